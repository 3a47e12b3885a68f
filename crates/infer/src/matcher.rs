//! Nearest-neighbour matching of embeddings with mutual-NN / cycle-consistency filtering.
//!
//! For unit embeddings, the nearest neighbour in Euclidean distance is the one of highest
//! cosine similarity: `NN(i) = argmax_j <s_i, t_j>`.

use rayon::prelude::*;

use crate::model::EmbeddingMap;

/// `(index, similarity)` of a best match.
pub type Best = (u32, f32);

/// Forward and backward nearest neighbours of two point sets.
#[derive(Clone, Debug, PartialEq)]
pub struct NearestNeighbours {
    /// For every source row: `(argmax_j <s_i, t_j>, max similarity)`.
    pub forward: Vec<(u32, f32)>,
    /// For every target row: `(argmax_i <s_i, t_j>, max similarity)`.
    pub backward: Vec<(u32, f32)>,
}

/// Dot product of two equally long slices.
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    // Four accumulators so the compiler vectorises without reassociation concerns.
    let mut acc = [0.0f32; 4];
    let chunks = a.len() / 4;
    for k in 0..chunks {
        for l in 0..4 {
            acc[l] += a[4 * k + l] * b[4 * k + l];
        }
    }
    let mut s = acc[0] + acc[1] + acc[2] + acc[3];
    for k in 4 * chunks..a.len() {
        s += a[k] * b[k];
    }
    s
}

/// Brute-force forward and backward nearest neighbours by inner product of `src`
/// (`n x dim`, row-major) against `tgt` (`m x dim`), in one pass over the `n x m` similarity
/// matrix (rows in parallel blocks; column maxima merged across blocks). Ties go to the
/// lower index. Empty sets give empty results.
pub fn nearest_neighbours(src: &[f32], tgt: &[f32], dim: usize) -> NearestNeighbours {
    assert!(dim > 0 && src.len().is_multiple_of(dim) && tgt.len().is_multiple_of(dim));
    let (n, m) = (src.len() / dim, tgt.len() / dim);
    if n == 0 || m == 0 {
        return NearestNeighbours {
            forward: vec![(u32::MAX, f32::NEG_INFINITY); n],
            backward: vec![(u32::MAX, f32::NEG_INFINITY); m],
        };
    }
    const BLOCK: usize = 256;
    let blocks: Vec<(Vec<Best>, Vec<Best>)> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .map(|b| {
            let rows = b * BLOCK..((b + 1) * BLOCK).min(n);
            let mut fwd = Vec::with_capacity(rows.len());
            let mut col = vec![(u32::MAX, f32::NEG_INFINITY); m];
            for i in rows {
                let s = &src[i * dim..(i + 1) * dim];
                let mut best = (u32::MAX, f32::NEG_INFINITY);
                for (j, c) in col.iter_mut().enumerate() {
                    let v = dot(s, &tgt[j * dim..(j + 1) * dim]);
                    if v > best.1 {
                        best = (j as u32, v);
                    }
                    if v > c.1 {
                        *c = (i as u32, v);
                    }
                }
                fwd.push(best);
            }
            (fwd, col)
        })
        .collect();
    let mut forward = Vec::with_capacity(n);
    let mut backward = vec![(u32::MAX, f32::NEG_INFINITY); m];
    // Blocks are in row order, so a strict `>` keeps the lowest row index on ties.
    for (fwd, col) in blocks {
        forward.extend(fwd);
        for (b, c) in backward.iter_mut().zip(col) {
            if c.1 > b.1 {
                *b = c;
            }
        }
    }
    NearestNeighbours { forward, backward }
}

