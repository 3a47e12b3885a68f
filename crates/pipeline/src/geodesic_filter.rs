//! Geodesic consistency of the semantic flows: matches that break the body's intrinsic
//! distances are dropped before they pull the registration.
//!
//! Every flow pixel is a 3D correspondence `s -> t` (source vertex to target vertex, see
//! [`flow_votes`]). A correct map between two bodies roughly preserves geodesic distances
//! (exactly for a new pose of the same body, up to the change of proportions between two
//! bodies, both in their unit frame of area 1), so two correct matches `a`, `b` agree:
//!
//! `|d_S(s_a, s_b) - d_T(t_a, t_b)| <= tol_abs + tol_rel * max(d_S, d_T)`.
//!
//! A limb matched to the wrong limb while the rest of the body is right breaks this against
//! the majority: a left hand matched to the right hand is far from the target's left
//! shoulder, near which the source's left hand sits. The filter (spectral matching in the
//! manner of Leordeanu and Hebert, ICCV 2005, with graph geodesics):
//! 1. `anchors` votes spread over the source by farthest-point sampling in 3D; graph
//!    geodesics (Dijkstra on the edge graphs) from their source and target vertices;
//! 2. the anchors' pairwise agreement matrix `C` (1 where two anchors agree), its leading
//!    eigenvector `x` by power iteration (the largest mutually consistent cluster);
//! 3. anchors taken in decreasing `x`, each accepted when it agrees with at least
//!    `anchor_agreement` of those accepted before (the inlier anchors);
//! 4. every vote kept when it agrees with at least `vote_agreement` of the inlier anchors,
//!    and, with `near_anchors > 0` (the pipeline's retry uses it), with `near_agreement` of
//!    the `near_anchors` inlier anchors nearest to its source point: far anchors cannot
//!    tell a left hand from a right one, near ones can.
//!
//! It cannot see a global symmetry (the whole body mirrored left to right preserves every
//! distance): that is the orientation search's and the 2D model's job.

use glam::DVec3;
use rayon::prelude::*;
use stablescore_infer::flow::SemanticFlow;
use stablescore_mesh::geodesic::EdgeGraph;

use crate::consensus::{FlowVote, ViewedMesh, flow_votes};

/// Settings of [`geodesic_consistency`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GeodesicFilterConfig {
    /// Number of anchor votes (farthest-point sampled over the source).
    pub anchors: usize,
    /// Absolute distance tolerance (unit frame: the mesh has area 1).
    pub tol_abs: f64,
    /// Relative distance tolerance (share of the larger of the two distances).
    pub tol_rel: f64,
    /// An anchor joins the inlier set when it agrees with this share of the inliers so far.
    pub anchor_agreement: f64,
    /// A vote is kept when it agrees with this share of the inlier anchors.
    pub vote_agreement: f64,
    /// Re-match the source cells left without a match (dropped here, or by the cycle
    /// check) to their most similar target cell that agrees with the inlier anchors
    /// ([`crate::rematch`]): a limb whose matches all went to the wrong limb gets matches on
    /// the right one.
    pub rematch: bool,
    /// At most this many of the most similar target cells are tried per source cell.
    pub rematch_candidates: usize,
    /// A re-match must agree with this share of the inlier anchors (stricter than
    /// `vote_agreement`: 0.95 halved the wrong re-matches on the dev pairs and lowered the
    /// error on all four dev sets by 0.01-1.0 per pair, docs/benchmarks.md).
    pub rematch_agreement: f64,
    /// A match must also agree with `near_agreement` of the `near_anchors` inlier anchors
    /// nearest to its source point (0: off). Far anchors cannot tell a left hand from a
    /// right one (the two differ by a shoulder width, within the relative tolerance of a
    /// long distance), so the share over all anchors lets a mirrored limb through; the
    /// near anchors' distances are short, their tolerance tight.
    pub near_anchors: usize,
    pub near_agreement: f64,
}

