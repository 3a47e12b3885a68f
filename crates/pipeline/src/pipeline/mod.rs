//! The whole Stable-SCore job: renders, semantic flow, flow-guided registration.
//!
//! Split by stage: `job` (shared state, orientation, the stages of one resolution),
//! `resolutions` (coarse to fine), `guidance` (flows, filters, layout prior), `rotation`.

use crate::orientation::OrientationChoice;
use crate::patch_fit::fit_patches;
use crate::spectral::{SpectralConfig, refine_spectral};
use burn::prelude::Device;
use glam::DVec3;
use stablescore_infer::ViewImage;
use stablescore_infer::flow::SemanticFlow;
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_mesh::geodesic::SurfacePoint;
use stablescore_register::frame::Similarity;
use stablescore_register::{RegistrationResult, RunControl};
use stablescore_render::Camera;
use std::collections::BTreeMap;
use std::time::Instant;

mod guidance;
mod job;
mod resolutions;
mod rotation;

pub use crate::config::*;
pub use crate::prepare::*;
pub use crate::views::*;
pub use guidance::WRONG_MATCH_DISTANCE;
use job::*;
pub use rotation::*;

/// Metric distortion (unit frames) of the map `source -> target` that sends each source
/// vertex to the target vertex nearest its registered position `registered` (the target's
/// frame), measured from `samples` geodesic farthest-point samples of the source.
pub fn registration_distortion(
    source: &Mesh,
    registered: &[DVec3],
    target: &Mesh,
    samples: usize,
) -> anyhow::Result<f64> {
    use stablescore_mesh::geodesic::{EdgeGraph, map_distortion};
    anyhow::ensure!(
        registered.len() == source.v.len(),
        "registration_distortion: {} registered positions for {} source vertices",
        registered.len(),
        source.v.len()
    );
    let knn = stablescore_mesh::knn::PointKnn::new(&target.v)?;
    let map: Vec<u32> = knn
        .nearest_many(registered)
        .iter()
        .map(|h| h.0 as u32)
        .collect();
    let (gs, gt) = rayon::join(
        || EdgeGraph::new(&source.v, &source.f),
        || EdgeGraph::new(&target.v, &target.f),
    );
    let (gs, gt) = (gs?, gt?);
    let samples = gs.farthest_point_sampling(samples, 0);
    let scale = |m: &Mesh| {
        stablescore_mesh::ops::face_areas(&m.v, &m.f)
            .iter()
            .sum::<f64>()
            .sqrt()
    };
    Ok(map_distortion(
        &gs,
        &gt,
        &map,
        &samples,
        scale(source),
        scale(target),
    ))
}

/// What the job returns besides the registration itself.
pub struct PipelineOutput {
    pub result: RegistrationResult,
    /// Per view: source and target renders (unit frame) and the semantic flow (empty
    /// without flow guidance).
    pub source_views: Vec<ViewImage>,
    pub target_views: Vec<ViewImage>,
    pub flows: Vec<SemanticFlow>,
    pub cameras: Vec<Camera>,
    /// Seconds per stage.
    pub timings: BTreeMap<String, f64>,
    /// The initial rotation applied to the source, when searched.
    pub rotation: Option<RotationChoice>,
    /// The outcome of the full orientation search, when run.
    pub orientation: Option<OrientationChoice>,
    /// Number of 3D vertex matches (`corr3d` guidance).
    pub corr3d_matches: usize,
    /// The spectrally refined maps (forward: per source vertex a target point; backward:
    /// per target vertex a source point), when [`PipelineConfig::spectral`] is set.
    pub refined_maps: Option<(Vec<SurfacePoint>, Vec<SurfacePoint>)>,
    /// The registered vertices before the patch fit, when it ran (benchmarks compare both).
    pub before_patch_fit: Option<Vec<DVec3>>,
}

