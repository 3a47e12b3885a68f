//! Geodesically guided re-matching of the source cells left without a match.
//!
//! The geodesic filter ([`crate::geodesic_filter`]) removes the matches of a limb that the 2D
//! model matched to the wrong limb, but then that limb has no guidance at all, and the
//! geometric terms alone rarely pull it out of the wrong place. Its right matches are
//! usually among the model's next choices (two arms look alike: the confusion is between
//! them). So every foreground source cell of a view whose flow pixel the filter dropped is
//! matched again (the cells the cycle check dropped are left alone: re-matched, 5% of them
//! landed more than a hand's length off, against 0.1% of the filtered matches): the target cells in decreasing
//! embedding similarity, at most `rematch_candidates` of them, and the first whose 3D match
//! agrees with the inlier anchors' geodesic distances (the filter's test, with the stricter
//! share `rematch_agreement`: a re-match is a guess among many candidates) is taken. The cell matches become a flow by the same bilinear upsampling as the model's
//! ([`flow_from_matches`]) and fill only the pixels that had no valid flow.

use rayon::prelude::*;
use stablescore_infer::ViewImage;
use stablescore_infer::flow::{SemanticFlow, flow_from_matches};
use stablescore_infer::matcher::GridMatches;
use stablescore_infer::model::EmbeddingMap;
use stablescore_render::{BACKGROUND, Raster};

use crate::consensus::nearest_corner;
use crate::geodesic_filter::{AnchorDistances, GeodesicFilterConfig};

/// Pixel of a `px`-wide raster under the centre of grid cell `c` of `cells` across.
fn cell_pixel(c: usize, cells: usize, px: usize) -> usize {
    (((c as f64 + 0.5) * px as f64 / cells as f64) as usize).min(px - 1)
}

/// The face corner nearest to what raster pixel `p` sees, if it sees a face.
fn vertex_at(r: &Raster, p: usize, f: &[[u32; 3]]) -> Option<usize> {
    r.face
        .get(p)
        .is_some_and(|&face| face != BACKGROUND)
        .then(|| nearest_corner(r, p, f) as usize)
}

/// Per grid cell the raster vertex under its centre.
fn cell_vertices(e: &EmbeddingMap, r: &Raster, f: &[[u32; 3]]) -> Vec<Option<usize>> {
    (0..e.width * e.height)
        .map(|i| {
            if !e.mask[i] {
                return None;
            }
            let x = cell_pixel(i % e.width, e.width, r.width as usize);
            let y = cell_pixel(i / e.width, e.height, r.height as usize);
            vertex_at(r, y * r.width as usize + x, f)
        })
        .collect()
}

/// Inputs of one view: the source and target embedding grids, renders and views.
pub struct RematchView<'a> {
    pub source_grid: &'a EmbeddingMap,
    pub target_grid: &'a EmbeddingMap,
    pub source_raster: &'a Raster,
    pub target_raster: &'a Raster,
    pub source_view: &'a ViewImage,
    pub target_view: &'a ViewImage,
}

