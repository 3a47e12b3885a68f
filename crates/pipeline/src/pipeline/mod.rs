//! The executor of a [`Plan`]: one loop over its stages, passing one [`State`] along.
//!
//! - `state`: the working meshes (turned once by the frame and orientation stages), the
//!   stages' results, and the one undo of the turns on the outputs;
//! - `job`: what every stage shares, and one guided registration;
//! - `register_stages`: the proxy, retry, fine and full registration stages;
//! - `guidance`: flows (computed once per proxy stage and reused by the retry), filters,
//!   the layout prior.

use crate::landmarks::{LandmarkCheck, LandmarkReport, Landmarks, check_landmarks};
use crate::oracle::OracleMap;
use crate::orientation::OrientationChoice;
use crate::plan::{Plan, StageKind};
use burn::prelude::Device;
use glam::DVec3;
use stablescore_infer::ViewImage;
use stablescore_infer::flow::SemanticFlow;
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_mesh::geodesic::SurfacePoint;
use stablescore_register::{RegistrationResult, RunControl};
use stablescore_render::Camera;
use std::collections::BTreeMap;
use std::sync::Arc;

mod guidance;
mod job;
mod register_stages;
mod state;

pub use crate::prepare::*;
pub use crate::views::*;
pub use guidance::WRONG_MATCH_DISTANCE;
use job::*;
use state::State;

/// Ground-truth experiments only (benchmarks): never part of a user's plan.
#[derive(Clone, Debug, Default)]
pub struct Diagnostics {
    /// Take the semantic flows from this ground-truth map instead of the 2D model (the
    /// oracle diagnostic, [`crate::oracle`]). The frame and orientation stages run as they
    /// would without it (the map follows their turns), so the two runs differ in the flows
    /// alone.
    pub oracle: Option<Arc<OracleMap>>,
    /// Measure the share of flow pixels whose match is wrong against this ground truth
    /// (more than [`WRONG_MATCH_DISTANCE`] from the true point), before and after the
    /// filters; reported as `match_*` metrics. Changes nothing else.
    pub match_truth: Option<Arc<OracleMap>>,
}

impl Diagnostics {
    /// The same diagnostics for meshes moved by `source_map` and `target_map`.
    pub fn mapped(
        &self,
        source_map: impl Fn(DVec3) -> DVec3 + Copy,
        target_map: impl Fn(DVec3) -> DVec3 + Copy,
    ) -> anyhow::Result<Self> {
        let map = |m: &Option<Arc<OracleMap>>| -> anyhow::Result<Option<Arc<OracleMap>>> {
            m.as_ref()
                .map(|o| o.mapped(source_map, target_map).map(Arc::new))
                .transpose()
        };
        Ok(Self {
            oracle: map(&self.oracle)?,
            match_truth: map(&self.match_truth)?,
        })
    }
}

/// What one run has besides its plan: the stop flag and progress, work made beforehand,
/// and the diagnostics.
#[derive(Clone, Default)]
pub struct RunContext {
    pub control: RunControl,
    /// The source's decimations made beforehand ([`SourcePreparation`], e.g. once for a
    /// batch of targets); used when they were made from this source with these settings,
    /// otherwise they are made again.
    pub prepared: Option<Arc<SourcePreparation>>,
    /// The user's landmarks on the input meshes (run-time data, like the meshes; the
    /// plan's `landmarks` settings say how they are weighed).
    pub landmarks: Option<Arc<Landmarks>>,
    pub diagnostics: Diagnostics,
}

impl RunContext {
    /// A run with this control and nothing else.
    pub fn new(control: RunControl) -> Self {
        Self {
            control,
            ..Self::default()
        }
    }
}

/// What one stage did: its name, wall-clock seconds and named figures (counts, distortions,
/// seconds of its parts). `note` says why a stage had nothing to do.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct StageReport {
    pub stage: String,
    pub seconds: f64,
    pub metrics: BTreeMap<String, f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

impl StageReport {
    fn new(kind: StageKind) -> Self {
        Self {
            stage: kind.name().to_string(),
            ..Self::default()
        }
    }
}

/// The frame the job worked in: the up axis both meshes were turned by.
#[derive(Clone, Debug, serde::Serialize)]
pub struct FrameReport {
    /// `+y` when the meshes were taken as they are.
    pub up: String,
    /// Whether it was detected from the source's shape (`up = "auto"`).
    pub detected: bool,
}

