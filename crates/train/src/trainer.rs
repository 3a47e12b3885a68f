//! The training loop: pairs rendered on the fly by a loader thread, `L = L_con +
//! lambda_neg L_neg` minimised with AdamW, periodic validation and checkpoints, resume,
//! a progress bar, CSV logs, a loss plot, and a clean stop on a flag (Ctrl-C).
//!
//! Output directory layout:
//! - `log.csv` (per step), `val.csv` (per validation), `loss.png`;
//! - `checkpoint/{model.ssc, optim.bpk, state.json}` (full precision, resumable);
//! - `model.ssc`: the final weights in half precision (what ships in `models/`);
//! - `config.toml`: the configuration used.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, sync_channel};
use std::time::Instant;

use anyhow::{Context, bail};
use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};
use stablescore_infer::foundation::{
    FoundationConfig, FoundationModel, FrozenBackbone, adapter_from_bytes, adapter_to_bytes,
    load_frozen_dinov2,
};
use stablescore_infer::loss::paired_loss;
use stablescore_infer::model::{Corr2d, CorrespondenceModel, load_model, save_model};

/// Checkpoints, plots and configs go into a fresh folder: the mesh crate's atomic write,
/// creating it.
fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    Ok(stablescore_mesh::io::atomic_write_creating_dir(
        path, bytes,
    )?)
}
use stablescore_infer::{Backbone, ImageKind, ModelConfig, ViewImage};

use crate::batch::{point_batch, step_tensors};
use crate::config::{BackboneName, SourceName, TrainConfig};
use crate::data::{PairSource, SyntheticPairs, TemplatePairs, TrainPair};
use crate::plot::training_plot;
use crate::validate::{ValMetrics, evaluate_maps, raw_feature_maps};

/// What [`train`] needs besides the configuration.
pub struct TrainOptions {
    pub config: TrainConfig,
    pub out: PathBuf,
    /// A checkpoint directory (or its `state.json`) to continue from.
    pub resume: Option<PathBuf>,
    /// Fine-tune: start from this model file's weights (e.g. the shipped `models/corr2d.ssc`)
    /// with a fresh optimiser and schedule, instead of a random initialisation. Ignored with
    /// `resume`.
    pub init: Option<PathBuf>,
    /// Compute device without autodiff (training wraps it with autodiff).
    pub device: Device,
    /// Set (e.g. by a Ctrl-C handler) to save a checkpoint and stop after the current step.
    pub stop: Arc<AtomicBool>,
    pub progress: bool,
}

/// Summary of a run.
#[derive(Clone, Debug, Default)]
pub struct TrainReport {
    pub start_step: usize,
    /// Steps completed in total (including those before a resume).
    pub steps: usize,
    pub wall_s: f64,
    /// Mean wall time of one step in this run (data loading included).
    pub mean_step_s: f64,
    pub final_loss: f64,
    /// `(step, metrics)` of every validation in this run.
    pub val: Vec<(usize, ValMetrics)>,
    /// The raw normal-colour nearest-neighbour baseline on the validation set.
    pub baseline: ValMetrics,
    /// PCK of predicting the source pixel position itself (meaningful for same-camera pairs).
    pub identity: ValMetrics,
    pub interrupted: bool,
}

/// Resume state written next to the checkpoint weights.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CheckpointState {
    /// Next step to run.
    pub step: usize,
    pub config: TrainConfig,
}

/// Builds the pair source named by the configuration; `collection` is the folder of a
/// `source = "collection"` run (`train --collection DIR`).
pub fn build_source(
    cfg: &TrainConfig,
    collection: Option<&std::path::Path>,
) -> anyhow::Result<Arc<dyn PairSource>> {
    let size = cfg.model.input_size;
    Ok(match cfg.data.source {
        SourceName::Collection => {
            let root = collection.ok_or_else(|| {
                anyhow::anyhow!(
                    "data.source = \"collection\" needs the folder: `train --collection DIR`"
                )
            })?;
            let mut s = stablescore_data_gen::sampler2d::SamplerConfig {
                size: size as u32,
                rgb: false,
                p_same_shape: cfg.data.p_same_shape,
                ..Default::default()
            };
            s.camera.p_same = cfg.data.p_same_camera;
            Arc::new(
                crate::data::CollectionPairs::load(
                    root,
                    &cfg.data.collection,
                    s,
                    (
                        cfg.data.geodesic_samples,
                        &stablescore_data_gen::assets::cache_dir(),
                    ),
                    cfg.val.seed,
                )
                .with_context(|| format!("cannot load the collection {}", root.display()))?,
            )
        }
        SourceName::Synthetic => Arc::new(SyntheticPairs::new(size)),
        SourceName::Template => {
            let mut s = stablescore_data_gen::sampler2d::SamplerConfig {
                size: size as u32,
                rgb: false,
                p_same_shape: cfg.data.p_same_shape,
                p_extreme: cfg.data.p_extreme,
                ..Default::default()
            };
            s.camera.p_same = cfg.data.p_same_camera;
            s.pose_limits.p_hard = cfg.data.p_hard_pose;
            Arc::new(
                TemplatePairs::load(s, cfg.data.geodesic_samples)
                    .context("cannot load the template")?,
            )
        }
    })
}

