//! Feature extractors ("backbones") for the 2D correspondence model.
//!
//! The paper uses frozen foundation features (DINOv2 + Stable Diffusion) followed by a
//! trainable adapter. [`Backbone`] abstracts "image in, multi-level feature maps out" so a
//! frozen foundation backbone (e.g. a DINOv2 port loaded from safetensors) and the compact
//! trainable [`UNetBackbone`] used by default are interchangeable in
//! [`CorrespondenceModel`](crate::model::CorrespondenceModel).

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

/// Image in, feature maps at one or more levels out.
///
/// Levels are returned coarse to fine; each is `[B, C_l, H / s_l, W / s_l]` with the strides
/// `s_l` given by [`level_strides`](Backbone::level_strides). The finest stride is the
/// resolution of the embeddings the adapter produces.
pub trait Backbone: Module + burn::module::ModuleDisplay {
    /// Number of input channels the backbone expects (4 for normal/RGB + mask).
    fn in_channels(&self) -> usize;
    /// Channels of each returned level, coarse to fine.
    fn level_channels(&self) -> Vec<usize>;
    /// Stride (input pixels per feature cell) of each returned level, coarse to fine.
    fn level_strides(&self) -> Vec<usize>;
    /// Input sizes must be multiples of this (the coarsest stride).
    fn size_multiple(&self) -> usize {
        self.level_strides().into_iter().max().unwrap_or(1)
    }
    /// Stride of the finest level (the resolution of the embeddings), at least 1.
    fn finest_stride(&self) -> usize {
        self.level_strides().last().copied().unwrap_or(1).max(1)
    }
    /// Feature maps of `x: [B, in_channels, H, W]`, coarse to fine.
    fn features(&self, x: Tensor<4>) -> Vec<Tensor<4>>;
}

/// Number of GroupNorm groups for `channels`: 8 where it divides, else the largest divisor
/// of `channels` not above 8 (GroupNorm needs `channels % groups == 0`).
pub fn norm_groups(channels: usize) -> usize {
    (1..=8.min(channels))
        .rev()
        .find(|g| channels.is_multiple_of(*g))
        .unwrap_or(1)
}

/// `3x3 conv -> GroupNorm -> ReLU`, optionally strided (downsampling) or dilated.
#[derive(Module, Debug)]
pub struct ConvNormAct {
    pub conv: Conv2d,
    pub norm: GroupNorm,
}

impl ConvNormAct {
    pub fn new(c_in: usize, c_out: usize, stride: usize, dilation: usize, device: &Device) -> Self {
        let conv = Conv2dConfig::new([c_in, c_out], [3, 3])
            .with_stride([stride, stride])
            .with_dilation([dilation, dilation])
            .with_padding(PaddingConfig2d::Explicit(
                dilation, dilation, dilation, dilation,
            ))
            .with_bias(false)
            .init(device);
        let norm = GroupNormConfig::new(norm_groups(c_out), c_out).init(device);
        Self { conv, norm }
    }

    /// `relu(gn(conv(x)))`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.norm.forward(self.conv.forward(x)))
    }
}

/// Configuration of the default trainable backbone.
#[derive(Config, Debug, PartialEq)]
pub struct UNetConfig {
    /// Input channels: 3 (normal or RGB, masked) + 1 (mask).
    #[config(default = 4)]
    pub in_channels: usize,
    /// Encoder channels per level; level `k` has stride `2^(k+1)` (first level at half
    /// resolution). With 4 levels a 128 input reaches 8x8 at the bottleneck.
    #[config(default = "vec![24, 32, 48, 64]")]
    pub encoder_channels: Vec<usize>,
    /// Decoder channels, finest last; one entry per encoder level above the bottleneck.
    #[config(default = "vec![48, 32, 24]")]
    pub decoder_channels: Vec<usize>,
    /// Dilations of the extra bottleneck blocks (enlarge the receptive field at the
    /// coarsest level); empty for none.
    #[config(default = "vec![1, 2]")]
    pub bottleneck_dilations: Vec<usize>,
    /// Add a globally pooled context vector (through a linear layer) to the bottleneck, so
    /// every cell sees the whole character (needed to tell left from right).
    #[config(default = true)]
    pub global_context: bool,
}

