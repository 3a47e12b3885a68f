//! Semantic flow (paper Sec. 3.2): for a source and a target view rendered with the same
//! camera, every source foreground pixel gets the displacement to its corresponding target
//! pixel, `S(p) = q(p) - p` (pixels, x right / y down), from nearest neighbours in the
//! embedding space filtered by cycle consistency.
//!
//! Matching runs on a `match_size x match_size` grid (the model's embeddings bilinearly
//! upsampled and renormalised, as the paper upsamples the adapter output before matching);
//! the flow is then bilinearly upsampled to the render resolution.

use burn::prelude::*;

use crate::adapter::l2_normalize_channels;
use crate::backbone::Backbone;
use crate::backbone::resize_bilinear;
use crate::input::ImageKind;
use crate::input::{ViewImage, encode_view, encoded_mask};
use crate::matcher::{GridMatches, MatchFilter, match_grids_on};
use crate::model::{CorrespondenceModel, EmbeddingMap, LoadedModel};
use burn::module::Module;
use rayon::prelude::*;

/// Semantic flow settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FlowConfig {
    /// Side of the matching grid (embeddings are upsampled to it). `0` = the model's
    /// embedding resolution.
    pub match_size: usize,
    pub filter: MatchFilter,
    /// Views per forward pass. On the CPU 4 is faster than 8: the convolutions' buffers for
    /// 8 views at 256 px are fresh pages on every call (twice the system time), for 4 they
    /// are reused. The scores and flows are the same.
    pub batch: usize,
}

impl Default for FlowConfig {
    fn default() -> Self {
        Self {
            match_size: 128,
            filter: MatchFilter::default(),
            batch: 4,
        }
    }
}

/// A dense flow field over the source view's pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct SemanticFlow {
    pub width: usize,
    pub height: usize,
    /// `target pixel - source pixel` per source pixel (0 where not valid).
    pub flow: Vec<[f32; 2]>,
    /// Cosine similarity of the match, interpolated (0 where not valid).
    pub confidence: Vec<f32>,
    /// Source foreground pixels with a match that passed the filter.
    pub valid: Vec<bool>,
}

impl SemanticFlow {
    /// Number of valid pixels.
    pub fn n_valid(&self) -> usize {
        self.valid.iter().filter(|v| **v).count()
    }

    /// A `width x height` flow with no valid pixel (all zero).
    pub fn empty(width: usize, height: usize) -> Self {
        let n = width * height;
        Self {
            width,
            height,
            flow: vec![[0.0; 2]; n],
            confidence: vec![0.0; n],
            valid: vec![false; n],
        }
    }
}

/// Centre of grid cell `c` (of `cells` across) in the pixel coordinates of an image `px`
/// wide: `(c + 0.5) * px / cells`.
#[inline]
fn cell_centre(c: usize, cells: usize, px: usize) -> f32 {
    (c as f32 + 0.5) * px as f32 / cells as f32
}

