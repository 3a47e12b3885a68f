//! Turning [`TrainPair`]s into the tensors of one training step.

use burn::prelude::*;
use stablescore_infer::ImageKind;
use stablescore_infer::model::input_tensor;

use crate::data::{PairSource, PixelMatch, TrainPair};
use crate::validate::cell_centre_pixel;
use stablescore_infer::ViewImage;

/// Host-side batch: everything but the images is small.
#[derive(Clone, Debug)]
pub struct PointBatch {
    /// Pairs in the batch.
    pub pairs: usize,
    /// Points per pair (`n`).
    pub points: usize,
    /// Flat feature-grid cells of the source / target points, `[pairs][n]`.
    pub src_cells: Vec<Vec<u32>>,
    pub tgt_cells: Vec<Vec<u32>>,
    /// 1 for real points, 0 for padding, `[pairs * n]`.
    pub valid: Vec<f32>,
    /// 1 where the template geodesic between point `i`'s and point `j`'s vertices exceeds
    /// the threshold and both are real, `[pairs * n * n]`.
    pub far: Vec<f32>,
}

/// Feature-grid cell of pixel coordinate `p` (pixel centres at `+0.5`) in an image of
/// `image_px` pixels mapped to a grid of `grid` cells: `floor(p * grid / image_px)`.
#[inline]
pub fn pixel_to_cell(p: [f32; 2], image_px: (usize, usize), grid: usize) -> u32 {
    let cx = ((p[0] * grid as f32 / image_px.0 as f32).floor() as i64).clamp(0, grid as i64 - 1);
    let cy = ((p[1] * grid as f32 / image_px.1 as f32).floor() as i64).clamp(0, grid as i64 - 1);
    (cy * grid as i64 + cx) as u32
}

/// Keeps at most one match per source cell and per target cell (several template vertices
/// fall into one cell; duplicates would be false negatives in the contrastive loss).
pub fn unique_cell_matches(pair: &TrainPair, grid: usize) -> Vec<(u32, u32, PixelMatch)> {
    let mut used_s = vec![false; grid * grid];
    let mut used_t = vec![false; grid * grid];
    let mut out = Vec::new();
    for m in &pair.matches {
        let s = pixel_to_cell(m.a, (pair.src.width, pair.src.height), grid);
        let t = pixel_to_cell(m.b, (pair.tgt.width, pair.tgt.height), grid);
        if used_s[s as usize] || used_t[t as usize] {
            continue;
        }
        used_s[s as usize] = true;
        used_t[t as usize] = true;
        out.push((s, t, *m));
    }
    out
}

