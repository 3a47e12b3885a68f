//! Spectral refinement of the registration's map (beyond the paper): ZoomOut
//! ([`stablescore_mesh::zoomout`]) started from the registration, in both directions, then
//! a short NJF stage pulled by the refined correspondences so that the registered mesh (and
//! the transfers built on it) agree with the refined map.
//!
//! The registration gets the global layout right (which limb is which, where the
//! spectral methods flip left and right); ZoomOut, started from it, removes the local
//! errors the Chamfer and flow terms leave (a limb placed a little off, sliding along the
//! body). Both meshes are welded first (`clean`), so UV seams do not split the spectrum;
//! the maps are returned on the input meshes.

use std::collections::BTreeMap;
use std::time::Instant;

use burn::prelude::Device;
use glam::DVec3;
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::{CleanOptions, CleanResult, clean};
use stablescore_mesh::geodesic::SurfacePoint;
use stablescore_mesh::knn::PointKnn;
use stablescore_mesh::spectral::{LbOptions, lb_eigen};
use stablescore_mesh::zoomout::{ZoomOutOptions, surface_points, zoomout};
use stablescore_register::correspond::{eval_point, project_onto};
use stablescore_register::{RegisterConfig, Registrar, RegistrationResult, RunControl};

use crate::corr3d::{Corr3dLoss, VertexMatch};

/// Which embedding of the source's connectivity its eigenbasis is computed on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceBasis {
    /// The source as given.
    Source,
    /// The registered source (source connectivity, the target's shape): nearly isometric
    /// to the target, so the two spectra agree even for very different bodies.
    Registered,
}

/// Settings of the spectral refinement.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpectralConfig {
    pub basis: SourceBasis,
    /// ZoomOut schedule `k = k0, k0 + step, ..., k_max`.
    pub k0: usize,
    pub k_max: usize,
    pub step: usize,
    /// Iterations of the final NJF stage pulled by the refined map (0: keep the registered
    /// mesh as it is; the maps are refined either way).
    pub final_iterations: usize,
    /// Weight of the refined correspondences in that stage.
    pub lambda_corr: f64,
    /// Its learning rate, as a fraction of the registration's.
    pub lr_scale: f64,
    /// Take the maps from the final stage's mesh (closest points, continuous) instead of
    /// ZoomOut's vertex-level surface points (only with `final_iterations > 0`).
    pub project_final: bool,
}

impl Default for SpectralConfig {
    fn default() -> Self {
        Self {
            basis: SourceBasis::Registered,
            k0: 20,
            k_max: 100,
            step: 5,
            final_iterations: 200,
            lambda_corr: 10.0,
            lr_scale: 0.3,
            project_final: true,
        }
    }
}

/// The refined maps on the input meshes, and the registered vertices that agree with them.
pub struct SpectralRefinement {
    /// Per input source vertex: a point of the target.
    pub forward: Vec<SurfacePoint>,
    /// Per input target vertex: a point of the source (input faces).
    pub backward: Vec<SurfacePoint>,
    /// Per input source vertex, target frame (the final stage's result).
    pub vertices: Vec<DVec3>,
    pub timings: BTreeMap<String, f64>,
}

/// Surface points `welded` (per vertex of `from`'s welded mesh, on `to`'s welded faces) per
/// input vertex of `from`, on `to`'s input faces; `fallback` for vertices the welding
/// dropped.
fn on_input(
    welded: &[SurfacePoint],
    from: &CleanResult,
    to: &CleanResult,
    fallback: &[SurfacePoint],
) -> Vec<SurfacePoint> {
    from.vertex_map
        .iter()
        .enumerate()
        .map(|(i, &m)| match welded.get(m as usize) {
            Some(p) => (to.face_map[p.0 as usize], p.1),
            None => fallback[i],
        })
        .collect()
}

/// A welded copy of `m` with maps back to `m`'s faces.
fn welded(m: &Mesh) -> CleanResult {
    clean(m, &CleanOptions::default())
}