/// What the job returns besides the registration itself.
pub struct PipelineOutput {
    /// The plan that ran.
    pub plan: Plan,
    /// The registration; its vertices are in the input target's frame.
    pub result: RegistrationResult,
    /// Per view: source and target renders (unit frames of the working meshes) and the
    /// semantic flow (empty without flow guidance).
    pub source_views: Vec<ViewImage>,
    pub target_views: Vec<ViewImage>,
    pub flows: Vec<SemanticFlow>,
    pub cameras: Vec<Camera>,
    /// Every stage's metrics in one map (later stages win on equal names), for tables.
    pub timings: BTreeMap<String, f64>,
    /// One report per stage of the plan, in order.
    pub stages: Vec<StageReport>,
    /// The up axis the job worked with.
    pub frame: FrameReport,
    /// The outcome of the orientation stage, when it ran.
    pub orientation: Option<OrientationChoice>,
    /// Number of 3D vertex matches (`corr3d` guidance).
    pub corr3d_matches: usize,
    /// What the last registration stage's guidance found (the retry reads it).
    pub guide: GuideSummary,
    /// The spectrally refined maps (forward: per source vertex a target point; backward:
    /// per target vertex a source point), when the plan has the spectral stage.
    pub refined_maps: Option<(Vec<SurfacePoint>, Vec<SurfacePoint>)>,
    /// The registered vertices before the patch fit, when it ran (benchmarks compare both).
    pub before_patch_fit: Option<Vec<DVec3>>,
    /// The landmarks' check, and their residuals once the maps are made
    /// ([`crate::runner::PairRunner`]); `None` without landmarks.
    pub landmarks: Option<LandmarkReport>,
}

/// What a registration stage's guidance found, for the stages after it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GuideSummary {
    /// The geodesic filter's distortion of the consistent matches (its anchors), the
    /// retry's reference; `None` without the filter.
    pub inlier_distortion: Option<f64>,
    /// The flows were the cached ones of an earlier run on the same renders (no 2D model
    /// run).
    pub flows_cached: bool,
}

/// Registers `source` onto `target` by running `plan`'s stages in order. `device` runs the
/// registration (autodiff), and `infer_device` the 2D model (plain). `model` is needed for
/// flow guidance and the orientation search.
pub fn run_pipeline(
    source: &Mesh,
    target: &Mesh,
    model: Option<&LoadedModel>,
    plan: &Plan,
    run: &RunContext,
    device: Device,
    infer_device: &Device,
) -> anyhow::Result<PipelineOutput> {
    plan.check("the plan")?;
    if run.diagnostics.oracle.is_some() {
        anyhow::ensure!(
            plan.guidance == crate::plan::Guidance::Flow,
            "the oracle flow needs the flow guidance"
        );
    }
    anyhow::ensure!(
        plan.guidance != crate::plan::Guidance::Landmarks
            || run.landmarks.as_ref().is_some_and(|l| !l.is_empty()),
        "the landmarks guidance needs landmarks (--landmarks FILE, or --source-landmarks S \
         --target-landmarks T)"
    );
    let t = std::time::Instant::now();
    let landmarks = match &run.landmarks {
        Some(l) if !l.is_empty() => {
            l.check_meshes(source, target)?;
            let check = check_landmarks(source, target, l, &plan.landmarks)?;
            for w in &check.wrong {
                anyhow::ensure!(
                    !plan.landmarks.strict,
                    "{} (strict landmarks: fix or drop it)",
                    w.describe()
                );
                eprintln!(
                    "warning: {}; its weight is multiplied by {} (--strict-landmarks makes this an error)",
                    w.describe(),
                    plan.landmarks.wrong_weight
                );
            }
            Some((l.clone(), check, t.elapsed().as_secs_f64()))
        }
        _ => None,
    };
    let mut job = Job {
        model,
        cfg: plan,
        device,
        infer_device,
        control: &run.control,
        run,
        diagnostics: run.diagnostics.clone(),
        landmarks: None,
    };
    let mut state = State::new(source, target, &run.diagnostics);
    // The sure proposal's landmarks, once the orientation has kept its turn.
    let mut from_proposal: Option<(Landmarks, LandmarkCheck)> = None;
    for stage in &plan.stages {
        job.diagnostics = state.diagnostics.clone();
        job.landmarks = match (&landmarks, &from_proposal) {
            (Some((l, c, _)), _) => Some(LandmarkPoints::new(l, &state.source, &state.target, c)),
            (None, Some((l, c))) => Some(LandmarkPoints {
                from_proposal: true,
                ..LandmarkPoints::new(l, &state.source, &state.target, c)
            }),
            (None, None) => None,
        }
        .map(Arc::new);
        let t = std::time::Instant::now();
        let mut report = StageReport::new(stage.kind());
        // Stopped (Ctrl-C, or a caller's flag): the optional stages are skipped, so the
        // result comes soon; a registration stage stops at its first iteration.
        let optional = matches!(
            stage.kind(),
            StageKind::Orient | StageKind::Retry | StageKind::PatchFit | StageKind::Spectral
        );
        if optional && run.control.stopped() {
            report.note = Some("skipped: the run was stopped".to_string());
            state.reports.push(report);
            continue;
        }
        job.run_stage(stage, &mut state, &mut report)?;
        if stage.kind() == StageKind::Orient && landmarks.is_none() {
            from_proposal = proposal_landmarks(source, target, &state, &plan.landmarks)?;
            if let Some((l, c)) = &from_proposal {
                let m = &mut report.metrics;
                m.insert("proposal_landmarks".into(), l.len() as f64);
                m.insert("proposal_landmarks_wrong".into(), c.wrong.len() as f64);
            }
        }
        report.seconds = t.elapsed().as_secs_f64();
        state.reports.push(report);
    }
    let mut out = state.finish(plan, source, target)?;
    out.landmarks = landmarks.map(|(_, check, seconds)| LandmarkReport {
        check,
        check_s: seconds,
        residuals: Vec::new(),
    });
    Ok(out)
}

