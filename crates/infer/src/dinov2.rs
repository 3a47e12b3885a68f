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

use std::path::{Path, PathBuf};

use anyhow::{Context, bail, ensure};
use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::gelu;
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::backbone::Backbone;
use crate::safetensors::SafeTensors;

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

/// Patch embedding, CLS token and position embeddings.
#[derive(Module, Debug)]
pub struct Dinov2Embeddings {
    pub projection: Conv2d,
    /// `[1, 1, C]`.
    pub cls_token: Param<Tensor<3>>,
    /// `[1, 1 + g*g, C]` for the stored `g x g` grid.
    pub position_embeddings: Param<Tensor<3>>,
    patch_size: usize,
    grid: usize,
}

/// Multi-head self-attention with its output projection.
#[derive(Module, Debug)]
pub struct Dinov2Attention {
    pub query: Linear,
    pub key: Linear,
    pub value: Linear,
    pub output: Linear,
    heads: usize,
}

/// Two-layer GELU MLP.
#[derive(Module, Debug)]
pub struct Dinov2Mlp {
    pub fc1: Linear,
    pub fc2: Linear,
}

/// One pre-norm transformer block with LayerScale.
#[derive(Module, Debug)]
pub struct Dinov2Layer {
    pub norm1: LayerNorm,
    pub attention: Dinov2Attention,
    pub layer_scale1: Param<Tensor<1>>,
    pub norm2: LayerNorm,
    pub mlp: Dinov2Mlp,
    pub layer_scale2: Param<Tensor<1>>,
}

/// The DINOv2 ViT.
#[derive(Module, Debug)]
pub struct Dinov2 {
    pub embeddings: Dinov2Embeddings,
    pub layers: Vec<Dinov2Layer>,
    pub layernorm: LayerNorm,
    hidden_size: usize,
}

/// Outputs of [`Dinov2::forward`], as the reference's `output_hidden_states=True`.
#[derive(Debug, Clone)]
pub struct Dinov2Output {
    /// `hidden_states[0]` = embeddings (patches + CLS + positions), `hidden_states[k]` =
    /// output of block `k`; each `[B, 1 + h*w, C]` (token 0 = CLS, then patches row-major),
    /// before the final LayerNorm. Only the first `n + 1` when run up to block `n`.
    pub hidden_states: Vec<Tensor<3>>,
    /// Final LayerNorm of the last block's output (`None` when stopped early).
    pub last_hidden_state: Option<Tensor<3>>,
}

impl Dinov2Attention {
    /// `x: [B, N, C] -> [B, N, C]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, n, c] = x.dims();
        let h = self.heads;
        let d = c / h;
        let split = |t: Tensor<3>| t.reshape([b, n, h, d]).swap_dims(1, 2);
        let q = split(self.query.forward(x.clone()));
        let k = split(self.key.forward(x.clone()));
        let v = split(self.value.forward(x));
        let options = AttentionModuleOptions {
            scale: Some(1.0 / (d as f64).sqrt()),
            ..Default::default()
        };
        let ctx = attention(q, k, v, None, None, options);
        self.output.forward(ctx.swap_dims(1, 2).reshape([b, n, c]))
    }
}

impl Dinov2Mlp {
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.fc2.forward(gelu(self.fc1.forward(x)))
    }
}

impl Dinov2Layer {
    /// `x + ls1 * attn(norm1(x))`, then `+ ls2 * mlp(norm2(.))`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let ls1 = self.layer_scale1.val().unsqueeze::<3>();
        let ls2 = self.layer_scale2.val().unsqueeze::<3>();
        let x = x.clone() + self.attention.forward(self.norm1.forward(x)) * ls1;
        x.clone() + self.mlp.forward(self.norm2.forward(x)) * ls2
    }
}

