//! A wrong landmark is found, not obeyed: a pair whose geodesic distances to the other
//! landmarks disagree between the two meshes (a left hand paired with a right hand) is
//! reported by name, with the numbers, and down-weighted (or refused with `strict`).
//!
//! ```text
//! e_ij   = |a - b| / max(a, b, D0),   a = d_S(i, j) / sqrt(A_S),  b = d_T(i, j) / sqrt(A_T)
//! s_i    = median_{j in N_i} e_ij
//! ```
//!
//! `N_i` are the [`NEAR`] kept landmarks nearest to `i` on the source and the [`NEAR`]
//! nearest on the target (together): a left foot paired with the right foot agrees with
//! the far landmarks (head, hands: both feet are as far from them) but not with its
//! neighbours, which differ on the two meshes (left knee on the source, right shin on the
//! target). `D0` keeps the ratio of two short distances from counting as a disagreement.
//! The landmark of largest `s_i` above `max_disagreement` is set aside and the scores of
//! the others recomputed without it, until none is above (or fewer than 4 remain): a right
//! landmark next to a wrong one shares one bad distance with it, which the median ignores,
//! while the wrong one disagrees with most of its neighbours on both meshes. Geodesics are
//! on the edge graphs (seeded at the corners of each landmark's face), so a turn or a new
//! pose of the target changes nothing.

use super::{LandmarkConfig, Landmarks, eval};
use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;
use stablescore_mesh::Mesh;
use stablescore_mesh::geodesic::{EdgeGraph, SurfacePoint};

/// Fewer landmarks than this cannot out-vote a wrong one.
pub const MIN_LANDMARKS_TO_CHECK: usize = 4;
/// Neighbours per mesh that a landmark is compared with.
pub const NEAR: usize = 3;
/// Distances below this (÷ sqrt(area), about a hand's width on a body) count as this
/// long in the relative disagreement.
const D0: f64 = 0.1;

/// The consistency check's result.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LandmarkCheck {
    /// Per landmark its score `s_i` (the last computed; `None` when too few to check).
    pub scores: Vec<Option<f64>>,
    /// The landmarks found wrong, in the order they were set aside.
    pub wrong: Vec<WrongLandmark>,
    /// Per landmark its weight in the landmark term (1, or `wrong_weight`).
    pub weights: Vec<f64>,
    /// Why nothing was checked, when nothing was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// A landmark found wrong, with the figures that say so.
#[derive(Clone, Debug, Serialize)]
pub struct WrongLandmark {
    pub index: usize,
    pub name: String,
    /// Its score `s_i` (median relative disagreement with its neighbours).
    pub disagreement: f64,
    /// The other landmark it disagrees with most, and the two distances (÷ sqrt(area)).
    pub worst_partner: String,
    pub source_distance: f64,
    pub target_distance: f64,
}

impl WrongLandmark {
    /// One line for stderr and errors.
    pub fn describe(&self) -> String {
        format!(
            "landmark {:?} disagrees with the landmarks near it (median relative disagreement \
             of the geodesic distances {:.2}; to {:?}: {:.3} on the source, {:.3} on the \
             target, ÷ sqrt(area))",
            self.name,
            self.disagreement,
            self.worst_partner,
            self.source_distance,
            self.target_distance
        )
    }
}

