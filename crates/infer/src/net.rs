//! The network of the 2D correspondence model (backbone + adapter), its configuration, and
//! the embeddings it makes: the types both model file formats ([`crate::model`], the U-Net
//! model; [`crate::foundation`], an adapter on a frozen backbone) build on.

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::DType;

use crate::adapter::{Adapter, AdapterConfig};
use crate::backbone::{Backbone, UNetBackbone, UNetConfig};
use crate::input::{BodyFrame, ImageKind, ViewImage, encode_view};

/// Full model configuration.
#[derive(Config, Debug, PartialEq)]
pub struct ModelConfig {
    #[config(default = "UNetConfig::new()")]
    pub unet: UNetConfig,
    #[config(default = "AdapterConfig::new()")]
    pub adapter: AdapterConfig,
    /// Square input size the model runs at (views are resampled to it). Must be a
    /// multiple of the backbone's coarsest stride.
    #[config(default = 128)]
    pub input_size: usize,
    /// What the input images hold.
    #[config(default = "ImageKind::Normal")]
    pub image_kind: ImageKind,
    /// How the training characters stood (files without it: upright).
    #[config(default = "BodyFrame::Upright")]
    pub frame: BodyFrame,
}

impl ModelConfig {
    /// Checks the configuration can build a model.
    pub fn validate(&self) -> Result<(), String> {
        self.unet.validate()?;
        let multiple = 1usize << self.unet.encoder_channels.len();
        if self.input_size == 0 || !self.input_size.is_multiple_of(multiple) {
            return Err(format!(
                "input_size {} must be a positive multiple of {multiple} (2^encoder levels)",
                self.input_size
            ));
        }
        if self.adapter.embed_dim == 0 {
            return Err("adapter.embed_dim must be positive".into());
        }
        Ok(())
    }

    /// Builds a freshly initialised model.
    pub fn init(&self, device: &Device) -> anyhow::Result<Corr2d> {
        self.validate().map_err(anyhow::Error::msg)?;
        let backbone = self.unet.init(device);
        let adapter = self.adapter.init(&backbone.level_channels(), device);
        Ok(CorrespondenceModel { backbone, adapter })
    }
}

/// Backbone + adapter. Generic over the backbone so frozen foundation features and the
/// trainable U-Net are interchangeable.
#[derive(Module, Debug)]
pub struct CorrespondenceModel<B: Module + Backbone> {
    pub backbone: B,
    pub adapter: Adapter,
}

/// The default model: trainable U-Net backbone + adapter.
pub type Corr2d = CorrespondenceModel<UNetBackbone>;

/// Per-pixel embeddings of one view on the host: `data[(y * width + x) * dim + k]`.
#[derive(Clone, Debug)]
pub struct EmbeddingMap {
    pub width: usize,
    pub height: usize,
    pub dim: usize,
    pub data: Vec<f32>,
    /// Foreground cells (the encoded input mask resampled to this grid).
    pub mask: Vec<bool>,
}

impl EmbeddingMap {
    /// Embedding of cell `i`.
    pub fn at(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }
}

impl<B: Module + Backbone> CorrespondenceModel<B> {
    /// Unit-length embeddings `[B, D, H/s, W/s]` of `x: [B, C, H, W]`.
    pub fn embed(&self, x: Tensor<4>) -> Tensor<4> {
        self.adapter.forward(self.backbone.features(x))
    }

    /// Contrastive temperature `tau = exp(clamp(ln tau, ln 0.01, ln 1))`.
    pub fn temperature(&self) -> f32 {
        let v = crate::host_f32(self.adapter.log_temperature.val());
        v.first()
            .map(|t| t.clamp(0.01f32.ln(), 0.0).exp())
            .unwrap_or(0.07)
    }
}

/// Builds the `[N, 4, S, S]` input tensor of `views` (see [`encode_view`]).
pub fn input_tensor(
    views: &[&ViewImage],
    kind: ImageKind,
    size: usize,
    device: &Device,
) -> Tensor<4> {
    let mut data = Vec::with_capacity(views.len() * 4 * size * size);
    for v in views {
        data.extend(encode_view(v, kind, size));
    }
    Tensor::from_data(TensorData::new(data, [views.len(), 4, size, size]), device)
}

/// Converts an embedding tensor `[N, D, h, w]` to host maps; `masks` are the encoded input
/// masks (size `S x S`), downsampled to `h x w` by majority of their cells.
pub fn to_host_maps(emb: Tensor<4>, masks: &[Vec<bool>], input_size: usize) -> Vec<EmbeddingMap> {
    let [n, d, h, w] = emb.dims();
    // [N, h, w, D] so each pixel's embedding is contiguous.
    let data = crate::host_f32(emb.permute([0, 2, 3, 1]));
    let per = h * w * d;
    (0..n)
        .map(|b| {
            let mask = downsample_mask(&masks[b], input_size, w, h);
            EmbeddingMap {
                width: w,
                height: h,
                dim: d,
                data: data[b * per..(b + 1) * per].to_vec(),
                mask,
            }
        })
        .collect()
}

/// Majority downsampling of a square `size x size` mask to `w x h` (integer factor).
fn downsample_mask(mask: &[bool], size: usize, w: usize, h: usize) -> Vec<bool> {
    let (fx, fy) = ((size / w).max(1), (size / h).max(1));
    let mut out = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut fg = 0;
            for dy in 0..fy {
                for dx in 0..fx {
                    let (sx, sy) = (x * fx + dx, y * fy + dy);
                    if sx < size && sy < size && mask[sy * size + sx] {
                        fg += 1;
                    }
                }
            }
            out[y * w + x] = 2 * fg >= fx * fy && fg > 0;
        }
    }
    out
}

impl<B: Module + Backbone> CorrespondenceModel<B> {
    /// Host embedding maps of `views`, run in batches of `batch` on `device`.
    pub fn embed_views(
        &self,
        views: &[&ViewImage],
        kind: ImageKind,
        input_size: usize,
        batch: usize,
        device: &Device,
    ) -> anyhow::Result<Vec<EmbeddingMap>> {
        for v in views {
            v.validate().map_err(anyhow::Error::msg)?;
        }
        let model = self.valid();
        let mut out = Vec::with_capacity(views.len());
        for chunk in views.chunks(batch.max(1)) {
            let masks: Vec<Vec<bool>> = chunk
                .iter()
                .map(|v| crate::input::encoded_mask(&encode_view(v, kind, input_size), input_size))
                .collect();
            let x = input_tensor(chunk, kind, input_size, device);
            out.extend(to_host_maps(model.embed(x), &masks, input_size));
        }
        Ok(out)
    }
}

/// Casts every float parameter to `dtype` (used to store weights in half precision).
pub(crate) struct CastParams(pub(crate) DType);

impl ModuleMapper for CastParams {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let dtype = self.0;
        param.map(|t| t.cast(dtype))
    }
}