/// SplitMix64 finaliser: decorrelated seeds from `(base, index)`.
pub fn mix_seed(base: u64, index: u64) -> u64 {
    stablescore_mesh::sample::splitmix64_mix(
        base ^ index
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(0x632B_E59B_D9B4_E019),
    )
}

/// Seed of training pair `k` of step `step` (disjoint in practice from validation seeds,
/// which are `val.seed + k`).
pub fn train_seed(cfg: &TrainConfig, step: usize, k: usize) -> u64 {
    mix_seed(cfg.train.seed, (step * cfg.train.batch_pairs + k) as u64)
}

/// The fixed held-out pairs.
pub fn validation_pairs(
    cfg: &TrainConfig,
    source: &dyn PairSource,
) -> anyhow::Result<Vec<TrainPair>> {
    (0..cfg.val.pairs)
        .map(|k| source.sample(cfg.val.seed + k as u64))
        .collect()
}

/// Validation metrics of `model` (any device; run without autodiff).
pub fn validate_model(
    model: &Corr2d,
    model_cfg: &ModelConfig,
    pairs: &[TrainPair],
    source: &dyn PairSource,
    max_points: usize,
    device: &Device,
) -> anyhow::Result<ValMetrics> {
    validate_net(
        model,
        model_cfg.image_kind,
        model_cfg.input_size,
        pairs,
        source,
        max_points,
        device,
    )
}

/// [`validate_model`] for any backbone.
pub fn validate_net<B: Backbone>(
    net: &CorrespondenceModel<B>,
    kind: ImageKind,
    input_size: usize,
    pairs: &[TrainPair],
    source: &dyn PairSource,
    max_points: usize,
    device: &Device,
) -> anyhow::Result<ValMetrics> {
    let views: Vec<&ViewImage> = pairs.iter().flat_map(|p| [&p.src, &p.tgt]).collect();
    let maps = net.embed_views(&views, kind, input_size, 8, device)?;
    Ok(evaluate_maps(pairs, &maps, source, max_points))
}

/// The raw-colour baseline on the embedding grid of the model (stride 2).
pub fn validate_raw(cfg: &TrainConfig, pairs: &[TrainPair], source: &dyn PairSource) -> ValMetrics {
    validate_raw_on(cfg.model.input_size / 2, cfg, pairs, source)
}

/// The raw-colour baseline on a `grid x grid` grid.
pub fn validate_raw_on(
    grid: usize,
    cfg: &TrainConfig,
    pairs: &[TrainPair],
    source: &dyn PairSource,
) -> ValMetrics {
    let views: Vec<&ViewImage> = pairs.iter().flat_map(|p| [&p.src, &p.tgt]).collect();
    let maps = raw_feature_maps(&views, ImageKind::Normal, grid);
    evaluate_maps(pairs, &maps, source, cfg.val.max_points)
}

/// What the training loop needs to know about a kind of model: how to build, save and load
/// it, and which parameters the optimiser steps.
pub trait NetKind {
    type Backbone: Backbone;
    fn image_kind(&self) -> ImageKind;
    fn input_size(&self) -> usize;
    /// A fresh model (on an autodiff `device` for training).
    fn init(&self, device: &Device) -> anyhow::Result<CorrespondenceModel<Self::Backbone>>;
    /// Writes the model file (`half`: f16 weights).
    fn save(
        &self,
        path: &Path,
        net: &CorrespondenceModel<Self::Backbone>,
        half: bool,
    ) -> anyhow::Result<()>;
    /// Reads a file written by [`save`](NetKind::save).
    fn load(
        &self,
        path: &Path,
        device: &Device,
    ) -> anyhow::Result<CorrespondenceModel<Self::Backbone>>;
    /// One optimiser step on the trainable parameters.
    fn step(
        &self,
        optim: &mut ModuleOptimizer,
        lr: f64,
        net: CorrespondenceModel<Self::Backbone>,
        grads: burn::tensor::Gradients,
    ) -> CorrespondenceModel<Self::Backbone>;
}

