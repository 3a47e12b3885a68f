//! Speed of the default 2D model on CPU: inference of 8 views and one training step
//! (forward + backward + Adam) at the default 128x128 input.
//!
//! `cargo bench -p stablescore-infer --bench model` (env: `BENCH_BATCH` pairs per step,
//! default 8; `BENCH_BACKEND` = flex | ndarray; `BENCH_SIZE`, default 128).

use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use stablescore_infer::ViewImage;
use stablescore_infer::flow::{FlowConfig, semantic_flows};
use stablescore_infer::loss::{LossConfig, paired_loss};
use stablescore_infer::model::{LoadedModel, ModelConfig};

mod common;
#[path = "../tests/it/common/view.rs"]
mod view;

use common::{device, env_usize};

fn main() {
    let batch = env_usize("BENCH_BATCH", 8);
    let size = env_usize("BENCH_SIZE", 128);
    let n_points = 256;
    let cfg = ModelConfig::new().with_input_size(size);
    let base = device();
    let model = cfg.init(&base).expect("default config is valid");
    println!("params: {}", model.num_params());

    // Inference: 8 views in one batch.
    let x = Tensor::<4>::random([8, 4, size, size], Distribution::Normal(0.0, 1.0), &base);
    let infer = model.valid();
    let _ = stablescore_infer::host_f32(infer.embed(x.clone()));
    let t = Instant::now();
    let reps = 3;
    for _ in 0..reps {
        let _ = stablescore_infer::host_f32(infer.embed(x.clone()));
    }
    let infer_s = t.elapsed().as_secs_f64() / reps as f64;

    // Training step.
    let device = base.clone().autodiff();
    let mut model = cfg.init(&device).expect("valid");
    let mut optim = AdamConfig::new().init();
    let feat = size / 2;
    let cells: Vec<Vec<u32>> = (0..batch)
        .map(|b| {
            (0..n_points)
                .map(|i| ((i * 37 + b * 11) % (feat * feat)) as u32)
                .collect()
        })
        .collect();
    let mut step = |model: Corr| -> Corr {
        let x = Tensor::<4>::random(
            [2 * batch, 4, size, size],
            Distribution::Normal(0.0, 1.0),
            &device,
        );
        let emb = model.embed(x);
        let valid = Tensor::<2>::ones([batch, n_points], &device);
        let far = Tensor::<3>::ones([batch, n_points, n_points], &device);
        let temperature = model.adapter.log_temperature.val();
        let cfg = LossConfig::default();
        let (loss, _, _) = paired_loss(emb, &cells, &cells, valid, far, temperature, &cfg);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        optim.step(1e-3, model, grads)
    };
    model = step(model);
    let t = Instant::now();
    let steps = 3;
    for _ in 0..steps {
        model = step(model);
    }
    let _ = stablescore_infer::host_f32(model.adapter.mixing.val());
    let step_s = t.elapsed().as_secs_f64() / steps as f64;

    // Semantic flow: 8 view pairs rendered at 512x512 (synthetic elliptic silhouettes with
    // smooth normals), matched on a 128 grid, flow upsampled to 512.
    let view = |cx: f32, sx: f32| view::ellipse_view(512, [cx, 256.0], [sx, 230.0], 0.0);
    let loaded = LoadedModel::new(cfg.clone(), cfg.init(&base).expect("valid"));
    let views: Vec<(ViewImage, ViewImage)> = (0..8)
        .map(|k| (view(256.0, 60.0 + 5.0 * k as f32), view(250.0, 70.0)))
        .collect();
    let pairs: Vec<(&ViewImage, &ViewImage)> = views.iter().map(|(a, b)| (a, b)).collect();
    let fcfg = FlowConfig::default();
    let _ = semantic_flows(&loaded, &pairs[..1], &fcfg, &base).expect("flow");
    let t = Instant::now();
    let flows = semantic_flows(&loaded, &pairs, &fcfg, &base).expect("flow");
    let flow_s = t.elapsed().as_secs_f64();
    let fg: usize = views.iter().map(|(a, _)| a.foreground()).sum();
    assert_eq!(flows.len(), 8);

    let backend = std::env::var("BENCH_BACKEND").unwrap_or_else(|_| "flex".into());
    println!();
    println!("| backend | input | measurement | seconds |");
    println!("|---|---|---|---|");
    println!("| {backend} | {size}x{size} | inference, 8 views | {infer_s:.3} |");
    println!(
        "| {backend} | {size}x{size} | train step, {batch} pairs ({} images), {n_points} pts/pair | {step_s:.3} |",
        2 * batch
    );
    println!(
        "| {backend} | 512x512 renders | semantic flow, 8 view pairs ({} fg px/view), 128 match grid | {flow_s:.3} |",
        fg / 8
    );
}

type Corr = stablescore_infer::Corr2d;