/// Bicubic resize of a channel-last grid `src: [h_in, w_in, C]` to `[h_out, w_out, C]`,
/// matching `torch.nn.functional.interpolate(mode="bicubic", align_corners=False)` with an
/// explicit output size and no antialiasing: source coordinate `(o + 0.5) * in / out - 0.5`,
/// cubic convolution with `A = -0.75`, border samples clamped.
pub fn bicubic_resize_hwc(
    src: &[f32],
    [h_in, w_in]: [usize; 2],
    channels: usize,
    [h_out, w_out]: [usize; 2],
) -> Vec<f32> {
    assert_eq!(src.len(), h_in * w_in * channels, "bicubic: source size");
    // Per output index: the 4 clamped source indices and their weights.
    let taps = |n_in: usize, n_out: usize| -> Vec<([usize; 4], [f64; 4])> {
        let scale = n_in as f64 / n_out as f64;
        (0..n_out)
            .map(|o| {
                let real = (o as f64 + 0.5) * scale - 0.5;
                let i0 = real.floor();
                let t = real - i0;
                let a = BICUBIC_A;
                let near = |x: f64| ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
                let far = |x: f64| ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a;
                let w = [far(t + 1.0), near(t), near(1.0 - t), far(2.0 - t)];
                let idx =
                    [-1i64, 0, 1, 2].map(|k| (i0 as i64 + k).clamp(0, n_in as i64 - 1) as usize);
                (idx, w)
            })
            .collect()
    };
    let ty = taps(h_in, h_out);
    let tx = taps(w_in, w_out);
    let mut out = vec![0.0f32; h_out * w_out * channels];
    let mut acc = vec![0.0f64; channels];
    for (oy, (iy, wy)) in ty.iter().enumerate() {
        for (ox, (ix, wx)) in tx.iter().enumerate() {
            acc.iter_mut().for_each(|a| *a = 0.0);
            for (&sy, &wyk) in iy.iter().zip(wy) {
                for (&sx, &wxk) in ix.iter().zip(wx) {
                    let w = wyk * wxk;
                    let base = (sy * w_in + sx) * channels;
                    for (a, &s) in acc.iter_mut().zip(&src[base..base + channels]) {
                        *a += w * s as f64;
                    }
                }
            }
            let o = (oy * w_out + ox) * channels;
            for (dst, a) in out[o..o + channels].iter_mut().zip(&acc) {
                *dst = *a as f32;
            }
        }
    }
    out
}

/// Position embeddings for an `h x w` patch grid of an `H x W` image: the stored ones when
/// the patch count equals the stored count and `H == W` (the reference's condition), else the
/// stored grid (CLS excluded) bicubically resized to `h x w` ([`bicubic_resize_hwc`]).
/// `stored: [1, 1 + g*g, C]` -> `[1, 1 + h*w, C]`.
pub fn interpolate_pos_embed(
    stored: Tensor<3>,
    grid: usize,
    [h, w]: [usize; 2],
    [height, width]: [usize; 2],
) -> Tensor<3> {
    let [_, n, c] = stored.dims();
    if h * w == n - 1 && height == width {
        return stored;
    }
    let device = stored.device();
    let cls = stored.clone().narrow(1, 0, 1);
    let host = crate::host_f32(stored.narrow(1, 1, n - 1));
    let resized = bicubic_resize_hwc(&host, [grid, grid], c, [h, w]);
    let patch = Tensor::<3>::from_data(TensorData::new(resized, [1, h * w, c]), &device);
    Tensor::cat(vec![cls, patch], 1)
}

impl Dinov2Embeddings {
    /// `x: [B, 3, H, W]` (H, W multiples of the patch size) -> `[B, 1 + h*w, C]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<3> {
        let [b, _, height, width] = x.dims();
        let p = self.patch_size;
        let (gh, gw) = (height / p, width / p);
        let patches = self.projection.forward(x); // [B, C, gh, gw]
        let [_, c, _, _] = patches.dims();
        let patches = patches.reshape([b, c, gh * gw]).swap_dims(1, 2);
        let cls = self.cls_token.val().expand([b, 1, c]);
        let tokens = Tensor::cat(vec![cls, patches], 1);
        let pos = interpolate_pos_embed(
            self.position_embeddings.val(),
            self.grid,
            [gh, gw],
            [height, width],
        );
        tokens + pos
    }
}

