//! Helpers shared by the DINOv2 integration tests: the tiny fixture and modified copies of
//! it written into temporary directories.
#![allow(dead_code)] // each test binary uses a subset

pub mod view;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use stablescore_infer::safetensors::{Dtype, SafeTensors, TensorOut, encode, serialize};

/// `tests/fixtures/dinov2-tiny`.
pub fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/dinov2-tiny")
}

/// A tensor as `(name, shape, f32 values)`.
pub type Entry = (String, Vec<usize>, Vec<f32>);

/// Every tensor of the fixture's `model.safetensors`.
pub fn fixture_tensors() -> Vec<Entry> {
    let st = SafeTensors::read(&fixture().join("model.safetensors")).unwrap();
    st.tensors
        .keys()
        .map(|k| {
            let (v, shape) = st.f32(k).unwrap();
            (k.clone(), shape, v)
        })
        .collect()
}

/// Writes `config.json` (the fixture's, optionally edited) and `tensors` as `dtype` into
/// `root/name`, returning that directory.
pub fn write_checkpoint(
    root: &Path,
    name: &str,
    tensors: &[Entry],
    dtype: Dtype,
    edit_config: impl FnOnce(&mut serde_json::Value),
) -> PathBuf {
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    let mut cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture().join("config.json")).unwrap())
            .unwrap();
    edit_config(&mut cfg);
    std::fs::write(dir.join("config.json"), cfg.to_string()).unwrap();
    let data: Vec<Vec<u8>> = tensors.iter().map(|t| encode(&t.2, dtype)).collect();
    let outs: Vec<TensorOut> = tensors
        .iter()
        .zip(&data)
        .map(|(t, d)| TensorOut {
            name: &t.0,
            dtype: dtype.name(),
            shape: &t.1,
            data: d,
        })
        .collect();
    let bytes = serialize(
        &outs,
        &BTreeMap::from([("format".to_string(), "pt".to_string())]),
    );
    std::fs::write(dir.join("model.safetensors"), bytes).unwrap();
    dir
}
