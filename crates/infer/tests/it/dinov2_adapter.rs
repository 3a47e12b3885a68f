//! Adapter files on the frozen DINOv2 backbone (tiny fixture): save + load round trip gives
//! the same embeddings, the file refuses a backbone other than the one it was trained on,
//! and semantic flow runs end to end at stride 14.

use crate::common;

use burn::prelude::*;
use common::{fixture, fixture_tensors, write_checkpoint};
use stablescore_infer::flow::{FlowConfig, embedding_grids, semantic_flow};
use stablescore_infer::foundation::{
    FoundationModel, load_adapter, load_frozen_dinov2, save_adapter,
};
use stablescore_infer::model::{LoadedModel, load_model};
use stablescore_infer::safetensors::Dtype;
use stablescore_infer::{AdapterConfig, ImageKind, ViewImage};

const INPUT: usize = 112; // 8 x 8 patches (the stored grid is 4 x 4: positions interpolated)

fn fresh(device: &Device) -> FoundationModel {
    let frozen = load_frozen_dinov2(&fixture(), &[2, 3], true, device).unwrap();
    FoundationModel::init(
        frozen,
        AdapterConfig::new().with_embed_dim(16),
        INPUT,
        ImageKind::Normal,
        device,
    )
    .unwrap()
}

/// A shaded disc of radius `r` centred at `(cx, n / 2)` on an `n x n` view.
fn disc(n: usize, cx: f32, r: f32) -> ViewImage {
    crate::common::view::ellipse_view(n, [cx, n as f32 / 2.0], [r, r], 0.5)
}

fn embeddings(m: &FoundationModel, views: &[&ViewImage], device: &Device) -> Vec<f32> {
    m.net
        .embed_views(views, m.config.image_kind, m.config.input_size, 4, device)
        .unwrap()
        .into_iter()
        .flat_map(|e| {
            assert_eq!((e.width, e.height, e.dim), (8, 8, 16));
            e.data
        })
        .collect()
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}

#[test]
fn adapter_round_trip_gives_the_same_embeddings() {
    let device = Device::flex();
    let model = fresh(&device);
    assert_eq!(model.config.backbone.layers, vec![2, 3]);
    let (a, b) = (disc(100, 45.0, 30.0), disc(100, 55.0, 25.0));
    let want = embeddings(&model, &[&a, &b], &device);
    let dir = tempfile::tempdir().unwrap();
    for (half, tol) in [(false, 1e-6f32), (true, 2e-2)] {
        let path = dir.path().join(format!("adapter-{half}.ssc"));
        save_adapter(&path, &model, half).unwrap();
        let loaded = load_adapter(&path, &fixture(), &device).unwrap();
        assert_eq!(loaded.config, model.config);
        let got = embeddings(&loaded, &[&a, &b], &device);
        let err = max_abs(&got, &want);
        assert!(err <= tol, "half={half}: max error {err}");
        // The file holds only the adapter, not the backbone's weights.
        let size = std::fs::metadata(&path).unwrap().len();
        assert!(size < 200_000, "{size} bytes");
    }
    // A full-model loader names the right way to load it.
    let err = format!(
        "{:#}",
        load_model(&dir.path().join("adapter-false.ssc"), &device).unwrap_err()
    );
    assert!(err.contains("--backbone-weights"), "{err}");
}

#[test]
fn another_backbone_is_refused_with_what_differs() {
    let device = Device::flex();
    let model = fresh(&device);
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("adapter.ssc");
    save_adapter(&path, &model, false).unwrap();
    // Same architecture, other weights.
    let mut t = fixture_tensors();
    t.iter_mut().find(|e| e.0 == "layernorm.bias").unwrap().2[3] += 0.25;
    let other = write_checkpoint(tmp.path(), "other", &t, Dtype::F32, |_| {});
    let err = format!("{:#}", load_adapter(&path, &other, &device).unwrap_err());
    assert!(
        err.contains("adapter.ssc") && err.contains("other dinov2 weights"),
        "{err}"
    );
    // Another architecture (two blocks): reported as such, not as a missing layer.
    let mut t = fixture_tensors();
    t.retain(|e| !e.0.starts_with("encoder.layer.2."));
    let small = write_checkpoint(tmp.path(), "two", &t, Dtype::F32, |c| {
        c["num_hidden_layers"] = 2.into()
    });
    let err = format!("{:#}", load_adapter(&path, &small, &device).unwrap_err());
    assert!(
        err.contains("trained on dinov2 (hidden 48, 3 blocks") && err.contains("2 blocks"),
        "{err}"
    );
    // An f16 copy of the same weights is other weights too (the features differ).
    let f16 = write_checkpoint(tmp.path(), "f16", &fixture_tensors(), Dtype::F16, |_| {});
    assert!(load_adapter(&path, &f16, &device).is_err());
    // The original loads.
    assert!(load_adapter(&path, &fixture(), &device).is_ok());
}

#[test]
fn semantic_flow_runs_at_stride_14() {
    let device = Device::flex();
    let model = LoadedModel::from_foundation(fresh(&device), &device).unwrap();
    assert_eq!(model.embedding_stride(), 14);
    assert_eq!(model.config.input_size, INPUT);
    let (s, t) = (disc(96, 40.0, 24.0), disc(96, 56.0, 24.0));
    // Native grid: 112 / 14 = 8 cells.
    let grids = embedding_grids(&model, &[&s, &t], 0, 2, &device).unwrap();
    assert_eq!((grids[0].width, grids[0].height, grids[0].dim), (8, 8, 16));
    assert!(grids[0].mask.iter().any(|m| *m) && !grids[0].mask.iter().all(|m| *m));
    for g in &grids {
        for i in 0..64 {
            let n: f32 = g.at(i).iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-3, "unit embeddings");
        }
    }
    // Upsampled to a 30-cell matching grid (30 / 8 is not an integer factor).
    let cfg = FlowConfig {
        match_size: 30,
        ..Default::default()
    };
    let f = semantic_flow(&model, &s, &t, &cfg, &device).unwrap();
    assert_eq!((f.width, f.height), (96, 96));
    assert!(f.n_valid() > 0);
    for i in 0..96 * 96 {
        if f.valid[i] {
            assert!(s.mask[i]);
            assert!(f.flow[i][0].is_finite() && f.flow[i][1].is_finite());
            let x = (i % 96) as f32 + 0.5 + f.flow[i][0];
            assert!(x > 0.0 && x < 96.0);
        }
    }
    // The grids are the foundation model's own embeddings (not the placeholder U-Net's).
    let f = model.foundation.as_ref().unwrap();
    let own = f
        .net
        .embed_views(&[&s], ImageKind::Normal, INPUT, 1, &device)
        .unwrap();
    assert!(max_abs(&own[0].data, &grids[0].data) < 1e-6);
}