/// Picks `n` matched points per pair (a deterministic shuffle by `seed`, padded when fewer),
/// then `unmatched` more per view, and the far-pair mask `G(v_i, v_j) > threshold`.
///
/// The `unmatched` points are foreground cells of each render drawn at random, whether or not
/// the other render shows their vertex: slots `n..n + unmatched` hold a source cell and a
/// target cell that do not match each other, so they are padding for the contrastive loss
/// (`valid` 0) and enter only the negative loss, against every point of the other view. A
/// view from behind then learns that the far points of a view from the front are not its
/// matches, which matched points alone never show (a back seen by one camera is not seen by
/// the other).
pub fn point_batch(
    pairs: &[TrainPair],
    source: &dyn PairSource,
    grid: usize,
    n: usize,
    unmatched: usize,
    threshold: f32,
    seed: u64,
) -> PointBatch {
    let total = n + unmatched;
    let mut b = PointBatch {
        pairs: pairs.len(),
        points: total,
        src_cells: Vec::with_capacity(pairs.len()),
        tgt_cells: Vec::with_capacity(pairs.len()),
        valid: Vec::with_capacity(pairs.len() * total),
        far: Vec::with_capacity(pairs.len() * total * total),
    };
    for (k, pair) in pairs.iter().enumerate() {
        let pair_seed = seed.wrapping_add(k as u64 * 7919);
        let mut ms = unique_cell_matches(pair, grid);
        shuffle(&mut ms, pair_seed);
        ms.truncate(n);
        let real = ms.len();
        let mut sc: Vec<u32> = ms.iter().map(|m| m.0).collect();
        let mut tc: Vec<u32> = ms.iter().map(|m| m.1).collect();
        // Vertex per slot and view (`None`: padding).
        let mut sv: Vec<Option<u32>> = ms.iter().map(|m| Some(m.2.vertex)).collect();
        let mut tv = sv.clone();
        sc.resize(n, 0);
        tc.resize(n, 0);
        sv.resize(n, None);
        tv.resize(n, None);
        let one_sided = |view: &ViewImage, vertex: &[u32], salt: u64| {
            let mut cells = labelled_cells(view, vertex, grid);
            shuffle(&mut cells, pair_seed ^ salt);
            cells.truncate(unmatched);
            cells
        };
        for (cells, vs, list) in [
            (
                &mut sc,
                &mut sv,
                one_sided(&pair.src, &pair.src_vertex, 0x5A),
            ),
            (
                &mut tc,
                &mut tv,
                one_sided(&pair.tgt, &pair.tgt_vertex, 0xA5),
            ),
        ] {
            cells.extend(list.iter().map(|c| c.0));
            cells.resize(total, 0);
            vs.extend(list.iter().map(|c| Some(c.1)));
            vs.resize(total, None);
        }
        b.valid.extend((0..total).map(|i| (i < real) as u8 as f32));
        for s in &sv {
            for t in &tv {
                let far =
                    matches!((s, t), (Some(s), Some(t)) if source.geodesic(*s, *t) > threshold);
                b.far.push(far as u8 as f32);
            }
        }
        b.src_cells.push(sc);
        b.tgt_cells.push(tc);
    }
    b
}

/// Every `grid x grid` cell whose centre pixel shows a template vertex, with that vertex.
fn labelled_cells(view: &ViewImage, vertex: &[u32], grid: usize) -> Vec<(u32, u32)> {
    (0..grid * grid)
        .filter_map(|c| {
            let p = cell_centre_pixel((view.width, view.height), c, grid);
            let v = *vertex.get(p)?;
            (v != u32::MAX).then_some((c as u32, v))
        })
        .collect()
}

/// Fisher-Yates shuffle with a small LCG (deterministic, no global RNG).
fn shuffle<T>(v: &mut [T], seed: u64) {
    let mut rng = crate::data::Lcg::new(seed);
    for i in (1..v.len()).rev() {
        let j = ((rng.uniform() as f64) * (i + 1) as f64) as usize;
        v.swap(i, j.min(i));
    }
}