impl Default for GeodesicFilterConfig {
    fn default() -> Self {
        Self {
            anchors: 128,
            tol_abs: 0.05,
            tol_rel: 0.2,
            anchor_agreement: 0.8,
            vote_agreement: 0.85,
            rematch: true,
            rematch_candidates: 1024,
            rematch_agreement: 0.95,
            near_anchors: 0,
            near_agreement: 0.75,
        }
    }
}

/// What [`geodesic_consistency`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct GeodesicFilterReport {
    /// Flow pixels read as 3D matches.
    pub votes: usize,
    pub anchors: usize,
    pub inlier_anchors: usize,
    /// Votes kept.
    pub kept: usize,
    /// Mean `|d_S - d_T|` over the pairs of inlier anchors (unit frames): how far from
    /// isometric the consistent matches are, the reference a registered map's distortion is
    /// judged against ([`crate::plan::RetryConfig`]); 0 with fewer than two inliers.
    pub inlier_distortion: f64,
}

/// Graph-geodesic distances from the inlier anchors (rows) to every vertex, on the source
/// (`ds`) and on the target (`dt`): the reference frame in which a candidate match is judged.
#[derive(Clone, Debug, Default)]
pub struct AnchorDistances {
    pub ds: Vec<Vec<f64>>,
    pub dt: Vec<Vec<f64>>,
    /// The anchors' `(source vertex, target vertex)`, row by row.
    pub pairs: Vec<(u32, u32)>,
}

impl AnchorDistances {
    /// Whether the match `s -> t` agrees with at least `share` of the anchors that reach
    /// both (true when none does); stops as soon as the answer is known.
    pub fn agrees(&self, s: usize, t: usize, cfg: &GeodesicFilterConfig, share: f64) -> bool {
        let n = self.ds.len();
        let (mut yes, mut no, mut unseen) = (0usize, 0usize, 0usize);
        for (a, b) in self.ds.iter().zip(&self.dt) {
            let (x, y) = (a[s], b[t]);
            if !(x.is_finite() && y.is_finite()) {
                unseen += 1;
            } else if cfg.agrees(x, y) {
                yes += 1;
            } else {
                no += 1;
                // The best share still possible: every remaining anchor agrees.
                let seen_max = n - unseen;
                if ((seen_max - no) as f64) < share * seen_max as f64 {
                    return false;
                }
            }
        }
        let seen = yes + no;
        (seen == 0 || yes as f64 >= share * seen as f64) && self.agrees_near(s, t, cfg)
    }

    /// Whether `s -> t` agrees with `cfg.near_agreement` of the `cfg.near_anchors` anchors
    /// nearest to `s` on the source (true when off or none reaches both).
    fn agrees_near(&self, s: usize, t: usize, cfg: &GeodesicFilterConfig) -> bool {
        if cfg.near_anchors == 0 {
            return true;
        }
        let mut near: Vec<(f64, f64)> = self
            .ds
            .iter()
            .zip(&self.dt)
            .map(|(a, b)| (a[s], b[t]))
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        if near.is_empty() {
            return true;
        }
        let k = cfg.near_anchors.min(near.len());
        if k < near.len() {
            near.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
        }
        let yes = near[..k].iter().filter(|(x, y)| cfg.agrees(*x, *y)).count();
        yes as f64 >= cfg.near_agreement * k as f64
    }
}

/// Fewer inlier anchors than this: nothing can be judged and every vote is kept.
const MIN_INLIERS: usize = 8;

impl GeodesicFilterConfig {
    /// Whether source distance `ds` and target distance `dt` agree.
    #[inline]
    pub fn agrees(&self, ds: f64, dt: f64) -> bool {
        (ds - dt).abs() <= self.tol_abs + self.tol_rel * ds.max(dt)
    }
}