/// One encoder stage: a stride-2 conv block then a stride-1 conv block.
#[derive(Module, Debug)]
pub struct DownStage {
    pub down: ConvNormAct,
    pub conv: ConvNormAct,
}

/// One decoder stage: 2x bilinear upsampling, concatenation with the skip, two conv blocks.
#[derive(Module, Debug)]
pub struct UpStage {
    pub conv1: ConvNormAct,
    pub conv2: ConvNormAct,
}

/// Compact U-Net: strided encoder down to stride `2^L`, dilated bottleneck blocks plus a
/// global context vector, and a decoder back to stride 2.
///
/// Returned levels (coarse to fine): the bottleneck and every decoder stage.
#[derive(Module, Debug)]
pub struct UNetBackbone {
    pub encoder: Vec<DownStage>,
    pub bottleneck: Vec<ConvNormAct>,
    pub context: Option<Linear>,
    pub decoder: Vec<UpStage>,
    in_channels: usize,
    encoder_channels: Vec<usize>,
    decoder_channels: Vec<usize>,
}

impl UNetConfig {
    /// Checks the channel lists are consistent.
    pub fn validate(&self) -> Result<(), String> {
        if self.encoder_channels.is_empty() {
            return Err("unet: encoder_channels must not be empty".into());
        }
        if self.decoder_channels.len() + 1 > self.encoder_channels.len() {
            return Err(format!(
                "unet: {} decoder stages need at least {} encoder levels, got {}",
                self.decoder_channels.len(),
                self.decoder_channels.len() + 1,
                self.encoder_channels.len()
            ));
        }
        if self
            .encoder_channels
            .iter()
            .chain(&self.decoder_channels)
            .any(|&c| c == 0)
        {
            return Err("unet: channel counts must be positive".into());
        }
        Ok(())
    }

    /// Builds the backbone with fresh (Kaiming) weights.
    pub fn init(&self, device: &Device) -> UNetBackbone {
        let enc = &self.encoder_channels;
        let mut encoder = Vec::with_capacity(enc.len());
        let mut c_prev = self.in_channels;
        for &c in enc {
            encoder.push(DownStage {
                down: ConvNormAct::new(c_prev, c, 2, 1, device),
                conv: ConvNormAct::new(c, c, 1, 1, device),
            });
            c_prev = c;
        }
        let c_bottom = *enc.last().expect("validated non-empty");
        let bottleneck = self
            .bottleneck_dilations
            .iter()
            .map(|&d| ConvNormAct::new(c_bottom, c_bottom, 1, d.max(1), device))
            .collect();
        let context = self
            .global_context
            .then(|| LinearConfig::new(c_bottom, c_bottom).init(device));
        let mut decoder = Vec::with_capacity(self.decoder_channels.len());
        let mut c_up = c_bottom;
        for (k, &c) in self.decoder_channels.iter().enumerate() {
            let skip = enc[enc.len() - 2 - k];
            decoder.push(UpStage {
                conv1: ConvNormAct::new(c_up + skip, c, 1, 1, device),
                conv2: ConvNormAct::new(c, c, 1, 1, device),
            });
            c_up = c;
        }
        UNetBackbone {
            encoder,
            bottleneck,
            context,
            decoder,
            in_channels: self.in_channels,
            encoder_channels: self.encoder_channels.clone(),
            decoder_channels: self.decoder_channels.clone(),
        }
    }
}

