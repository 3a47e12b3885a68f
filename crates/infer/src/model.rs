//! The 2D character correspondence model as the pipeline uses it ([`LoadedModel`]: the
//! U-Net model or an adapter on a frozen backbone), the U-Net model's file (the JSON config
//! and the burnpack weights in one file), and [`load_any`], which reads either format.

use std::path::Path;

use anyhow::{Context, bail};
use burn::module::Module;
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, DType};

use crate::adapter::AdapterConfig;
use crate::backbone::{Backbone, UNetConfig};
use crate::foundation::FoundationModel;
use crate::net::CastParams;
pub use crate::net::{
    Corr2d, CorrespondenceModel, EmbeddingMap, ModelConfig, input_tensor, to_host_maps,
};

const MAGIC: &[u8; 8] = b"SSC2DM01";

/// A model together with the configuration that built it.
///
/// Either the default kind (`model`, a U-Net backbone + adapter built by `config`), or an
/// adapter on a frozen foundation backbone (`foundation`; see
/// [`LoadedModel::from_foundation`]). The flow functions ([`crate::flow`]) embed with
/// whichever is set; `config.input_size` and `config.image_kind` describe the input of both.
#[derive(Debug)]
pub struct LoadedModel {
    pub config: ModelConfig,
    /// The U-Net model (a minimal unused placeholder when `foundation` is set).
    pub model: Corr2d,
    /// An adapter on a frozen DINOv2 backbone; when set, embeddings come from it.
    pub foundation: Option<Box<FoundationModel>>,
}

impl LoadedModel {
    /// The default kind of model.
    pub fn new(config: ModelConfig, model: Corr2d) -> Self {
        Self {
            config,
            model,
            foundation: None,
        }
    }

    /// Wraps an adapter on a frozen foundation backbone. `config` gets its input size,
    /// image kind and adapter settings; `model` is a minimal U-Net that is never run.
    pub fn from_foundation(f: FoundationModel, device: &Device) -> anyhow::Result<Self> {
        let placeholder = UNetConfig::new()
            .with_encoder_channels(vec![1])
            .with_decoder_channels(vec![])
            .with_bottleneck_dilations(vec![])
            .with_global_context(false);
        let config = ModelConfig::new()
            .with_unet(placeholder.clone())
            .with_adapter(f.config.adapter.clone())
            .with_input_size(f.config.input_size)
            .with_image_kind(f.config.image_kind);
        let backbone = placeholder.init(device);
        let adapter = AdapterConfig::new()
            .with_embed_dim(1)
            .init(&backbone.level_channels(), device);
        Ok(Self {
            config,
            model: CorrespondenceModel { backbone, adapter },
            foundation: Some(Box::new(f)),
        })
    }

    /// Stride of the embeddings (input pixels per embedding cell).
    pub fn embedding_stride(&self) -> usize {
        match &self.foundation {
            Some(f) => f.net.backbone.finest_stride(),
            None => self.model.backbone.finest_stride(),
        }
    }
}

/// A model file's JSON config. Fields added after a file was written take their defaults
/// (burn's `Config` requires every field): `frame` (upright).
pub fn parse_model_config(json: &[u8]) -> anyhow::Result<ModelConfig> {
    let mut value: serde_json::Value = serde_json::from_slice(json)?;
    if let Some(obj) = value.as_object_mut() {
        obj.entry("frame")
            .or_insert_with(|| serde_json::json!(crate::input::BodyFrame::Upright));
    }
    Ok(serde_json::from_value(value)?)
}

/// Serialises `model` and `config` into one buffer:
/// `MAGIC | u32 LE json length | json config | burnpack weights` (f16 when `half`).
pub fn model_to_bytes(model: &Corr2d, config: &ModelConfig, half: bool) -> anyhow::Result<Vec<u8>> {
    let json = serde_json::to_vec(config)?;
    pack_module(MAGIC, &json, model.clone(), half, "weights")
}

/// One model file: `magic | u32 LE json length | json | burnpack weights of module` (the
/// weights cast to f16 when `half`); `what` names the weights in the error.
pub(crate) fn pack_module<M: Module>(
    magic: &[u8; 8],
    json: &[u8],
    module: M,
    half: bool,
    what: &str,
) -> anyhow::Result<Vec<u8>> {
    let module = if half {
        module.map(&mut CastParams(DType::F16))
    } else {
        module
    };
    let weights = module
        .into_record()
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("cannot serialise {what}: {e}"))?;
    let mut out = Vec::with_capacity(12 + json.len() + weights.len());
    out.extend_from_slice(magic);
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(json);
    out.extend_from_slice(&weights);
    Ok(out)
}