/// Per view, per pixel: whether the flow pixel passes (see the module docs); pixels that are
/// not `valid`, or whose match does not land on the target, are `false`. Errors if a face
/// index is out of range.
pub fn geodesic_consistency(
    src: ViewedMesh,
    tgt: ViewedMesh,
    flows: &[SemanticFlow],
    cfg: &GeodesicFilterConfig,
) -> anyhow::Result<(
    Vec<Vec<bool>>,
    GeodesicFilterReport,
    Option<AnchorDistances>,
)> {
    let votes = flow_votes(src, tgt, flows);
    let mut keep: Vec<Vec<bool>> = flows.iter().map(|f| vec![false; f.valid.len()]).collect();
    let (gs, gt) = (EdgeGraph::new(src.v, src.f)?, EdgeGraph::new(tgt.v, tgt.f)?);
    let (kept_votes, report, anchors) = filter_votes(&votes, &gs, &gt, cfg);
    for (v, ok) in votes.iter().zip(kept_votes) {
        keep[v.view][v.pixel] = ok;
    }
    Ok((keep, report, anchors))
}

/// [`geodesic_consistency`] on votes: per vote whether it is kept, and the inlier anchors'
/// distances (`None` when too few anchors agree to judge anything).
pub fn filter_votes(
    votes: &[FlowVote],
    gs: &EdgeGraph,
    gt: &EdgeGraph,
    cfg: &GeodesicFilterConfig,
) -> (Vec<bool>, GeodesicFilterReport, Option<AnchorDistances>) {
    let mut report = GeodesicFilterReport {
        votes: votes.len(),
        ..Default::default()
    };
    let anchors = farthest_votes(votes, cfg.anchors);
    report.anchors = anchors.len();
    // Distances from every anchor's source and target vertex to all vertices.
    let ds: Vec<Vec<f64>> = anchors
        .par_iter()
        .map(|&a| gs.dijkstra(votes[a].s_vertex as usize))
        .collect();
    let dt: Vec<Vec<f64>> = anchors
        .par_iter()
        .map(|&a| gt.dijkstra(votes[a].t_vertex as usize))
        .collect();
    // Agreement of anchor i with vote v (None: unreachable on either side).
    let agree = |i: usize, v: &FlowVote| -> Option<bool> {
        let (a, b) = (ds[i][v.s_vertex as usize], dt[i][v.t_vertex as usize]);
        (a.is_finite() && b.is_finite()).then(|| cfg.agrees(a, b))
    };
    let n = anchors.len();
    let c: Vec<Vec<bool>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| agree(i, &votes[anchors[j]]).unwrap_or(false))
                .collect()
        })
        .collect();
    // Leading eigenvector of C (+ I, which keeps the iteration from oscillating).
    let mut x = vec![1.0 / (n.max(1) as f64).sqrt(); n];
    for _ in 0..50 {
        let mut y: Vec<f64> = (0..n)
            .map(|i| x[i] + (0..n).filter(|&j| c[i][j]).map(|j| x[j]).sum::<f64>())
            .collect();
        let norm = y.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm == 0.0 {
            break;
        }
        y.iter_mut().for_each(|v| *v /= norm);
        x = y;
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| x[b].total_cmp(&x[a]).then(a.cmp(&b)));
    let mut inliers: Vec<usize> = Vec::new();
    for &i in &order {
        let agreeing = inliers.iter().filter(|&&j| c[i][j]).count();
        if inliers.is_empty() || agreeing as f64 >= cfg.anchor_agreement * inliers.len() as f64 {
            inliers.push(i);
        }
    }
    report.inlier_anchors = inliers.len();
    let (mut sum, mut pairs) = (0.0, 0usize);
    for &i in &inliers {
        for &j in &inliers {
            let v = &votes[anchors[j]];
            let (a, b) = (ds[i][v.s_vertex as usize], dt[i][v.t_vertex as usize]);
            if i != j && a.is_finite() && b.is_finite() {
                sum += (a - b).abs();
                pairs += 1;
            }
        }
    }
    report.inlier_distortion = if pairs > 0 { sum / pairs as f64 } else { 0.0 };
    if inliers.len() < MIN_INLIERS {
        report.kept = votes.len();
        return (vec![true; votes.len()], report, None);
    }
    let (mut ds, mut dt) = (ds, dt);
    let anchors = AnchorDistances {
        ds: inliers
            .iter()
            .map(|&i| std::mem::take(&mut ds[i]))
            .collect(),
        dt: inliers
            .iter()
            .map(|&i| std::mem::take(&mut dt[i]))
            .collect(),
        pairs: inliers
            .iter()
            .map(|&i| (votes[anchors[i]].s_vertex, votes[anchors[i]].t_vertex))
            .collect(),
    };
    let kept: Vec<bool> = votes
        .par_iter()
        .map(|v| {
            anchors.agrees(
                v.s_vertex as usize,
                v.t_vertex as usize,
                cfg,
                cfg.vote_agreement,
            )
        })
        .collect();
    report.kept = kept.iter().filter(|k| **k).count();
    (kept, report, Some(anchors))
}

