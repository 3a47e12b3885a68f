//! Training an adapter on the frozen tiny DINOv2 fixture (random weights, the released
//! checkpoints' format): the loss falls, only the adapter is written and it loads back with
//! the backbone (same embeddings from the full-precision checkpoint and the f16 final file),
//! resume works, and another backbone is refused.

use std::path::PathBuf;

use burn::prelude::*;
use stablescore_infer::ViewImage;
use stablescore_infer::foundation::load_adapter;
use stablescore_train::config::BackboneName;
use stablescore_train::{TrainConfig, build_source, train};

use crate::common::{losses, mean, options, resume_options, short_config};

fn weights() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../infer/tests/fixtures/dinov2-tiny")
}

fn config(steps: usize) -> TrainConfig {
    let mut c = short_config(steps, 32, 5, 4);
    c.model.backbone = BackboneName::Dinov2;
    c.model.backbone_weights = Some(weights());
    c.model.backbone_layers = vec![2, 3];
    c.model.input_size = 112; // 8 x 8 patches
    c.model.embed_dim = 16;
    c
}

#[test]
fn adapter_trains_on_the_frozen_backbone_and_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(80);
    let source = build_source(&cfg, None).unwrap();
    let report = train(&options(cfg.clone(), dir.path()), source.clone()).unwrap();
    assert_eq!(report.steps, 80);
    let l = losses(dir.path());
    assert_eq!(l.len(), 80);
    let (first, last) = (mean(&l[..10]), mean(&l[l.len() - 10..]));
    assert!(last < 0.85 * first, "loss {first:.3} -> {last:.3}");
    eprintln!(
        "dinov2-tiny adapter: loss {first:.3} -> {last:.3}, {:.3} s/step",
        report.mean_step_s
    );

    // Both files are adapters (small: no backbone weights inside) that load with the
    // backbone and agree: checkpoint (f32) vs final (f16).
    let device = Device::flex();
    let ckpt = load_adapter(
        &dir.path().join("checkpoint/model.ssc"),
        &weights(),
        &device,
    )
    .unwrap();
    let fin = load_adapter(&dir.path().join("model.ssc"), &weights(), &device).unwrap();
    assert_eq!(ckpt.config.backbone.layers, vec![2, 3]);
    assert_eq!(ckpt.config.input_size, 112);
    let pair = source.sample(12345).unwrap();
    let views: Vec<&ViewImage> = vec![&pair.src, &pair.tgt];
    let a = ckpt
        .net
        .embed_views(&views, ckpt.config.image_kind, 112, 2, &device)
        .unwrap();
    let b = fin
        .net
        .embed_views(&views, fin.config.image_kind, 112, 2, &device)
        .unwrap();
    let err = a
        .iter()
        .zip(&b)
        .flat_map(|(x, y)| x.data.iter().zip(&y.data).map(|(p, q)| (p - q).abs()))
        .fold(0.0f32, f32::max);
    assert!(err < 2e-2, "f16 vs f32 adapter: {err}");

    // Resume continues from the checkpoint.
    let mut more = cfg.clone();
    more.train.steps = 84;
    let opts = resume_options(more, dir.path());
    let report = train(&opts, source.clone()).unwrap();
    assert_eq!((report.start_step, report.steps), (80, 84));
    assert_eq!(losses(dir.path()).len(), 84);

    // The same run on other backbone layers is refused at resume.
    let mut other = cfg;
    other.model.backbone_layers = vec![3];
    let opts = resume_options(other, dir.path());
    let err = format!("{:#}", train(&opts, source).unwrap_err());
    assert!(err.contains("architecture"), "{err}");
}

#[test]
fn dinov2_config_without_weights_is_refused() {
    let mut cfg = config(1);
    cfg.model.backbone_weights = Some(PathBuf::from("/nonexistent/dinov2"));
    let dir = tempfile::tempdir().unwrap();
    let source = build_source(&cfg, None).unwrap();
    let err = format!(
        "{:#}",
        train(&options(cfg, dir.path()), source).unwrap_err()
    );
    assert!(
        err.contains("config.json") && err.contains("not found"),
        "{err}"
    );
}
