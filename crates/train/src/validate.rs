//! Validation metrics on held-out pairs: 2D PCK and the symmetry-flip rate.
//!
//! For every ground-truth match `(p, q, v)` (one per source cell), the prediction is the
//! centre of the target foreground cell nearest to `p`'s embedding. With `H` the height of
//! the target character's mask bounding box:
//! - `PCK@a = mean [ |pred - q| <= a H ]` for `a = 0.05, 0.10`;
//! - flip rate = share of predictions landing on the mirrored body side: among matches
//!   whose GT vertex and predicted vertex (the template vertex seen at the predicted pixel)
//!   both lie off the midline (`|side| > margin`), the share with opposite signs.

use stablescore_infer::input::{encode_view, encoded_mask};
use stablescore_infer::matcher::nearest_neighbours;
use stablescore_infer::{EmbeddingMap, ImageKind, ViewImage};

use crate::batch::unique_cell_matches;
use crate::data::{PairSource, TrainPair};

/// Metrics over a validation set.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ValMetrics {
    pub pck05: f64,
    pub pck10: f64,
    pub flip_rate: f64,
    /// Mean error in units of the character height.
    pub mean_error: f64,
    /// Matches evaluated.
    pub n_points: usize,
    /// Matches counted for the flip rate.
    pub n_side: usize,
}

/// Lateral distance from the midline below which a vertex counts as "middle" (metres).
pub const SIDE_MARGIN: f32 = 0.05;

/// Height of the mask's bounding box in pixels (0 for an empty mask).
pub fn mask_height(v: &ViewImage) -> f32 {
    let rows: Vec<usize> = (0..v.height)
        .filter(|&y| v.mask[y * v.width..(y + 1) * v.width].iter().any(|m| *m))
        .collect();
    match (rows.first(), rows.last()) {
        (Some(a), Some(b)) => (b - a + 1) as f32,
        _ => 0.0,
    }
}

/// Template vertex seen in grid cell `c` of the target: the pixel at the cell centre, or the
/// first foreground pixel of the cell.
fn cell_vertex(pair: &TrainPair, c: usize, grid: usize) -> u32 {
    let (w, h) = (pair.tgt.width, pair.tgt.height);
    let centre = cell_centre_pixel((w, h), c, grid);
    if pair.tgt_vertex[centre] != u32::MAX {
        return pair.tgt_vertex[centre];
    }
    let (x0, x1, y0, y1) = cell_pixels((w, h), c, grid);
    for y in y0..y1.min(h) {
        for x in x0..x1.min(w) {
            let v = pair.tgt_vertex[y * w + x];
            if v != u32::MAX {
                return v;
            }
        }
    }
    u32::MAX
}

/// The pixel ranges `x0..x1`, `y0..y1` of grid cell `c` in an image of `image_px` pixels
/// (at least one pixel each way).
fn cell_pixels(image_px: (usize, usize), c: usize, grid: usize) -> (usize, usize, usize, usize) {
    let (w, h) = image_px;
    let (cx, cy) = (c % grid, c / grid);
    let (x0, x1) = (cx * w / grid, ((cx + 1) * w / grid).max(cx * w / grid + 1));
    let (y0, y1) = (cy * h / grid, ((cy + 1) * h / grid).max(cy * h / grid + 1));
    (x0, x1, y0, y1)
}

/// Row-major index of the pixel at the centre of grid cell `c` ([`cell_pixels`]).
pub(crate) fn cell_centre_pixel(image_px: (usize, usize), c: usize, grid: usize) -> usize {
    let (w, h) = image_px;
    let (x0, x1, y0, y1) = cell_pixels(image_px, c, grid);
    ((y0 + y1) / 2).min(h - 1) * w + ((x0 + x1) / 2).min(w - 1)
}