/// Registers `source` onto `target`. `device` runs the registration (autodiff), and
/// `infer_device` the 2D model (plain). `model` is needed for flow guidance.
///
/// With `cfg.refine_rounds = k > 0` the iterations are split into `k + 1` stages: after each
/// stage the *deformed* source is re-rendered and matched to the target again, and the next
/// stage registers that deformed mesh (source topology) with the new flows. Once the poses
/// roughly agree, the 2D matches are between near-identical views and so more reliable
/// than the first ones.
pub fn run_pipeline(
    source: &Mesh,
    target: &Mesh,
    model: Option<&LoadedModel>,
    cfg: &PipelineConfig,
    device: Device,
    infer_device: &Device,
    control: &RunControl,
) -> anyhow::Result<PipelineOutput> {
    if cfg.oracle.is_some() {
        anyhow::ensure!(
            cfg.up == UpAxis::PosY
                && cfg.rotation_search.is_none()
                && cfg.orientation.as_ref().is_none_or(|o| o.quick)
                && cfg.refine_rounds == 0
                && cfg.guidance == Guidance::Flow,
            "the oracle flow needs the flow guidance on the meshes as given (no rotation or orientation search, no refinement stages, +Y up)"
        );
    }
    // The default orientation handling also stands a source from a Z-up tool upright
    // (both meshes turned, as with `up`), before the target is turned to face like it.
    if cfg.up == UpAxis::PosY
        && model.is_some()
        && cfg.oracle.is_none()
        && let Some(o) = cfg.orientation.as_ref().filter(|o| o.quick)
        && let Some(up) = crate::orientation::source_up_axis(source, o)
    {
        let inner = PipelineConfig { up, ..cfg.clone() };
        let mut out = run_pipeline(source, target, model, &inner, device, infer_device, control)?;
        if let Some(c) = &mut out.orientation {
            c.source_up = if up == UpAxis::PosX { "+x" } else { "+z" }.to_string();
        }
        return Ok(out);
    }
    if cfg.up != UpAxis::PosY {
        // Turn both meshes so the given up axis is +Y, run, and turn the results back.
        let u = cfg.up.to_y_up();
        let turn = |m: &Mesh| Mesh {
            v: m.v.iter().map(|p| u * *p).collect(),
            ..m.clone()
        };
        let inner = PipelineConfig {
            up: UpAxis::PosY,
            ..cfg.clone()
        };
        let mut out = run_pipeline(
            &turn(source),
            &turn(target),
            model,
            &inner,
            device,
            infer_device,
            control,
        )?;
        let ut = u.transpose();
        for p in &mut out.result.vertices {
            *p = ut * *p;
        }
        out.result.target_frame = Similarity::unit_frame(&target.v, &target.f);
        return Ok(out);
    }
    let job = Job {
        model,
        cfg,
        device,
        infer_device,
        control,
    };
    // The cheap default orientation handling (`quick`) steps aside where it cannot run:
    // without a 2D model, and for the oracle flows (the meshes as given).
    let orientation = cfg
        .orientation
        .as_ref()
        .filter(|o| !(o.quick && (model.is_none() || cfg.oracle.is_some())));
    let mut out = match (orientation, &cfg.rotation_search) {
        (Some(o), _) => job.with_orientation_search(source, target, o)?,
        (None, Some(search)) => job.with_rotation_search(source, target, search)?,
        (None, None) => job.resolutions(source, target)?,
    };
    // The spectral refinement (opt-in) continues the registration's own Jacobians and
    // replaces the registered mesh: it takes the place of the patch fit.
    if let Some(pc) = &cfg.patch_fit
        && cfg.spectral.is_none()
        && !out.result.stopped_early
    {
        let fit = fit_patches(source, target, &out.result.vertices, pc)?;
        out.before_patch_fit = Some(std::mem::replace(&mut out.result.vertices, fit.vertices));
        // The registration's Jacobian field no longer describes the vertices.
        out.result.field = None;
        let r = &fit.report;
        for (k, v) in [
            ("patch_fit_s", r.seconds),
            ("patch_fit_patches", r.patches as f64),
            ("patch_fit_turned", r.turned as f64),
            ("patch_fit_score", r.mean_score),
            ("patch_fit_shift", r.mean_shift),
        ] {
            out.timings.insert(k.to_string(), v);
        }
    }
    if let Some(sc) = &cfg.spectral {
        let t = Instant::now();
        // The final stage continues the registration's own Jacobians, which describe a map
        // of the input source onto the input target only without rotation search and
        // refinement stages; otherwise only the maps are refined.
        let sc = SpectralConfig {
            final_iterations: if cfg.rotation_search.is_none()
                && out.orientation.as_ref().is_none_or(|o| o.angle_deg == 0.0)
                && cfg.refine_rounds == 0
            {
                sc.final_iterations
            } else {
                0
            },
            ..sc.clone()
        };
        let r = refine_spectral(
            source,
            target,
            &out.result,
            &cfg.register,
            &sc,
            job.device.clone(),
            control,
        )?;
        for (k, v) in r.timings {
            out.timings.insert(format!("spectral_{k}"), v);
        }
        out.timings
            .insert("spectral_s".to_string(), t.elapsed().as_secs_f64());
        out.result.vertices = r.vertices;
        out.refined_maps = Some((r.forward, r.backward));
    }
    Ok(out)
}