/// Fills the pixels of every view's `flow` that are marked in `unmatched` (per view, per
/// pixel; e.g. the pixels the geodesic filter dropped) and not valid with geodesically
/// guided re-matches (see the module docs); returns the number of source cells re-matched.
pub fn rematch_unmatched(
    views: &[RematchView<'_>],
    flows: &mut [SemanticFlow],
    unmatched: &[Vec<bool>],
    src_f: &[[u32; 3]],
    tgt_f: &[[u32; 3]],
    anchors: &AnchorDistances,
    cfg: &GeodesicFilterConfig,
) -> usize {
    let found: Vec<(SemanticFlow, usize)> = views
        .par_iter()
        .zip(flows.par_iter().zip(unmatched))
        .map(|(v, (flow, work))| rematch_view(v, flow, work, src_f, tgt_f, anchors, cfg))
        .collect();
    let mut total = 0;
    for ((flow, (extra, n)), todo) in flows.iter_mut().zip(found).zip(unmatched) {
        total += n;
        for p in 0..flow.valid.len() {
            if !flow.valid[p] && extra.valid[p] && todo.get(p).copied().unwrap_or(false) {
                flow.valid[p] = true;
                flow.flow[p] = extra.flow[p];
                flow.confidence[p] = extra.confidence[p];
            }
        }
    }
    total
}

/// The re-match flow of one view (valid only where a cell was re-matched) and its count.
fn rematch_view(
    v: &RematchView<'_>,
    flow: &SemanticFlow,
    work: &[bool],
    src_f: &[[u32; 3]],
    tgt_f: &[[u32; 3]],
    anchors: &AnchorDistances,
    cfg: &GeodesicFilterConfig,
) -> (SemanticFlow, usize) {
    let (gs, gt) = (v.source_grid, v.target_grid);
    let sv = cell_vertices(gs, v.source_raster, src_f);
    let tv = cell_vertices(gt, v.target_raster, tgt_f);
    let tcells: Vec<usize> = (0..tv.len()).filter(|&j| tv[j].is_some()).collect();
    let n = gs.width * gs.height;
    let mut m = GridMatches {
        width: gs.width,
        height: gs.height,
        target: vec![u32::MAX; n],
        similarity: vec![0.0; n],
        valid: vec![false; n],
    };
    let (w, h) = (flow.width, flow.height);
    let mut sims: Vec<(f32, usize)> = Vec::with_capacity(tcells.len());
    let mut count = 0;
    for (i, s) in sv.iter().enumerate() {
        let Some(s) = *s else { continue };
        let p = cell_pixel(i / gs.width, gs.height, h) * w + cell_pixel(i % gs.width, gs.width, w);
        if flow.valid.get(p).copied().unwrap_or(true) || !work.get(p).copied().unwrap_or(false) {
            continue;
        }
        let e = gs.at(i);
        sims.clear();
        sims.extend(tcells.iter().map(|&j| {
            let sim: f32 = e.iter().zip(gt.at(j)).map(|(a, b)| a * b).sum();
            (sim, j)
        }));
        let k = cfg.rematch_candidates.clamp(1, sims.len().max(1));
        if sims.len() > k {
            sims.select_nth_unstable_by(k - 1, |a, b| b.0.total_cmp(&a.0));
            sims.truncate(k);
        }
        sims.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let hit = sims.iter().find(|&&(_, j)| {
            tv[j].is_some_and(|t| anchors.agrees(s, t, cfg, cfg.rematch_agreement))
        });
        if let Some(&(sim, j)) = hit {
            m.target[i] = j as u32;
            m.similarity[i] = sim;
            m.valid[i] = true;
            count += 1;
        }
    }
    let sview = v.source_view;
    let out = flow_from_matches(
        &m,
        (gt.width, gt.height),
        (sview.width, sview.height, &sview.mask),
        (v.target_view.width, v.target_view.height),
    );
    (out, count)
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablescore_mesh::geodesic::EdgeGraph;
    use stablescore_mesh::ops::primitives::grid;

    const NX: usize = 41;
    const NY: usize = 9;

    /// A raster of `NX x NY` pixels whose pixel `i` sees vertex `i` (face `[i, i, i]`).
    fn raster() -> (Raster, Vec<[u32; 3]>) {
        let mut r = Raster::new(NX as u32, NY as u32);
        for i in 0..NX * NY {
            r.face[i] = i as u32;
            r.bary[i] = [1.0, 0.0, 0.0];
            r.depth[i] = 1.0;
        }
        (r, (0..(NX * NY) as u32).map(|i| [i, i, i]).collect())
    }

    fn view() -> ViewImage {
        ViewImage {
            width: NX,
            height: NY,
            pixels: vec![[0.0; 3]; NX * NY],
            mask: vec![true; NX * NY],
        }
    }

    /// One-hot source embeddings. Target cells of columns 0..=4 resemble their source cell
    /// weakly (0.44), those of the decoy band 24..=28 resemble their own source cell (1.0)
    /// and the source cell 24 columns back (0.9): the model's best match of a source cell in
    /// columns 0..=4 is 0.6 along the strip, its second best the right one.
    fn grids() -> (EmbeddingMap, EmbeddingMap) {
        let n = NX * NY;
        let mut s = vec![0.0f32; n * n];
        let mut t = vec![0.0f32; n * n];
        for i in 0..n {
            s[i * n + i] = 1.0;
            match i % NX {
                0..=4 => t[i * n + i] = 0.44,
                24..=28 => {
                    t[i * n + i] = 1.0;
                    t[i * n + i - 24] = 0.9;
                }
                _ => t[i * n + i] = 1.0,
            }
        }
        let map = |data| EmbeddingMap {
            width: NX,
            height: NY,
            dim: n,
            data,
            mask: vec![true; n],
        };
        (map(s), map(t))
    }

    #[test]
    fn dropped_cells_are_rematched_to_the_consistent_candidate() {
        let (v, f) = grid(NX, NY, 0.025, 0.025);
        let g = EdgeGraph::new(&v, &f).expect("strip");
        // Inlier anchors: columns 10..40 matched to themselves (the identity).
        let anchor_vertices: Vec<usize> = (0..NX * NY)
            .filter(|i| i % NX >= 10 && (i / NX).is_multiple_of(4) && i.is_multiple_of(3))
            .collect();
        let d: Vec<Vec<f64>> = anchor_vertices.iter().map(|&a| g.dijkstra(a)).collect();
        let anchors = AnchorDistances {
            ds: d.clone(),
            dt: d,
            pairs: anchor_vertices
                .iter()
                .map(|&a| (a as u32, a as u32))
                .collect(),
        };
        let (r, pf) = raster();
        let (gs, gt) = grids();
        let (sv, tv) = (view(), view());
        let views = [RematchView {
            source_grid: &gs,
            target_grid: &gt,
            source_raster: &r,
            target_raster: &r,
            source_view: &sv,
            target_view: &tv,
        }];
        // The filter dropped columns 0..=4; column 5 has no flow and is not to be re-matched.
        let block = |i: usize| i % NX <= 4;
        let base = SemanticFlow {
            width: NX,
            height: NY,
            flow: vec![[0.0; 2]; NX * NY],
            confidence: vec![1.0; NX * NY],
            valid: (0..NX * NY).map(|i| !block(i) && i % NX != 5).collect(),
        };
        let dropped: Vec<Vec<bool>> = vec![(0..NX * NY).map(block).collect()];
        let cfg = GeodesicFilterConfig::default();

        let mut flows = vec![base.clone()];
        let n = rematch_unmatched(&views, &mut flows, &dropped, &pf, &pf, &anchors, &cfg);
        assert_eq!(n, 5 * NY, "every dropped cell is re-matched");
        for i in (0..NX * NY).filter(|&i| block(i)) {
            assert!(flows[0].valid[i]);
            // Matched to itself (the consistent second choice), not 24 columns on.
            assert!(
                flows[0].flow[i][0].abs() < 1e-4,
                "cell {i}: {:?}",
                flows[0].flow[i]
            );
            assert!((flows[0].confidence[i] - 0.44).abs() < 1e-4);
        }
        assert!(
            (0..NX * NY)
                .filter(|i| i % NX == 5)
                .all(|i| !flows[0].valid[i]),
            "cells not dropped by the filter stay unmatched"
        );

        // With only the best candidate allowed, the decoy is rejected and nothing is added.
        let one = GeodesicFilterConfig {
            rematch_candidates: 1,
            ..cfg
        };
        let mut flows = vec![base.clone()];
        let n = rematch_unmatched(&views, &mut flows, &dropped, &pf, &pf, &anchors, &one);
        assert_eq!(n, 0);
        assert_eq!(flows[0], base);
    }
}