/// Evaluates embeddings (`maps[2k]` source, `maps[2k + 1]` target of pair `k`, all on one
/// square grid) on `pairs`, using at most `max_points` matches per pair.
pub fn evaluate_maps(
    pairs: &[TrainPair],
    maps: &[EmbeddingMap],
    source: &dyn PairSource,
    max_points: usize,
) -> ValMetrics {
    let mut hits05 = 0usize;
    let mut hits10 = 0usize;
    let mut err_sum = 0.0f64;
    let mut n = 0usize;
    let mut n_side = 0usize;
    let mut flips = 0usize;
    for (k, pair) in pairs.iter().enumerate() {
        let (ms, mt) = (&maps[2 * k], &maps[2 * k + 1]);
        let grid = ms.width;
        let height = mask_height(&pair.tgt).max(1.0);
        let mut gt = unique_cell_matches(pair, grid);
        gt.truncate(max_points);
        let tcells: Vec<usize> = (0..mt.width * mt.height).filter(|&i| mt.mask[i]).collect();
        if tcells.is_empty() || gt.is_empty() {
            continue;
        }
        let sdata: Vec<f32> = gt
            .iter()
            .flat_map(|m| ms.at(m.0 as usize).to_vec())
            .collect();
        let tdata: Vec<f32> = tcells.iter().flat_map(|&c| mt.at(c).to_vec()).collect();
        let nn = nearest_neighbours(&sdata, &tdata, ms.dim);
        let sx = pair.tgt.width as f32 / mt.width as f32;
        let sy = pair.tgt.height as f32 / mt.height as f32;
        for (m, &(j, _)) in gt.iter().zip(&nn.forward) {
            let c = tcells[j as usize];
            let pred = [
                ((c % mt.width) as f32 + 0.5) * sx,
                ((c / mt.width) as f32 + 0.5) * sy,
            ];
            let e = ((pred[0] - m.2.b[0]).powi(2) + (pred[1] - m.2.b[1]).powi(2)).sqrt() / height;
            n += 1;
            err_sum += e as f64;
            hits05 += (e <= 0.05) as usize;
            hits10 += (e <= 0.10) as usize;
            let pv = cell_vertex(pair, c, mt.width);
            if pv != u32::MAX {
                let (sg, sp) = (source.side(m.2.vertex), source.side(pv));
                if sg.abs() > SIDE_MARGIN && sp.abs() > SIDE_MARGIN {
                    n_side += 1;
                    flips += (sg.signum() != sp.signum()) as usize;
                }
            }
        }
    }
    let nf = n.max(1) as f64;
    ValMetrics {
        pck05: hits05 as f64 / nf,
        pck10: hits10 as f64 / nf,
        flip_rate: flips as f64 / n_side.max(1) as f64,
        mean_error: err_sum / nf,
        n_points: n,
        n_side,
    }
}

/// PCK of the identity prediction `pred = p` (the source pixel), over the same matches as
/// [`evaluate_maps`] on a `grid`-cell grid; a reference for same-camera pairs, where small
/// motions are matched by doing nothing. The flip rate is not scored (0).
pub fn evaluate_identity(pairs: &[TrainPair], grid: usize, max_points: usize) -> ValMetrics {
    let (mut n, mut h05, mut h10, mut err) = (0usize, 0usize, 0usize, 0.0f64);
    for pair in pairs {
        let height = mask_height(&pair.tgt).max(1.0);
        let mut gt = unique_cell_matches(pair, grid);
        gt.truncate(max_points);
        for (_, _, m) in gt {
            let e = ((m.a[0] - m.b[0]).powi(2) + (m.a[1] - m.b[1]).powi(2)).sqrt() / height;
            n += 1;
            err += e as f64;
            h05 += (e <= 0.05) as usize;
            h10 += (e <= 0.10) as usize;
        }
    }
    let nf = n.max(1) as f64;
    ValMetrics {
        pck05: h05 as f64 / nf,
        pck10: h10 as f64 / nf,
        mean_error: err / nf,
        n_points: n,
        ..Default::default()
    }
}