/// The default model: U-Net + adapter, everything trains.
pub struct UNetKind(pub ModelConfig);

impl NetKind for UNetKind {
    type Backbone = stablescore_infer::UNetBackbone;
    fn image_kind(&self) -> ImageKind {
        self.0.image_kind
    }
    fn input_size(&self) -> usize {
        self.0.input_size
    }
    fn init(&self, device: &Device) -> anyhow::Result<Corr2d> {
        self.0.init(device)
    }
    fn save(&self, path: &Path, net: &Corr2d, half: bool) -> anyhow::Result<()> {
        save_model(path, net, &self.0, half)
    }
    fn load(&self, path: &Path, device: &Device) -> anyhow::Result<Corr2d> {
        let m = load_model(path, device)?;
        // The body frame is not architecture: a human model may be fine-tuned into a level
        // (quadruped) one, which is saved with the configuration's frame.
        if m.config.clone().with_frame(self.0.frame) != self.0 {
            bail!(
                "{}: the model's architecture differs from the configuration's [model] section",
                path.display()
            );
        }
        Ok(m.model)
    }
    fn step(
        &self,
        optim: &mut ModuleOptimizer,
        lr: f64,
        net: Corr2d,
        grads: burn::tensor::Gradients,
    ) -> Corr2d {
        let grads = GradientsParams::from_grads(grads, &net);
        optim.step(lr, net, grads)
    }
}

/// An adapter on a frozen DINOv2 backbone: only the adapter trains; files hold only the
/// adapter (and the backbone's identity).
pub struct Dinov2Kind {
    pub frozen: FrozenBackbone,
    pub config: FoundationConfig,
    /// The weights directory (for error messages).
    pub weights: String,
}

impl Dinov2Kind {
    /// Loads the backbone named by `cfg.model` (frozen, on `device` without autodiff).
    pub fn load(cfg: &TrainConfig, device: &Device) -> anyhow::Result<Self> {
        let m = &cfg.model;
        let dir = m
            .backbone_weights
            .as_ref()
            .context("model.backbone = \"dinov2\" needs model.backbone_weights")?;
        let frozen = load_frozen_dinov2(dir, &m.backbone_layers, m.backbone_final_norm, device)?;
        let config = FoundationConfig {
            backbone: frozen.spec.clone(),
            adapter: m.model_config().adapter,
            input_size: m.input_size,
            image_kind: ImageKind::Normal,
        };
        config
            .validate()
            .context("[model] of the training config")?;
        Ok(Self {
            frozen,
            config,
            weights: dir.display().to_string(),
        })
    }

    fn frozen(&self) -> FrozenBackbone {
        FrozenBackbone {
            backbone: self.frozen.backbone.clone(),
            spec: self.frozen.spec.clone(),
        }
    }
}

impl NetKind for Dinov2Kind {
    type Backbone = stablescore_infer::dinov2::Dinov2Backbone;
    fn image_kind(&self) -> ImageKind {
        self.config.image_kind
    }
    fn input_size(&self) -> usize {
        self.config.input_size
    }
    fn init(&self, device: &Device) -> anyhow::Result<CorrespondenceModel<Self::Backbone>> {
        let c = &self.config;
        Ok(FoundationModel::init(
            self.frozen(),
            c.adapter.clone(),
            c.input_size,
            c.image_kind,
            device,
        )?
        .net)
    }
    fn save(
        &self,
        path: &Path,
        net: &CorrespondenceModel<Self::Backbone>,
        half: bool,
    ) -> anyhow::Result<()> {
        write_atomic(path, &adapter_to_bytes(net, &self.config, half)?)
    }
    fn load(
        &self,
        path: &Path,
        device: &Device,
    ) -> anyhow::Result<CorrespondenceModel<Self::Backbone>> {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Ok(adapter_from_bytes(
            &bytes,
            &path.display().to_string(),
            self.frozen(),
            &self.weights,
            device,
        )?
        .net)
    }
    fn step(
        &self,
        optim: &mut ModuleOptimizer,
        lr: f64,
        mut net: CorrespondenceModel<Self::Backbone>,
        grads: burn::tensor::Gradients,
    ) -> CorrespondenceModel<Self::Backbone> {
        let grads = GradientsParams::from_grads(grads, &net.adapter);
        net.adapter = optim.step(lr, net.adapter, grads);
        net
    }
}