/// Parses a buffer written by [`model_to_bytes`]; `what` names the source in errors.
pub fn model_from_bytes(bytes: &[u8], what: &str, device: &Device) -> anyhow::Result<LoadedModel> {
    if crate::foundation::is_adapter_file(bytes) {
        bail!(
            "{what}: is an adapter trained on a frozen DINOv2 backbone, not a full model: \
             load it with the backbone weights (`--backbone-weights DIR` on the command line)"
        );
    }
    if bytes.len() < 12 || &bytes[..8] != MAGIC {
        bail!("{what}: not a stablescore 2D model file (bad magic)");
    }
    let n = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
    if bytes.len() < 12 + n {
        bail!("{what}: truncated (config of {n} bytes announced)");
    }
    let config = parse_model_config(&bytes[12..12 + n])
        .with_context(|| format!("{what}: bad model config"))?;
    let model = config
        .init(device)
        .with_context(|| format!("{what}: invalid model config"))?;
    let model = load_weights(model, &bytes[12 + n..], what, "weights")?;
    Ok(LoadedModel::new(config, model))
}

/// Loads `weights` (the record after a model or adapter file's config) into `module`;
/// `what` names the file and `part` the weights (`weights`, `adapter weights`) in errors.
pub(crate) fn load_weights<M: Module>(
    module: M,
    weights: &[u8],
    what: &str,
    part: &str,
) -> anyhow::Result<M> {
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(weights.to_vec()))
        .map_err(|e| anyhow::anyhow!("{what}: bad {part}: {e}"))?
        .cast_to_module_dtype();
    module
        .try_load_record(record)
        .map_err(|e| anyhow::anyhow!("{what}: {part} do not fit the config: {e}"))
}

/// Writes the model file atomically (temp file + rename).
pub fn save_model(
    path: &Path,
    model: &Corr2d,
    config: &ModelConfig,
    half: bool,
) -> anyhow::Result<()> {
    let bytes = model_to_bytes(model, config, half)?;
    Ok(stablescore_mesh::io::atomic_write_creating_dir(
        path, &bytes,
    )?)
}

/// Loads a model file written by [`save_model`].
pub fn load_model(path: &Path, device: &Device) -> anyhow::Result<LoadedModel> {
    let bytes = crate::read_weights_file(path)?;
    model_from_bytes(&bytes, &path.display().to_string(), device)
}

/// The default weights shipped in `models/corr2d.ssc`, embedded at build time (if present).
pub fn default_model_bytes() -> Option<&'static [u8]> {
    let b: &'static [u8] = include_bytes!(concat!(env!("OUT_DIR"), "/default_model.bin"));
    (!b.is_empty()).then_some(b)
}

/// Loads the embedded default model.
pub fn load_default_model(device: &Device) -> anyhow::Result<LoadedModel> {
    match default_model_bytes() {
        Some(b) => model_from_bytes(b, "embedded default model", device),
        None => bail!(
            "no default 2D model was embedded at build time (models/corr2d.ssc missing); \
             pass --model FILE or train one with `stablescore train`"
        ),
    }
}