/// The landmarks of the sure proposal whose turn the orientation kept
/// ([`crate::orientation::OrientationChoice::proposal_extremities`]), the first
/// `cfg.from_proposal`, checked as the user's are (on the input meshes: the working meshes
/// share their vertices); `None` when off or there are fewer than 3.
fn proposal_landmarks(
    source: &Mesh,
    target: &Mesh,
    state: &State,
    cfg: &crate::landmarks::LandmarkConfig,
) -> anyhow::Result<Option<(Landmarks, LandmarkCheck)>> {
    let pairs = match &state.orientation {
        Some(o) if cfg.from_proposal >= 3 => &o.proposal_extremities,
        _ => return Ok(None),
    };
    let n = cfg.from_proposal.min(pairs.len());
    if n < 3 {
        return Ok(None);
    }
    // Each vertex at a corner of a face that uses it (a sketch sample always has one).
    let (s, t): (Vec<u32>, Vec<u32>) = pairs[..n].iter().copied().unzip();
    let points = stablescore_register::correspond::vertex_points;
    let (Ok(sp), Ok(tp)) = (
        points(&source.f, source.v.len(), &s),
        points(&target.f, target.v.len(), &t),
    ) else {
        return Ok(None);
    };
    let pairs: Vec<crate::landmarks::LandmarkPair> = sp
        .into_iter()
        .zip(tp)
        .enumerate()
        .map(|(k, (source, target))| crate::landmarks::LandmarkPair {
            name: format!("proposal {}", k + 1),
            source,
            target,
        })
        .collect();
    let l = Landmarks { pairs };
    let check = check_landmarks(source, target, &l, cfg)?;
    Ok(Some((l, check)))
}

/// The turn a registration made: the rigid fit of the source's vertices onto their
/// registered positions (area-weighted, the target's frame), and its angle in degrees (the
/// retry stage reports it as `proxy_check_turn_deg`). The orientation stage turned the
/// target to face like the source, so this is what the registration found left to turn:
/// 2.5-14 degrees on the SCAPE pairs that register, 24-29 on two SCAPE failures, and 5-67 on
/// the 48 template-tier pairs, which register well (28 of them above 20: between poses the
/// registration turns the body itself). It says neither which way the right turn lies nor
/// whether the map is right: a report.
pub fn registration_turn(source: &Mesh, registered: &[DVec3]) -> (glam::DMat3, f64) {
    let w = stablescore_mesh::ops::mass_matrix(&source.v, &source.f);
    let (r, _) = crate::articulated_start::rigid_fit(&source.v, registered, &w);
    (r, crate::orientation::angle_deg(r))
}

/// Metric distortion (unit frames) of the map `source -> target` that sends each source
/// vertex to the target vertex nearest its registered position `registered` (the target's
/// frame), measured from `samples` geodesic farthest-point samples of the source.
pub fn registration_distortion(
    source: &Mesh,
    registered: &[DVec3],
    target: &Mesh,
    samples: usize,
) -> anyhow::Result<f64> {
    Ok(distortions(source, registered, target, samples, false)?.0)
}

