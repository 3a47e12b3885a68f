//! What every stage shares, the stage dispatch, one guided registration and the renders
//! it is guided by.

use super::guidance::RawFlows;
use super::state::State;
use super::*;
use crate::landmarks::orient::{choice_from_landmarks, landmark_turn};
use crate::orientation::{angle_deg, long_axis_up, search_orientation};
use crate::patch_fit::{PatchAnchor, fit_patches_with};
use crate::plan::*;
use crate::spectral::refine_spectral;
use crate::views::*;
use burn::prelude::Device;
use glam::DMat3;
use stablescore_infer::flow::SemanticFlow;
use stablescore_infer::model::LoadedModel;
use stablescore_infer::{ImageKind, ViewImage};
use stablescore_mesh::Mesh;
use stablescore_register::frame::Similarity;
use stablescore_register::multires::{ProxyDeformation, carry_over};
use stablescore_register::{Registrar, RunControl};
use stablescore_render::{Camera, Raster};
use std::collections::BTreeMap;
use std::time::Instant;

/// What every stage of one [`run_pipeline`] call shares.
pub(super) struct Job<'a> {
    pub(super) model: Option<&'a LoadedModel>,
    pub(super) cfg: &'a Plan,
    pub(super) device: Device,
    pub(super) infer_device: &'a Device,
    pub(super) control: &'a RunControl,
    pub(super) run: &'a RunContext,
    /// The run's diagnostics in the working frame of the stage that runs.
    pub(super) diagnostics: Diagnostics,
    /// The landmarks on the working meshes of the stage that runs.
    pub(super) landmarks: Option<Arc<LandmarkPoints>>,
}

/// The landmarks as the stages see them: their source points (input topology) and
/// positions on the working source, their target positions on the working target, and
/// their weights from the check.
pub(super) struct LandmarkPoints {
    pub(super) source_points: Vec<stablescore_mesh::geodesic::SurfacePoint>,
    pub(super) source: Vec<glam::DVec3>,
    pub(super) target: Vec<glam::DVec3>,
    pub(super) weights: Vec<f64>,
    /// The orientation's proposal landmarks, not the user's: each stage keeps only those
    /// its flows' inlier anchors near them agree with (at `landmarks.proposal_weight` of
    /// the term's weight), and the patch fit none.
    pub(super) from_proposal: bool,
}

impl LandmarkPoints {
    pub(super) fn new(
        l: &crate::landmarks::Landmarks,
        source: &Mesh,
        target: &Mesh,
        check: &crate::landmarks::LandmarkCheck,
    ) -> Self {
        let (s, t) = l.positions(source, target);
        Self {
            source_points: l.pairs.iter().map(|p| p.source).collect(),
            source: s,
            target: t,
            weights: check.weights.clone(),
            from_proposal: false,
        }
    }
}

/// The semantic guidance of one stage: the loss term and what it was made from.
pub(super) struct Guide {
    pub(super) loss: Box<dyn stablescore_register::Loss>,
    pub(super) prior: Option<Prior>,
    pub(super) record: GuideRecord,
    /// Per proposal landmark, whether the flows' inlier anchors near it agree with it
    /// (`None`: no proposal landmarks, or no anchors to judge them).
    pub(super) proposal_agreed: Option<Vec<bool>>,
}

/// The layout prior's pull: its term, starting weight and the share of the run over which
/// the weight fades to 0.
pub(super) struct Prior {
    /// The placements the pull is made of (the articulated start fits them).
    pub(super) matches: Vec<crate::corr3d::VertexMatch>,
    pub(super) loss: Box<dyn stablescore_register::Loss>,
    pub(super) weight: f64,
    pub(super) fade: f64,
}

/// What a guidance term was made from (reported in [`PipelineOutput`]).
#[derive(Default)]
pub(super) struct GuideRecord {
    pub(super) source_views: Vec<ViewImage>,
    pub(super) target_views: Vec<ViewImage>,
    pub(super) flows: Vec<SemanticFlow>,
    pub(super) cameras: Vec<Camera>,
    pub(super) corr3d_matches: usize,
    pub(super) summary: GuideSummary,
}

