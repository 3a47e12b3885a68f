//! The DINOv2 port against the reference implementation (Hugging Face `Dinov2Model`,
//! transformers 4.57.1, f32 CPU) on the tiny random-weight fixture in `fixtures/dinov2-tiny`:
//! every hidden state and the final output, at the stored position grid (`native`, 2x3x56x56)
//! and on a non-square input that needs the bicubic position resize (`resized`, 1x3x70x98),
//! on the flex and ndarray backends.

use std::path::PathBuf;

use burn::prelude::*;
use stablescore_infer::dinov2::{Dinov2Backbone, load_dinov2};
use stablescore_infer::safetensors::SafeTensors;
use stablescore_infer::{Backbone, host_f32};

const TOL: f32 = 1e-4;

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/dinov2-tiny")
}

#[allow(deprecated)] // burn-ndarray is deprecated upstream, still supported.
fn devices() -> Vec<(&'static str, Device)> {
    #[allow(unused_mut)]
    let mut d = vec![("flex", Device::flex())];
    #[cfg(feature = "ndarray")]
    d.push(("ndarray", Device::ndarray()));
    d
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}

fn reference() -> SafeTensors {
    SafeTensors::read(&fixture().join("reference.safetensors")).expect("reference fixture")
}

fn input(reference: &SafeTensors, name: &str, device: &Device) -> Tensor<4> {
    let (v, shape) = reference.f32(&format!("{name}.pixel_values")).unwrap();
    Tensor::from_data(
        TensorData::new(v, [shape[0], shape[1], shape[2], shape[3]]),
        device,
    )
}

#[test]
fn reproduces_every_hidden_state_and_the_output() {
    let reference = reference();
    for (backend, device) in devices() {
        let loaded = load_dinov2(&fixture(), &device).unwrap();
        assert_eq!(loaded.config.hidden_size, 48);
        assert_eq!(loaded.fingerprint.len(), 64);
        for name in ["native", "resized"] {
            let out = loaded.model.forward(input(&reference, name, &device));
            assert_eq!(out.hidden_states.len(), 4, "embeddings + 3 blocks");
            let mut worst = 0.0f32;
            for (k, h) in out.hidden_states.iter().enumerate() {
                let (want, shape) = reference.f32(&format!("{name}.hidden_states.{k}")).unwrap();
                assert_eq!(
                    h.dims().to_vec(),
                    shape,
                    "{backend} {name} hidden_states.{k}"
                );
                let err = max_abs(&host_f32(h.clone()), &want);
                assert!(
                    err <= TOL,
                    "{backend} {name} hidden_states.{k}: max abs error {err:e}"
                );
                worst = worst.max(err);
            }
            let last = out.last_hidden_state.expect("ran every block");
            let (want, shape) = reference.f32(&format!("{name}.last_hidden_state")).unwrap();
            assert_eq!(last.dims().to_vec(), shape);
            let got = host_f32(last);
            let err = max_abs(&got, &want);
            assert!(err <= TOL, "{backend} {name} last_hidden_state: {err:e}");
            // pooler_output is the CLS token of last_hidden_state.
            let (pool, _) = reference.f32(&format!("{name}.pooler_output")).unwrap();
            let n = shape[1] * shape[2];
            let cls: Vec<f32> = (0..shape[0])
                .flat_map(|b| got[b * n..b * n + shape[2]].to_vec())
                .collect();
            assert!(max_abs(&cls, &pool) <= TOL);
            eprintln!(
                "{backend} {name}: max abs error last_hidden_state {err:.2e}, hidden states {worst:.2e}"
            );
        }
    }
}

#[test]
fn stopping_early_gives_the_same_hidden_states() {
    let reference = reference();
    let device = Device::flex();
    let loaded = load_dinov2(&fixture(), &device).unwrap();
    let out = loaded
        .model
        .forward_until(input(&reference, "resized", &device), 2);
    assert_eq!(out.hidden_states.len(), 3);
    assert!(out.last_hidden_state.is_none());
    let (want, _) = reference.f32("resized.hidden_states.2").unwrap();
    assert!(max_abs(&host_f32(out.hidden_states[2].clone()), &want) <= TOL);
}