/// Geodesic distances (÷ sqrt(area)) between all of `points` on `mesh`: `d[i][j]`,
/// infinite when unreachable.
fn distances(mesh: &Mesh, points: &[SurfacePoint]) -> anyhow::Result<Vec<Vec<f64>>> {
    let graph = EdgeGraph::new(&mesh.v, &mesh.f)?;
    let scale = mesh.area().sqrt().max(1e-300);
    let pos: Vec<DVec3> = points.iter().map(|&p| eval(mesh, p)).collect();
    let corners = |&(face, _): &SurfacePoint| mesh.f[face as usize].map(|c| c as usize);
    Ok(points
        .par_iter()
        .zip(&pos)
        .map(|(p, &x)| {
            let seeds: Vec<(usize, f64)> = corners(p)
                .iter()
                .map(|&c| (c, x.distance(mesh.v[c])))
                .collect();
            let d = graph.dijkstra_seeded(&seeds);
            points
                .iter()
                .zip(&pos)
                .map(|(q, &y)| {
                    let via = corners(q)
                        .iter()
                        .map(|&c| d[c] + mesh.v[c].distance(y))
                        .fold(f64::INFINITY, f64::min);
                    // Points of one face: the straight segment (exact on a flat face).
                    let d = if q.0 == p.0 {
                        via.min(x.distance(y))
                    } else {
                        via
                    };
                    d / scale
                })
                .collect()
        })
        .collect())
}