/// [`nearest_neighbours`] with the similarity blocks computed as matrix products on a Burn
/// `device` (GEMM; several times faster than the scalar loop for thousands of points), in
/// row chunks of at most `chunk` rows to bound memory (`chunk x m` floats per block).
/// Ties may resolve to either index.
pub fn nearest_neighbours_on(
    device: &burn::prelude::Device,
    src: &[f32],
    tgt: &[f32],
    dim: usize,
    chunk: usize,
) -> NearestNeighbours {
    use burn::prelude::*;
    assert!(dim > 0 && src.len().is_multiple_of(dim) && tgt.len().is_multiple_of(dim));
    let (n, m) = (src.len() / dim, tgt.len() / dim);
    if n == 0 || m == 0 {
        return nearest_neighbours(src, tgt, dim);
    }
    let t: Tensor<2> =
        Tensor::from_data(TensorData::new(tgt.to_vec(), [m, dim]), device).transpose();
    let mut forward = Vec::with_capacity(n);
    let mut backward = vec![(u32::MAX, f32::NEG_INFINITY); m];
    let chunk = chunk.max(1);
    for r0 in (0..n).step_by(chunk) {
        let rows = chunk.min(n - r0);
        let s: Tensor<2> = Tensor::from_data(
            TensorData::new(src[r0 * dim..(r0 + rows) * dim].to_vec(), [rows, dim]),
            device,
        );
        let sim = s.matmul(t.clone()); // [rows, m]
        let (fv, fi) = sim.clone().max_dim_with_indices(1);
        let (bv, bi) = sim.max_dim_with_indices(0);
        let fv = crate::host_f32(fv);
        let fi = crate::host_i64(fi);
        forward.extend(fi.iter().zip(&fv).map(|(&j, &v)| (j as u32, v)));
        let bv = crate::host_f32(bv);
        let bi = crate::host_i64(bi);
        for (b, (&i, &v)) in backward.iter_mut().zip(bi.iter().zip(&bv)) {
            if v > b.1 {
                *b = ((r0 as i64 + i) as u32, v);
            }
        }
    }
    NearestNeighbours { forward, backward }
}

/// Filtering of nearest-neighbour matches.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MatchFilter {
    /// Cycle consistency: a match `i -> j` is kept when `NN_back(j)` lies within this many
    /// grid cells of `i` (0 = strict mutual nearest neighbours).
    pub cycle_tolerance: f32,
    /// Matches with cosine similarity below this are dropped.
    pub min_similarity: f32,
}

impl Default for MatchFilter {
    fn default() -> Self {
        Self {
            cycle_tolerance: 1.5,
            min_similarity: 0.0,
        }
    }
}

/// Matches of every source cell of an embedding grid.
#[derive(Clone, Debug, PartialEq)]
pub struct GridMatches {
    pub width: usize,
    pub height: usize,
    /// Target grid cell matched by each source cell (`u32::MAX` for background).
    pub target: Vec<u32>,
    /// Cosine similarity of the match (0 for background).
    pub similarity: Vec<f32>,
    /// Foreground source cells whose match passes the filter.
    pub valid: Vec<bool>,
}

impl GridMatches {
    /// A `width x height` grid with no match (every cell background).
    pub fn empty(width: usize, height: usize) -> Self {
        let n = width * height;
        Self {
            width,
            height,
            target: vec![u32::MAX; n],
            similarity: vec![0.0; n],
            valid: vec![false; n],
        }
    }
}

/// Matches every foreground cell of `src` to its nearest foreground cell of `tgt` and
/// filters them with `filter` (cycle distance measured on the source grid).
pub fn match_grids(src: &EmbeddingMap, tgt: &EmbeddingMap, filter: &MatchFilter) -> GridMatches {
    match_grids_with(src, tgt, filter, nearest_neighbours)
}

/// [`match_grids`] with the nearest-neighbour search on a Burn device (GEMM).
pub fn match_grids_on(
    device: &burn::prelude::Device,
    src: &EmbeddingMap,
    tgt: &EmbeddingMap,
    filter: &MatchFilter,
) -> GridMatches {
    match_grids_with(src, tgt, filter, |s, t, d| {
        nearest_neighbours_on(device, s, t, d, 2048)
    })
}