/// The 4-channel encoding whose preprocessing gives the reference pixel values:
/// `pixel = ((x + 1) / 2 * mask - mean) / std` with `mask = 1`, so
/// `x = 2 (pixel * std + mean) - 1`.
fn encoding_of(reference: &SafeTensors, name: &str, device: &Device) -> Tensor<4> {
    use stablescore_infer::dinov2::{IMAGENET_MEAN, IMAGENET_STD};
    let (pix, shape) = reference.f32(&format!("{name}.pixel_values")).unwrap();
    let (b, h, w) = (shape[0], shape[2], shape[3]);
    let plane = h * w;
    let mut enc = vec![1.0f32; b * 4 * plane];
    for n in 0..b {
        for c in 0..3 {
            for i in 0..plane {
                let p = pix[(n * 3 + c) * plane + i];
                enc[(n * 4 + c) * plane + i] = 2.0 * (p * IMAGENET_STD[c] + IMAGENET_MEAN[c]) - 1.0;
            }
        }
    }
    Tensor::from_data(TensorData::new(enc, [b, 4, h, w]), device)
}

/// Max abs difference between a level `[1, C, h, w]` and the patch tokens (1..) of a
/// reference sequence `[1, 1 + h*w, C]`.
fn level_error(level: Tensor<4>, tokens: &[f32]) -> f32 {
    let [_, c, h, w] = level.dims();
    let got = host_f32(level);
    let mut err = 0.0f32;
    for ch in 0..c {
        for t in 0..h * w {
            err = err.max((got[ch * h * w + t] - tokens[(1 + t) * c + ch]).abs());
        }
    }
    err
}

#[test]
fn backbone_levels_are_the_selected_blocks_patch_tokens() {
    let reference = reference();
    let device = Device::flex();
    let loaded = load_dinov2(&fixture(), &device).unwrap();
    let backbone = Dinov2Backbone::new(loaded.model, &[1, 3], false).unwrap();
    assert_eq!(backbone.level_strides(), vec![14, 14]);
    assert_eq!(backbone.level_channels(), vec![48, 48]);
    assert_eq!(backbone.size_multiple(), 14);
    let levels = backbone.features(encoding_of(&reference, "resized", &device));
    assert_eq!(levels.len(), 2);
    for (level, k) in levels.into_iter().zip([1, 3]) {
        assert_eq!(level.dims(), [1, 48, 5, 7]);
        let (want, _) = reference
            .f32(&format!("resized.hidden_states.{k}"))
            .unwrap();
        let err = level_error(level, &want);
        // The encoding round trip (x -> (x + 1) / 2 -> normalised) costs a few ulps.
        assert!(err <= 1e-3, "level of block {k}: {err:e}");
    }
    // With the final norm, the last block's level is last_hidden_state's patches.
    let normed = Dinov2Backbone::new(backbone.vit.clone(), &[3], true).unwrap();
    let level = normed
        .features(encoding_of(&reference, "resized", &device))
        .remove(0);
    let (want, _) = reference.f32("resized.last_hidden_state").unwrap();
    let err = level_error(level, &want);
    assert!(err <= 1e-3, "final-norm level: {err:e}");
    // Layer indices outside 1..=3 are refused.
    let err = Dinov2Backbone::new(backbone.vit.clone(), &[4], true).unwrap_err();
    assert!(err.to_string().contains("layer 4"), "{err}");
}

#[test]
fn features_under_autodiff_carry_no_gradient_to_the_backbone() {
    let device = Device::flex().autodiff();
    let loaded = load_dinov2(&fixture(), &device).unwrap();
    let backbone = Dinov2Backbone::new(loaded.model, &[], true).unwrap();
    assert_eq!(backbone.layers(), &[1, 2, 3]);
    let x = Tensor::<4>::ones([1, 4, 28, 28], &device).require_grad();
    let levels = backbone.features(x.clone());
    assert_eq!(levels.len(), 3);
    // A trainable scale after the features stands in for the adapter.
    let scale = Tensor::<1>::ones([1], &device).require_grad();
    let loss = levels
        .into_iter()
        .map(|l| l.sum())
        .reduce(|a, b| a + b)
        .unwrap()
        * scale.clone();
    let grads = loss.backward();
    assert!(
        scale.grad(&grads).is_some(),
        "the parameter after the features trains"
    );
    assert!(
        x.grad(&grads).is_none(),
        "no gradient flows through the frozen backbone"
    );
    let w = backbone.vit.layers[0].mlp.fc1.weight.val();
    assert!(w.grad(&grads).is_none(), "backbone weights get no gradient");
}
