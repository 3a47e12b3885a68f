//! Cost of the frozen DINOv2 backbone: ViT-S/14 and ViT-B/14 forward passes (all blocks +
//! final norm) with random weights of the released sizes, at 448x448 (32x32 patches, so the
//! 37x37 position grid is resized), per image and for the 16 views of one pair (8 views x
//! source and target), on CPU; and the process's peak resident memory after each model.
//!
//! `cargo bench -p stablescore-infer --bench dinov2` (env: `BENCH_BACKEND` = flex | ndarray,
//! `BENCH_SIZE` (default 448), `BENCH_MODELS` = "s,b" (default both), `BENCH_BATCH` views
//! per forward pass for the 16 views (default 4)).

use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use stablescore_infer::dinov2::{Dinov2, Dinov2Config};

mod common;

use common::{device, env_usize};

/// `VmHWM` (peak resident set) of this process in MiB, when /proc is there.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn run(model: &Dinov2, x: Tensor<4>) -> f32 {
    let out = model.forward(x).last_hidden_state.expect("all blocks");
    // Read one value back so the work is done (and not only queued).
    stablescore_infer::host_f32(out.narrow(1, 0, 1).narrow(2, 0, 1))[0]
}

fn main() {
    let device = device();
    let size = env_usize("BENCH_SIZE", 448);
    let batch = env_usize("BENCH_BATCH", 4).max(1);
    let models = std::env::var("BENCH_MODELS").unwrap_or_else(|_| "s,b".into());
    let backend = std::env::var("BENCH_BACKEND").unwrap_or_else(|_| "flex".into());
    let threads = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!(
        "DINOv2 forward at {size}x{size} ({} patches), backend {backend}, {threads} threads",
        (size / 14) * (size / 14)
    );
    let mut rows = Vec::new();
    for name in models.split(',') {
        let (label, cfg) = match name.trim() {
            "s" => ("ViT-S/14", Dinov2Config::vit_small()),
            "b" => ("ViT-B/14", Dinov2Config::vit_base()),
            "l" => ("ViT-L/14", Dinov2Config::vit_large()),
            other => panic!("BENCH_MODELS: unknown model {other:?} (s, b, l)"),
        };
        let t = Instant::now();
        let model = Dinov2::random(&cfg, 7, &device).expect("valid config");
        let build_s = t.elapsed().as_secs_f64();
        let params = burn::module::Module::num_params(&model);
        let one = Tensor::<4>::random([1, 3, size, size], Distribution::Normal(0.0, 1.0), &device);
        let _ = run(&model, one.clone()); // warm-up
        let reps = 3;
        let t = Instant::now();
        for _ in 0..reps {
            let _ = run(&model, one.clone());
        }
        let per_image = t.elapsed().as_secs_f64() / reps as f64;
        let views =
            Tensor::<4>::random([16, 3, size, size], Distribution::Normal(0.0, 1.0), &device);
        let t = Instant::now();
        for k in (0..16).step_by(batch) {
            let n = batch.min(16 - k);
            let _ = run(&model, views.clone().narrow(0, k, n));
        }
        let sixteen = t.elapsed().as_secs_f64();
        let peak = peak_rss_mib();
        println!(
            "{label}: {:.1} M params (random init {build_s:.2} s), 1 image {per_image:.3} s, \
             16 views (batches of {batch}) {sixteen:.2} s, peak RSS so far {}",
            params as f64 / 1e6,
            peak.map_or("n/a".into(), |p| format!("{p:.0} MiB"))
        );
        rows.push((label, params, per_image, sixteen, peak));
    }
    println!();
    println!("| model | params | backend | input | 1 image (s) | 16 views (s) | peak RSS (MiB) |");
    println!("|---|---|---|---|---|---|---|");
    for (label, params, one, sixteen, peak) in rows {
        println!(
            "| {label} | {:.1} M | {backend} | {size}x{size} | {one:.3} | {sixteen:.2} | {} |",
            params as f64 / 1e6,
            peak.map_or("n/a".into(), |p| format!("{p:.0}"))
        );
    }
}
