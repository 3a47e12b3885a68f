//! Correspondence accuracy: geodesic error normalised by the square root of the target's
//! area (the paper's metric, reported x100).
//!
//! For source vertex `i` with predicted target surface point `p_i` (face + barycentrics)
//! and ground-truth target vertex `g_i`, the error is the edge-graph geodesic distance
//!
//! ```text
//! e_i = min_{c in corners(face(p_i))} ( d_G(g_i, c) + |v_c - p_i| ) / sqrt(A_target)
//! ```
//!
//! (Dijkstra on the target's edge graph from `g_i`, an upper bound of the surface geodesic
//! that converges to it under refinement). Vertices on a component unreachable from `g_i`
//! get the largest finite distance from `g_i` (a penalty of about the shape's diameter).
//! Dijkstra runs once per distinct ground-truth vertex, in parallel, stopping as soon as all
//! corners it needs are settled.

use std::collections::HashMap;

use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;
use stablescore_mesh::geodesic::EdgeGraph;

use crate::correspond::{SurfacePoint, eval_point};
use crate::error::{RegisterError, Result};

/// Summary statistics of normalised errors, all **x100**.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalSummary {
    pub n: usize,
    /// Mean geodesic error x100 (the paper's number).
    pub mean: f64,
    pub median: f64,
    pub max: f64,
    /// Fraction of vertices with error x100 < 5, i.e. within 5% of sqrt(target area).
    pub pck5: f64,
    /// Fraction of vertices with error x100 < 10.
    pub pck10: f64,
}

/// Normalised geodesic error per source vertex (not x100).
pub fn geodesic_errors(
    target_v: &[DVec3],
    target_f: &[[u32; 3]],
    pred: &[SurfacePoint],
    gt: &[u32],
) -> Result<Vec<f64>> {
    if pred.len() != gt.len() {
        return Err(RegisterError::BadFile {
            path: "prediction / ground truth".into(),
            msg: format!(
                "{} predicted points but {} ground-truth vertices",
                pred.len(),
                gt.len()
            ),
        });
    }
    let area: f64 = stablescore_mesh::ops::face_areas(target_v, target_f)
        .iter()
        .sum();
    if area.is_nan() || area <= 0.0 {
        return Err(RegisterError::bad_mesh("target", "zero surface area"));
    }
    if let Some(p) = pred.iter().find(|p| p.0 as usize >= target_f.len()) {
        return Err(RegisterError::BadFile {
            path: "prediction".into(),
            msg: format!(
                "face {} out of range ({} target faces)",
                p.0,
                target_f.len()
            ),
        });
    }
    if let Some(&g) = gt.iter().find(|&&g| g as usize >= target_v.len()) {
        return Err(RegisterError::BadFile {
            path: "ground truth".into(),
            msg: format!(
                "vertex {g} out of range ({} target vertices)",
                target_v.len()
            ),
        });
    }
    let graph = EdgeGraph::new(target_v, target_f)
        .map_err(|e| RegisterError::bad_mesh("target", e.kind.to_string()))?;
    let mut groups: HashMap<u32, Vec<usize>> = HashMap::new();
    for (i, &g) in gt.iter().enumerate() {
        groups.entry(g).or_default().push(i);
    }
    let groups: Vec<(u32, Vec<usize>)> = groups.into_iter().collect();
    let per_group: Vec<Vec<(usize, f64)>> = groups
        .par_iter()
        .map(|(g, members)| {
            let mut corners: Vec<usize> = members
                .iter()
                .flat_map(|&i| target_f[pred[i].0 as usize].map(|c| c as usize))
                .collect();
            corners.sort_unstable();
            corners.dedup();
            let d = graph.distances_to(*g as usize, &corners);
            let dist_of = |c: usize| d[corners.binary_search(&c).expect("corner listed")];
            let mut penalty: Option<f64> = None;
            members
                .iter()
                .map(|&i| {
                    let p = eval_point(target_v, target_f, &pred[i]);
                    let face = target_f[pred[i].0 as usize];
                    let mut e = face
                        .iter()
                        .map(|&c| dist_of(c as usize) + (target_v[c as usize] - p).length())
                        .fold(f64::INFINITY, f64::min);
                    if face.contains(g) {
                        e = e.min((target_v[*g as usize] - p).length());
                    }
                    if !e.is_finite() {
                        e = *penalty.get_or_insert_with(|| {
                            graph
                                .dijkstra(*g as usize)
                                .into_iter()
                                .filter(|x| x.is_finite())
                                .fold(0.0, f64::max)
                        });
                    }
                    (i, e / area.sqrt())
                })
                .collect()
        })
        .collect();
    let mut out = vec![0.0; gt.len()];
    for (i, e) in per_group.into_iter().flatten() {
        out[i] = e;
    }
    Ok(out)
}