impl Dinov2 {
    pub fn hidden_size(&self) -> usize {
        self.hidden_size
    }

    pub fn patch_size(&self) -> usize {
        self.embeddings.patch_size
    }

    pub fn num_layers(&self) -> usize {
        self.layers.len()
    }

    /// The full forward pass with every hidden state (see [`Dinov2Output`]).
    pub fn forward(&self, pixel_values: Tensor<4>) -> Dinov2Output {
        self.forward_until(pixel_values, self.layers.len())
    }

    /// Runs the blocks `1..=last` only (the later ones are not needed for their features).
    pub fn forward_until(&self, pixel_values: Tensor<4>, last: usize) -> Dinov2Output {
        let [_, _, h, w] = pixel_values.dims();
        let p = self.patch_size();
        assert!(
            h % p == 0 && w % p == 0 && h > 0 && w > 0,
            "DINOv2 input {h}x{w} is not a multiple of the patch size {p}"
        );
        let last = last.min(self.layers.len());
        let mut x = self.embeddings.forward(pixel_values);
        let mut hidden_states = vec![x.clone()];
        for layer in &self.layers[..last] {
            x = layer.forward(x);
            hidden_states.push(x.clone());
        }
        let last_hidden_state = (last == self.layers.len()).then(|| self.layernorm.forward(x));
        Dinov2Output {
            hidden_states,
            last_hidden_state,
        }
    }

