//! A layout prior for the registration (beyond the paper): every source vertex placed on the
//! target by *geodesic trilateration* from the geodesic filter's inlier anchors, used as a
//! fading 3D pull early in a registration so that a limb with few 2D matches goes to the
//! right limb before the Chamfer term settles it on whatever surface is nearest.
//!
//! Where the 2D model sees a limb poorly (a hand hanging against the hip, an arm across the
//! chest), the flow leaves it with few matches while the rest of the body is matched densely
//! and right; the Chamfer term then pulls the limb onto the nearest target surface (the hip,
//! the chest) and the registration locks in a wrong layout. With perfect matches the same
//! pairs register well (the oracle diagnostic, docs/benchmarks.md). The inlier anchors know
//! where the rest of the body is on both meshes, and geodesic distances do not depend on the
//! pose: a source vertex `s` goes to the target vertex `t` whose distances to the anchors'
//! target vertices match its own distances to their source vertices,
//!
//! ```text
//! t(s) = argmin_t sum_{k in N(s)} w_k(s) (d_S(a_k, s) - d_T(b_k, t))^2,
//! w_k(s) = 1 / (tol_abs + tol_rel d_S(a_k, s))^2,
//! ```
//!
//! over the `near` anchors `N(s)` geodesically nearest to `s` (near anchors pin a point
//! precisely and tell left from right; `w` trusts long distances less, as the filter's
//! tolerance does). The residual `r(s) = sqrt(cost / sum_k w_k)` is in units of that
//! tolerance; placements above `max_residual` are not used. The pull is
//! [`Corr3dLoss`](crate::corr3d::Corr3dLoss) on these matches with a weight fading linearly
//! to 0 at `fade` of the run, so the flow and the geometry terms have the last word.

use rayon::prelude::*;

use crate::corr3d::VertexMatch;
use crate::geodesic_filter::{AnchorDistances, GeodesicFilterConfig};

/// Settings of the layout prior ([`trilaterate`] and its loss).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LayoutPriorConfig {
    /// Weight of the 3D pull at the start of the run (the flow term's is `lambda_flow`).
    pub weight: f64,
    /// The pull's weight falls linearly to 0 at this share of the run's iterations.
    pub fade: f64,
    /// Anchors (geodesically nearest to each source vertex) a placement is made from.
    pub near: usize,
    /// Placements whose residual exceeds this (in units of the distance tolerance) are not
    /// used.
    pub max_residual: f64,
    /// [`consistent_anchors`]: neighbourhood size and the share that must agree.
    pub check_near: usize,
    pub check_share: f64,
    /// At most this many target vertices are candidates ([`trilaterate`]).
    pub max_candidates: usize,
}

impl Default for LayoutPriorConfig {
    fn default() -> Self {
        Self {
            weight: 100.0,
            fade: 0.5,
            near: 24,
            max_residual: 1.0,
            check_near: 8,
            check_share: 0.75,
            max_candidates: 20_000,
        }
    }
}