/// Mean, median, max and PCK of normalised errors (inputs not x100; outputs x100).
pub fn summarize(errors: &[f64]) -> EvalSummary {
    let n = errors.len();
    if n == 0 {
        return EvalSummary {
            n,
            mean: 0.0,
            median: 0.0,
            max: 0.0,
            pck5: 0.0,
            pck10: 0.0,
        };
    }
    let mut s: Vec<f64> = errors.iter().map(|e| 100.0 * e).collect();
    s.sort_by(f64::total_cmp);
    let median = if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    };
    EvalSummary {
        n,
        mean: s.iter().sum::<f64>() / n as f64,
        median,
        max: s[n - 1],
        pck5: s.iter().filter(|&&e| e < 5.0).count() as f64 / n as f64,
        pck10: s.iter().filter(|&&e| e < 10.0).count() as f64 / n as f64,
    }
}

/// Share of the registered mesh's area whose faces point against the target: a face counts
/// when its unit normal and the normal of the target face closest to its centroid have a
/// negative dot product (folds, creases and inside-out patches an artist would see).
/// Degenerate faces do not count. Both meshes in the same frame.
pub fn opposed_face_fraction(
    registered_v: &[DVec3],
    registered_f: &[[u32; 3]],
    target_v: &[DVec3],
    target_f: &[[u32; 3]],
) -> Result<f64> {
    let bvh = stablescore_mesh::bvh::Bvh::new(target_v, target_f)
        .map_err(|e| RegisterError::bad_mesh("target", e.kind.to_string()))?;
    let target_n = stablescore_mesh::ops::face_normals(target_v, target_f);
    let (opposed, total) = registered_f
        .par_iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| registered_v[i as usize]);
            let cross = (b - a).cross(c - a);
            let area = 0.5 * cross.length();
            if area <= 0.0 || !area.is_finite() {
                return (0.0, 0.0);
            }
            let hit = bvh.closest_point((a + b + c) / 3.0);
            let d = cross.normalize().dot(target_n[hit.face as usize]);
            (if d < 0.0 { area } else { 0.0 }, area)
        })
        .reduce(|| (0.0, 0.0), |x, y| (x.0 + y.0, x.1 + y.1));
    Ok(if total > 0.0 { opposed / total } else { 0.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_prediction_has_zero_error() {
        let (v, f) = crate::shapes::icosphere(2);
        // Predict each vertex at a corner of a face containing it.
        let pred = crate::shapes::identity_corner_map(v.len(), &f);
        let gt: Vec<u32> = (0..v.len() as u32).collect();
        let e = geodesic_errors(&v, &f, &pred, &gt).unwrap();
        assert!(e.iter().all(|&x| x < 1e-12));
        let s = summarize(&e);
        assert_eq!((s.pck5, s.pck10), (1.0, 1.0));
    }

    #[test]
    fn antipodal_prediction_on_sphere_is_half_circumference() {
        let (v, f) = crate::shapes::icosphere(4);
        // Vertex 0 and its antipode; predict the antipode for vertex 0.
        let anti = (0..v.len())
            .min_by(|&a, &b| (v[a] + v[0]).length().total_cmp(&(v[b] + v[0]).length()))
            .unwrap();
        let face = f.iter().position(|t| t.contains(&(anti as u32))).unwrap();
        let k = f[face].iter().position(|&c| c as usize == anti).unwrap();
        let mut b = [0.0; 3];
        b[k] = 1.0;
        let e = geodesic_errors(&v, &f, &[(face as u32, b)], &[0]).unwrap()[0];
        let area: f64 = stablescore_mesh::ops::face_areas(&v, &f).iter().sum();
        let exact = std::f64::consts::PI / area.sqrt();
        // Edge-graph paths overestimate the great circle by a few percent.
        assert!(e > exact * 0.999 && e < exact * 1.08, "{e} vs {exact}");
    }

    #[test]
    fn summary_statistics() {
        let s = summarize(&[0.01, 0.02, 0.04, 0.2]);
        assert!((s.mean - 6.75).abs() < 1e-12);
        assert!((s.median - 3.0).abs() < 1e-12);
        assert_eq!(s.pck5, 0.75);
        assert_eq!(s.pck10, 0.75);
        assert_eq!(s.max, 20.0);
    }

    #[test]
    fn mismatched_lengths_are_an_error() {
        let (v, f) = crate::shapes::icosphere(1);
        assert!(geodesic_errors(&v, &f, &[(0, [1.0, 0.0, 0.0])], &[0, 1]).is_err());
        assert!(geodesic_errors(&v, &f, &[(9999, [1.0, 0.0, 0.0])], &[0]).is_err());
    }

    #[test]
    fn opposed_faces_zero_on_itself_all_when_inside_out() {
        let (v, f) = crate::shapes::icosphere(2);
        assert_eq!(opposed_face_fraction(&v, &f, &v, &f).unwrap(), 0.0);
        let flipped: Vec<[u32; 3]> = f.iter().map(|t| [t[0], t[2], t[1]]).collect();
        let all = opposed_face_fraction(&v, &flipped, &v, &f).unwrap();
        assert!((all - 1.0).abs() < 1e-12, "{all}");
        // Half the faces flipped (by area, on a regular sphere roughly half).
        let half: Vec<[u32; 3]> = f
            .iter()
            .enumerate()
            .map(|(i, t)| if i % 2 == 0 { [t[0], t[2], t[1]] } else { *t })
            .collect();
        let h = opposed_face_fraction(&v, &half, &v, &f).unwrap();
        assert!((h - 0.5).abs() < 0.05, "{h}");
    }
}