/// Both meshes rendered under the shared rig (unit frames) for the 2D model.
pub(super) struct Renders {
    pub(super) cameras: Vec<Camera>,
    pub(super) source_rasters: Vec<Raster>,
    pub(super) source_images: Vec<ViewImage>,
    pub(super) target_rasters: Vec<Raster>,
    pub(super) target_images: Vec<ViewImage>,
}

impl Job<'_> {
    /// The 2D model, required for semantic guidance and the orientation search.
    pub(super) fn model(&self, what: &str) -> anyhow::Result<&LoadedModel> {
        self.model
            .ok_or_else(|| anyhow::anyhow!("{what} needs a 2D model"))
    }

    /// A copy of the shared references with other settings and control.
    pub(super) fn with<'b>(&'b self, cfg: &'b Plan, control: &'b RunControl) -> Job<'b> {
        Job {
            model: self.model,
            cfg,
            device: self.device.clone(),
            infer_device: self.infer_device,
            control,
            run: self.run,
            diagnostics: self.diagnostics.clone(),
            landmarks: self.landmarks.clone(),
        }
    }

    /// Runs one stage of the plan on `state`.
    pub(super) fn run_stage(
        &self,
        stage: &Stage,
        state: &mut State,
        report: &mut StageReport,
    ) -> anyhow::Result<()> {
        match stage {
            Stage::Frame(f) => self.frame(f, state, report),
            Stage::Orient(o) => self.orient(o, state, report),
            Stage::Register(r) => match r.resolution {
                Resolution::Proxy => self.proxy(state, report),
                Resolution::Fine => self.fine(state, report),
                Resolution::Full => self.full(state, report),
            },
            Stage::Retry(rc) => self.retry(rc, state, report),
            Stage::PatchFit(pc) => {
                // (A stopped run skips this stage: see the stage loop.)
                let out = state.out.as_mut().ok_or_else(no_registration)?;
                // Landmarks hold their patches (pinned in the fit, vetoed if moved away);
                // not the ones the check found wrong.
                let anchors: Vec<PatchAnchor> = match &self.landmarks {
                    Some(l) if !l.from_proposal => l
                        .source_points
                        .iter()
                        .zip(&l.target)
                        .zip(&l.weights)
                        .filter(|(_, w)| **w >= 1.0)
                        .map(|((&point, &goal), _)| PatchAnchor { point, goal })
                        .collect(),
                    _ => Vec::new(),
                };
                let slack = self.cfg.landmarks.patch_fit_slack;
                let fit = fit_patches_with(
                    &state.source,
                    &state.target,
                    &out.result.vertices,
                    pc,
                    &anchors,
                    slack,
                )?;
                out.before_patch_fit =
                    Some(std::mem::replace(&mut out.result.vertices, fit.vertices));
                // The registration's Jacobian field no longer describes the vertices.
                out.result.field = None;
                let r = &fit.report;
                for (k, v) in [
                    ("patch_fit_s", r.seconds),
                    ("patch_fit_patches", r.patches as f64),
                    ("patch_fit_turned", r.turned as f64),
                    ("patch_fit_score", r.mean_score),
                    ("patch_fit_shift", r.mean_shift),
                    ("patch_fit_landmark_vetoes", r.landmark_vetoes as f64),
                ] {
                    report.metrics.insert(k.to_string(), v);
                }
                Ok(())
            }
            Stage::Spectral(sc) => {
                let t = Instant::now();
                let out = state.out.as_mut().ok_or_else(no_registration)?;
                // The final NJF stage continues the registration's own Jacobians (when no
                // patch fit replaced the vertices); otherwise only the maps are refined.
                let r = refine_spectral(
                    &state.source,
                    &state.target,
                    &out.result,
                    &self.cfg.register,
                    sc,
                    self.device.clone(),
                    self.control,
                )?;
                for (k, v) in r.timings {
                    report.metrics.insert(format!("spectral_{k}"), v);
                }
                report
                    .metrics
                    .insert("spectral_s".to_string(), t.elapsed().as_secs_f64());
                out.result.vertices = r.vertices;
                out.refined_maps = Some((r.forward, r.backward));
                Ok(())
            }
        }
    }

    /// The frame stage: the up axis given, or detected: the source's long axis; when the source has none (a
    /// crouch), the target's, since the two files of a pair usually come from one tool.
    /// A source standing along Y keeps +Y whatever the target does (the orientation
    /// stage turns a lying target).
    fn frame(
        &self,
        f: &FrameConfig,
        state: &mut State,
        report: &mut StageReport,
    ) -> anyhow::Result<()> {
        let along = |m: &Mesh| long_axis_up(m, f.min_elongation, f.up_tolerance_deg);
        let level = self
            .model
            .is_some_and(|m| m.config.frame == stablescore_infer::BodyFrame::Level);
        let (up, from) = match f.up {
            UpChoice::Axis(a) => (a, None),
            // A level model's characters (quadrupeds) lie along a horizontal long axis: the
            // files' +Y is kept (`--up` turns others).
            UpChoice::Auto if level => (UpAxis::PosY, Some("the level 2D model: +Y kept")),
            UpChoice::Auto => match along(&state.source) {
                Some(a) => (a, Some("the source's long axis")),
                None => match along(&state.target) {
                    Some(a) => (a, Some("the target's long axis (the source has none)")),
                    None => (UpAxis::PosY, None),
                },
            },
        };
        let detected = from.is_some() && up != UpAxis::PosY;
        if up != UpAxis::PosY {
            state.set_up(up, detected)?;
        }
        report.note = Some(match from {
            Some(w) => format!("up {} (from {w})", up.name()),
            None => format!("up {}", up.name()),
        });
        Ok(())
    }

    /// The orientation stage: the target turned to face like the source. With three or more
    /// landmarks (not found wrong, not on a line) their fit gives a turn: without a 2D model
    /// it is the stage's answer; with one, the search runs as usual and the landmarks'
    /// turn replaces its choice when the two differ by more than `landmarks.override_deg`.
    /// Without a model or landmarks the quick check steps aside.
    fn orient(
        &self,
        o: &OrientationSearch,
        state: &mut State,
        report: &mut StageReport,
    ) -> anyhow::Result<()> {
        let sf = Similarity::unit_frame(&state.source.v, &state.source.f);
        let tf = Similarity::unit_frame(&state.target.v, &state.target.f);
        let lm = self.landmarks.as_ref().and_then(|l| {
            let s: Vec<_> = l.source.iter().map(|p| sf.to_unit(*p)).collect();
            let t: Vec<_> = l.target.iter().map(|p| tf.to_unit(*p)).collect();
            landmark_turn(&s, &t, &l.weights)
        });
        if let Some(t) = &lm {
            report
                .metrics
                .insert("landmark_turn_deg".into(), t.angle_deg);
            report
                .metrics
                .insert("landmark_fit_residual".into(), t.residual);
            report
                .metrics
                .insert("landmarks_used".into(), t.used as f64);
        }
        let lc = &self.cfg.landmarks;
        if self.model.is_none() {
            match &lm {
                Some(t) => {
                    let choice = if t.angle_deg < lc.aligned_deg {
                        choice_from_landmarks(DMat3::IDENTITY, "landmarks: aligned", t)
                    } else {
                        state.turn_target(t.rotation)?;
                        choice_from_landmarks(t.rotation, "landmarks", t)
                    };
                    state.orientation = Some(choice);
                    return Ok(());
                }
                None if o.quick || self.cfg.guidance == Guidance::Landmarks => {
                    report.note = Some(
                        "skipped: no 2D model, and fewer than 3 landmarks off a line".to_string(),
                    );
                    return Ok(());
                }
                None => {}
            }
        }
        let model = self.model("the orientation search")?;
        // Files that lay along another axis carry no facing: the pose-blind proposals join,
        // with landmarks too (SCAPE, 5 landmarks: all 16 pairs 3.44 without them, 2.72 with
        // the curvature-ranked proposals; docs/benchmarks.md, "Landmarks").
        let proposals_for_detected_up =
            !o.intrinsic.enabled && o.intrinsic.when_up_detected && state.up_detected;
        let search = if proposals_for_detected_up {
            report.note = Some(format!(
                "intrinsic proposals on: the up axis {} was detected",
                state.up.name()
            ));
            let mut s = o.clone();
            s.intrinsic.enabled = true;
            std::borrow::Cow::Owned(s)
        } else {
            std::borrow::Cow::Borrowed(o)
        };
        let t = Instant::now();
        let mut choice = search_orientation(
            &sf.map_mesh(&state.source),
            &tf.map_mesh(&state.target),
            model,
            self.cfg,
            &search,
            self.infer_device,
        )?;
        report.metrics.insert(
            "orientation_search_s".to_string(),
            t.elapsed().as_secs_f64(),
        );
        if let Some(l) = &lm {
            let apart = angle_deg(choice.matrix().transpose() * l.rotation);
            report
                .metrics
                .insert("landmarks_vs_search_deg".into(), apart);
            if apart > lc.override_deg {
                let mut from_lm = choice_from_landmarks(l.rotation, "landmarks over the search", l);
                from_lm.source_up = choice.source_up.clone();
                from_lm.candidates = std::mem::take(&mut choice.candidates);
                choice = from_lm;
            }
        }
        if choice.angle_deg != 0.0 {
            state.turn_target(choice.matrix())?;
        }
        state.orientation = Some(choice);
        Ok(())
    }

    /// One registration: set-up (started from `carry` when given), the guidance term (its
    /// raw flows taken from `cache` when filled, and left there), the run.
    pub(super) fn stage(
        &self,
        source: &Mesh,
        target: &Mesh,
        control: &RunControl,
        carry: Option<&ProxyDeformation>,
        cache: Option<&mut Option<RawFlows>>,
    ) -> anyhow::Result<PipelineOutput> {
        let mut timings = BTreeMap::new();
        let t = Instant::now();
        let mut reg = Registrar::new(
            source,
            target,
            self.cfg.register.clone(),
            self.device.clone(),
            ("source", "target"),
        )?;
        if let Some(c) = carry {
            let field = carry_over(c, &reg)?;
            reg.start_from(field)?;
        }
        timings.insert("setup_s".to_string(), t.elapsed().as_secs_f64());
        let guide = match self.cfg.guidance {
            // A carried deformation with no iterations to run needs no guidance.
            _ if control.iterations == Some(0) && carry.is_some() => None,
            Guidance::None | Guidance::Landmarks => None,
            Guidance::Flow | Guidance::Corr3d => {
                Some(self.guidance(&reg, source, target, &mut timings, cache)?)
            }
        };
        let mut agreed = None;
        let record = match guide {
            Some(g) => {
                agreed = g.proposal_agreed;
                reg.add_loss(self.cfg.register.lambda_flow, g.loss);
                if let Some(p) = g.prior {
                    if let (None, Some(cfg)) = (carry, &self.cfg.articulated_start) {
                        self.articulated_start(&mut reg, &p.matches, cfg, &mut timings)?;
                    }
                    reg.add_fading_loss(p.weight, p.fade, p.loss);
                }
                g.record
            }
            None => GuideRecord::default(),
        };
        // The landmarks pull at full weight from the first iteration of every stage that
        // runs iterations (proxy, retry, fine, full).
        let runs = !(control.iterations == Some(0) && carry.is_some());
        // The proposal's landmarks only as the guidance judged them (none without its
        // geodesic filter, no term when it kept none); `agreed` comes only with them.
        let weights: Option<Vec<f64>> = self.landmarks.as_ref().and_then(|l| match &agreed {
            Some(a) => {
                let n = a.iter().filter(|&&ok| ok).count();
                timings.insert("proposal_landmarks_agreed".to_string(), n as f64);
                let w: Vec<f64> = l
                    .weights
                    .iter()
                    .zip(a)
                    .map(|(w, &ok)| if ok { *w } else { 0.0 })
                    .collect();
                (n > 0).then_some(w)
            }
            None => (!l.from_proposal).then(|| l.weights.clone()),
        });
        if let (Some(l), Some(weights), true) = (
            &self.landmarks,
            &weights,
            runs && self.cfg.landmarks.weight > 0.0,
        ) {
            let t = Instant::now();
            let loss = crate::landmarks::LandmarkLoss::for_registrar(
                &reg,
                &l.source,
                &l.target,
                weights,
                self.cfg.register.chamfer.eps,
                &self.device,
            )?;
            let share = if l.from_proposal {
                self.cfg.landmarks.proposal_weight
            } else {
                1.0
            };
            reg.add_loss(self.cfg.landmarks.weight * share, Box::new(loss));
            timings.insert("landmarks_s".to_string(), t.elapsed().as_secs_f64());
        }
        let t = Instant::now();
        let result = reg.run(control)?;
        timings.insert("register_s".to_string(), t.elapsed().as_secs_f64());
        Ok(PipelineOutput {
            plan: self.cfg.clone(),
            result,
            source_views: record.source_views,
            target_views: record.target_views,
            flows: record.flows,
            cameras: record.cameras,
            timings,
            stages: Vec::new(),
            frame: FrameReport {
                up: "+y".to_string(),
                detected: false,
            },
            orientation: None,
            corr3d_matches: record.corr3d_matches,
            guide: record.summary,
            refined_maps: None,
            before_patch_fit: None,
            landmarks: None,
        })
    }

    /// Starts `reg` from the articulated start of the layout prior's `matches` when it
    /// applies (`articulated_*` in `timings`).
    fn articulated_start(
        &self,
        reg: &mut Registrar,
        matches: &[crate::corr3d::VertexMatch],
        cfg: &crate::articulated_start::ArticulatedStartConfig,
        timings: &mut BTreeMap<String, f64>,
    ) -> anyhow::Result<()> {
        let t = Instant::now();
        let (field, report) = crate::articulated_start::articulated_start(
            reg.source_vertices(),
            reg.source_faces(),
            reg.solver(),
            reg.target_vertices(),
            matches,
            cfg,
        )?;
        if let Some(field) = field {
            reg.start_posed(field)?;
        }
        for (k, v) in [
            ("used", f64::from(u8::from(report.used))),
            ("fitted_cells", report.fitted_cells as f64),
            ("max_turn_deg", report.max_turn_deg),
            ("cost_ratio", report.cost_ratio),
            ("s", t.elapsed().as_secs_f64()),
        ] {
            timings.insert(format!("articulated_{k}"), v);
        }
        Ok(())
    }

    /// Renders both meshes (unit frames of `reg`) for the 2D model: normal maps, or colour
    /// renders of the input meshes' appearance for an RGB model.
    pub(super) fn render(
        &self,
        model: &LoadedModel,
        reg: &Registrar,
        source: &Mesh,
        target: &Mesh,
    ) -> anyhow::Result<Renders> {
        let kind = model.config.image_kind;
        check_input(kind, source, target)?;
        let src = Mesh::new(reg.source_vertices().to_vec(), reg.source_faces().to_vec());
        let tgt = Mesh::new(reg.target_vertices().to_vec(), reg.target_faces().to_vec());
        let appearance = (kind == ImageKind::Rgb).then(|| {
            (
                reg.source_frame().map_mesh(source),
                reg.target_frame().map_mesh(target),
            )
        });
        let input = match &appearance {
            Some((a, b)) => Input::Rgb(a, b),
            None => Input::Normal,
        };
        let (cameras, s, t) =
            render_pair(&src, &tgt, &self.cfg.views, self.cfg.render_size, input)?;
        let (source_rasters, source_images) = s.into_iter().unzip();
        let (target_rasters, target_images) = t.into_iter().unzip();
        Ok(Renders {
            cameras,
            source_rasters,
            source_images,
            target_rasters,
            target_images,
        })
    }
}

fn no_registration() -> anyhow::Error {
    anyhow::anyhow!("the plan ran no registration at full resolution before this stage")
}
