//! Lightweight adapter from multi-level backbone features to per-pixel embeddings,
//! after GeoAware-SC's `AggregationNetwork` ("Telling Left from Right", Zhang et al. 2023):
//! one ResNet bottleneck block per feature level projecting to the embedding dimension,
//! a softmax-weighted sum of the levels, then L2 normalisation per pixel.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::{relu, softmax};

use crate::backbone::{norm_groups, resize_bilinear};

/// Adapter configuration.
#[derive(Config, Debug, PartialEq)]
pub struct AdapterConfig {
    /// Embedding dimension `D` of the output.
    #[config(default = 64)]
    pub embed_dim: usize,
    /// Bottleneck width of each block as a fraction `embed_dim / bottleneck_div`
    /// (GeoAware-SC uses `projection_dim / 4`).
    #[config(default = 4)]
    pub bottleneck_div: usize,
    /// Initial temperature of the contrastive loss (stored log-parametrised, learnable).
    #[config(default = 0.07)]
    pub init_temperature: f64,
}

/// ResNet bottleneck block (detectron2 style, GN): `1x1 -> 3x3 -> 1x1` with a projected
/// shortcut: `y = gn3(c3(relu(gn2(c2(relu(gn1(c1 x))))))) + gn_s(c_s x)`.
///
/// Unlike detectron2 (and GeoAware-SC) there is no ReLU after the sum: the block output is
/// the embedding itself, and a final ReLU would confine all embeddings to the positive
/// orthant (cosines >= 0, all-zero pixels whose normalisation has no gradient).
#[derive(Module, Debug)]
pub struct BottleneckBlock {
    pub conv1: Conv2d,
    pub norm1: GroupNorm,
    pub conv2: Conv2d,
    pub norm2: GroupNorm,
    pub conv3: Conv2d,
    pub norm3: GroupNorm,
    pub shortcut: Conv2d,
    pub norm_shortcut: GroupNorm,
}

fn conv(c_in: usize, c_out: usize, k: usize, device: &Device) -> Conv2d {
    let p = k / 2;
    Conv2dConfig::new([c_in, c_out], [k, k])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .with_bias(false)
        .init(device)
}

fn gn(c: usize, device: &Device) -> GroupNorm {
    GroupNormConfig::new(norm_groups(c), c).init(device)
}

impl BottleneckBlock {
    pub fn new(c_in: usize, c_mid: usize, c_out: usize, device: &Device) -> Self {
        Self {
            conv1: conv(c_in, c_mid, 1, device),
            norm1: gn(c_mid, device),
            conv2: conv(c_mid, c_mid, 3, device),
            norm2: gn(c_mid, device),
            conv3: conv(c_mid, c_out, 1, device),
            norm3: gn(c_out, device),
            shortcut: conv(c_in, c_out, 1, device),
            norm_shortcut: gn(c_out, device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let s = self.norm_shortcut.forward(self.shortcut.forward(x.clone()));
        let h = relu(self.norm1.forward(self.conv1.forward(x)));
        let h = relu(self.norm2.forward(self.conv2.forward(h)));
        self.norm3.forward(self.conv3.forward(h)) + s
    }
}

/// Aggregation adapter: per-level bottleneck blocks, softmax mixing weights, L2 norm.
#[derive(Module, Debug)]
pub struct Adapter {
    pub blocks: Vec<BottleneckBlock>,
    /// Unnormalised mixing weights, one per level (softmax-ed in the forward pass).
    pub mixing: Param<Tensor<1>>,
    /// `ln(tau)` of the contrastive loss; lives here as in GeoAware-SC so checkpoints keep it.
    pub log_temperature: Param<Tensor<1>>,
    embed_dim: usize,
}

impl AdapterConfig {
    /// Builds the adapter for backbone levels with `level_channels` (coarse to fine).
    pub fn init(&self, level_channels: &[usize], device: &Device) -> Adapter {
        let d = self.embed_dim.max(1);
        let mid = (d / self.bottleneck_div.max(1)).max(1);
        let blocks = level_channels
            .iter()
            .map(|&c| BottleneckBlock::new(c, mid, d, device))
            .collect();
        let n = level_channels.len().max(1);
        Adapter {
            blocks,
            mixing: Param::from_tensor(Tensor::ones([n], device)),
            log_temperature: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![self.init_temperature.max(1e-6).ln() as f32], [1]),
                device,
            )),
            embed_dim: d,
        }
    }
}