/// Bilinear resize of `x: [B, C, H, W]` to `[B, C, h, w]` (half-pixel centres, torch's
/// `align_corners=False`).
///
/// Inference on the CPU (a tensor no autodiff graph tracks, on the Flex device) runs the
/// separable kernel [`resize_bilinear_planes`]: Burn's kernel recomputes both source
/// coordinates in f64 for every output element and took a quarter of the CPU time of an
/// orientation search (`perf`).
/// Training and the GPU keep Burn's `interpolate` (its backward, the device's own kernel).
pub fn resize_bilinear(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    if [h, w] == size {
        return x;
    }
    let device = x.device();
    if !x.is_tracked() && device == Device::flex() {
        let src = crate::host_f32(x);
        let out = resize_bilinear_planes(&src, b * c, [h, w], size);
        return Tensor::from_data(TensorData::new(out, [b, c, size[0], size[1]]), &device);
    }
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear)
            .with_output_size(size)
            .with_align_corners(false),
    )
}

/// The two taps of output coordinate `o` on an axis of `n_in` samples resized to `n_out`
/// with half-pixel centres: `s = max((o + 1/2) n_in / n_out - 1/2, 0)`, `lo = floor(s)`,
/// `hi = min(lo + 1, n_in - 1)`, weight `s - lo` on `hi` (as torch and Burn).
fn bilinear_taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32)> {
    let ratio = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let s = ((o as f64 + 0.5) * ratio - 0.5).max(0.0);
            let lo = (s.floor() as usize).min(n_in - 1);
            let hi = (lo + 1).min(n_in - 1);
            (lo, hi, (s - lo as f64) as f32)
        })
        .collect()
}

/// Bilinear resize of `planes` row-major `[H, W]` planes (`src`, contiguous) to `size`:
/// rows first (`[H, w]`), then columns, each plane on its own rayon task.
pub fn resize_bilinear_planes(
    src: &[f32],
    planes: usize,
    [h, w]: [usize; 2],
    [oh, ow]: [usize; 2],
) -> Vec<f32> {
    use rayon::prelude::*;
    assert_eq!(
        src.len(),
        planes * h * w,
        "resize: {planes} planes of {h}x{w}"
    );
    assert!(h > 0 && w > 0, "resize: empty input plane");
    let (tx, ty) = (bilinear_taps(w, ow), bilinear_taps(h, oh));
    let mut out = vec![0f32; planes * oh * ow];
    if out.is_empty() {
        return out;
    }
    out.par_chunks_mut(oh * ow)
        .zip(src.par_chunks(h * w))
        .for_each_init(
            || vec![0f32; h * ow],
            |rows, (dst, plane)| {
                for (row_in, row_out) in plane.chunks_exact(w).zip(rows.chunks_exact_mut(ow)) {
                    for (o, &(lo, hi, t)) in row_out.iter_mut().zip(&tx) {
                        *o = row_in[lo] + t * (row_in[hi] - row_in[lo]);
                    }
                }
                for (row_out, &(lo, hi, t)) in dst.chunks_exact_mut(ow).zip(&ty) {
                    let (a, b) = (&rows[lo * ow..(lo + 1) * ow], &rows[hi * ow..(hi + 1) * ow]);
                    for ((o, &a), &b) in row_out.iter_mut().zip(a).zip(b) {
                        *o = a + t * (b - a);
                    }
                }
            },
        );
    out
}

impl Backbone for UNetBackbone {
    fn in_channels(&self) -> usize {
        self.in_channels
    }

    fn level_channels(&self) -> Vec<usize> {
        let mut c = vec![*self.encoder_channels.last().unwrap_or(&0)];
        c.extend(&self.decoder_channels);
        c
    }

    fn level_strides(&self) -> Vec<usize> {
        let levels = self.encoder_channels.len();
        (0..=self.decoder_channels.len())
            .map(|k| 1usize << (levels - k))
            .collect()
    }