    /// Builds the model with each tensor of [`Dinov2Config::tensor_map`] taken from `fetch`
    /// (given the spec, returns the values in the stored layout, row-major).
    pub fn build(
        cfg: &Dinov2Config,
        device: &Device,
        mut fetch: impl FnMut(&TensorSpec) -> anyhow::Result<Vec<f32>>,
    ) -> anyhow::Result<Self> {
        cfg.validate()?;
        let specs = cfg.tensor_map();
        let mut it = specs.iter();
        let mut next = |expect: &str| -> anyhow::Result<Tensor<1>> {
            let spec = it.next().context("tensor map exhausted")?;
            ensure!(
                spec.name.ends_with(expect),
                "internal: tensor map order ({} where {expect} was expected)",
                spec.name
            );
            let values = fetch(spec)?;
            let n: usize = spec.shape.iter().product();
            ensure!(
                values.len() == n,
                "`{}`: {} values for shape {:?}",
                spec.name,
                values.len(),
                spec.shape
            );
            Ok(Tensor::from_data(TensorData::new(values, [n]), device))
        };
        let c = cfg.hidden_size;
        let m = cfg.mlp_hidden();
        let p = cfg.patch_size;
        let g = cfg.position_grid();
        // Linear weights are stored [out, in]; Burn's Linear holds [in, out].
        let linear = |w: Tensor<1>, b: Option<Tensor<1>>, d_in: usize, d_out: usize| Linear {
            weight: Param::from_tensor(w.reshape([d_out, d_in]).transpose()),
            bias: b.map(Param::from_tensor),
        };
        let norm = |w: Tensor<1>, b: Tensor<1>| {
            let mut ln = LayerNormConfig::new(c)
                .with_epsilon(cfg.layer_norm_eps)
                .init(device);
            ln.gamma = Param::from_tensor(w);
            ln.beta = Some(Param::from_tensor(b));
            ln
        };
        let cls_token = Param::from_tensor(next("cls_token")?.reshape([1, 1, c]));
        let position_embeddings =
            Param::from_tensor(next("position_embeddings")?.reshape([1, g * g + 1, c]));
        let pw = next("projection.weight")?.reshape([c, cfg.num_channels, p, p]);
        let pb = next("projection.bias")?;
        let projection = Conv2d {
            weight: Param::from_tensor(pw),
            bias: Some(Param::from_tensor(pb)),
            stride: [p, p],
            kernel_size: [p, p],
            dilation: [1, 1],
            groups: 1,
            padding: PaddingConfig2d::Valid,
        };
        let mut layers = Vec::with_capacity(cfg.num_hidden_layers);
        for _ in 0..cfg.num_hidden_layers {
            let norm1 = norm(next("norm1.weight")?, next("norm1.bias")?);
            let mut qkv = Vec::with_capacity(3);
            for name in ["query", "key", "value"] {
                let w = next(&format!("{name}.weight"))?;
                let b = if cfg.qkv_bias {
                    Some(next(&format!("{name}.bias"))?)
                } else {
                    None
                };
                qkv.push(linear(w, b, c, c));
            }
            let output = linear(next("dense.weight")?, Some(next("dense.bias")?), c, c);
            let layer_scale1 = Param::from_tensor(next("layer_scale1.lambda1")?);
            let norm2 = norm(next("norm2.weight")?, next("norm2.bias")?);
            let fc1 = linear(next("fc1.weight")?, Some(next("fc1.bias")?), c, m);
            let fc2 = linear(next("fc2.weight")?, Some(next("fc2.bias")?), m, c);
            let layer_scale2 = Param::from_tensor(next("layer_scale2.lambda1")?);
            let mut qkv = qkv.into_iter();
            let (query, key, value) = match (qkv.next(), qkv.next(), qkv.next()) {
                (Some(q), Some(k), Some(v)) => (q, k, v),
                _ => bail!("internal: query/key/value not built"),
            };
            layers.push(Dinov2Layer {
                norm1,
                attention: Dinov2Attention {
                    query,
                    key,
                    value,
                    output,
                    heads: cfg.num_attention_heads,
                },
                layer_scale1,
                norm2,
                mlp: Dinov2Mlp { fc1, fc2 },
                layer_scale2,
            });
        }
        let layernorm = norm(next("layernorm.weight")?, next("layernorm.bias")?);
        ensure!(
            it.next().is_none(),
            "internal: tensors of the map left unused"
        );
        Ok(Self {
            embeddings: Dinov2Embeddings {
                projection,
                cls_token,
                position_embeddings,
                patch_size: p,
                grid: g,
            },
            layers,
            layernorm,
            hidden_size: c,
        })
    }