/// The raw-feature baseline: the (masked) input colours themselves as 3D embeddings on a
/// `grid x grid` grid, normalised to unit length.
pub fn raw_feature_maps(views: &[&ViewImage], kind: ImageKind, grid: usize) -> Vec<EmbeddingMap> {
    views
        .iter()
        .map(|v| {
            let e = encode_view(v, kind, grid);
            let plane = grid * grid;
            let mask = encoded_mask(&e, grid);
            let mut data = Vec::with_capacity(plane * 3);
            for i in 0..plane {
                let c = [e[i], e[plane + i], e[2 * plane + i]];
                let norm = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt().max(1e-6);
                data.extend(c.map(|x| x / norm));
            }
            EmbeddingMap {
                width: grid,
                height: grid,
                dim: 3,
                data,
                mask,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::SyntheticPairs;

    /// Oracle embeddings: one-hot-ish codes of the vertex seen in each cell, so the NN of a
    /// source cell is a target cell showing the same vertex.
    fn oracle_maps(pair: &TrainPair, grid: usize, src_vertex: &[u32]) -> Vec<EmbeddingMap> {
        let code = |v: u32| -> [f32; 3] {
            if v == u32::MAX {
                return [0.0, 0.0, 1.0];
            }
            let a = v as f32 * 0.618_034 * std::f32::consts::TAU;
            [a.cos(), a.sin(), 0.0]
        };
        let mk = |vid: &[u32], view: &ViewImage| {
            let mut m = raw_feature_maps(&[view], ImageKind::Normal, grid).remove(0);
            for c in 0..grid * grid {
                let (cx, cy) = (c % grid, c / grid);
                let px = (cy * view.height / grid) * view.width + cx * view.width / grid;
                m.data[3 * c..3 * c + 3].copy_from_slice(&code(vid[px]));
            }
            m
        };
        vec![mk(src_vertex, &pair.src), mk(&pair.tgt_vertex, &pair.tgt)]
    }

    #[test]
    fn oracle_scores_high_and_mirrored_oracle_flips() {
        let src = SyntheticPairs::new(64);
        let pair = src.sample(5).unwrap();
        // Source vertex map: rebuild from the matches' pixels is partial, so render again
        // through the public API by swapping roles: the target map of a pair with the same
        // seed for both is not available; instead use the GT matches' cells directly.
        let grid = 64;
        let mut src_vertex = vec![u32::MAX; 64 * 64];
        for m in &pair.matches {
            src_vertex[(m.a[1] as usize) * 64 + m.a[0] as usize] = m.vertex;
        }
        let maps = oracle_maps(&pair, grid, &src_vertex);
        let good = evaluate_maps(std::slice::from_ref(&pair), &maps, &src, 10_000);
        assert!(good.n_points > 100);
        assert!(good.pck10 > 0.95, "{good:?}");
        assert!(good.flip_rate < 0.02, "{good:?}");
        // Mirror the target embeddings left-right: predictions land on the other side.
        let mut mirrored = maps.clone();
        let t = &maps[1];
        for y in 0..grid {
            for x in 0..grid {
                let (a, b) = (y * grid + x, y * grid + (grid - 1 - x));
                mirrored[1].data[3 * a..3 * a + 3].copy_from_slice(&t.data[3 * b..3 * b + 3]);
                mirrored[1].mask[a] = t.mask[b];
            }
        }
        let bad = evaluate_maps(std::slice::from_ref(&pair), &mirrored, &src, 10_000);
        assert!(bad.flip_rate > 0.5, "{bad:?}");
        assert!(bad.pck05 < good.pck05);
    }

    #[test]
    fn mask_height_is_bbox_rows() {
        let mut v = ViewImage {
            width: 3,
            height: 5,
            pixels: vec![[0.0; 3]; 15],
            mask: vec![false; 15],
        };
        assert_eq!(mask_height(&v), 0.0);
        v.mask[3] = true; // row 1
        v.mask[13] = true; // row 4
        assert_eq!(mask_height(&v), 4.0);
    }
}
