//! Multi-view consistency of the semantic flows.
//!
//! Every flow pixel of view `i` says "source surface point `P` corresponds to target surface
//! point `X`": `P` from the source raster at the pixel, `X` from the target raster at the
//! matched pixel `p + S^i(p)`. The same source region is seen in several views, so its votes
//! can be compared: source points are grouped in cells of a grid of side `cell`, each group
//! seen from at least two views gets the coordinate-wise median `m` of its `X`, and pixels
//! whose `|X - m| > tau` are dropped. A symmetric confusion (a left hand matched to the right
//! one) made in a minority of views is thereby removed before it pulls the registration.
//! Pixels whose match lands on the target background keep no vote and are dropped too.

use std::collections::HashMap;

use glam::DVec3;
use stablescore_infer::flow::SemanticFlow;
use stablescore_render::Raster;

/// A mesh and its rasterization in each view (`rasters[i]`: view `i`), as the flows are
/// read against it.
#[derive(Clone, Copy, Debug)]
pub struct ViewedMesh<'a> {
    pub rasters: &'a [Raster],
    pub v: &'a [DVec3],
    pub f: &'a [[u32; 3]],
}

impl<'a> ViewedMesh<'a> {
    pub fn new(rasters: &'a [Raster], v: &'a [DVec3], f: &'a [[u32; 3]]) -> Self {
        Self { rasters, v, f }
    }
}

/// Settings of [`multiview_consensus`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConsensusConfig {
    /// Grid cell of the source grouping (unit frame: the mesh has area 1).
    pub cell: f64,
    /// Largest distance of a vote from its group's median (unit frame).
    pub tau: f64,
}

impl Default for ConsensusConfig {
    fn default() -> Self {
        Self {
            cell: 0.04,
            tau: 0.12,
        }
    }
}

/// Per view, per pixel: whether the flow pixel passes (see the module docs). Pixels that are
/// not `valid` in the flow are `false`.
pub fn multiview_consensus(
    src: ViewedMesh,
    tgt: ViewedMesh,
    flows: &[SemanticFlow],
    cfg: &ConsensusConfig,
) -> Vec<Vec<bool>> {
    let mut keep: Vec<Vec<bool>> = flows.iter().map(|f| vec![false; f.valid.len()]).collect();
    let votes = flow_votes(src, tgt, flows);
    for (v, ok) in votes.iter().zip(consensus_of_votes(&votes, cfg)) {
        keep[v.view][v.pixel] = ok;
    }
    keep
}

/// [`multiview_consensus`] on votes: per vote, whether it passes.
pub fn consensus_of_votes(votes: &[FlowVote], cfg: &ConsensusConfig) -> Vec<bool> {
    let mut keep = vec![false; votes.len()];
    let key = |p: DVec3| {
        let c = (p / cfg.cell).floor();
        (c.x as i64, c.y as i64, c.z as i64)
    };
    let mut groups: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for (i, v) in votes.iter().enumerate() {
        groups.entry(key(v.p)).or_default().push(i);
    }
    let median = |mut xs: Vec<f64>| {
        xs.sort_by(f64::total_cmp);
        xs[xs.len() / 2]
    };
    for members in groups.values() {
        let first = votes[members[0]].view;
        let multi_view = members.iter().any(|&i| votes[i].view != first);
        if !multi_view {
            for &i in members {
                keep[i] = true;
            }
            continue;
        }
        let m = DVec3::new(
            median(members.iter().map(|&i| votes[i].x.x).collect()),
            median(members.iter().map(|&i| votes[i].x.y).collect()),
            median(members.iter().map(|&i| votes[i].x.z).collect()),
        );
        for &i in members {
            if votes[i].x.distance(m) <= cfg.tau {
                keep[i] = true;
            }
        }
    }
    keep
}

/// One flow pixel read as a 3D correspondence: source pixel `pixel` of view `view` sees the
/// source surface point `p` (nearest face corner `s_vertex`), its match sees the target
/// surface point `x` (nearest corner `t_vertex`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowVote {
    pub view: usize,
    pub pixel: usize,
    pub p: DVec3,
    pub x: DVec3,
    pub s_vertex: u32,
    pub t_vertex: u32,
}

/// The face corner with the largest barycentric weight of raster pixel `i` (which must see
/// a face of `f`).
pub(crate) fn nearest_corner(r: &Raster, i: usize, f: &[[u32; 3]]) -> u32 {
    let w = r.bary[i];
    let k = if w[0] >= w[1] && w[0] >= w[2] {
        0
    } else if w[1] >= w[2] {
        1
    } else {
        2
    };
    f[r.face[i] as usize][k]
}

