//! A wrong landmark is found, not obeyed: a pair whose geodesic distances to the other
//! landmarks disagree between the two meshes (a left hand paired with a right hand) is
//! reported by name, with the numbers, and down-weighted (or refused with `strict`).
//!
//! ```text
//! e_ij   = |d_S(i, j) / sqrt(A_S) - d_T(i, j) / sqrt(A_T)| / max(both)
//! s_i    = median_{j kept, j != i} e_ij
//! ```
//!
//! The landmark of largest `s_i` above `max_disagreement` is set aside and the scores of the
//! others recomputed without it, until none is above (or fewer than 4 remain): each other
//! landmark shares one bad distance with a wrong one, which the median ignores, while the
//! wrong one disagrees with most. Geodesics are on the edge graphs (seeded at the corners
//! of each landmark's face), so a turn or a new pose of the target changes nothing.

use super::{LandmarkConfig, Landmarks, eval};
use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;
use stablescore_mesh::Mesh;
use stablescore_mesh::geodesic::{EdgeGraph, SurfacePoint};

/// Fewer landmarks than this cannot out-vote a wrong one.
pub const MIN_LANDMARKS_TO_CHECK: usize = 4;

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
    /// Its score `s_i` (median relative disagreement).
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
            "landmark {:?} disagrees with the others (median relative disagreement of the \
             geodesic distances {:.2}; to {:?}: {:.3} on the source, {:.3} on the target, \
             ÷ sqrt(area))",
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
        (a.is_finite() && b.is_finite() && a.max(b) > 0.0).then(|| (a - b).abs() / a.max(b))
    };
    let mut kept: Vec<usize> = (0..n).collect();
    while kept.len() >= MIN_LANDMARKS_TO_CHECK {
        let mut worst: Option<(usize, f64)> = None;
        for &i in &kept {
            let mut e: Vec<f64> = kept
                .iter()
                .filter(|&&j| j != i)
                .filter_map(|&j| disagreement(i, j))
                .collect();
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