/// Up to `k` votes spread over the source: farthest-point sampling of their source points
/// (Euclidean), starting from the vote farthest from the votes' centroid.
fn farthest_votes(votes: &[FlowVote], k: usize) -> Vec<usize> {
    if votes.is_empty() || k == 0 {
        return Vec::new();
    }
    let centroid = votes.iter().map(|v| v.p).sum::<DVec3>() / votes.len() as f64;
    let first = argmax(votes.iter().map(|v| v.p.distance_squared(centroid)));
    let mut picked = vec![first];
    let mut d: Vec<f64> = votes
        .iter()
        .map(|v| v.p.distance_squared(votes[first].p))
        .collect();
    while picked.len() < k.min(votes.len()) {
        let next = argmax(d.iter().copied());
        if d[next] <= 0.0 {
            break; // every remaining vote sits on a picked point
        }
        picked.push(next);
        let p = votes[next].p;
        d.par_iter_mut()
            .zip(votes.par_iter())
            .for_each(|(di, v)| *di = di.min(v.p.distance_squared(p)));
    }
    picked
}

/// Index of the largest value (the first on ties; 0 for an empty iterator).
fn argmax(xs: impl Iterator<Item = f64>) -> usize {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, x) in xs.enumerate() {
        if x > best.1 {
            best = (i, x);
        }
    }
    best.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablescore_mesh::ops::primitives::grid;

    /// A 1.0 x 0.2 strip of 41 x 9 vertices (spacing 0.025) and its edge graph.
    fn strip() -> (Vec<DVec3>, EdgeGraph) {
        let (v, f) = grid(41, 9, 0.025, 0.025);
        let g = EdgeGraph::new(&v, &f).expect("valid strip");
        (v, g)
    }

    /// One vote per source vertex, matched to target vertex `map(i)`.
    fn votes(v: &[DVec3], map: impl Fn(usize) -> usize) -> Vec<FlowVote> {
        (0..v.len())
            .map(|i| FlowVote {
                view: 0,
                pixel: i,
                p: v[i],
                x: v[map(i)],
                s_vertex: i as u32,
                t_vertex: map(i) as u32,
            })
            .collect()
    }

    #[test]
    fn agreement_is_the_documented_tolerance() {
        let c = GeodesicFilterConfig {
            tol_abs: 0.05,
            tol_rel: 0.2,
            ..Default::default()
        };
        // |1.0 - 0.76| = 0.24 <= 0.05 + 0.2 * 1.0 = 0.25; 0.74 is 0.26 away.
        assert!(c.agrees(1.0, 0.76) && c.agrees(0.76, 1.0));
        assert!(!c.agrees(1.0, 0.74) && !c.agrees(0.74, 1.0));
        // From 0: d <= 0.05 + 0.2 d, i.e. d <= 0.0625.
        assert!(c.agrees(0.0, 0.0624) && !c.agrees(0.0, 0.0627));
    }

    #[test]
    fn an_isometric_map_keeps_every_vote() {
        let (v, g) = strip();
        let votes = votes(&v, |i| i);
        let (kept, report, _) = filter_votes(&votes, &g, &g, &GeodesicFilterConfig::default());
        assert!(kept.iter().all(|k| *k));
        assert_eq!(report.kept, votes.len());
        assert_eq!(report.anchors, 128);
        assert_eq!(
            report.inlier_anchors, 128,
            "every anchor agrees with every other"
        );
    }

    #[test]
    fn a_misplaced_block_is_dropped_and_the_rest_kept() {
        // The end x <= 0.1 (5 of 41 columns, 12% of the votes: a "limb") is matched 0.6
        // further along the strip; the rest is the identity.
        let (v, g) = strip();
        let misplaced = |i: usize| i % 41 <= 4;
        let votes = votes(&v, |i| if misplaced(i) { i + 24 } else { i });
        let (kept, report, _) = filter_votes(&votes, &g, &g, &GeodesicFilterConfig::default());
        let wrong_kept = (0..v.len()).filter(|&i| misplaced(i) && kept[i]).count();
        let right_kept = (0..v.len()).filter(|&i| !misplaced(i) && kept[i]).count();
        let right = (0..v.len()).filter(|&i| !misplaced(i)).count();
        assert_eq!(wrong_kept, 0, "every misplaced match is dropped");
        assert!(
            right_kept as f64 >= 0.95 * right as f64,
            "{right_kept} of {right} correct matches kept"
        );
        assert!(report.inlier_anchors < report.anchors);
        assert_eq!(report.kept, right_kept);
    }

    #[test]
    fn a_limb_a_little_off_passes_the_share_over_all_anchors_but_not_the_near_ones() {
        // A strip 6.0 long; its end x <= 0.1 (the "limb") is matched 0.2 further along.
        // Anchors farther than 0.75 from it tolerate the shift (0.2 <= 0.05 + 0.2 d), and
        // those are ~87% of the anchors: the share over all anchors keeps the limb.
        let (v, f) = grid(241, 9, 0.025, 0.025);
        let g = EdgeGraph::new(&v, &f).expect("valid strip");
        let misplaced = |i: usize| i % 241 <= 4;
        let votes = votes(&v, |i| if misplaced(i) { i + 8 } else { i });
        let count = |kept: &[bool], wrong: bool| {
            (0..v.len())
                .filter(|&i| misplaced(i) == wrong && kept[i])
                .count()
        };
        let n_wrong = (0..v.len()).filter(|&i| misplaced(i)).count();
        let n_right = v.len() - n_wrong;
        let global = GeodesicFilterConfig::default();
        let (kept, _, _) = filter_votes(&votes, &g, &g, &global);
        assert!(
            count(&kept, true) * 2 > n_wrong,
            "the share over all anchors keeps most of the limb ({} of {n_wrong})",
            count(&kept, true)
        );
        let near = GeodesicFilterConfig {
            near_anchors: 12,
            near_agreement: 0.75,
            ..global
        };
        let (kept, _, _) = filter_votes(&votes, &g, &g, &near);
        assert!(
            count(&kept, true) * 20 <= n_wrong,
            "{} of {n_wrong} misplaced matches kept",
            count(&kept, true)
        );
        assert!(
            count(&kept, false) as f64 >= 0.95 * n_right as f64,
            "{} of {n_right} correct matches kept",
            count(&kept, false)
        );
    }

    #[test]
    fn too_few_votes_to_judge_keep_everything() {
        let (v, g) = strip();
        // Five votes, all inconsistent with each other: fewer inliers than MIN_INLIERS.
        let all = votes(&v, |i| (i * 97) % v.len());
        let few: Vec<FlowVote> = all.into_iter().step_by(73).take(5).collect();
        let (kept, report, _) = filter_votes(&few, &g, &g, &GeodesicFilterConfig::default());
        assert!(report.inlier_anchors < MIN_INLIERS);
        assert_eq!(kept, vec![true; 5]);
        let (none, r, _) = filter_votes(&[], &g, &g, &GeodesicFilterConfig::default());
        assert!(none.is_empty() && r.anchors == 0);
    }

    #[test]
    fn anchors_spread_over_the_source() {
        let (v, _) = strip();
        let votes = votes(&v, |i| i);
        let a = farthest_votes(&votes, 4);
        // The first is a corner (farthest from the centroid), the second the opposite corner.
        assert_eq!(a.len(), 4);
        let (p0, p1) = (votes[a[0]].p, votes[a[1]].p);
        assert!((p0.distance(p1) - (1.0f64 + 0.04).sqrt()).abs() < 1e-9);
        // Duplicated points give no duplicated anchors.
        let dup = vec![votes[0]; 10];
        assert_eq!(farthest_votes(&dup, 5), vec![0]);
    }
}
