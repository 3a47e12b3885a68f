//! The whole Stable-SCore job: renders, semantic flow, flow-guided registration.

use std::collections::BTreeMap;
use std::time::Instant;

use burn::prelude::Device;
use glam::DVec3;
use rayon::prelude::*;
use stablescore_infer::ViewImage;
use stablescore_infer::flow::{FlowConfig, SemanticFlow, semantic_flows};
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_register::{RegisterConfig, Registrar, RegistrationResult, RunControl};
use stablescore_render::{self as render, BACKGROUND, Camera, Raster, RigConfig, ViewRig};

use crate::consensus::{ConsensusConfig, multiview_consensus};
use crate::flow_loss::{FlowLoss, FlowTarget};

/// What guides the registration besides geometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Guidance {
    /// Multi-view semantic flow from the 2D model (the paper's method).
    Flow,
    /// Geometry only (Chamfer, normals, regularizers).
    None,
}

/// Settings of the end-to-end job (the registration's own settings are in `register`).
#[derive(Clone, Debug)]
pub struct PipelineConfig {
    pub register: RegisterConfig,
    pub guidance: Guidance,
    /// Camera rig `(azimuth, elevation)` in degrees, shared by source and target.
    pub views: Vec<(f64, f64)>,
    /// Square render size of the views fed to the 2D model and of the flow maps.
    pub render_size: u32,
    pub flow: FlowConfig,
    /// Flow pixels whose match similarity is below this are not used.
    pub min_confidence: f32,
    /// At most this many flow pixels per view enter the loss (regular subsample).
    pub max_pixels_per_view: usize,
    /// Drop flow pixels that disagree with the other views (`None`: keep all). Off by
    /// default: on two template pairs it did not lower the error (the 2D model's left/right
    /// confusions are consistent across views; see docs/benchmarks.md).
    pub consensus: Option<ConsensusConfig>,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            register: RegisterConfig::default(),
            guidance: Guidance::Flow,
            views: render::default_views(),
            render_size: 256,
            flow: FlowConfig::default(),
            min_confidence: 0.0,
            max_pixels_per_view: 4000,
            consensus: None,
        }
    }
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
}

/// Renders `v`/`f` as two-sided camera-space normal maps (the model's "Normal" input) under
/// every camera, with the rasterization kept for the flow loss.
pub fn render_views(v: &[DVec3], f: &[[u32; 3]], cameras: &[Camera]) -> Vec<(Raster, ViewImage)> {
    cameras
        .iter()
        .map(|cam| {
            let raster = render::rasterize(v, f, cam);
            let mut normal = render::normal_map(&raster, v, f, cam, true);
            render::face_camera(&mut normal, &raster);
            let mask = raster.face.iter().map(|&x| x != BACKGROUND).collect();
            let view = ViewImage {
                width: raster.width as usize,
                height: raster.height as usize,
                pixels: normal,
                mask,
            };
            (raster, view)
        })
        .collect()
}

/// Registers `source` onto `target`. `device` runs the registration (autodiff), and
/// `infer_device` the 2D model (plain). `model` is needed for flow guidance.
pub fn run_pipeline(
    source: &Mesh,
    target: &Mesh,
    model: Option<&LoadedModel>,
    cfg: &PipelineConfig,
    device: Device,
    infer_device: &Device,
    control: &RunControl,
) -> anyhow::Result<PipelineOutput> {
    let mut timings = BTreeMap::new();
    let t0 = Instant::now();
    let mut reg = Registrar::new(
        source,
        target,
        cfg.register.clone(),
        device.clone(),
        ("source", "target"),
    )?;
    timings.insert("setup_s".to_string(), t0.elapsed().as_secs_f64());

    let mut source_views = Vec::new();
    let mut target_views = Vec::new();
    let mut flows = Vec::new();
    let mut cameras = Vec::new();
    if cfg.guidance == Guidance::Flow {
        let model = model.ok_or_else(|| anyhow::anyhow!("flow guidance needs a 2D model"))?;
        let t = Instant::now();
        let src = Mesh::new(reg.source_vertices().to_vec(), reg.source_faces().to_vec());
        let tgt = Mesh::new(reg.target_vertices().to_vec(), reg.target_faces().to_vec());
        let rig_cfg = RigConfig {
            width: cfg.render_size,
            height: cfg.render_size,
            ..Default::default()
        };
        let rig = ViewRig::for_meshes(&[&src, &tgt], &cfg.views, &rig_cfg)?;
        cameras = rig.cameras.clone();
        let (s, tv) = rayon::join(
            || render_views(&src.v, &src.f, &cameras),
            || render_views(&tgt.v, &tgt.f, &cameras),
        );
        let (src_rasters, src_imgs): (Vec<Raster>, Vec<ViewImage>) = s.into_iter().unzip();
        let (tgt_rasters, tgt_imgs): (Vec<Raster>, Vec<ViewImage>) = tv.into_iter().unzip();
        timings.insert("render_s".to_string(), t.elapsed().as_secs_f64());

        let t = Instant::now();
        let pairs: Vec<(&ViewImage, &ViewImage)> = src_imgs.iter().zip(&tgt_imgs).collect();
        flows = semantic_flows(model, &pairs, &cfg.flow, infer_device)?;
        timings.insert("flow_s".to_string(), t.elapsed().as_secs_f64());

        if let Some(c) = &cfg.consensus {
            let t = Instant::now();
            let keep = multiview_consensus(
                &src_rasters,
                &src.v,
                &src.f,
                &tgt_rasters,
                &tgt.v,
                &tgt.f,
                &flows,
                c,
            );
            for (fl, k) in flows.iter_mut().zip(&keep) {
                for (valid, &ok) in fl.valid.iter_mut().zip(k) {
                    *valid &= ok;
                }
            }
            timings.insert("consensus_s".to_string(), t.elapsed().as_secs_f64());
        }
        let targets: Vec<FlowTarget> = flows
            .par_iter()
            .map(|fl| FlowTarget {
                width: fl.width,
                height: fl.height,
                flow: fl.flow.clone(),
                weight: fl
                    .valid
                    .iter()
                    .zip(&fl.confidence)
                    .map(|(&ok, &c)| {
                        if ok && c >= cfg.min_confidence {
                            1.0
                        } else {
                            0.0
                        }
                    })
                    .collect(),
            })
            .collect();
        let loss = FlowLoss::new(
            &src.v,
            &src.f,
            &cameras,
            &src_rasters,
            &targets,
            cfg.max_pixels_per_view,
            &device,
        )?;
        reg.add_loss(cfg.register.lambda_flow, Box::new(loss));
        source_views = src_imgs;
        target_views = tgt_imgs;
    }
    let t = Instant::now();
    let result = reg.run(control)?;
    timings.insert("register_s".to_string(), t.elapsed().as_secs_f64());
    Ok(PipelineOutput {
        result,
        source_views,
        target_views,
        flows,
        cameras,
        timings,
    })
}
