//! Loader errors of the DINOv2 port, on modified copies of the tiny fixture written into a
//! temporary directory: a missing, mis-shaped or extra tensor and a bad `config.json` are
//! errors that name the tensor (or setting) and the file; half-precision copies load and
//! agree with the f32 original.

use crate::common;

use std::path::Path;

use burn::prelude::*;
use common::{fixture, fixture_tensors, write_checkpoint};
use stablescore_infer::dinov2::load_dinov2;
use stablescore_infer::host_f32;
use stablescore_infer::safetensors::{Dtype, SafeTensors};

fn load_err(dir: &Path) -> String {
    match load_dinov2(dir, &Device::flex()) {
        Ok(_) => panic!("{} loaded but should not", dir.display()),
        Err(e) => format!("{e:#}"),
    }
}

/// The load error of `tensors` (as f32) with the fixture's config edited by `edit`,
/// written as `root/name`.
fn checkpoint_err(
    root: &Path,
    name: &str,
    tensors: &[common::Entry],
    edit: impl FnOnce(&mut serde_json::Value),
) -> String {
    load_err(&write_checkpoint(root, name, tensors, Dtype::F32, edit))
}

/// Asserts that `err` holds every one of `parts`.
fn assert_names(err: &str, parts: &[&str]) {
    for part in parts {
        assert!(err.contains(part), "no {part:?} in: {err}");
    }
}

#[test]
fn a_rewritten_copy_loads_with_the_same_fingerprint() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_checkpoint(tmp.path(), "copy", &fixture_tensors(), Dtype::F32, |_| {});
    let device = Device::flex();
    let a = load_dinov2(&fixture(), &device).unwrap();
    let b = load_dinov2(&dir, &device).unwrap();
    assert_eq!(
        a.fingerprint, b.fingerprint,
        "same tensors, same fingerprint"
    );
    // Other weights, other fingerprint.
    let mut t = fixture_tensors();
    let ls = t
        .iter_mut()
        .find(|e| e.0 == "encoder.layer.1.layer_scale2.lambda1")
        .unwrap();
    ls.2[0] += 0.5;
    let dir = write_checkpoint(tmp.path(), "other", &t, Dtype::F32, |_| {});
    assert_ne!(
        load_dinov2(&dir, &device).unwrap().fingerprint,
        a.fingerprint
    );
}

#[test]
fn missing_tensor_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let mut t = fixture_tensors();
    t.retain(|e| e.0 != "encoder.layer.2.attention.attention.value.bias");
    let err = checkpoint_err(tmp.path(), "missing", &t, |_| {});
    assert_names(
        &err,
        &[
            "missing tensor `encoder.layer.2.attention.attention.value.bias`",
            "model.safetensors",
        ],
    );
}

#[test]
fn wrong_shape_is_named_with_both_shapes() {
    let tmp = tempfile::tempdir().unwrap();
    let mut t = fixture_tensors();
    let e = t
        .iter_mut()
        .find(|e| e.0 == "encoder.layer.0.mlp.fc1.weight")
        .unwrap();
    // [192, 48] stored as [48, 192]: same element count, wrong layout.
    e.1 = vec![48, 192];
    let err = checkpoint_err(tmp.path(), "shape", &t, |_| {});
    assert_names(
        &err,
        &["`encoder.layer.0.mlp.fc1.weight`", "[48, 192]", "[192, 48]"],
    );
}

#[test]
fn extra_tensor_is_named_but_the_mask_token_is_accepted() {
    let tmp = tempfile::tempdir().unwrap();
    let mut t = fixture_tensors();
    assert!(
        t.iter().any(|e| e.0 == "embeddings.mask_token"),
        "the fixture, like the released files, has a mask token"
    );
    t.push((
        "encoder.layer.3.norm1.weight".into(),
        vec![48],
        vec![1.0; 48],
    ));
    let err = checkpoint_err(tmp.path(), "extra", &t, |_| {});
    assert_names(&err, &["unexpected", "encoder.layer.3.norm1.weight"]);
    // Without the mask token the file is still complete.
    let mut t = fixture_tensors();
    t.retain(|e| e.0 != "embeddings.mask_token");
    let dir = write_checkpoint(tmp.path(), "no_mask", &t, Dtype::F32, |_| {});
    assert!(load_dinov2(&dir, &Device::flex()).is_ok());
}

#[test]
fn bad_configs_are_refused_with_the_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let t = fixture_tensors();
    let err = checkpoint_err(tmp.path(), "swiglu", &t, |c| {
        c["use_swiglu_ffn"] = true.into()
    });
    assert_names(&err, &["SwiGLU", "config.json"]);
    let err = checkpoint_err(tmp.path(), "act", &t, |c| c["hidden_act"] = "silu".into());
    assert!(err.contains("silu"), "{err}");
    // A config with more layers than the weights: the first absent block is named.
    let err = checkpoint_err(tmp.path(), "layers", &t, |c| {
        c["num_hidden_layers"] = 4.into()
    });
    assert!(err.contains("missing tensor `encoder.layer.3."), "{err}");
    // Hidden size disagreeing with the weights.
    let err = checkpoint_err(tmp.path(), "hidden", &t, |c| c["hidden_size"] = 96.into());
    assert!(err.contains("has shape") && err.contains("96"), "{err}");
    // Not JSON / no weights.
    let dir = tmp.path().join("garbage");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("config.json"), "not json").unwrap();
    std::fs::write(dir.join("model.safetensors"), [0u8; 4]).unwrap();
    assert!(load_err(&dir).contains("config.json"));
    let err = load_err(&tmp.path().join("nowhere"));
    assert_names(&err, &["config.json", "not found"]);
}

#[test]
fn half_precision_files_load_and_agree() {
    let tmp = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let full = load_dinov2(&fixture(), &device).unwrap();
    let x = Tensor::<4>::random(
        [1, 3, 42, 56],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let want = host_f32(full.model.forward(x.clone()).last_hidden_state.unwrap());
    for (dtype, tol) in [(Dtype::F16, 0.05f32), (Dtype::BF16, 0.3)] {
        let dir = write_checkpoint(tmp.path(), dtype.name(), &fixture_tensors(), dtype, |_| {});
        let st = SafeTensors::read(&dir.join("model.safetensors")).unwrap();
        assert!(st.tensors.values().all(|t| t.dtype == dtype));
        let half = load_dinov2(&dir, &device).unwrap();
        assert_ne!(half.fingerprint, full.fingerprint);
        let got = host_f32(half.model.forward(x.clone()).last_hidden_state.unwrap());
        let err = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        // LayerNormed outputs of order 1; rounding the weights moves them a little.
        assert!(err > 0.0 && err < tol, "{dtype:?}: max abs error {err}");
    }
}