/// The anchors that agree with their geodesic neighbourhoods on *both* meshes: the
/// filter's inliers agree with most anchors at a tolerance that grows with the distance, so a
/// small group of consistently wrong anchors (a hand matched to the hip it hangs against)
/// passes; the anchors *near the wrong place on the target* (the hip's) see it: its source
/// distance to them is an arm's length, its target distance none. Each anchor's agreement is
/// the mean of two shares: of its `near` nearest other anchors on the source (by `d_S` from
/// its source vertex) and of its `near` nearest on the target (by `d_T` from its target
/// vertex) that agree with it by the filter's `agrees`. The anchor with the lowest
/// agreement is removed while it is below `share`, one at a time with the neighbourhoods
/// recomputed: a wrong anchor disagrees with its neighbours on both meshes, a right one
/// next to the place the wrong ones were sent to only on the target, so the wrong ones go
/// first and the right ones recover. Returns the kept rows of `anchors`.
pub fn consistent_anchors(
    anchors: &AnchorDistances,
    filter: &GeodesicFilterConfig,
    near: usize,
    share: f64,
) -> Vec<usize> {
    let n = anchors
        .pairs
        .len()
        .min(anchors.ds.len())
        .min(anchors.dt.len());
    let mut kept: Vec<usize> = (0..n).collect();
    let agreement = |i: usize, kept: &[usize]| -> f64 {
        let (s, t) = (anchors.pairs[i].0 as usize, anchors.pairs[i].1 as usize);
        let side = |by_source: bool| -> f64 {
            let mut others: Vec<(f64, usize)> = kept
                .iter()
                .filter(|&&j| j != i)
                .filter_map(|&j| {
                    let d = if by_source {
                        anchors.ds[j][s]
                    } else {
                        anchors.dt[j][t]
                    };
                    d.is_finite().then_some((d, j))
                })
                .collect();
            others.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            others.truncate(near);
            if others.is_empty() {
                return 1.0;
            }
            let yes = others
                .iter()
                .filter(|&&(_, j)| {
                    let (a, b) = (anchors.ds[j][s], anchors.dt[j][t]);
                    a.is_finite() && b.is_finite() && filter.agrees(a, b)
                })
                .count();
            yes as f64 / others.len() as f64
        };
        0.5 * (side(true) + side(false))
    };
    while kept.len() > near {
        let scores: Vec<f64> = kept.par_iter().map(|&i| agreement(i, &kept)).collect();
        let (worst, score) = scores
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1).then(a.0.cmp(&b.0)))
            .map(|(k, &v)| (k, v))
            .unwrap_or((0, 1.0));
        if score >= share {
            break;
        }
        kept.remove(worst);
    }
    kept
}

/// `anchors` restricted to the rows `keep`.
pub fn select_anchors(anchors: &AnchorDistances, keep: &[usize]) -> AnchorDistances {
    AnchorDistances {
        ds: keep.iter().map(|&i| anchors.ds[i].clone()).collect(),
        dt: keep.iter().map(|&i| anchors.dt[i].clone()).collect(),
        pairs: keep.iter().map(|&i| anchors.pairs[i]).collect(),
    }
}

/// One placement: source vertex `source` at target vertex `target` with `residual` (units
/// of the filter's distance tolerance).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    pub source: u32,
    pub target: u32,
    pub residual: f64,
}

/// Geodesic trilateration of every source vertex (see the module docs) from the anchors'
/// distance fields `anchors.ds` (over the source's vertices) and `anchors.dt` (over the
/// target's), among at most `max_candidates` target vertices (an even stride of them).
/// Source vertices no anchor reaches get no placement. Brute force over the candidates
/// with the anchors taken nearest first and an early exit once the partial cost exceeds the
/// best so far.
pub fn trilaterate(
    anchors: &AnchorDistances,
    filter: &GeodesicFilterConfig,
    near: usize,
    max_candidates: usize,
) -> Vec<Placement> {
    let k = anchors.ds.len();
    if k == 0 || near == 0 || max_candidates == 0 {
        return Vec::new();
    }
    let ns = anchors.ds[0].len();
    // Candidate target vertices: all, or an even stride of them on large targets (the
    // prior only has to be right to a few centimetres).
    let nt_all = anchors.dt[0].len();
    let stride = nt_all.div_ceil(max_candidates).max(1);
    let candidates: Vec<usize> = (0..nt_all).step_by(stride).collect();
    let nt = candidates.len();
    // Target distances by candidate (row c holds the k anchors' distances): one cache line
    // per candidate instead of k.
    let mut dt = vec![f64::INFINITY; nt * k];
    for (a, row) in anchors.dt.iter().enumerate() {
        for (c, &t) in candidates.iter().enumerate() {
            dt[c * k + a] = row[t];
        }
    }
    (0..ns)
        .into_par_iter()
        .filter_map(|s| {
            let mut nearest: Vec<(f64, usize)> = (0..k)
                .filter_map(|a| {
                    let d = anchors.ds[a][s];
                    d.is_finite().then_some((d, a))
                })
                .collect();
            if nearest.is_empty() {
                return None;
            }
            nearest.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
            nearest.truncate(near);
            let terms: Vec<(usize, f64, f64)> = nearest
                .iter()
                .map(|&(d, a)| {
                    let tol = filter.tol_abs + filter.tol_rel * d;
                    (a, d, 1.0 / (tol * tol))
                })
                .collect();
            let wsum: f64 = terms.iter().map(|t| t.2).sum();
            let mut best = (f64::INFINITY, usize::MAX);
            for t in 0..nt {
                let row = &dt[t * k..(t + 1) * k];
                let mut cost = 0.0;
                for &(a, d, w) in &terms {
                    let e = d - row[a];
                    cost += w * e * e;
                    if cost >= best.0 {
                        break;
                    }
                }
                if cost < best.0 {
                    best = (cost, t);
                }
            }
            (best.1 != usize::MAX).then(|| Placement {
                source: s as u32,
                target: candidates[best.1] as u32,
                residual: (best.0 / wsum).sqrt(),
            })
        })
        .collect()
}