/// Device tensors of one step: images `[2B, 4, S, S]` (sources first), `valid [B, n]`,
/// `far [B, n, n]`.
pub fn step_tensors(
    pairs: &[TrainPair],
    points: &PointBatch,
    kind: ImageKind,
    size: usize,
    device: &Device,
) -> (Tensor<4>, Tensor<2>, Tensor<3>) {
    let views: Vec<_> = pairs
        .iter()
        .map(|p| &p.src)
        .chain(pairs.iter().map(|p| &p.tgt))
        .collect();
    let images = input_tensor(&views, kind, size, device);
    let (b, n) = (points.pairs, points.points);
    let valid = Tensor::from_data(TensorData::new(points.valid.clone(), [b, n]), device);
    let far = Tensor::from_data(TensorData::new(points.far.clone(), [b, n, n]), device);
    (images, valid, far)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::SyntheticPairs;

    #[test]
    fn pixel_to_cell_maps_centres() {
        // 128 px image, 64 cells: pixel 3 (centre 3.5) -> cell 1; last pixel -> last cell.
        assert_eq!(pixel_to_cell([3.5, 0.5], (128, 128), 64), 1);
        assert_eq!(pixel_to_cell([127.5, 127.5], (128, 128), 64), 64 * 64 - 1);
        assert_eq!(pixel_to_cell([-3.0, 200.0], (128, 128), 64), 63 * 64);
    }

    #[test]
    fn point_batch_is_unique_padded_and_far_masked() {
        let src = SyntheticPairs::new(64);
        let pairs = vec![src.sample(1).unwrap(), src.sample(2).unwrap()];
        let grid = 32;
        let b = point_batch(&pairs, &src, grid, 4000, 0, 0.3, 9);
        assert_eq!(b.src_cells.len(), 2);
        for k in 0..2 {
            let real = (0..b.points)
                .filter(|&i| b.valid[k * b.points + i] > 0.0)
                .count();
            assert!(
                real > 20 && real < b.points,
                "pair {k}: {real} real points, padded"
            );
            let mut cells = b.src_cells[k][..real].to_vec();
            cells.sort_unstable();
            cells.dedup();
            assert_eq!(cells.len(), real, "one point per source cell");
            // far is symmetric, zero on the diagonal and on padding.
            let n = b.points;
            let f = |i: usize, j: usize| b.far[k * n * n + i * n + j];
            for i in (0..real).step_by(7) {
                assert_eq!(f(i, i), 0.0);
                for j in (0..real).step_by(5) {
                    assert_eq!(f(i, j), f(j, i));
                }
                assert_eq!(f(i, real), 0.0);
            }
            let n_far: f32 = (0..real)
                .flat_map(|i| (0..real).map(move |j| (i, j)))
                .map(|(i, j)| f(i, j))
                .sum();
            assert!(
                n_far > 0.2 * (real * real) as f32,
                "most pairs are far: {n_far}"
            );
        }
        // Same seed, same batch.
        let c = point_batch(&pairs, &src, grid, 4000, 0, 0.3, 9);
        assert_eq!(c.src_cells, b.src_cells);
    }

    #[test]
    fn unmatched_points_are_one_sided_negatives_only() {
        let src = SyntheticPairs::new(64);
        let pairs = vec![src.sample(3).unwrap()];
        let (grid, n, e) = (32, 40, 30);
        let b = point_batch(&pairs, &src, grid, n, e, 0.3, 5);
        let total = n + e;
        assert_eq!(b.points, total);
        assert_eq!(b.src_cells[0].len(), total);
        assert_eq!(b.valid.len(), total);
        // The matched slots are real, the one-sided ones padding for the contrastive loss.
        assert!(b.valid[..n].iter().all(|&v| v == 1.0));
        assert!(b.valid[n..].iter().all(|&v| v == 0.0));
        // Each one-sided cell shows the vertex its far entries were computed from: a source
        // cell's far row against a matched target point agrees with the geodesic table.
        let pair = &pairs[0];
        let labels = |view: &ViewImage, vertex: &[u32]| labelled_cells(view, vertex, grid);
        let src_labels = labels(&pair.src, &pair.src_vertex);
        let tgt_labels = labels(&pair.tgt, &pair.tgt_vertex);
        let matched = unique_cell_matches(pair, grid);
        let mut checked = 0;
        for i in n..total {
            let cell = b.src_cells[0][i];
            let v = src_labels
                .iter()
                .find(|c| c.0 == cell)
                .expect("a foreground cell")
                .1;
            for j in 0..n {
                let tcell = b.tgt_cells[0][j];
                let tv = matched
                    .iter()
                    .find(|m| m.1 == tcell)
                    .expect("a matched cell")
                    .2
                    .vertex;
                let far = (src.geodesic(v, tv) > 0.3) as u8 as f32;
                assert_eq!(b.far[i * total + j], far, "slot {i} against {j}");
                checked += 1;
            }
            let tcell = b.tgt_cells[0][i];
            assert!(tgt_labels.iter().any(|c| c.0 == tcell), "target slot {i}");
        }
        assert_eq!(checked, e * n);
        // Some one-sided pairs are far, so they do enter the negative loss.
        let far_extra: f32 = (n..total)
            .flat_map(|i| (n..total).map(move |j| (i, j)))
            .map(|(i, j)| b.far[i * total + j])
            .sum();
        assert!(far_extra > 0.0);
        // Without one-sided points the batch is the matched one.
        let m = point_batch(&pairs, &src, grid, n, 0, 0.3, 5);
        assert_eq!(m.src_cells[0][..], b.src_cells[0][..n]);
    }
}