/// Spawns the loader thread: batches for steps `start..end`, `prefetch` ahead.
fn spawn_loader(
    cfg: &TrainConfig,
    source: Arc<dyn PairSource>,
    start: usize,
    end: usize,
) -> Receiver<anyhow::Result<Vec<TrainPair>>> {
    let (tx, rx) = sync_channel(cfg.data.prefetch.max(1));
    let cfg = cfg.clone();
    std::thread::spawn(move || {
        for step in start..end {
            let batch: anyhow::Result<Vec<TrainPair>> = (0..cfg.train.batch_pairs)
                .map(|k| source.sample(train_seed(&cfg, step, k)))
                .collect();
            if tx.send(batch).is_err() {
                return; // trainer stopped
            }
        }
    });
    rx
}

fn optimizer(cfg: &TrainConfig) -> ModuleOptimizer {
    let t = &cfg.train;
    AdamWConfig::new()
        .with_weight_decay(t.weight_decay)
        .with_grad_clipping(
            (t.grad_clip > 0.0).then_some(GradientClippingConfig::Norm(t.grad_clip)),
        )
        .init()
}

/// Saves a resumable checkpoint into `dir` (each file atomically; `state.json` last).
pub fn save_checkpoint<K: NetKind>(
    kind: &K,
    dir: &Path,
    model: &CorrespondenceModel<K::Backbone>,
    optim: &ModuleOptimizer,
    cfg: &TrainConfig,
    next_step: usize,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    kind.save(&dir.join("model.ssc"), model, false)?;
    let bytes = optim
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("cannot serialise the optimizer state: {e}"))?;
    write_atomic(&dir.join("optim.bpk"), &bytes)?;
    let state = CheckpointState {
        step: next_step,
        config: cfg.clone(),
    };
    write_atomic(
        &dir.join("state.json"),
        serde_json::to_string_pretty(&state)?.as_bytes(),
    )
}

/// The model, optimiser and state of a checkpoint written by [`save_checkpoint`].
pub type Checkpoint<B> = (CorrespondenceModel<B>, ModuleOptimizer, CheckpointState);

/// Loads a checkpoint written by [`save_checkpoint`] onto `device` (autodiff for training).
pub fn load_checkpoint<K: NetKind>(
    kind: &K,
    path: &Path,
    cfg: &TrainConfig,
    device: &Device,
) -> anyhow::Result<Checkpoint<K::Backbone>> {
    let dir = if path.is_dir() {
        path.to_path_buf()
    } else {
        path.parent().unwrap_or(Path::new(".")).to_path_buf()
    };
    let state_path = dir.join("state.json");
    let text = std::fs::read_to_string(&state_path)
        .with_context(|| format!("cannot read {}", state_path.display()))?;
    let state: CheckpointState = serde_json::from_str(&text)
        .with_context(|| format!("{}: bad checkpoint state", state_path.display()))?;
    if state.config.model != cfg.model {
        bail!(
            "{}: checkpoint model architecture differs from the configuration's [model] section",
            state_path.display()
        );
    }
    let model = kind.load(&dir.join("model.ssc"), device)?;
    let optim_path = dir.join("optim.bpk");
    let bytes = std::fs::read(&optim_path)
        .with_context(|| format!("cannot read {}", optim_path.display()))?;
    let optim = optimizer(cfg)
        .from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| anyhow::anyhow!("{}: bad optimizer state: {e}", optim_path.display()))?;
    Ok((model, optim, state))
}

/// Appends a line to a CSV file, writing `header` first when the file is new.
fn append_csv(path: &Path, header: &str, line: &str) -> anyhow::Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    if new {
        writeln!(f, "{header}")?;
    }
    writeln!(f, "{line}").with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Reads numeric columns of a CSV written by this module (header skipped).
fn read_csv(path: &Path) -> Vec<Vec<f64>> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|x| x.trim().parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}