/// Converts grid matches to a flow over the source render: the cell flow
/// `centre_t(j) - centre_s(i)` (each in its own image's pixels) is bilinearly interpolated
/// over valid cells at every source foreground pixel; a pixel is valid when valid cells carry
/// more than half of its bilinear weight inside the grid.
pub fn flow_from_matches(
    m: &GridMatches,
    tgt_grid: (usize, usize),
    src_view: (usize, usize, &[bool]),
    tgt_size: (usize, usize),
) -> SemanticFlow {
    let (gw, gh) = (m.width, m.height);
    let (w, h, mask) = src_view;
    let cell_flow: Vec<[f32; 2]> = (0..gw * gh)
        .map(|i| {
            if !m.valid[i] {
                return [0.0, 0.0];
            }
            let j = m.target[i] as usize;
            let (tx, ty) = (
                cell_centre(j % tgt_grid.0, tgt_grid.0, tgt_size.0),
                cell_centre(j / tgt_grid.0, tgt_grid.1, tgt_size.1),
            );
            [
                tx - cell_centre(i % gw, gw, w),
                ty - cell_centre(i / gw, gh, h),
            ]
        })
        .collect();
    let mut out = SemanticFlow::empty(w, h);
    for y in 0..h {
        // Continuous grid coordinate of the pixel centre.
        let gy = (y as f32 + 0.5) * gh as f32 / h as f32 - 0.5;
        for x in 0..w {
            let p = y * w + x;
            if !mask[p] {
                continue;
            }
            let gx = (x as f32 + 0.5) * gw as f32 / w as f32 - 0.5;
            let (x0, y0) = (gx.floor(), gy.floor());
            let (fx, fy) = (gx - x0, gy - y0);
            let mut acc = [0.0f32; 2];
            let mut conf = 0.0f32;
            let mut wsum = 0.0f32;
            let mut win = 0.0f32;
            for (dx, dy, wt) in [
                (0, 0, (1.0 - fx) * (1.0 - fy)),
                (1, 0, fx * (1.0 - fy)),
                (0, 1, (1.0 - fx) * fy),
                (1, 1, fx * fy),
            ] {
                let (cx, cy) = (x0 as i64 + dx, y0 as i64 + dy);
                if cx < 0 || cy < 0 || cx >= gw as i64 || cy >= gh as i64 || wt <= 0.0 {
                    continue;
                }
                let c = cy as usize * gw + cx as usize;
                win += wt;
                if m.valid[c] {
                    acc[0] += wt * cell_flow[c][0];
                    acc[1] += wt * cell_flow[c][1];
                    conf += wt * m.similarity[c];
                    wsum += wt;
                }
            }
            if wsum > 0.5 * win {
                out.flow[p] = [acc[0] / wsum, acc[1] / wsum];
                out.confidence[p] = conf / wsum;
                out.valid[p] = true;
            }
        }
    }
    out
}

/// Embedding grids of `views` at `match_size` (0 = native), masks from the views.
pub fn embedding_grids(
    model: &LoadedModel,
    views: &[&ViewImage],
    match_size: usize,
    batch: usize,
    device: &Device,
) -> anyhow::Result<Vec<EmbeddingMap>> {
    let c = &model.config;
    match &model.foundation {
        Some(f) => embedding_grids_of(
            &f.net,
            f.config.image_kind,
            f.config.input_size,
            views,
            match_size,
            batch,
            device,
        ),
        None => embedding_grids_of(
            &model.model,
            c.image_kind,
            c.input_size,
            views,
            match_size,
            batch,
            device,
        ),
    }
}

/// [`embedding_grids`] for any backbone: `views` are encoded as `kind` at `input_size`,
/// embedded in batches of `batch`, upsampled (bilinear, renormalised) to
/// `match_size x match_size` (0 = the finest backbone level's resolution).
pub fn embedding_grids_of<B: Module + Backbone + Sync>(
    net: &CorrespondenceModel<B>,
    kind: ImageKind,
    input_size: usize,
    views: &[&ViewImage],
    match_size: usize,
    batch: usize,
    device: &Device,
) -> anyhow::Result<Vec<EmbeddingMap>> {
    for v in views {
        v.validate().map_err(anyhow::Error::msg)?;
    }
    let net = net.valid();
    let stride = net.backbone.finest_stride();
    let size = if match_size == 0 {
        input_size / stride
    } else {
        match_size
    };
    let s = input_size;
    // The batches run side by side (each view's embedding is independent of the others in
    // its batch, so the grids are the same as one after another).
    let embed_batch = |chunk: &[&ViewImage]| -> Vec<EmbeddingMap> {
        let enc: Vec<Vec<f32>> = chunk.iter().map(|v| encode_view(v, kind, s)).collect();
        let x = Tensor::from_data(
            TensorData::new(enc.concat(), [chunk.len(), 4, s, s]),
            device,
        );
        let mut e = net.embed(x);
        let [n, d, h, w] = e.dims();
        if [h, w] != [size, size] {
            e = l2_normalize_channels(resize_bilinear(e, [size, size]));
        }
        let data = crate::host_f32(e.permute([0, 2, 3, 1]));
        let per = size * size * d;
        chunk
            .iter()
            .enumerate()
            .take(n)
            .map(|(b, v)| {
                let mask = if size == s {
                    encoded_mask(&enc[b], s)
                } else {
                    encoded_mask(&encode_view(v, kind, size), size)
                };
                EmbeddingMap {
                    width: size,
                    height: size,
                    dim: d,
                    data: data[b * per..(b + 1) * per].to_vec(),
                    mask,
                }
            })
            .collect()
    };
    let batches: Vec<Vec<EmbeddingMap>> = views.par_chunks(batch.max(1)).map(embed_batch).collect();
    Ok(batches.into_iter().flatten().collect())
}

