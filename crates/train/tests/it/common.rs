//! Helpers shared by the training tests.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use burn::prelude::*;
use stablescore_train::config::SourceName;
use stablescore_train::{TrainConfig, TrainOptions};

/// A short synthetic-source run: `steps` steps of 4 pairs at learning rate 3e-3,
/// no validation during training and no intermediate checkpoints, with `points_per_pair`,
/// `warmup_steps` and `val_pairs` validation pairs. The callers set the model.
pub fn short_config(
    steps: usize,
    points_per_pair: usize,
    warmup_steps: usize,
    val_pairs: usize,
) -> TrainConfig {
    let mut c = TrainConfig::default();
    c.data.source = SourceName::Synthetic;
    c.train.steps = steps;
    c.train.points_per_pair = points_per_pair;
    c.train.warmup_steps = warmup_steps;
    c.val.pairs = val_pairs;
    c.train.batch_pairs = 4;
    c.train.lr = 3e-3;
    c.train.neg_threshold = 0.3;
    c.val.every = 0;
    c.checkpoint.every = 0;
    c
}

/// Options of a quiet run of `cfg` on the CPU into `out`.
pub fn options(cfg: TrainConfig, out: &Path) -> TrainOptions {
    TrainOptions {
        config: cfg,
        out: out.to_path_buf(),
        resume: None,
        init: None,
        device: Device::flex(),
        stop: Arc::new(AtomicBool::new(false)),
        progress: false,
    }
}

/// [`options`] resuming from `out/checkpoint`.
pub fn resume_options(cfg: TrainConfig, out: &Path) -> TrainOptions {
    let mut opts = options(cfg, out);
    opts.resume = Some(out.join("checkpoint"));
    opts
}

/// Column `k` of `out/log.csv` (0: step, 1: loss).
pub fn log_column<T: std::str::FromStr>(out: &Path, k: usize) -> Vec<T>
where
    T::Err: std::fmt::Debug,
{
    std::fs::read_to_string(out.join("log.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(k).unwrap().parse().unwrap())
        .collect()
}

/// The training losses logged in `out/log.csv`.
pub fn losses(out: &Path) -> Vec<f64> {
    log_column(out, 1)
}

/// The mean of `v`.
pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}