/// Redraws `loss.png` from the CSV logs.
pub fn write_plot(out: &Path, lambda_neg: f64) -> anyhow::Result<()> {
    let log = read_csv(&out.join("log.csv"));
    let val = read_csv(&out.join("val.csv"));
    let col = |rows: &[Vec<f64>], c: usize, scale: f64| -> Vec<(f64, f64)> {
        rows.iter()
            .filter(|r| r.len() > c)
            .map(|r| (r[0], r[c] * scale))
            .collect()
    };
    let img = training_plot(
        &col(&log, 1, 1.0),
        &col(&log, 2, 1.0),
        &col(&log, 3, lambda_neg),
        &col(&val, 1, 1.0),
        &col(&val, 2, 1.0),
        &col(&val, 3, 1.0),
    );
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    write_atomic(&out.join("loss.png"), &png)
}

/// Runs (or continues) a training run: the U-Net model, or an adapter on a frozen DINOv2
/// backbone when `model.backbone = "dinov2"`.
pub fn train(opts: &TrainOptions, source: Arc<dyn PairSource>) -> anyhow::Result<TrainReport> {
    let cfg = &opts.config;
    cfg.validate()?;
    match cfg.model.backbone {
        BackboneName::Unet => train_with(&UNetKind(cfg.model.model_config()), opts, source),
        BackboneName::Dinov2 => train_with(&Dinov2Kind::load(cfg, &opts.device)?, opts, source),
    }
}

