//! Adapters trained on a frozen foundation backbone (DINOv2, as the paper's 2D model): the
//! adapter file and the model that pairs it with the backbone weights.
//!
//! The backbone weights are not part of the adapter file (they are the user's download of
//! `facebook/dinov2-*`). The file records which backbone it was trained on — architecture,
//! the blocks whose patch tokens feed the adapter, and a fingerprint of the weights — and
//! loading it with any other backbone is an error that says what differs.
//!
//! File layout: `SSC2DA01 | u32 LE json length | json FoundationConfig | burnpack adapter`.

use std::path::Path;

use anyhow::{Context, bail, ensure};
use burn::module::Module;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::adapter::AdapterConfig;
use crate::backbone::Backbone;
use crate::dinov2::{Dinov2Backbone, LoadedDinov2, load_dinov2};
use crate::input::ImageKind;
use crate::net::CorrespondenceModel;

/// Magic of an adapter file.
pub const ADAPTER_MAGIC: &[u8; 8] = b"SSC2DA01";

/// Identity of the frozen backbone an adapter was trained on.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BackboneSpec {
    /// `"dinov2"`.
    pub kind: String,
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub patch_size: usize,
    /// Blocks whose patch tokens feed the adapter (1-based hidden-state indices).
    pub layers: Vec<usize>,
    /// Whether the final LayerNorm is applied to each selected block's tokens.
    pub final_norm: bool,
    /// SHA-256 of the weights (see [`LoadedDinov2::fingerprint`]).
    pub fingerprint: String,
}

impl BackboneSpec {
    fn architecture(&self) -> String {
        format!(
            "{} (hidden {}, {} blocks, {} heads, patch {})",
            self.kind,
            self.hidden_size,
            self.num_hidden_layers,
            self.num_attention_heads,
            self.patch_size
        )
    }

    fn short_fingerprint(&self) -> &str {
        &self.fingerprint[..self.fingerprint.len().min(16)]
    }
}

/// Everything an adapter file records besides its weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FoundationConfig {
    pub backbone: BackboneSpec,
    pub adapter: AdapterConfig,
    /// Square input size (a multiple of the patch size).
    pub input_size: usize,
    pub image_kind: ImageKind,
}

impl FoundationConfig {
    pub fn validate(&self) -> anyhow::Result<()> {
        let p = self.backbone.patch_size.max(1);
        ensure!(
            self.input_size > 0 && self.input_size.is_multiple_of(p),
            "input_size {} must be a positive multiple of the patch size {p}",
            self.input_size
        );
        ensure!(
            self.adapter.embed_dim > 0,
            "adapter.embed_dim must be positive"
        );
        ensure!(
            !self.backbone.layers.is_empty(),
            "no backbone layers selected"
        );
        Ok(())
    }
}

/// Backbone + adapter for DINOv2 features.
pub type Dinov2Corr = CorrespondenceModel<Dinov2Backbone>;

/// A frozen DINOv2 backbone and its identity.
#[derive(Debug)]
pub struct FrozenBackbone {
    pub backbone: Dinov2Backbone,
    pub spec: BackboneSpec,
}

/// Loads the DINOv2 checkpoint in `dir` as a frozen backbone feeding `layers` (empty = the
/// last 4 blocks). The weights live on `device` without autodiff whatever `device` is.
pub fn load_frozen_dinov2(
    dir: &Path,
    layers: &[usize],
    final_norm: bool,
    device: &Device,
) -> anyhow::Result<FrozenBackbone> {
    let loaded = load_dinov2(dir, &device.clone().without_autodiff())?;
    freeze_loaded(loaded, layers, final_norm, dir)
}

fn spec_of(loaded: &LoadedDinov2, layers: Vec<usize>, final_norm: bool) -> BackboneSpec {
    let c = &loaded.config;
    BackboneSpec {
        kind: "dinov2".into(),
        hidden_size: c.hidden_size,
        num_hidden_layers: c.num_hidden_layers,
        num_attention_heads: c.num_attention_heads,
        patch_size: c.patch_size,
        layers,
        final_norm,
        fingerprint: loaded.fingerprint.clone(),
    }
}

fn freeze_loaded(
    loaded: LoadedDinov2,
    layers: &[usize],
    final_norm: bool,
    dir: &Path,
) -> anyhow::Result<FrozenBackbone> {
    let mut spec = spec_of(&loaded, Vec::new(), final_norm);
    let backbone = Dinov2Backbone::new(loaded.model, layers, final_norm)
        .with_context(|| format!("DINOv2 weights in {}", dir.display()))?;
    spec.layers = backbone.layers().to_vec();
    Ok(FrozenBackbone { backbone, spec })
}

/// An adapter on a frozen DINOv2 backbone, ready to embed views.
#[derive(Debug)]
pub struct FoundationModel {
    pub config: FoundationConfig,
    pub net: Dinov2Corr,
}

impl FoundationModel {
    /// A fresh adapter (on `device`, which may be an autodiff device for training) over
    /// `frozen`.
    pub fn init(
        frozen: FrozenBackbone,
        adapter: AdapterConfig,
        input_size: usize,
        image_kind: ImageKind,
        device: &Device,
    ) -> anyhow::Result<Self> {
        let config = FoundationConfig {
            backbone: frozen.spec,
            adapter,
            input_size,
            image_kind,
        };
        config.validate()?;
        let adapter = config
            .adapter
            .init(&frozen.backbone.level_channels(), device);
        Ok(Self {
            config,
            net: CorrespondenceModel {
                backbone: frozen.backbone,
                adapter,
            },
        })
    }
}