/// [`registration_distortion`] both ways: `(forward, backward)`, the backward map sending
/// each target vertex to the source vertex whose registered position is nearest it,
/// measured from `samples` samples of the target. A target part that no source part was
/// registered onto takes its images from a neighbour's: the forward map may keep the
/// distances while the backward one cannot.
pub fn registration_distortions(
    source: &Mesh,
    registered: &[DVec3],
    target: &Mesh,
    samples: usize,
) -> anyhow::Result<(f64, f64)> {
    let (forward, backward) = distortions(source, registered, target, samples, true)?;
    Ok((forward, backward.unwrap_or(f64::NAN)))
}

fn distortions(
    source: &Mesh,
    registered: &[DVec3],
    target: &Mesh,
    samples: usize,
    both: bool,
) -> anyhow::Result<(f64, Option<f64>)> {
    use stablescore_mesh::geodesic::{EdgeGraph, map_distortion};
    crate::patch_fit::ensure_one_per_vertex("registration_distortion", registered, source)?;
    let nearest = |points: &[DVec3], queries: &[DVec3]| -> anyhow::Result<Vec<u32>> {
        let knn = stablescore_mesh::knn::PointKnn::new(points)?;
        Ok(knn
            .nearest_many(queries)
            .iter()
            .map(|h| h.0 as u32)
            .collect())
    };
    let forward = nearest(&target.v, registered)?;
    let backward = both.then(|| nearest(registered, &target.v)).transpose()?;
    let (gs, gt) = rayon::join(
        || EdgeGraph::new(&source.v, &source.f),
        || EdgeGraph::new(&target.v, &target.f),
    );
    let (gs, gt) = (gs?, gt?);
    let scale = |m: &Mesh| {
        stablescore_mesh::ops::face_areas(&m.v, &m.f)
            .iter()
            .sum::<f64>()
            .sqrt()
    };
    let (ss, st) = (scale(source), scale(target));
    let samples_s = gs.farthest_point_sampling(samples, 0);
    let d_forward = map_distortion(&gs, &gt, &forward, &samples_s, ss, st);
    let d_backward = backward.map(|map| {
        let samples_t = gt.farthest_point_sampling(samples, 0);
        map_distortion(&gt, &gs, &map, &samples_t, st, ss)
    });
    Ok((d_forward, d_backward))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::landmarks::LandmarkConfig;

    #[test]
    fn proposal_landmarks_are_the_extremities_pairs_at_their_vertices() {
        let (v, f) = stablescore_mesh::ops::primitives::grid(6, 5, 0.2, 0.2);
        let source = Mesh::new(v.clone(), f.clone());
        let target = Mesh::new(v.iter().map(|p| *p * 2.0).collect(), f);
        let mut state = State::new(&source, &target, &Diagnostics::default());
        let cfg = |n: usize| LandmarkConfig {
            from_proposal: n,
            ..LandmarkConfig::default()
        };
        // No orientation yet: none.
        assert!(
            proposal_landmarks(&source, &target, &state, &cfg(5))
                .unwrap()
                .is_none()
        );
        let turn = crate::landmarks::orient::LandmarkTurn {
            rotation: glam::DMat3::IDENTITY,
            angle_deg: 0.0,
            residual: 0.0,
            used: 0,
        };
        let mut choice =
            crate::landmarks::orient::choice_from_landmarks(glam::DMat3::IDENTITY, "t", &turn);
        choice.proposal_extremities = vec![(0, 29), (5, 24), (24, 5), (29, 0), (14, 15)];
        state.orientation = Some(choice);
        let (l, check) = proposal_landmarks(&source, &target, &state, &cfg(4))
            .unwrap()
            .expect("4 pairs asked for, 5 there");
        assert_eq!(l.len(), 4);
        assert_eq!(check.weights.len(), 4);
        assert_eq!(l.pairs[0].name, "proposal 1");
        let (ps, pt) = l.positions(&source, &target);
        for (k, &(s, t)) in [(0u32, 29u32), (5, 24), (24, 5), (29, 0)]
            .iter()
            .enumerate()
        {
            assert!(ps[k].distance(source.v[s as usize]) < 1e-12, "source {k}");
            assert!(pt[k].distance(target.v[t as usize]) < 1e-12, "target {k}");
        }
        // Off, or fewer than 3 asked for.
        for n in [0, 2] {
            let got = proposal_landmarks(&source, &target, &state, &cfg(n)).unwrap();
            assert!(got.is_none(), "from_proposal = {n}");
        }
        // Fewer than 3 extremities: none.
        if let Some(o) = state.orientation.as_mut() {
            o.proposal_extremities.truncate(2);
        }
        assert!(
            proposal_landmarks(&source, &target, &state, &cfg(5))
                .unwrap()
                .is_none()
        );
    }
}
