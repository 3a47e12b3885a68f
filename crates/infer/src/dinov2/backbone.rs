//! The frozen DINOv2 backbone: the hidden states of chosen blocks as feature levels.

use anyhow::ensure;
use burn::module::Module;
use burn::prelude::*;

use crate::backbone::Backbone;

use super::*;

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
