//! The DINOv2 network: patch embedding, pre-norm transformer blocks, final norm.

use anyhow::{bail, ensure};
use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::gelu;
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;

use super::*;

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
