//! The checkpoint folder (`config.json` + `model.safetensors`) and its loading.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail, ensure};
use burn::prelude::*;
use sha2::{Digest, Sha256};

use crate::safetensors::SafeTensors;

use super::*;

/// A checkpoint directory's files.
#[derive(Clone, Debug)]
pub struct Dinov2Files {
    pub config: PathBuf,
    pub weights: PathBuf,
}

impl Dinov2Files {
    /// `config.json` and `model.safetensors` in `dir` (or `dir` is the `.safetensors` file
    /// itself, with `config.json` next to it).
    pub fn locate(dir: &Path) -> anyhow::Result<Self> {
        let (base, weights) = if dir.is_file() {
            (
                dir.parent().unwrap_or(Path::new(".")).to_path_buf(),
                dir.to_path_buf(),
            )
        } else {
            (dir.to_path_buf(), dir.join("model.safetensors"))
        };
        let config = base.join("config.json");
        for f in [&config, &weights] {
            ensure!(
                f.is_file(),
                "DINOv2 weights: {} not found (a checkpoint directory holds config.json and \
                 model.safetensors, e.g. facebook/dinov2-small from the Hugging Face hub)",
                f.display()
            );
        }
        Ok(Self { config, weights })
    }
}

/// A loaded checkpoint.
#[derive(Debug)]
pub struct LoadedDinov2 {
    pub config: Dinov2Config,
    pub model: Dinov2,
    /// SHA-256 (hex) over the name, dtype, shape and bytes of every tensor the model uses,
    /// in the order of [`Dinov2Config::tensor_map`]: identifies the weights an adapter was
    /// trained on.
    pub fingerprint: String,
}

/// Loads `config.json` + `model.safetensors` from `dir` (see [`Dinov2Files::locate`]) onto
/// `device`. Every tensor is checked against the name map: a missing, mis-shaped or extra
/// tensor is an error naming it and the file. F32, F16, BF16 (and F64) tensors are accepted
/// and computed in f32.
pub fn load_dinov2(dir: &Path, device: &Device) -> anyhow::Result<LoadedDinov2> {
    let files = Dinov2Files::locate(dir)?;
    let config = Dinov2Config::load(&files.config)?;
    let st = SafeTensors::read(&files.weights)?;
    let (model, fingerprint) = dinov2_from_safetensors(&config, &st, device)?;
    Ok(LoadedDinov2 {
        config,
        model,
        fingerprint,
    })
}

/// [`load_dinov2`] from parsed parts; returns the model and the weights' fingerprint.
pub fn dinov2_from_safetensors(
    cfg: &Dinov2Config,
    st: &SafeTensors,
    device: &Device,
) -> anyhow::Result<(Dinov2, String)> {
    let src = &st.source;
    let specs = cfg.tensor_map();
    let mut unexpected: Vec<&str> = st
        .tensors
        .keys()
        .map(String::as_str)
        .filter(|k| !IGNORED_TENSORS.contains(k) && !specs.iter().any(|s| s.name == *k))
        .collect();
    unexpected.sort_unstable();
    if !unexpected.is_empty() {
        let shown: Vec<&str> = unexpected.iter().take(8).copied().collect();
        bail!(
            "{src}: {} unexpected tensor(s) for a DINOv2 with {} layers (config.json and \
             weights disagree?): {}{}",
            unexpected.len(),
            cfg.num_hidden_layers,
            shown.join(", "),
            if unexpected.len() > shown.len() {
                ", ..."
            } else {
                ""
            }
        );
    }
    let mut hasher = Sha256::new();
    let model = Dinov2::build(cfg, device, |spec| {
        let info = st.tensors.get(&spec.name).with_context(|| {
            format!(
                "{src}: missing tensor `{}` (shape {:?})",
                spec.name, spec.shape
            )
        })?;
        ensure!(
            info.shape == spec.shape,
            "{src}: tensor `{}` has shape {:?}, expected {:?}",
            spec.name,
            info.shape,
            spec.shape
        );
        let (values, _) = st.f32(&spec.name)?;
        hasher.update(spec.name.as_bytes());
        hasher.update(info.dtype_name.as_bytes());
        for d in &info.shape {
            hasher.update((*d as u64).to_le_bytes());
        }
        hasher.update(st.raw(&spec.name).unwrap_or_default());
        Ok(values)
    })?;
    let digest = hasher.finalize();
    let fingerprint = digest.iter().map(|b| format!("{b:02x}")).collect();
    Ok((model, fingerprint))
}
