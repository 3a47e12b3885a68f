//! One `run_pipeline` call's shared state and its stages: orientation, the stages of one
//! resolution, one registration and the renders it is guided by.

use super::rotation::*;
use super::*;
use crate::config::*;
use crate::orientation::{OrientationSearch, search_orientation};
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
    pub(super) cfg: &'a PipelineConfig,
    pub(super) device: Device,
    pub(super) infer_device: &'a Device,
    pub(super) control: &'a RunControl,
}

/// The semantic guidance of one stage: the loss term and what it was made from.
pub(super) struct Guide {
    pub(super) loss: Box<dyn stablescore_register::Loss>,
    pub(super) prior: Option<Prior>,
    pub(super) record: GuideRecord,
}

/// The layout prior's pull: its term, starting weight and the share of the run over which
/// the weight fades to 0.
pub(super) struct Prior {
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
    /// The 2D model, required for semantic guidance and the rotation search.
    pub(super) fn model(&self, what: &str) -> anyhow::Result<&LoadedModel> {
        self.model
            .ok_or_else(|| anyhow::anyhow!("{what} needs a 2D model"))
    }

    /// The candidate rotation R turns the source to face like the target. The *target* is
    /// turned by R^T instead (about its centre), so the camera rig keeps seeing the source
    /// (the mesh the user supplies as the reference, usually facing the front view) as it
    /// is; the registered vertices are turned back by R at the end. Correspondences are
    /// barycentric on the target's faces, which the rotation does not change.
    pub(super) fn with_rotation_search(
        &self,
        source: &Mesh,
        target: &Mesh,
        search: &RotationSearch,
    ) -> anyhow::Result<PipelineOutput> {
        let model = self.model("the rotation search")?;
        let t = Instant::now();
        let sf = Similarity::unit_frame(&source.v, &source.f);
        let tf = Similarity::unit_frame(&target.v, &target.f);
        let choice = search_rotation(
            &sf.map_mesh(source),
            &tf.map_mesh(target),
            model,
            self.cfg,
            search,
            self.infer_device,
        )?;
        let search_s = t.elapsed().as_secs_f64();
        let mut out = self.turned(source, target, choice.matrix())?;
        out.timings
            .insert("rotation_search_s".to_string(), search_s);
        out.rotation = Some(choice);
        Ok(out)
    }

    /// [`with_rotation_search`](Self::with_rotation_search) with the full
    /// [`OrientationSearch`].
    pub(super) fn with_orientation_search(
        &self,
        source: &Mesh,
        target: &Mesh,
        search: &OrientationSearch,
    ) -> anyhow::Result<PipelineOutput> {
        let model = self.model("the orientation search")?;
        let t = Instant::now();
        let sf = Similarity::unit_frame(&source.v, &source.f);
        let tf = Similarity::unit_frame(&target.v, &target.f);
        let choice = search_orientation(
            &sf.map_mesh(source),
            &tf.map_mesh(target),
            model,
            self.cfg,
            search,
            self.infer_device,
        )?;
        let search_s = t.elapsed().as_secs_f64();
        let mut out = if choice.angle_deg == 0.0 {
            self.resolutions(source, target)?
        } else {
            self.turned(source, target, choice.matrix())?
        };
        out.timings
            .insert("orientation_search_s".to_string(), search_s);
        out.orientation = Some(choice);
        Ok(out)
    }

    /// Registers `source` onto `target` turned by `r^T` about its centre (`r` turns the
    /// source to face like the target), and turns the registered vertices back by `r`.
    pub(super) fn turned(
        &self,
        source: &Mesh,
        target: &Mesh,
        r: DMat3,
    ) -> anyhow::Result<PipelineOutput> {
        let tf = Similarity::unit_frame(&target.v, &target.f);
        let turned = Mesh {
            v: target
                .v
                .iter()
                .map(|p| tf.from_unit(r.transpose() * tf.to_unit(*p)))
                .collect(),
            ..target.clone()
        };
        let mut out = self.resolutions(source, &turned)?;
        let tf_turned = Similarity::unit_frame(&turned.v, &turned.f);
        for p in &mut out.result.vertices {
            *p = tf.from_unit(r * tf_turned.to_unit(*p));
        }
        out.result.target_frame = tf;
        Ok(out)
    }

    /// The refinement stages (one without `refine_rounds`).
    pub(super) fn stages(&self, source: &Mesh, target: &Mesh) -> anyhow::Result<PipelineOutput> {
        let cfg = self.cfg;
        let stages = cfg.refine_rounds + 1;
        if stages == 1 || cfg.guidance == Guidance::None {
            return self.stage(source, target, self.control, None);
        }
        let total = self.control.iterations.unwrap_or(cfg.register.iterations);
        anyhow::ensure!(
            total >= stages,
            "{total} iterations cannot be split into {stages} refinement stages"
        );
        let mut current = source.clone();
        let mut timings = BTreeMap::new();
        let mut iterations_run = 0;
        for stage in 0..stages {
            let iters = total / stages + usize::from(stage < total % stages);
            let ctl = RunControl {
                iterations: Some(iters),
                ..self.control.clone()
            };
            let mut out = self.stage(&current, target, &ctl, None)?;
            for (k, v) in &out.timings {
                *timings.entry(k.clone()).or_insert(0.0) += v;
            }
            iterations_run += out.result.iterations_run;
            if stage + 1 == stages || out.result.stopped_early {
                out.result.iterations_run = iterations_run;
                out.timings = timings;
                out.timings
                    .insert("refine_stages".to_string(), (stage + 1) as f64);
                return Ok(out);
            }
            current = Mesh {
                v: out.result.vertices.clone(),
                ..source.clone()
            };
        }
        unreachable!("the last stage returns")
    }

    /// A copy of the shared references (for a job with other settings).
    pub(super) fn clone_ref(&self) -> Job<'_> {
        Job {
            model: self.model,
            cfg: self.cfg,
            device: self.device.clone(),
            infer_device: self.infer_device,
            control: self.control,
        }
    }

    /// One registration: set-up (started from `carry` when given), the guidance term, the
    /// run.
    pub(super) fn stage(
        &self,
        source: &Mesh,
        target: &Mesh,
        control: &RunControl,
        carry: Option<&ProxyDeformation>,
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
            Guidance::None => None,
            Guidance::Flow | Guidance::Corr3d => {
                Some(self.guidance(&reg, source, target, &mut timings)?)
            }
        };
        let record = match guide {
            Some(g) => {
                reg.add_loss(self.cfg.register.lambda_flow, g.loss);
                if let Some(p) = g.prior {
                    reg.add_fading_loss(p.weight, p.fade, p.loss);
                }
                g.record
            }
            None => GuideRecord::default(),
        };
        let t = Instant::now();
        let result = reg.run(control)?;
        timings.insert("register_s".to_string(), t.elapsed().as_secs_f64());
        Ok(PipelineOutput {
            result,
            source_views: record.source_views,
            target_views: record.target_views,
            flows: record.flows,
            cameras: record.cameras,
            timings,
            rotation: None,
            orientation: None,
            corr3d_matches: record.corr3d_matches,
            refined_maps: None,
            before_patch_fit: None,
        })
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