/// `x / sqrt(|x|^2 + eps^2)` along dim 1 of `[B, D, H, W]` (`eps = 1e-6`; the epsilon
/// inside the root keeps the gradient finite at `x = 0`).
pub fn l2_normalize_channels(x: Tensor<4>) -> Tensor<4> {
    let norm = (x.clone().square().sum_dim(1) + 1e-12).sqrt();
    x / norm
}

impl Adapter {
    pub fn embed_dim(&self) -> usize {
        self.embed_dim
    }

    /// Embeddings `[B, D, H_f, W_f]` at the resolution of the finest level, unit length per
    /// pixel: `e = normalize(sum_l softmax(w)_l * up(block_l(f_l)))`.
    ///
    /// The blocks run at each level's own resolution and are upsampled afterwards (cheaper
    /// than GeoAware-SC's upsample-first; the 1x1/3x3 blocks commute with upsampling up to
    /// boundary effects).
    pub fn forward(&self, levels: Vec<Tensor<4>>) -> Tensor<4> {
        assert_eq!(
            levels.len(),
            self.blocks.len(),
            "adapter built for {} levels, got {}",
            self.blocks.len(),
            levels.len()
        );
        let [_, _, h, w] = levels.last().expect("at least one level").dims();
        let weights = softmax(self.mixing.val(), 0);
        let mut out: Option<Tensor<4>> = None;
        for (l, (block, f)) in self.blocks.iter().zip(levels).enumerate() {
            let y = resize_bilinear(block.forward(f), [h, w]);
            let wl = weights.clone().narrow(0, l, 1).reshape([1, 1, 1, 1]);
            let y = y * wl;
            out = Some(match out {
                None => y,
                Some(acc) => acc + y,
            });
        }
        l2_normalize_channels(out.expect("at least one level"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalisation_is_unit_and_has_finite_gradient_at_zero() {
        let device = Device::flex().autodiff();
        // Two pixels: (3, 4) and (0, 0).
        let x: Tensor<4> = Tensor::from_data(
            TensorData::new(vec![3.0f32, 0.0, 4.0, 0.0], [1, 2, 1, 2]),
            &device,
        )
        .require_grad();
        let y = l2_normalize_channels(x.clone());
        let v = crate::host_f32(y.clone());
        assert!((v[0] - 0.6).abs() < 1e-6 && (v[2] - 0.8).abs() < 1e-6);
        assert_eq!((v[1], v[3]), (0.0, 0.0));
        let g = crate::host_f32(x.grad(&y.sum().backward()).unwrap());
        assert!(g.iter().all(|g| g.is_finite()), "{g:?}");
        // d/dx of (x + y)/|v| at (3, 4): (|v|^2 - x(x + y)) / |v|^3 = (25 - 21) / 125.
        assert!((g[0] - 4.0 / 125.0).abs() < 1e-5, "{}", g[0]);
    }

    #[test]
    fn mixing_weights_start_uniform() {
        let device = Device::flex();
        let a = AdapterConfig::new()
            .with_embed_dim(8)
            .init(&[4, 6], &device);
        assert_eq!(a.blocks.len(), 2);
        let w = crate::host_f32(softmax(a.mixing.val(), 0));
        assert!((w[0] - 0.5).abs() < 1e-6 && (w[1] - 0.5).abs() < 1e-6);
        let f = vec![
            Tensor::<4>::ones([1, 4, 2, 2], &device),
            Tensor::<4>::ones([1, 6, 4, 4], &device),
        ];
        assert_eq!(a.forward(f).dims(), [1, 8, 4, 4]);
    }
}
