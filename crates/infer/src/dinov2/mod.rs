//! DINOv2 vision transformer (Oquab et al. 2023), ported from the Hugging Face `Dinov2Model`
//! so the released checkpoints (`facebook/dinov2-small|base|large`: `config.json` +
//! `model.safetensors`) load unchanged, and a frozen [`Backbone`] over it.
//!
//! Architecture (pre-norm ViT):
//! - patch embedding: a `p x p` convolution with stride `p` (`p = 14`), a CLS token in
//!   front, position embeddings added (bicubically resized when the patch grid differs
//!   from the stored one, see [`interpolate_pos_embed`]);
//! - `L` blocks `x = x + ls1 * attn(norm1(x)); x = x + ls2 * mlp(norm2(x))` with multi-head
//!   self-attention `softmax(q k^T / sqrt(d_h)) v`, LayerScale vectors `ls1, ls2` and a GELU
//!   (exact erf) MLP;
//! - a final LayerNorm.
//!
//! Every tensor of the checkpoint is named explicitly in [`Dinov2Config::tensor_map`]; a
//! missing, mis-shaped or unexpected tensor is an error naming it and the file.
//!
//! Split by part: the configuration and the checkpoint's tensor names (here), the network
//! and its forward pass (`vit`), the checkpoint files and their loading (`load`), and the
//! frozen [`Backbone`] over the network (`backbone`).

use std::path::Path;

use anyhow::{Context, ensure};
use serde::{Deserialize, Serialize};

mod backbone;
mod load;
mod vit;

pub use backbone::*;
pub use load::*;
pub use vit::*;

/// ImageNet mean of the RGB channels (the normalisation DINOv2 was trained with).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviation of the RGB channels.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Cubic convolution coefficient of PyTorch's (and so the reference's) bicubic resize.
pub const BICUBIC_A: f64 = -0.75;

fn default_channels() -> usize {
    3
}
fn default_true() -> bool {
    true
}
fn default_eps() -> f64 {
    1e-6
}
fn default_ls() -> f64 {
    1.0
}
fn default_act() -> String {
    "gelu".into()
}

/// The fields of a Hugging Face `Dinov2Config` (`config.json`) the port uses; other keys
/// (dropout rates, backbone stage names, ...) are ignored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dinov2Config {
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    /// MLP hidden width = `hidden_size * mlp_ratio`.
    pub mlp_ratio: f64,
    pub patch_size: usize,
    /// Training resolution; the stored position grid is `image_size / patch_size` square.
    pub image_size: usize,
    #[serde(default = "default_channels")]
    pub num_channels: usize,
    #[serde(default = "default_eps")]
    pub layer_norm_eps: f64,
    /// Initial LayerScale value (the trained values are in the checkpoint).
    #[serde(default = "default_ls")]
    pub layerscale_value: f64,
    /// The SwiGLU MLP of `dinov2-giant`: not supported.
    #[serde(default)]
    pub use_swiglu_ffn: bool,
    #[serde(default = "default_act")]
    pub hidden_act: String,
    #[serde(default = "default_true")]
    pub qkv_bias: bool,
    #[serde(default)]
    pub model_type: Option<String>,
}

/// Where a weight tensor goes (the explicit name map of the checkpoint).
#[derive(Clone, Debug, PartialEq)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<usize>,
}

/// Checkpoint tensors that exist in the released files and are deliberately unused.
pub const IGNORED_TENSORS: &[&str] = &[
    // Masked-image-modelling token, only used with `bool_masked_pos` during pre-training.
    "embeddings.mask_token",
];

impl Dinov2Config {
    /// ViT-S/14 (`facebook/dinov2-small`).
    pub fn vit_small() -> Self {
        Self::vit(384, 12, 6)
    }

    /// ViT-B/14 (`facebook/dinov2-base`).
    pub fn vit_base() -> Self {
        Self::vit(768, 12, 12)
    }

    /// ViT-L/14 (`facebook/dinov2-large`).
    pub fn vit_large() -> Self {
        Self::vit(1024, 24, 16)
    }

    fn vit(hidden: usize, layers: usize, heads: usize) -> Self {
        Self {
            hidden_size: hidden,
            num_hidden_layers: layers,
            num_attention_heads: heads,
            mlp_ratio: 4.0,
            patch_size: 14,
            image_size: 518,
            num_channels: 3,
            layer_norm_eps: 1e-6,
            layerscale_value: 1.0,
            use_swiglu_ffn: false,
            hidden_act: "gelu".into(),
            qkv_bias: true,
            model_type: Some("dinov2".into()),
        }
    }