/// Semantic flows of several `(source, target)` view pairs (forward passes batched).
pub fn semantic_flows(
    model: &LoadedModel,
    pairs: &[(&ViewImage, &ViewImage)],
    cfg: &FlowConfig,
    device: &Device,
) -> anyhow::Result<Vec<SemanticFlow>> {
    let grids = pair_grids(model, pairs, cfg, device)?;
    Ok(flows_from_grids(&grids, pairs, cfg, device))
}

/// The embedding grids of view pairs, interleaved: `[source 0, target 0, source 1, ...]`.
pub fn pair_grids(
    model: &LoadedModel,
    pairs: &[(&ViewImage, &ViewImage)],
    cfg: &FlowConfig,
    device: &Device,
) -> anyhow::Result<Vec<EmbeddingMap>> {
    let views: Vec<&ViewImage> = pairs.iter().flat_map(|(s, t)| [*s, *t]).collect();
    embedding_grids(model, &views, cfg.match_size, cfg.batch, device)
}

/// The semantic flows of view pairs from their embedding grids ([`pair_grids`]).
pub fn flows_from_grids(
    grids: &[EmbeddingMap],
    pairs: &[(&ViewImage, &ViewImage)],
    cfg: &FlowConfig,
    device: &Device,
) -> Vec<SemanticFlow> {
    pairs
        .iter()
        .enumerate()
        .map(|(k, (s, t))| {
            let (gs, gt) = (&grids[2 * k], &grids[2 * k + 1]);
            let m = match_grids_on(device, gs, gt, &cfg.filter);
            flow_from_matches(
                &m,
                (gt.width, gt.height),
                (s.width, s.height, &s.mask),
                (t.width, t.height),
            )
        })
        .collect()
}