/// The placements at or below `max_residual` as vertex matches for
/// [`Corr3dLoss`](crate::corr3d::Corr3dLoss), weighted `1 / (1 + residual)`.
pub fn prior_matches(placements: &[Placement], max_residual: f64) -> Vec<VertexMatch> {
    placements
        .iter()
        .filter(|p| p.residual <= max_residual)
        .map(|p| VertexMatch {
            source: p.source,
            target: p.target,
            similarity: (1.0 / (1.0 + p.residual)) as f32,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;
    use stablescore_mesh::geodesic::EdgeGraph;
    use stablescore_mesh::ops::primitives::grid;

    /// Anchors `(s, m(s))` with their distance fields on both grids.
    fn anchors_of(gs: &EdgeGraph, gt: &EdgeGraph, pairs: &[(u32, u32)]) -> AnchorDistances {
        AnchorDistances {
            ds: pairs.iter().map(|p| gs.dijkstra(p.0 as usize)).collect(),
            dt: pairs.iter().map(|p| gt.dijkstra(p.1 as usize)).collect(),
            pairs: pairs.to_vec(),
        }
    }

    #[test]
    fn trilateration_reproduces_the_identity_and_a_stretch() {
        // A 31 x 11 strip (cell 0.02), anchors by farthest-point sampling, identity map.
        let (v, f) = grid(31, 11, 0.02, 0.02);
        let g = EdgeGraph::new(&v, &f).expect("grid");
        let picks = g.farthest_point_sampling(12, 0);
        let pairs: Vec<(u32, u32)> = picks.iter().map(|&a| (a as u32, a as u32)).collect();
        let a = anchors_of(&g, &g, &pairs);
        let p = trilaterate(&a, &GeodesicFilterConfig::default(), 12, 100_000);
        assert_eq!(p.len(), v.len());
        for q in &p {
            assert!(
                v[q.target as usize].distance(v[q.source as usize]) < 1e-9,
                "vertex {} placed at {}",
                q.source,
                q.target
            );
            assert!(q.residual < 1e-9);
        }
        // The same strip stretched 10% along its length: each vertex lands within about a
        // cell of its stretched self (distances disagree by up to 10%, inside the tolerance).
        let vt: Vec<DVec3> = v.iter().map(|p| DVec3::new(1.1 * p.x, p.y, p.z)).collect();
        let gt = EdgeGraph::new(&vt, &f).expect("stretched grid");
        let a = anchors_of(&g, &gt, &pairs);
        let p = trilaterate(&a, &GeodesicFilterConfig::default(), 12, 100_000);
        let worst = p
            .iter()
            .map(|q| vt[q.target as usize].distance(vt[q.source as usize]))
            .fold(0.0f64, f64::max);
        assert!(worst <= 0.045, "worst placement {worst}");
        // At most a third of the target vertices as candidates (every fourth): placements only
        // there, each within two cells of the truth.
        let a = anchors_of(&g, &g, &pairs);
        let p = trilaterate(&a, &GeodesicFilterConfig::default(), 12, v.len() / 3);
        let stride = v.len().div_ceil(v.len() / 3);
        assert_eq!(stride, 4);
        for q in &p {
            assert_eq!(q.target as usize % stride, 0);
            assert!(v[q.target as usize].distance(v[q.source as usize]) <= 0.041);
        }
        // No anchors: nothing to place.
        let none = AnchorDistances::default();
        assert!(trilaterate(&none, &GeodesicFilterConfig::default(), 12, 100_000).is_empty());
    }

    #[test]
    fn a_consistent_group_of_wrong_anchors_is_removed() {
        // A 61 x 11 strip; identity anchors on x <= 1.0, and 5 anchors of the far end
        // (x > 1.0) mapped as a group to the middle (x - 0.6): among themselves they agree,
        // with their neighbours on either mesh they do not.
        let (v, f) = grid(61, 11, 0.02, 0.02);
        let g = EdgeGraph::new(&v, &f).expect("grid");
        let mut pairs: Vec<(u32, u32)> = g
            .farthest_point_sampling(40, 0)
            .iter()
            .map(|&a| (a as u32, a as u32))
            .collect();
        pairs.retain(|p| v[p.0 as usize].x <= 1.0);
        let good = pairs.len();
        let nearest = |q: DVec3| {
            (0..v.len())
                .min_by(|&i, &j| v[i].distance(q).total_cmp(&v[j].distance(q)))
                .unwrap_or(0) as u32
        };
        for (x, y) in [
            (1.1, 0.04),
            (1.12, 0.12),
            (1.15, 0.08),
            (1.18, 0.18),
            (1.2, 0.02),
        ] {
            let s = nearest(DVec3::new(x, y, 0.0));
            pairs.push((s, nearest(DVec3::new(x - 0.6, y, 0.0))));
        }
        let a = anchors_of(&g, &g, &pairs);
        let filter = GeodesicFilterConfig::default();
        let kept = consistent_anchors(&a, &filter, 8, 0.75);
        let wrong_kept = kept.iter().filter(|&&i| i >= good).count();
        let good_kept = kept.iter().filter(|&&i| i < good).count();
        assert_eq!(wrong_kept, 0, "kept {kept:?}");
        assert!(
            good_kept as f64 >= 0.9 * good as f64,
            "{good_kept} of {good}"
        );
        // Placed from the cleaned anchors, the far end lands on itself; from all anchors,
        // the wrong group drags it towards the middle.
        let err = |anchors: &AnchorDistances| {
            let p = trilaterate(anchors, &filter, 12, 100_000);
            let end: Vec<f64> = p
                .iter()
                .filter(|q| v[q.source as usize].x > 1.05)
                .map(|q| v[q.target as usize].distance(v[q.source as usize]))
                .collect();
            end.iter().sum::<f64>() / end.len() as f64
        };
        let (clean, all) = (err(&select_anchors(&a, &kept)), err(&a));
        assert!(
            clean < 0.03,
            "cleaned anchors: mean error {clean} at the far end"
        );
        assert!(all > 3.0 * clean, "all anchors {all} vs cleaned {clean}");
    }

    #[test]
    fn prior_matches_drop_poor_placements() {
        let p = [
            Placement {
                source: 0,
                target: 3,
                residual: 0.5,
            },
            Placement {
                source: 1,
                target: 4,
                residual: 1.5,
            },
        ];
        let m = prior_matches(&p, 1.0);
        assert_eq!(m.len(), 1);
        assert_eq!((m[0].source, m[0].target), (0, 3));
        assert!((m[0].similarity - 1.0 / 1.5).abs() < 1e-6);
    }
}