fn match_grids_with(
    src: &EmbeddingMap,
    tgt: &EmbeddingMap,
    filter: &MatchFilter,
    search: impl Fn(&[f32], &[f32], usize) -> NearestNeighbours,
) -> GridMatches {
    assert_eq!(src.dim, tgt.dim, "embedding dimensions differ");
    let gather = |e: &EmbeddingMap| -> (Vec<u32>, Vec<f32>) {
        let cells: Vec<u32> = (0..e.width * e.height)
            .filter(|&i| e.mask[i])
            .map(|i| i as u32)
            .collect();
        let mut data = Vec::with_capacity(cells.len() * e.dim);
        for &c in &cells {
            data.extend_from_slice(e.at(c as usize));
        }
        (cells, data)
    };
    let (sc, sd) = gather(src);
    let (tc, td) = gather(tgt);
    let nn = search(&sd, &td, src.dim);
    let mut out = GridMatches::empty(src.width, src.height);
    let tol2 = filter.cycle_tolerance.max(0.0).powi(2);
    for (k, &(j, sim)) in nn.forward.iter().enumerate() {
        if j == u32::MAX {
            continue;
        }
        let cell = sc[k] as usize;
        out.target[cell] = tc[j as usize];
        out.similarity[cell] = sim;
        let back = sc[nn.backward[j as usize].0 as usize] as usize;
        let (dx, dy) = (
            (back % src.width) as f32 - (cell % src.width) as f32,
            (back / src.width) as f32 - (cell / src.width) as f32,
        );
        out.valid[cell] = dx * dx + dy * dy <= tol2 && sim >= filter.min_similarity;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Unit vectors at angles `k * 2pi / n` in 2D.
    fn circle(n: usize, order: &[usize]) -> Vec<f32> {
        order
            .iter()
            .flat_map(|&k| {
                let a = k as f32 * std::f32::consts::TAU / n as f32;
                [a.cos(), a.sin()]
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_permutation() {
        let perm = [3usize, 0, 5, 1, 4, 2, 7, 6];
        let src = circle(8, &[0, 1, 2, 3, 4, 5, 6, 7]);
        // Target row j holds direction perm[j]: the NN of source i is j with perm[j] == i.
        let tgt = circle(8, &perm);
        let nn = nearest_neighbours(&src, &tgt, 2);
        for i in 0..8 {
            let j = nn.forward[i].0 as usize;
            assert_eq!(perm[j], i);
            assert!((nn.forward[i].1 - 1.0).abs() < 1e-6);
            assert_eq!(nn.backward[j].0 as usize, i);
        }
    }

    /// `n_src` then `n_tgt` pseudo-random rows of `dim` values in `[-0.5, 0.5)`, drawn in
    /// that order from one 64-bit LCG seeded with `seed`.
    fn random_sets(seed: u64, n_src: usize, n_tgt: usize, dim: usize) -> (Vec<f32>, Vec<f32>) {
        let mut x = seed;
        let mut rnd = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((x >> 33) as f32 / (1u64 << 31) as f32) - 0.5
        };
        let src: Vec<f32> = (0..n_src * dim).map(|_| rnd()).collect();
        let tgt: Vec<f32> = (0..n_tgt * dim).map(|_| rnd()).collect();
        (src, tgt)
    }

    #[test]
    fn blocked_pass_matches_brute_force_on_many_points() {
        // More rows than one block, pseudo-random embeddings.
        let dim = 5;
        let (src, tgt) = random_sets(12345, 600, 300, dim);
        let nn = nearest_neighbours(&src, &tgt, dim);
        let sim =
            |i: usize, j: usize| dot(&src[i * dim..(i + 1) * dim], &tgt[j * dim..(j + 1) * dim]);
        for i in (0..600).step_by(37) {
            let best = (0..300)
                .max_by(|&a, &b| sim(i, a).total_cmp(&sim(i, b)))
                .unwrap();
            assert_eq!(nn.forward[i].0 as usize, best);
        }
        for j in (0..300).step_by(23) {
            let best = (0..600)
                .max_by(|&a, &b| sim(a, j).total_cmp(&sim(b, j)))
                .unwrap();
            assert_eq!(nn.backward[j].0 as usize, best);
        }
    }

    #[test]
    fn gemm_path_agrees_with_the_scalar_loop() {
        let dim = 7;
        let (src, tgt) = random_sets(99, 333, 211, dim);
        let a = nearest_neighbours(&src, &tgt, dim);
        let b = nearest_neighbours_on(&burn::prelude::Device::flex(), &src, &tgt, dim, 100);
        for (p, q) in a
            .forward
            .iter()
            .zip(&b.forward)
            .chain(a.backward.iter().zip(&b.backward))
        {
            assert_eq!(p.0, q.0);
            assert!((p.1 - q.1).abs() < 1e-5);
        }
    }

    fn grid(width: usize, height: usize, emb: &[[f32; 2]], mask: &[bool]) -> EmbeddingMap {
        EmbeddingMap {
            width,
            height,
            dim: 2,
            data: emb.iter().flatten().copied().collect(),
            mask: mask.to_vec(),
        }
    }

    #[test]
    fn mutual_filter_rejects_non_mutual_match() {
        // Source cells 0 and 1 both point at target cell 0 (s1 is between t0 and t1 but
        // closer to t0); t0's backward NN is s0, so s1 -> t0 is not mutual. Cell 2 is bg.
        let s = [[1.0, 0.0], [0.8, 0.6], [0.0, 1.0]];
        let t = [[1.0, 0.0], [0.0, 1.0], [0.6, -0.8]];
        let src = grid(3, 1, &s, &[true, true, false]);
        let tgt = grid(3, 1, &t, &[true, true, true]);
        let strict = MatchFilter {
            cycle_tolerance: 0.0,
            min_similarity: -1.0,
        };
        let m = match_grids(&src, &tgt, &strict);
        assert_eq!(m.target, vec![0, 0, u32::MAX]);
        assert_eq!(m.valid, vec![true, false, false]);
        assert!((m.similarity[1] - 0.8).abs() < 1e-6);
        // One cell of cycle tolerance accepts s1 (its cycle returns to the neighbour s0).
        let loose = MatchFilter {
            cycle_tolerance: 1.0,
            min_similarity: -1.0,
        };
        assert_eq!(
            match_grids(&src, &tgt, &loose).valid,
            vec![true, true, false]
        );
        // A similarity floor above 0.8 rejects it again.
        let floor = MatchFilter {
            cycle_tolerance: 1.0,
            min_similarity: 0.9,
        };
        assert_eq!(
            match_grids(&src, &tgt, &floor).valid,
            vec![true, false, false]
        );
    }

    #[test]
    fn background_target_cells_are_never_matched() {
        // The best target direction sits on a background cell: the match goes elsewhere.
        let s = [[1.0, 0.0]];
        let t = [[1.0, 0.0], [0.0, 1.0]];
        let m = match_grids(
            &grid(1, 1, &s, &[true]),
            &grid(2, 1, &t, &[false, true]),
            &MatchFilter::default(),
        );
        assert_eq!(m.target, vec![1]);
    }

    #[test]
    fn empty_sets_give_no_matches() {
        let nn = nearest_neighbours(&[], &[1.0, 0.0], 2);
        assert!(nn.forward.is_empty());
        assert_eq!(nn.backward, vec![(u32::MAX, f32::NEG_INFINITY)]);
        let m = match_grids(
            &grid(1, 1, &[[1.0, 0.0]], &[true]),
            &grid(1, 1, &[[1.0, 0.0]], &[false]),
            &MatchFilter::default(),
        );
        assert_eq!(m.valid, vec![false]);
        assert_eq!(m.target, vec![u32::MAX]);
    }
}