/// Semantic flow of one view pair: `S = q - p` for every source foreground pixel `p`.
pub fn semantic_flow(
    model: &LoadedModel,
    src: &ViewImage,
    tgt: &ViewImage,
    cfg: &FlowConfig,
    device: &Device,
) -> anyhow::Result<SemanticFlow> {
    let mut f = semantic_flows(model, &[(src, tgt)], cfg, device)?;
    Ok(f.remove(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_flow_upsamples_to_a_constant_shift() {
        // 2x2 grid, every cell matched to the cell one to the right in a 4x2 target grid:
        // shift of one target cell = 2 px on 8 px wide renders... with equal sizes 4x4 px.
        let m = GridMatches {
            width: 2,
            height: 2,
            target: vec![1, 2, 5, 6],
            similarity: vec![0.9; 4],
            valid: vec![true; 4],
        };
        // Target grid 4x2 on an 8x4 px render: cell centres x = 1,3,5,7; y = 1,3.
        // Source grid 2x2 on a 4x4 px render: centres x = 1,3; y = 1,3.
        let mask = vec![true; 16];
        let f = flow_from_matches(&m, (4, 2), (4, 4, &mask), (8, 4));
        // Cell (0,0) -> target cell 1 at (3,1): flow (2,0); cell (1,0) -> cell 2 at (5,1):
        // flow (2,0); bottom row likewise. Every pixel interpolates (2, 0).
        assert_eq!(f.n_valid(), 16);
        for p in 0..16 {
            assert!(
                (f.flow[p][0] - 2.0).abs() < 1e-5 && f.flow[p][1].abs() < 1e-5,
                "{p}: {:?}",
                f.flow[p]
            );
            assert!((f.confidence[p] - 0.9).abs() < 1e-6);
        }
    }

    fn disc(n: usize, cx: f32, r: f32) -> ViewImage {
        let mut v = ViewImage {
            width: n,
            height: n,
            pixels: vec![[0.0; 3]; n * n],
            mask: vec![false; n * n],
        };
        for y in 0..n {
            for x in 0..n {
                let (u, w) = (
                    (x as f32 + 0.5 - cx) / r,
                    (y as f32 + 0.5 - n as f32 / 2.0) / r,
                );
                if u * u + w * w < 1.0 {
                    v.pixels[y * n + x] = [u, -w, (1.0 - u * u - w * w).sqrt()];
                    v.mask[y * n + x] = true;
                }
            }
        }
        v
    }

    /// A small untrained model (32 px input, 8-dimensional embeddings).
    fn tiny_model(device: &Device) -> LoadedModel {
        use crate::model::ModelConfig;
        use crate::{AdapterConfig, UNetConfig};
        let config = ModelConfig::new()
            .with_input_size(32)
            .with_unet(
                UNetConfig::new()
                    .with_encoder_channels(vec![8, 8, 16])
                    .with_decoder_channels(vec![8, 8]),
            )
            .with_adapter(AdapterConfig::new().with_embed_dim(8));
        LoadedModel::new(config.clone(), config.init(device).unwrap())
    }

    #[test]
    fn end_to_end_flow_is_inside_the_mask_and_finite() {
        let device = Device::flex();
        let model = tiny_model(&device);
        let (s, t) = (disc(96, 40.0, 20.0), disc(96, 56.0, 20.0));
        let cfg = FlowConfig {
            match_size: 32,
            ..Default::default()
        };
        let f = semantic_flow(&model, &s, &t, &cfg, &device).unwrap();
        assert_eq!((f.width, f.height), (96, 96));
        assert!(f.n_valid() > 0, "some pixels survive the cycle check");
        for i in 0..96 * 96 {
            if f.valid[i] {
                assert!(s.mask[i], "valid only on the source mask");
                let (x, y) = (
                    (i % 96) as f32 + 0.5 + f.flow[i][0],
                    (i / 96) as f32 + 0.5 + f.flow[i][1],
                );
                assert!(x > 0.0 && x < 96.0 && y > 0.0 && y < 96.0);
            } else {
                assert_eq!(f.flow[i], [0.0, 0.0]);
            }
        }
        // A view with a wrong buffer size is an error, not a panic.
        let mut bad = t.clone();
        bad.mask.pop();
        assert!(semantic_flow(&model, &s, &bad, &cfg, &device).is_err());
    }

    #[test]
    fn batches_side_by_side_keep_the_order_and_values_of_single_views() {
        let device = Device::flex();
        let model = tiny_model(&device);
        // Five different views in batches of 2 (the last one alone).
        let views: Vec<ViewImage> = (0..5)
            .map(|k| disc(64, 20.0 + 6.0 * k as f32, 10.0 + k as f32))
            .collect();
        let refs: Vec<&ViewImage> = views.iter().collect();
        let batched = embedding_grids(&model, &refs, 16, 2, &device).unwrap();
        assert_eq!(batched.len(), 5);
        for (k, v) in views.iter().enumerate() {
            let alone = embedding_grids(&model, &[v], 16, 1, &device).unwrap();
            let (a, b) = (&alone[0], &batched[k]);
            assert_eq!((a.width, a.height, a.dim), (b.width, b.height, b.dim));
            assert_eq!(a.mask, b.mask, "view {k}");
            let worst = a
                .data
                .iter()
                .zip(&b.data)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "view {k}: {worst}");
        }
        // The views differ, so a swapped order would show.
        assert_ne!(batched[0].mask, batched[4].mask);
    }

    #[test]
    fn invalid_cells_do_not_leak_into_pixels() {
        // Left cell valid (flow +1 px), right cell invalid: pixels nearer the right cell
        // lose more than half their weight and become invalid; background stays invalid.
        let m = GridMatches {
            width: 2,
            height: 1,
            target: vec![1, u32::MAX],
            similarity: vec![0.5, 0.0],
            valid: vec![true, false],
        };
        let mut mask = vec![true; 4];
        mask[0] = false;
        let f = flow_from_matches(&m, (2, 1), (4, 1, &mask), (4, 1));
        assert_eq!(f.valid, vec![false, true, false, false]);
        // Cell 0 centre x = 1, cell 1 centre x = 3: flow of cell 0 = 3 - 1 = 2 px.
        assert!((f.flow[1][0] - 2.0).abs() < 1e-6);
    }
}