/// Every valid flow pixel whose source pixel and matched target pixel both see a surface,
/// as a [`FlowVote`] (pixels whose match lands outside the image or on the target's
/// background give none).
pub fn flow_votes(src: ViewedMesh, tgt: ViewedMesh, flows: &[SemanticFlow]) -> Vec<FlowVote> {
    let (src_v, src_f, tgt_v, tgt_f) = (src.v, src.f, tgt.v, tgt.f);
    let mut votes = Vec::new();
    for (view, fl) in flows.iter().enumerate() {
        let (sr, tr) = (&src.rasters[view], &tgt.rasters[view]);
        for p in 0..fl.valid.len() {
            if !fl.valid[p] {
                continue;
            }
            let Some(ps) = sr.surface_point(p, src_v, src_f) else {
                continue;
            };
            let (px, py) = ((p % fl.width) as f32 + 0.5, (p / fl.width) as f32 + 0.5);
            let (qx, qy) = (px + fl.flow[p][0], py + fl.flow[p][1]);
            if qx < 0.0 || qy < 0.0 || qx >= tr.width as f32 || qy >= tr.height as f32 {
                continue;
            }
            let q = qy as usize * tr.width as usize + qx as usize;
            let Some(x) = tr.surface_point(q, tgt_v, tgt_f) else {
                continue;
            };
            votes.push(FlowVote {
                view,
                pixel: p,
                p: ps,
                x,
                s_vertex: nearest_corner(sr, p, src_f),
                t_vertex: nearest_corner(tr, q, tgt_f),
            });
        }
    }
    votes
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablescore_render::BACKGROUND;

    /// A 4x1 raster whose pixel `i` sees vertex `i` (face `i`, barycentrics on corner 0).
    fn raster(n: usize) -> Raster {
        let mut r = Raster::new(n as u32, 1);
        for i in 0..n {
            r.face[i] = i as u32;
            r.bary[i] = [1.0, 0.0, 0.0];
            r.depth[i] = 1.0;
        }
        r
    }

    #[test]
    fn a_minority_view_that_disagrees_is_dropped() {
        // Source: 4 points; faces (i, i, i) so pixel i is point i. Points 0 and 1 share a cell.
        let src_v = vec![
            DVec3::new(0.01, 0.01, 0.01),
            DVec3::new(0.02, 0.01, 0.01),
            DVec3::new(5.0, 0.0, 0.0),
            DVec3::new(9.0, 0.0, 0.0),
        ];
        let f: Vec<[u32; 3]> = (0..4).map(|i| [i, i, i]).collect();
        // Target: pixel j sees target point j; points 0 and 1 are close, 3 is far.
        let tgt_v = vec![
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(1.01, 0.0, 0.0),
            DVec3::new(2.0, 0.0, 0.0),
            DVec3::new(3.0, 0.0, 0.0),
        ];
        let r = raster(4);
        // Views 0 and 1 match source pixel 0 -> target pixel 0 or 1 (agree); view 2 matches it
        // to target pixel 3 (a confusion). Source pixel 2 is seen in view 0 only.
        let flow = |to0: f32, to2: Option<f32>| {
            let mut fl = SemanticFlow {
                width: 4,
                height: 1,
                flow: vec![[0.0; 2]; 4],
                confidence: vec![1.0; 4],
                valid: vec![false; 4],
            };
            fl.flow[0] = [to0, 0.0];
            fl.valid[0] = true;
            if let Some(d) = to2 {
                fl.flow[2] = [d, 0.0];
                fl.valid[2] = true;
            }
            fl
        };
        let flows = vec![flow(0.0, Some(0.0)), flow(1.0, None), flow(3.0, None)];
        let rasters = vec![r.clone(), r.clone(), r.clone()];
        let cfg = ConsensusConfig {
            cell: 0.5,
            tau: 0.1,
        };
        let keep = multiview_consensus(
            ViewedMesh::new(&rasters, &src_v, &f),
            ViewedMesh::new(&rasters, &tgt_v, &f),
            &flows,
            &cfg,
        );
        assert!(keep[0][0] && keep[1][0], "the agreeing views stay");
        assert!(!keep[2][0], "the disagreeing view is dropped");
        assert!(keep[0][2], "a region seen in one view only keeps its vote");
        assert!(
            !keep[0][1] && !keep[0][3],
            "pixels without a valid flow are not kept"
        );
    }

    #[test]
    fn matches_landing_on_background_are_dropped() {
        let src_v = vec![DVec3::ZERO, DVec3::X];
        let f: Vec<[u32; 3]> = vec![[0, 0, 0], [1, 1, 1]];
        let mut tr = raster(2);
        tr.face[1] = BACKGROUND;
        let sr = raster(2);
        let fl = SemanticFlow {
            width: 2,
            height: 1,
            flow: vec![[1.0, 0.0], [0.0, 0.0]],
            confidence: vec![1.0; 2],
            valid: vec![true, false],
        };
        let keep = multiview_consensus(
            ViewedMesh::new(&[sr], &src_v, &f),
            ViewedMesh::new(&[tr], &src_v, &f),
            &[fl],
            &ConsensusConfig::default(),
        );
        assert!(!keep[0][0]);
    }
}