    fn features(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let mut skips = Vec::with_capacity(self.encoder.len());
        let mut h = x;
        for stage in &self.encoder {
            h = stage.conv.forward(stage.down.forward(h));
            skips.push(h.clone());
        }
        for block in &self.bottleneck {
            // Residual so the dilated blocks refine rather than replace the encoder output.
            h = h.clone() + block.forward(h);
        }
        if let Some(ctx) = &self.context {
            let [b, c, _, _] = h.dims();
            let pooled = h.clone().mean_dim(3).mean_dim(2).reshape([b, c]);
            let g = relu(ctx.forward(pooled)).reshape([b, c, 1, 1]);
            h = h + g;
        }
        let mut levels = vec![h.clone()];
        for (k, stage) in self.decoder.iter().enumerate() {
            let skip = &skips[skips.len() - 2 - k];
            let [_, _, sh, sw] = skip.dims();
            let up = resize_bilinear(h, [sh, sw]);
            h = stage
                .conv2
                .forward(stage.conv1.forward(Tensor::cat(vec![up, skip.clone()], 1)));
            levels.push(h.clone());
        }
        levels
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn burn_resize(x: Tensor<4>, size: [usize; 2]) -> Vec<f32> {
        let out = interpolate(
            x,
            InterpolateOptions::new(InterpolateMode::Bilinear)
                .with_output_size(size)
                .with_align_corners(false),
        );
        crate::host_f32(out)
    }

    /// A 1x2 row doubled: half-pixel centres put the outputs at source coordinates -0.25,
    /// 0.25, 0.75, 1.25, clamped to [0, 1]: `[a, 0.75 a + 0.25 b, 0.25 a + 0.75 b, b]`.
    #[test]
    fn doubling_a_row_gives_the_hand_computed_quarters() {
        let out = resize_bilinear_planes(&[1.0, 5.0], 1, [1, 2], [1, 4]);
        assert_eq!(out, vec![1.0, 2.0, 4.0, 5.0]);
        // Columns the same way: a 2x1 plane to 3x1 samples at 0, 0.5, 1 (s = (o + 0.5) 2/3 - 0.5).
        let out = resize_bilinear_planes(&[2.0, 8.0], 1, [2, 1], [3, 1]);
        assert!(
            (out[0] - 2.0).abs() < 1e-6
                && (out[1] - 5.0).abs() < 1e-6
                && (out[2] - 8.0).abs() < 1e-6
        );
    }

    /// The host kernel against Burn's `interpolate` on upsampling by 2 and 8, a non-integer
    /// factor and a downsampling, several planes.
    #[test]
    fn the_host_kernel_matches_burns_interpolate() {
        let device = Device::flex();
        for (hw, size) in [
            ([8, 8], [16, 16]),
            ([4, 6], [32, 48]),
            ([7, 5], [16, 9]),
            ([16, 12], [7, 5]),
        ] {
            let n = 2 * 3 * hw[0] * hw[1];
            let data: Vec<f32> = (0..n)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 7.0)
                .collect();
            let x = Tensor::<4>::from_data(TensorData::new(data, [2, 3, hw[0], hw[1]]), &device);
            let ours = resize_bilinear(x.clone(), size);
            assert_eq!(ours.dims(), [2, 3, size[0], size[1]]);
            let ours = crate::host_f32(ours);
            let theirs = burn_resize(x, size);
            for (a, b) in ours.iter().zip(&theirs) {
                assert!((a - b).abs() < 1e-5, "{hw:?} -> {size:?}: {a} vs {b}");
            }
        }
    }

    /// A tracked input keeps Burn's kernel, so training gets its gradient: the gradient of
    /// `sum(resize(x))` for a doubling is the number of output samples each input feeds.
    #[test]
    fn a_tracked_input_keeps_its_gradient() {
        let device = Device::flex().autodiff();
        let x = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 2.0], [1, 1, 1, 2]), &device)
            .require_grad();
        let y = resize_bilinear(x.clone(), [1, 4]);
        let g = crate::host_f32(x.grad(&y.sum().backward()).expect("x has a gradient"));
        // Weights of a: 1 + 0.75 + 0.25 = 2, of b the same.
        assert!(
            (g[0] - 2.0).abs() < 1e-6 && (g[1] - 2.0).abs() < 1e-6,
            "{g:?}"
        );
    }
}