/// Serialises the adapter of `net` with `config` (weights in f16 when `half`).
pub fn adapter_to_bytes(
    net: &Dinov2Corr,
    config: &FoundationConfig,
    half: bool,
) -> anyhow::Result<Vec<u8>> {
    let json = serde_json::to_vec(config)?;
    let adapter = net.adapter.valid();
    crate::model::pack_module(ADAPTER_MAGIC, &json, adapter, half, "the adapter weights")
}

/// Whether `bytes` start like an adapter file.
pub fn is_adapter_file(bytes: &[u8]) -> bool {
    bytes.len() >= 8 && &bytes[..8] == ADAPTER_MAGIC
}

/// The configuration recorded in an adapter file (without loading anything).
pub fn adapter_config(bytes: &[u8], what: &str) -> anyhow::Result<FoundationConfig> {
    if !is_adapter_file(bytes) || bytes.len() < 12 {
        bail!("{what}: not a stablescore adapter file (bad magic)");
    }
    let n = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
    ensure!(
        bytes.len() >= 12 + n,
        "{what}: truncated (config of {n} bytes announced)"
    );
    let config: FoundationConfig = serde_json::from_slice(&bytes[12..12 + n])
        .with_context(|| format!("{what}: bad adapter config"))?;
    config
        .validate()
        .with_context(|| format!("{what}: invalid adapter config"))?;
    Ok(config)
}

/// Checks `frozen` is the backbone the adapter `config` was trained on.
pub fn check_backbone(
    config: &FoundationConfig,
    frozen: &BackboneSpec,
    what: &str,
    weights: &str,
) -> anyhow::Result<()> {
    let want = &config.backbone;
    if want.kind != frozen.kind
        || want.hidden_size != frozen.hidden_size
        || want.num_hidden_layers != frozen.num_hidden_layers
        || want.num_attention_heads != frozen.num_attention_heads
        || want.patch_size != frozen.patch_size
    {
        bail!(
            "{what} was trained on {} but {weights} holds {}: pass the backbone weights the \
             adapter was trained with",
            want.architecture(),
            frozen.architecture()
        );
    }
    if want.layers != frozen.layers || want.final_norm != frozen.final_norm {
        bail!(
            "{what} was trained on layers {:?} (final norm {}) of the backbone, not {:?} \
             (final norm {})",
            want.layers,
            want.final_norm,
            frozen.layers,
            frozen.final_norm
        );
    }
    if want.fingerprint != frozen.fingerprint {
        bail!(
            "{what} was trained on other {} weights (sha256 {}...) than those in {weights} \
             (sha256 {}...): pass the checkpoint it was trained with (a converted copy, e.g. \
             f16 instead of f32, counts as other weights)",
            want.kind,
            want.short_fingerprint(),
            frozen.short_fingerprint()
        );
    }
    Ok(())
}

/// Parses an adapter file and pairs it with `frozen` (checked with [`check_backbone`]);
/// the adapter goes to `device`.
pub fn adapter_from_bytes(
    bytes: &[u8],
    what: &str,
    frozen: FrozenBackbone,
    weights: &str,
    device: &Device,
) -> anyhow::Result<FoundationModel> {
    let config = adapter_config(bytes, what)?;
    check_backbone(&config, &frozen.spec, what, weights)?;
    let n = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
    let adapter = config
        .adapter
        .init(&frozen.backbone.level_channels(), device);
    let adapter = crate::model::load_weights(adapter, &bytes[12 + n..], what, "adapter weights")?;
    Ok(FoundationModel {
        config,
        net: CorrespondenceModel {
            backbone: frozen.backbone,
            adapter,
        },
    })
}

/// Writes an adapter file atomically.
pub fn save_adapter(path: &Path, model: &FoundationModel, half: bool) -> anyhow::Result<()> {
    let bytes = adapter_to_bytes(&model.net, &model.config, half)?;
    Ok(stablescore_mesh::io::atomic_write_creating_dir(
        path, &bytes,
    )?)
}

/// Loads the adapter file `path` with the DINOv2 checkpoint in `backbone_dir` (the layers
/// recorded in the file are selected); refuses a backbone other than the one it was
/// trained on.
pub fn load_adapter(
    path: &Path,
    backbone_dir: &Path,
    device: &Device,
) -> anyhow::Result<FoundationModel> {
    let bytes = crate::read_weights_file(path)?;
    let what = path.display().to_string();
    let config = adapter_config(&bytes, &what)?;
    let weights = backbone_dir.display().to_string();
    let loaded = load_dinov2(backbone_dir, &device.clone().without_autodiff())
        .with_context(|| format!("loading the backbone for {what}"))?;
    // Architecture and weights first, so another model is reported as such (not as a
    // missing layer).
    let spec = spec_of(
        &loaded,
        config.backbone.layers.clone(),
        config.backbone.final_norm,
    );
    check_backbone(&config, &spec, &what, &weights)?;
    let frozen = freeze_loaded(
        loaded,
        &config.backbone.layers,
        config.backbone.final_norm,
        backbone_dir,
    )?;
    adapter_from_bytes(&bytes, &what, frozen, &weights, device)
}