    /// A model of `cfg`'s sizes with random weights (N(0, 0.02) matrices, LayerScale 1e-1,
    /// unit norms): for benchmarks and tests, not for features.
    pub fn random(cfg: &Dinov2Config, seed: u64, device: &Device) -> anyhow::Result<Self> {
        let mut rng = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut normal = move || {
            // xorshift64* + Box-Muller.
            let mut u = || {
                rng ^= rng >> 12;
                rng ^= rng << 25;
                rng ^= rng >> 27;
                ((rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (a, b) = (u(), u());
            ((-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()) as f32
        };
        Self::build(cfg, device, |spec| {
            let n: usize = spec.shape.iter().product();
            let name = &spec.name;
            Ok(
                if name.ends_with("norm1.weight")
                    || name.ends_with("norm2.weight")
                    || name == "layernorm.weight"
                {
                    vec![1.0; n]
                } else if name.ends_with("lambda1") {
                    vec![0.1; n]
                } else if name.ends_with(".bias") {
                    vec![0.0; n]
                } else {
                    (0..n).map(|_| 0.02 * normal()).collect()
                },
            )
        })
    }
}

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

/// Frozen DINOv2 features for the correspondence adapter.
///
/// Input: the project's 4-channel encoding `[B, 4, H, W]` (3 colour channels in `[-1, 1]`:
/// normals as is or RGB mapped `2c - 1`, times the mask; then the mask). The colour channels
/// are mapped to `[0, 1]` by `(x + 1) / 2`, multiplied by the mask (background black), and
/// ImageNet-normalised; `H, W` must be multiples of the patch size (14).
///
/// Output: one level per selected block (`layers`, hidden-state indices: `k` = output of
/// block `k`, 1-based), the patch tokens as `[B, C, H/14, W/14]` (final LayerNorm applied
/// when `final_norm`, as DINOv2's `get_intermediate_layers(norm=True)`), in the order of
/// `layers`. All levels have stride 14.
///
/// Frozen: the features are computed without autodiff (on the plain inner device of the
/// input) and come back detached, so only the adapter trains.
#[derive(Module, Debug)]
pub struct Dinov2Backbone {
    pub vit: Dinov2,
    layers: Vec<usize>,
    final_norm: bool,
}

impl Dinov2Backbone {
    /// Wraps `vit` (frozen). `layers` empty = the last `min(4, L)` blocks.
    pub fn new(vit: Dinov2, layers: &[usize], final_norm: bool) -> anyhow::Result<Self> {
        let n = vit.num_layers();
        let layers = if layers.is_empty() {
            default_layers(n)
        } else {
            layers.to_vec()
        };
        for &l in &layers {
            ensure!(
                (1..=n).contains(&l),
                "DINOv2 layer {l} does not exist: the model has blocks 1..={n}"
            );
        }
        Ok(Self {
            vit: vit.freeze(),
            layers,
            final_norm,
        })
    }

    pub fn layers(&self) -> &[usize] {
        &self.layers
    }

    pub fn final_norm(&self) -> bool {
        self.final_norm
    }

    /// ImageNet-normalised RGB `[B, 3, H, W]` from the 4-channel encoding.
    pub fn preprocess(x: Tensor<4>) -> Tensor<4> {
        let [_, c, _, _] = x.dims();
        assert!(
            c == 4,
            "DINOv2 backbone expects the 4-channel encoding, got {c} channels"
        );
        let device = x.device();
        let colour = x.clone().narrow(1, 0, 3);
        let mask = x.narrow(1, 3, 1);
        let rgb01 = (colour + 1.0) * 0.5 * mask;
        let mean = Tensor::<4>::from_data(
            TensorData::new(IMAGENET_MEAN.to_vec(), [1, 3, 1, 1]),
            &device,
        );
        let std = Tensor::<4>::from_data(
            TensorData::new(IMAGENET_STD.to_vec(), [1, 3, 1, 1]),
            &device,
        );
        (rgb01 - mean) / std
    }
}

/// The last `min(4, n)` blocks of an `n`-block model (1-based hidden-state indices).
pub fn default_layers(n: usize) -> Vec<usize> {
    (n.saturating_sub(4) + 1..=n).collect()
}

impl Backbone for Dinov2Backbone {
    fn in_channels(&self) -> usize {
        4
    }

    fn level_channels(&self) -> Vec<usize> {
        vec![self.vit.hidden_size(); self.layers.len()]
    }

    fn level_strides(&self) -> Vec<usize> {
        vec![self.vit.patch_size(); self.layers.len()]
    }

    fn features(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let autodiff = x.is_autodiff();
        let x = Self::preprocess(x.without_autodiff());
        let [b, _, h, w] = x.dims();
        let p = self.vit.patch_size();
        let (gh, gw) = (h / p, w / p);
        let last = self.layers.iter().copied().max().unwrap_or(0);
        let out = self.vit.forward_until(x, last);
        let c = self.vit.hidden_size();
        self.layers
            .iter()
            .map(|&l| {
                let t = out.hidden_states[l].clone();
                let t = if self.final_norm {
                    self.vit.layernorm.forward(t)
                } else {
                    t
                };
                let n = t.dims()[1];
                let patches = t
                    .narrow(1, 1, n - 1)
                    .swap_dims(1, 2)
                    .reshape([b, c, gh, gw])
                    .detach();
                if autodiff {
                    patches.autodiff()
                } else {
                    patches
                }
            })
            .collect()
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