/// The check (module docs) of `landmarks` on the input meshes.
pub fn check_landmarks(
    source: &Mesh,
    target: &Mesh,
    landmarks: &Landmarks,
    cfg: &LandmarkConfig,
) -> anyhow::Result<LandmarkCheck> {
    let n = landmarks.len();
    let mut out = LandmarkCheck {
        scores: vec![None; n],
        weights: vec![1.0; n],
        ..LandmarkCheck::default()
    };
    if n < MIN_LANDMARKS_TO_CHECK {
        out.note = Some(format!(
            "not checked: {n} landmarks (the check needs {MIN_LANDMARKS_TO_CHECK})"
        ));
        return Ok(out);
    }
    let sp: Vec<SurfacePoint> = landmarks.pairs.iter().map(|p| p.source).collect();
    let tp: Vec<SurfacePoint> = landmarks.pairs.iter().map(|p| p.target).collect();
    let (ds, dt) = rayon::join(|| distances(source, &sp), || distances(target, &tp));
    let (ds, dt) = (ds?, dt?);
    let disagreement = |i: usize, j: usize| -> Option<f64> {
        let (a, b) = (ds[i][j], dt[i][j]);
        (a.is_finite() && b.is_finite()).then(|| (a - b).abs() / a.max(b).max(D0))
    };
    // The `NEAR` kept landmarks nearest `i` on one mesh (`d` its distances).
    let nearest = |i: usize, kept: &[usize], d: &[Vec<f64>]| -> Vec<usize> {
        let mut others: Vec<usize> = kept.iter().copied().filter(|&j| j != i).collect();
        others.sort_by(|&a, &b| d[i][a].total_cmp(&d[i][b]).then(a.cmp(&b)));
        others.truncate(NEAR);
        others
    };
    let mut kept: Vec<usize> = (0..n).collect();
    while kept.len() >= MIN_LANDMARKS_TO_CHECK {
        let mut worst: Option<(usize, f64)> = None;
        for &i in &kept {
            let mut near = nearest(i, &kept, &ds);
            near.extend(nearest(i, &kept, &dt));
            near.sort_unstable();
            near.dedup();
            let mut e: Vec<f64> = near.iter().filter_map(|&j| disagreement(i, j)).collect();
            if e.is_empty() {
                continue;
            }
            e.sort_by(f64::total_cmp);
            let s = e[e.len() / 2];
            out.scores[i] = Some(s);
            if worst.is_none_or(|(_, w)| s > w) {
                worst = Some((i, s));
            }
        }
        let Some((i, s)) = worst.filter(|&(_, s)| s > cfg.max_disagreement) else {
            break;
        };
        let partner = kept
            .iter()
            .filter(|&&j| j != i)
            .filter_map(|&j| disagreement(i, j).map(|e| (j, e)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(j, _)| j)
            .unwrap_or(i);
        out.wrong.push(WrongLandmark {
            index: i,
            name: landmarks.pairs[i].name.clone(),
            disagreement: s,
            worst_partner: landmarks.pairs[partner].name.clone(),
            source_distance: ds[i][partner],
            target_distance: dt[i][partner],
        });
        out.weights[i] = cfg.wrong_weight;
        kept.retain(|&j| j != i);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::landmarks::LandmarkPair;

    /// An `n` x `n` grid of the unit square times `scale`, two triangles per cell (vertex
    /// `(x, y)` at index `y (n + 1) + x`).
    fn grid(n: usize, scale: f64) -> Mesh {
        let step = scale / n as f64;
        let (v, f) = stablescore_mesh::ops::primitives::grid(n + 1, n + 1, step, step);
        Mesh::new(v, f)
    }

    /// The landmark at grid vertex `(x, y)` of `grid(20, _)`, as a corner of a face.
    fn at(m: &Mesh, x: usize, y: usize) -> SurfacePoint {
        let v = (y * 21 + x) as u32;
        let (face, corner) =
            m.f.iter()
                .enumerate()
                .find_map(|(i, f)| f.iter().position(|&c| c == v).map(|c| (i as u32, c)))
                .unwrap();
        let mut b = [0.0; 3];
        b[corner] = 1.0;
        (face, b)
    }

    #[test]
    fn a_mirrored_landmark_is_found_and_the_others_kept() {
        // The target is the source 1.5 times larger: distances ÷ sqrt(area) agree exactly.
        let (s, t) = (grid(20, 1.0), grid(20, 1.5));
        // Corners, centre, edge midpoints, and one landmark beside each end of the bottom
        // edge (the mirrored landmark's neighbours on either mesh).
        let spots = [
            (2, 2),
            (18, 2),
            (18, 18),
            (2, 18),
            (10, 10),
            (10, 2),
            (2, 10),
            (4, 2),
            (16, 2),
        ];
        let mut pairs: Vec<LandmarkPair> = spots
            .iter()
            .enumerate()
            .map(|(k, &(x, y))| LandmarkPair {
                name: format!("p{k}"),
                source: at(&s, x, y),
                target: at(&t, x, y),
            })
            .collect();
        let cfg = LandmarkConfig::default();
        let right = check_landmarks(
            &s,
            &t,
            &Landmarks {
                pairs: pairs.clone(),
            },
            &cfg,
        )
        .unwrap();
        assert!(right.wrong.is_empty(), "{:?}", right.wrong);
        let worst = right.scores.iter().flatten().copied().fold(0.0, f64::max);
        assert!(worst < 0.05, "consistent landmarks score {worst}");
        // p0 mirrored left-right: (2, 2) on the source paired with (18, 2) on the target.
        pairs[0].target = at(&t, 18, 2);
        let c = check_landmarks(&s, &t, &Landmarks { pairs }, &cfg).unwrap();
        assert_eq!(c.wrong.len(), 1, "{:?} {:?}", c.wrong, c.scores);
        let w = &c.wrong[0];
        assert_eq!(w.name, "p0");
        assert!(w.disagreement > cfg.max_disagreement, "{}", w.disagreement);
        assert_eq!(c.weights[0], cfg.wrong_weight);
        assert!(c.weights[1..].iter().all(|&x| x == 1.0), "{:?}", c.weights);
        // Its worst partner is p1, 16 cells away on the source, next to it on the target.
        assert_eq!(w.worst_partner, "p1");
        assert!(
            (w.source_distance - 0.8).abs() < 0.01,
            "{}",
            w.source_distance
        );
        assert!(w.target_distance < 0.01, "{}", w.target_distance);
        assert!(w.describe().contains("\"p0\""));
    }

    #[test]
    fn fewer_than_four_landmarks_are_not_checked() {
        let (s, t) = (grid(20, 1.0), grid(20, 1.0));
        let pairs = vec![
            LandmarkPair {
                name: "a".into(),
                source: at(&s, 1, 1),
                target: at(&t, 19, 19),
            };
            3
        ];
        let c = check_landmarks(&s, &t, &Landmarks { pairs }, &LandmarkConfig::default()).unwrap();
        assert!(c.wrong.is_empty() && c.note.is_some(), "{c:?}");
        assert_eq!(c.weights, vec![1.0; 3]);
    }
}