/// Reads either model file: the U-Net model, or (with `backbone`, the DINOv2 checkpoint
/// directory it was trained on) an adapter on a frozen backbone. Errors name the file.
pub fn load_any(
    path: &Path,
    backbone: Option<&Path>,
    device: &Device,
) -> anyhow::Result<LoadedModel> {
    match backbone {
        Some(dir) => LoadedModel::from_foundation(
            crate::foundation::load_adapter(path, dir, device)?,
            device,
        ),
        None => load_model(path, device),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::input::BodyFrame;

    fn small_config() -> ModelConfig {
        ModelConfig::new()
            .with_unet(
                UNetConfig::new()
                    .with_encoder_channels(vec![8, 8, 16])
                    .with_decoder_channels(vec![8, 8])
                    .with_bottleneck_dilations(vec![2]),
            )
            .with_adapter(AdapterConfig::new().with_embed_dim(16))
            .with_input_size(32)
    }

    fn random_input(n: usize, size: usize, device: &Device) -> Tensor<4> {
        Tensor::random(
            [n, 4, size, size],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            device,
        )
    }

    #[test]
    fn embeddings_have_expected_shape_and_unit_norm() {
        let device = Device::flex();
        let cfg = small_config();
        let model = cfg.init(&device).unwrap();
        assert_eq!(model.backbone.level_strides(), vec![8, 4, 2]);
        assert_eq!(model.backbone.level_channels(), vec![16, 8, 8]);
        let e = model.embed(random_input(2, 32, &device));
        assert_eq!(e.dims(), [2, 16, 16, 16]);
        let norms = crate::host_f32(e.square().sum_dim(1).sqrt());
        assert!(
            norms.iter().all(|n| (n - 1.0).abs() < 1e-4),
            "{:?}",
            &norms[..4]
        );
    }

    #[test]
    fn the_body_frame_is_stored_and_defaults_to_upright() {
        // A config written before the field existed (the shipped model's) reads as upright.
        let old = r#"{"unet":{"in_channels":4,"encoder_channels":[8,8,16],"decoder_channels":[8,8],"bottleneck_dilations":[2],"global_context":true},"adapter":{"embed_dim":16,"bottleneck_div":4,"init_temperature":0.07},"input_size":32,"image_kind":"Normal"}"#;
        let cfg = parse_model_config(old.as_bytes()).unwrap();
        assert_eq!(cfg.frame, BodyFrame::Upright);
        let device = Device::flex();
        let level = small_config().with_frame(BodyFrame::Level);
        let bytes = model_to_bytes(&level.init(&device).unwrap(), &level, true).unwrap();
        let back = model_from_bytes(&bytes, "level.ssc", &device).unwrap();
        assert_eq!(back.config.frame, BodyFrame::Level);
    }

    #[test]
    fn default_config_reaches_8x8_at_128() {
        let cfg = ModelConfig::new();
        assert!(cfg.validate().is_ok());
        let model = cfg.init(&Device::flex()).unwrap();
        // 4 encoder levels: 128 / 16 = 8 at the bottleneck, embeddings at stride 2.
        assert_eq!(model.backbone.level_strides(), vec![16, 8, 4, 2]);
        assert!((model.temperature() - 0.07).abs() < 1e-6);
    }

    #[test]
    fn invalid_configs_are_rejected() {
        assert!(small_config().with_input_size(36).validate().is_err());
        let bad = small_config().with_unet(UNetConfig::new().with_decoder_channels(vec![8; 5]));
        assert!(bad.validate().unwrap_err().contains("decoder"));
    }

    #[test]
    fn save_load_round_trip_full_and_half_precision() {
        let device = Device::flex();
        let cfg = small_config();
        let model = cfg.init(&device).unwrap();
        let x = random_input(1, 32, &device);
        let reference = crate::host_f32(model.embed(x.clone()));
        for half in [false, true] {
            let bytes = model_to_bytes(&model, &cfg, half).unwrap();
            let loaded = model_from_bytes(&bytes, "test", &device).unwrap();
            assert_eq!(loaded.config, cfg);
            let out = crate::host_f32(loaded.model.embed(x.clone()));
            let max_err = reference
                .iter()
                .zip(&out)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            let tol = if half { 2e-2 } else { 1e-6 };
            assert!(max_err <= tol, "half={half}: max error {max_err}");
        }
        let full = model_to_bytes(&model, &cfg, false).unwrap().len();
        let half = model_to_bytes(&model, &cfg, true).unwrap().len();
        // Per-tensor headers and alignment dominate this tiny model; weights halve.
        assert!(half < full * 7 / 10, "f16 file {half} vs f32 {full}");
    }

    #[test]
    fn corrupt_files_give_clear_errors() {
        let device = Device::flex();
        let err = model_from_bytes(b"not a model", "x.ssc", &device).unwrap_err();
        assert!(format!("{err:#}").contains("x.ssc"));
        let cfg = small_config();
        let model = cfg.init(&device).unwrap();
        let mut bytes = model_to_bytes(&model, &cfg, true).unwrap();
        bytes.truncate(bytes.len() / 2);
        assert!(model_from_bytes(&bytes, "y.ssc", &device).is_err());
        // Weights of another architecture do not load into this config.
        let other = ModelConfig::new().with_input_size(32).with_unet(
            UNetConfig::new()
                .with_encoder_channels(vec![8, 8, 16])
                .with_decoder_channels(vec![8, 8]),
        );
        let mut bytes = model_to_bytes(&model, &cfg, false).unwrap();
        let json = serde_json::to_vec(&other).unwrap();
        let n = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
        bytes.splice(12..12 + n, json.iter().copied());
        bytes[8..12].copy_from_slice(&(json.len() as u32).to_le_bytes());
        let err = model_from_bytes(&bytes, "z.ssc", &device).unwrap_err();
        assert!(format!("{err:#}").contains("z.ssc"));
    }

    #[test]
    fn default_model_loads_when_shipped() {
        match default_model_bytes() {
            Some(_) => {
                let m = load_default_model(&Device::flex()).unwrap();
                assert!(m.config.validate().is_ok());
            }
            None => {
                let err = format!("{:#}", load_default_model(&Device::flex()).unwrap_err());
                assert!(err.contains("models/corr2d.ssc"), "{err}");
            }
        }
    }

    #[test]
    fn save_model_writes_atomically_and_loads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/m.ssc");
        let device = Device::flex();
        let cfg = small_config();
        let model = cfg.init(&device).unwrap();
        save_model(&path, &model, &cfg, true).unwrap();
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temp file left behind");
        assert!(load_model(&path, &device).is_ok());
        let err = load_model(&dir.path().join("missing.ssc"), &device).unwrap_err();
        assert!(format!("{err:#}").contains("missing.ssc"));
    }
}