    /// Parses and validates `config.json` text; `source` names it in errors.
    pub fn from_json(text: &str, source: &str) -> anyhow::Result<Self> {
        let cfg: Self = serde_json::from_str(text)
            .with_context(|| format!("{source}: not a DINOv2 config.json"))?;
        cfg.validate()
            .with_context(|| format!("{source}: unsupported DINOv2 config"))?;
        Ok(cfg)
    }

    /// Reads `config.json`.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        use stablescore_mesh::io::untrusted::{MAX_CONFIG_FILE_BYTES, read_text_file};
        let text = read_text_file(path, MAX_CONFIG_FILE_BYTES)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        Self::from_json(&text, &path.display().to_string())
    }

    /// Checks the configuration describes a model this port runs exactly.
    pub fn validate(&self) -> anyhow::Result<()> {
        if let Some(t) = &self.model_type {
            ensure!(t == "dinov2", "model_type is \"{t}\", expected \"dinov2\"");
        }
        ensure!(
            !self.use_swiglu_ffn,
            "use_swiglu_ffn = true (the SwiGLU MLP of dinov2-giant) is not supported; \
             use dinov2-small, -base or -large"
        );
        ensure!(
            self.hidden_act == "gelu",
            "hidden_act is \"{}\"; only \"gelu\" (exact erf GELU) is supported",
            self.hidden_act
        );
        ensure!(
            self.hidden_size > 0 && self.num_hidden_layers > 0 && self.num_attention_heads > 0,
            "hidden_size, num_hidden_layers and num_attention_heads must be positive"
        );
        ensure!(
            self.hidden_size.is_multiple_of(self.num_attention_heads),
            "hidden_size {} is not a multiple of num_attention_heads {}",
            self.hidden_size,
            self.num_attention_heads
        );
        ensure!(self.patch_size > 0, "patch_size must be positive");
        ensure!(
            self.image_size >= self.patch_size && self.image_size.is_multiple_of(self.patch_size),
            "image_size {} is not a positive multiple of patch_size {}",
            self.image_size,
            self.patch_size
        );
        ensure!(
            self.mlp_ratio > 0.0 && self.mlp_ratio.is_finite(),
            "mlp_ratio must be positive"
        );
        ensure!(self.num_channels > 0, "num_channels must be positive");
        ensure!(self.layer_norm_eps > 0.0, "layer_norm_eps must be positive");
        Ok(())
    }

    /// Width of the MLP hidden layer (`int(hidden_size * mlp_ratio)` as in the reference).
    pub fn mlp_hidden(&self) -> usize {
        (self.hidden_size as f64 * self.mlp_ratio) as usize
    }

    /// Side of the stored (square) position grid.
    pub fn position_grid(&self) -> usize {
        self.image_size / self.patch_size
    }

    /// Every tensor the model reads, with its shape (Linear weights as stored: `[out, in]`).
    pub fn tensor_map(&self) -> Vec<TensorSpec> {
        let c = self.hidden_size;
        let m = self.mlp_hidden();
        let p = self.patch_size;
        let n = self.position_grid() * self.position_grid() + 1;
        let mut v = Vec::new();
        let mut add = |name: String, shape: &[usize]| {
            v.push(TensorSpec {
                name,
                shape: shape.to_vec(),
            })
        };
        add("embeddings.cls_token".into(), &[1, 1, c]);
        add("embeddings.position_embeddings".into(), &[1, n, c]);
        add(
            "embeddings.patch_embeddings.projection.weight".into(),
            &[c, self.num_channels, p, p],
        );
        add("embeddings.patch_embeddings.projection.bias".into(), &[c]);
        for i in 0..self.num_hidden_layers {
            let l = format!("encoder.layer.{i}");
            add(format!("{l}.norm1.weight"), &[c]);
            add(format!("{l}.norm1.bias"), &[c]);
            for qkv in ["query", "key", "value"] {
                add(format!("{l}.attention.attention.{qkv}.weight"), &[c, c]);
                if self.qkv_bias {
                    add(format!("{l}.attention.attention.{qkv}.bias"), &[c]);
                }
            }
            add(format!("{l}.attention.output.dense.weight"), &[c, c]);
            add(format!("{l}.attention.output.dense.bias"), &[c]);
            add(format!("{l}.layer_scale1.lambda1"), &[c]);
            add(format!("{l}.norm2.weight"), &[c]);
            add(format!("{l}.norm2.bias"), &[c]);
            add(format!("{l}.mlp.fc1.weight"), &[m, c]);
            add(format!("{l}.mlp.fc1.bias"), &[m]);
            add(format!("{l}.mlp.fc2.weight"), &[c, m]);
            add(format!("{l}.mlp.fc2.bias"), &[c]);
            add(format!("{l}.layer_scale2.lambda1"), &[c]);
        }
        add("layernorm.weight".into(), &[c]);
        add("layernorm.bias".into(), &[c]);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bicubic_identity_and_constant() {
        // Same size: identity (t = 0 picks the sample exactly).
        let src: Vec<f32> = (0..12).map(|i| i as f32 * 0.5).collect();
        let out = bicubic_resize_hwc(&src, [3, 4], 1, [3, 4]);
        for (a, b) in src.iter().zip(&out) {
            assert!((a - b).abs() < 1e-6);
        }
        // The cubic weights sum to 1: a constant grid stays constant at any size.
        let src = vec![2.5f32; 4 * 4 * 2];
        for size in [[5, 7], [2, 3], [8, 8]] {
            let out = bicubic_resize_hwc(&src, [4, 4], 2, size);
            assert_eq!(out.len(), size[0] * size[1] * 2);
            assert!(out.iter().all(|v| (v - 2.5).abs() < 1e-5), "{size:?}");
        }
    }

    #[test]
    fn bicubic_matches_hand_computed_torch_value() {
        // 1-D [0, 1, 2, 3] -> 2 samples (torch: F.interpolate(..., size=(1, 2), mode="bicubic")
        // on a 1x4 row): o = 0 -> real = 0.5*2 - 0.5 = 0.5, taps at -1..2 clamped to
        // [0, 0, 1, 2] with weights [-0.09375, 0.59375, 0.59375, -0.09375] -> 0.5 * ... :
        // 0*(-0.09375) + 0*0.59375 + 1*0.59375 + 2*(-0.09375) = 0.40625.
        let out = bicubic_resize_hwc(&[0.0, 1.0, 2.0, 3.0], [1, 4], 1, [1, 2]);
        assert!((out[0] - 0.40625).abs() < 1e-6, "{out:?}");
        // o = 1 -> real = 2.5: taps [1, 2, 3, 3] -> 1*(-0.09375) + 2*0.59375 + 3*0.59375 + 3*(-0.09375).
        let expect = -0.09375 + 2.0 * 0.59375 + 3.0 * 0.59375 - 3.0 * 0.09375;
        assert!((out[1] - expect as f32).abs() < 1e-6, "{out:?}");
    }

    #[test]
    fn config_refuses_swiglu_and_other_activations() {
        let base = serde_json::to_value(Dinov2Config::vit_small()).unwrap();
        let mut v = base.clone();
        v["use_swiglu_ffn"] = serde_json::Value::Bool(true);
        let err = format!(
            "{:#}",
            Dinov2Config::from_json(&v.to_string(), "giant.json").unwrap_err()
        );
        assert!(
            err.contains("giant.json") && err.contains("SwiGLU"),
            "{err}"
        );
        let mut v = base.clone();
        v["hidden_act"] = "relu".into();
        let err = format!(
            "{:#}",
            Dinov2Config::from_json(&v.to_string(), "c").unwrap_err()
        );
        assert!(err.contains("relu"), "{err}");
        let mut v = base;
        v["num_attention_heads"] = 5.into();
        assert!(Dinov2Config::from_json(&v.to_string(), "c").is_err());
        assert!(Dinov2Config::from_json("{}", "empty.json").is_err());
    }

    #[test]
    fn tensor_map_counts_match_released_checkpoints() {
        // dinov2-small: 4 embedding tensors + 18 per block + 2 final norm (mask_token aside).
        let m = Dinov2Config::vit_small().tensor_map();
        assert_eq!(m.len(), 4 + 18 * 12 + 2);
        let pos = m
            .iter()
            .find(|s| s.name == "embeddings.position_embeddings")
            .unwrap();
        assert_eq!(pos.shape, vec![1, 37 * 37 + 1, 384]);
        let fc1 = m
            .iter()
            .find(|s| s.name == "encoder.layer.11.mlp.fc1.weight")
            .unwrap();
        assert_eq!(fc1.shape, vec![1536, 384]);
        assert_eq!(default_layers(12), vec![9, 10, 11, 12]);
        assert_eq!(default_layers(3), vec![1, 2, 3]);
    }
}