/// Refines `result` (a registration of `source` onto `target`, vertices in the target's
/// frame). `device` (autodiff) runs the final stage with the registration's settings `reg`.
pub fn refine_spectral(
    source: &Mesh,
    target: &Mesh,
    result: &RegistrationResult,
    reg: &RegisterConfig,
    cfg: &SpectralConfig,
    device: Device,
    control: &RunControl,
) -> anyhow::Result<SpectralRefinement> {
    let mut timings = BTreeMap::new();
    let t = Instant::now();
    let cs = welded(source);
    let ct = welded(target);
    anyhow::ensure!(
        !cs.mesh.f.is_empty() && !ct.mesh.f.is_empty(),
        "spectral refinement: a mesh has no faces left after cleaning"
    );
    // Registered positions of the welded source's vertices.
    let mut reg_v = vec![DVec3::ZERO; cs.mesh.v.len()];
    for (i, &m) in cs.vertex_map.iter().enumerate() {
        if m != u32::MAX {
            reg_v[m as usize] = result.vertices[i];
        }
    }
    let basis_v = match cfg.basis {
        SourceBasis::Source => &cs.mesh.v,
        SourceBasis::Registered => &reg_v,
    };
    let (spec_s, spec_t) = rayon::join(
        || lb_eigen(basis_v, &cs.mesh.f, cfg.k_max, &LbOptions::default()),
        || lb_eigen(&ct.mesh.v, &ct.mesh.f, cfg.k_max, &LbOptions::default()),
    );
    let (spec_s, spec_t) = (spec_s?, spec_t?);
    timings.insert("spectrum_s".to_string(), t.elapsed().as_secs_f64());

    let t = Instant::now();
    let knn_t = PointKnn::new(&ct.mesh.v)?;
    let knn_r = PointKnn::new(&reg_v)?;
    let s2t: Vec<u32> = knn_t
        .nearest_many(&reg_v)
        .iter()
        .map(|h| h.0 as u32)
        .collect();
    let t2s: Vec<u32> = knn_r
        .nearest_many(&ct.mesh.v)
        .iter()
        .map(|h| h.0 as u32)
        .collect();
    let zo = ZoomOutOptions {
        k0: cfg.k0,
        k_max: cfg.k_max,
        step: cfg.step,
        ..ZoomOutOptions::default()
    };
    let refined = zoomout(&spec_s, &spec_t, &s2t, Some(&t2s), &zo)?;
    let fwd = surface_points(
        &spec_s,
        &spec_t,
        &ct.mesh.f,
        refined.fmap_s2t.as_ref(),
        &refined.source_to_target,
        zo.adjoint,
    )?;
    let bwd = surface_points(
        &spec_t,
        &spec_s,
        &cs.mesh.f,
        refined.fmap_t2s.as_ref(),
        &refined.target_to_source,
        zo.adjoint,
    )?;
    timings.insert("zoomout_s".to_string(), t.elapsed().as_secs_f64());

    // On the input meshes (welded faces keep their corners' order); vertices the welding
    // dropped keep the registration's closest-point map.
    let registered = Mesh::new(result.vertices.clone(), source.f.clone());
    let fallback_fwd = project_onto(&target.v, &target.f, &registered.v, "target")?;
    let fallback_bwd = project_onto(&registered.v, &registered.f, &target.v, "registered mesh")?;
    let forward = on_input(&fwd, &cs, &ct, &fallback_fwd);
    let backward = on_input(&bwd, &ct, &cs, &fallback_bwd);

    // The final stage: the registration continued from its own Jacobians, pulled by the
    // refined points (goals in the target's unit frame).
    let mut vertices = result.vertices.clone();
    if cfg.final_iterations > 0
        && let Some(field) = &result.field
    {
        let t = Instant::now();
        let fine = RegisterConfig {
            learning_rate: reg.learning_rate * cfg.lr_scale,
            lambda_identity_start: reg.lambda_identity_end,
            ..reg.clone()
        };
        let mut r = Registrar::new(source, target, fine, device.clone(), ("source", "target"))?;
        r.start_from(field.clone())?;
        let tf = r.target_frame();
        // The registrar's cleaned source is the same welding as `cs` (same options).
        let goals: Vec<DVec3> = fwd
            .iter()
            .map(|p| tf.to_unit(eval_point(&ct.mesh.v, &ct.mesh.f, p)))
            .collect();
        anyhow::ensure!(
            goals.len() == r.source_vertices().len(),
            "spectral refinement: welded source has {} vertices, the registration {}",
            goals.len(),
            r.source_vertices().len()
        );
        let matches = VertexMatch::identity(goals.len());
        let loss = Corr3dLoss::new(&matches, &goals, reg.chamfer.eps, &device)?;
        r.add_loss(cfg.lambda_corr, Box::new(loss));
        let ctl = RunControl {
            iterations: Some(cfg.final_iterations),
            ..control.clone()
        };
        vertices = r.run(&ctl)?.vertices;
        timings.insert("final_stage_s".to_string(), t.elapsed().as_secs_f64());
        if cfg.project_final {
            let reg_final = Mesh::new(vertices.clone(), source.f.clone());
            let forward = project_onto(&target.v, &target.f, &vertices, "target")?;
            let backward = project_onto(&reg_final.v, &reg_final.f, &target.v, "registered mesh")?;
            return Ok(SpectralRefinement {
                forward,
                backward,
                vertices,
                timings,
            });
        }
    }
    Ok(SpectralRefinement {
        forward,
        backward,
        vertices,
        timings,
    })
}