/// [`train`] for one kind of model.
pub fn train_with<K: NetKind>(
    kind: &K,
    opts: &TrainOptions,
    source: Arc<dyn PairSource>,
) -> anyhow::Result<TrainReport> {
    let cfg = &opts.config;
    cfg.validate()?;
    let out = &opts.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    write_atomic(&out.join("config.toml"), cfg.to_toml()?.as_bytes())?;
    let base = opts.device.clone();
    let device = base.clone().autodiff();
    let (image_kind, input_size) = (kind.image_kind(), kind.input_size());

    let (mut model, mut optim, start) = match &opts.resume {
        Some(p) => {
            let (m, o, s) = load_checkpoint(kind, p, cfg, &device)?;
            (m, o, s.step)
        }
        None => match &opts.init {
            Some(p) => (kind.load(p, &device)?, optimizer(cfg), 0),
            None => (kind.init(&device)?, optimizer(cfg), 0),
        },
    };
    // Points are sampled on the embedding grid (stride 2 for the U-Net, 14 for DINOv2).
    let stride = model
        .backbone
        .level_strides()
        .last()
        .copied()
        .unwrap_or(1)
        .max(1);
    let grid = input_size / stride;
    let total = cfg.train.steps;
    let t0 = Instant::now();
    let val_pairs = validation_pairs(cfg, source.as_ref())?;
    let mut report = TrainReport {
        start_step: start,
        steps: start,
        baseline: validate_raw_on(grid, cfg, &val_pairs, source.as_ref()),
        identity: crate::validate::evaluate_identity(&val_pairs, grid, cfg.val.max_points),
        ..Default::default()
    };
    let val_csv = out.join("val.csv");
    let val_header = "step,pck05,pck10,flip_rate,mean_error,n_points";
    let run_val = |model: &CorrespondenceModel<K::Backbone>,
                   step: usize,
                   report: &mut TrainReport|
     -> anyhow::Result<ValMetrics> {
        let m = validate_net(
            &model.valid(),
            image_kind,
            input_size,
            &val_pairs,
            source.as_ref(),
            cfg.val.max_points,
            &base,
        )?;
        append_csv(
            &val_csv,
            val_header,
            &format!(
                "{step},{:.5},{:.5},{:.5},{:.5},{}",
                m.pck05, m.pck10, m.flip_rate, m.mean_error, m.n_points
            ),
        )?;
        report.val.push((step, m));
        Ok(m)
    };
    if start == 0 {
        run_val(&model, 0, &mut report)?;
    }
    let bar = if opts.progress {
        let b = indicatif::ProgressBar::new(total as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_position(start as u64);
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let rx = spawn_loader(cfg, source.clone(), start, total);
    let log_csv = out.join("log.csv");
    let ckpt_dir = out.join("checkpoint");
    let t_run = Instant::now();
    let mut step = start;
    let mut last_loss = f64::NAN;
    let mut ema_step = 0.0f64;
    while step < total {
        let t_step = Instant::now();
        let pairs = rx
            .recv()
            .context("the data loader stopped")?
            .with_context(|| format!("sampling the pairs of step {step}"))?;
        // Time spent waiting for data (0 when the loader keeps ahead).
        let data_s = t_step.elapsed().as_secs_f64();
        let points = point_batch(
            &pairs,
            source.as_ref(),
            grid,
            cfg.train.points_per_pair,
            cfg.train.unmatched_points,
            cfg.train.neg_threshold,
            mix_seed(cfg.train.seed ^ 0xABCD, step as u64),
        );
        let (images, valid, far) = step_tensors(&pairs, &points, image_kind, input_size, &device);
        let emb = model.embed(images);
        let (loss, l_con, l_neg) = paired_loss(
            emb,
            &points.src_cells,
            &points.tgt_cells,
            valid,
            far,
            model.adapter.log_temperature.val(),
            &cfg.train.loss_config(),
        );
        let values = stablescore_infer::host_f32(Tensor::cat(
            vec![loss.clone().detach(), l_con.detach(), l_neg.detach()],
            0,
        ));
        let lr = cfg.train.lr_at(step);
        model = kind.step(&mut optim, lr, model, loss.backward());
        if !values.iter().all(|v| v.is_finite()) {
            bail!("non-finite loss at step {step}: {values:?}");
        }
        step += 1;
        let dt = t_step.elapsed().as_secs_f64();
        ema_step = if step == start + 1 {
            dt
        } else {
            0.9 * ema_step + 0.1 * dt
        };
        last_loss = values[0] as f64;
        let tau = model.temperature();
        append_csv(
            &log_csv,
            "step,loss,l_con,l_neg,tau,lr,step_s,data_s",
            &format!(
                "{step},{:.6},{:.6},{:.6},{tau:.5},{lr:.3e},{dt:.3},{data_s:.3}",
                values[0], values[1], values[2]
            ),
        )?;
        bar.set_position(step as u64);
        bar.set_message(format!(
            "loss {:.4} (con {:.4} neg {:.4}) tau {tau:.3} {:.2} s/step",
            values[0], values[1], values[2], ema_step
        ));
        let stop = opts.stop.load(Ordering::SeqCst);
        let last = step == total;
        if (cfg.val.every > 0 && step.is_multiple_of(cfg.val.every)) || last {
            let m = run_val(&model, step, &mut report)?;
            let line = format!(
                "step {step}: loss {:.4} PCK@5% {:.3} PCK@10% {:.3} flip {:.3} ({:.2} s/step)",
                values[0], m.pck05, m.pck10, m.flip_rate, ema_step
            );
            if opts.progress {
                bar.println(line);
            } else {
                eprintln!("{line}");
            }
            write_plot(out, cfg.train.lambda_neg)?;
        }
        if (cfg.checkpoint.every > 0 && step.is_multiple_of(cfg.checkpoint.every)) || last || stop {
            save_checkpoint(kind, &ckpt_dir, &model, &optim, cfg, step)?;
        }
        if stop && !last {
            report.interrupted = true;
            bar.println(format!(
                "stopped at step {step}; checkpoint in {}",
                ckpt_dir.display()
            ));
            break;
        }
    }
    bar.finish_and_clear();
    drop(rx);
    kind.save(&out.join("model.ssc"), &model.valid(), true)?;
    write_plot(out, cfg.train.lambda_neg)?;
    report.steps = step;
    report.wall_s = t0.elapsed().as_secs_f64();
    let run_steps = step - start;
    report.mean_step_s = if run_steps > 0 {
        t_run.elapsed().as_secs_f64() / run_steps as f64
    } else {
        0.0
    };
    report.final_loss = last_loss;
    let baseline = report.baseline;
    write_atomic(
        &out.join("report.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "start_step": report.start_step,
            "steps": report.steps,
            "wall_s": report.wall_s,
            "mean_step_s": report.mean_step_s,
            "final_loss": report.final_loss,
            "interrupted": report.interrupted,
            "source": source.describe(),
            "baseline_raw_normals": metrics_json(&baseline),
            "baseline_identity": metrics_json(&report.identity),
            "val": report.val.iter().map(|(s, m)| serde_json::json!({"step": s, "metrics": metrics_json(m)})).collect::<Vec<_>>(),
        }))?
        .as_bytes(),
    )?;
    Ok(report)
}

fn metrics_json(m: &ValMetrics) -> serde_json::Value {
    serde_json::json!({
        "pck05": m.pck05, "pck10": m.pck10, "flip_rate": m.flip_rate,
        "mean_error": m.mean_error, "n_points": m.n_points, "n_side": m.n_side,
    })
}
