//! Triangle-quality statistics of generated meshes: non-finite vertices, degenerate and
//! sliver faces, faces flipped by skinning, and the shape-quality distribution.
//!
//! Shape quality of a triangle with area `A` and edge lengths `a, b, c`:
//! `q = 4 sqrt(3) A / (a^2 + b^2 + c^2)`, 1 for an equilateral triangle, 0 when degenerate.
//!
//! Flipped faces: under a deformation whose local linear part at a face is `M`, a face that
//! deforms without folding has normal `n ~ cof(M) n_rest = det(M) M^{-T} n_rest`; the face is
//! flipped when `n . cof(M) n_rest <= 0`. For linear blend skinning `M` is the mean of the
//! blended matrices `sum_b w_vb R_b` of the face's corners.
//!
//! Self-intersecting faces: faces that cross a face they share no vertex with (one of the six
//! edges of the two triangles passes through the other triangle's interior), found through a
//! uniform grid of cell size twice the mean edge length.

use glam::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

/// Summary of one mesh.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct QualityReport {
    pub n_vertices: usize,
    pub n_faces: usize,
    /// Vertices with a NaN or infinite coordinate.
    pub non_finite_vertices: usize,
    /// Faces with area below `1e-12 * diag^2` (or a repeated index).
    pub degenerate_faces: usize,
    /// Faces with a smallest angle below 1 degree.
    pub sliver_faces: usize,
    /// Faces whose orientation was reversed by the deformation (0 when no reference given).
    pub flipped_faces: usize,
    /// Faces crossing another face they share no vertex with ([`self_intersecting_faces`]).
    #[serde(default)]
    pub self_intersecting_faces: usize,
    pub min_quality: f32,
    pub mean_quality: f32,
    /// Smallest angle over all faces, degrees.
    pub min_angle_deg: f32,
}

impl QualityReport {
    /// No NaN, no degenerate and no flipped faces.
    pub fn is_clean(&self) -> bool {
        self.non_finite_vertices == 0 && self.degenerate_faces == 0 && self.flipped_faces == 0
    }
}

/// `q = 4 sqrt(3) A / (a^2 + b^2 + c^2)` of a triangle.
pub fn triangle_quality(a: Vec3, b: Vec3, c: Vec3) -> f32 {
    let area2 = (b - a).cross(c - a).length();
    let s = (b - a).length_squared() + (c - b).length_squared() + (a - c).length_squared();
    if s <= 0.0 {
        return 0.0;
    }
    // 4 sqrt(3) A = 2 sqrt(3) |cross|.
    2.0 * 3f32.sqrt() * area2 / s
}

/// Smallest interior angle of a triangle, radians.
pub fn min_angle(a: Vec3, b: Vec3, c: Vec3) -> f32 {
    let ang = |p: Vec3, q: Vec3, r: Vec3| (q - p).angle_between(r - p);
    let x = ang(a, b, c).min(ang(b, c, a)).min(ang(c, a, b));
    if x.is_finite() { x } else { 0.0 }
}

/// Whether segment `p q` passes through the interior of triangle `a b c` (Moller-Trumbore,
/// both ends strictly outside the plane's touching tolerance).
fn segment_crosses_triangle(p: Vec3, q: Vec3, [a, b, c]: [Vec3; 3]) -> bool {
    let d = q - p;
    let (e1, e2) = (b - a, c - a);
    let h = d.cross(e2);
    let det = e1.dot(h);
    let scale = e1.length() * e2.length() * d.length();
    if det.abs() <= 1e-7 * scale {
        return false;
    }
    let inv = 1.0 / det;
    let s = p - a;
    let u = inv * s.dot(h);
    let qv = s.cross(e1);
    let w = inv * d.dot(qv);
    let t = inv * e2.dot(qv);
    const EPS: f32 = 1e-5;
    u > EPS && w > EPS && u + w < 1.0 - EPS && t > EPS && t < 1.0 - EPS
}

/// Whether two triangles with no shared vertex cross: an edge of one passes through the other.
pub fn triangles_cross(x: [Vec3; 3], y: [Vec3; 3]) -> bool {
    (0..3).any(|i| {
        segment_crosses_triangle(x[i], x[(i + 1) % 3], y)
            || segment_crosses_triangle(y[i], y[(i + 1) % 3], x)
    })
}

/// Number of faces of `(v, f)` that cross a face they share no vertex with. Pairs are found
/// through a uniform grid (cell = twice the mean edge length); each pair is tested once, in the
/// cell holding the low corner of the overlap of their bounding boxes.
pub fn self_intersecting_faces(v: &[Vec3], f: &[[u32; 3]]) -> usize {
    use std::collections::HashMap;
    if f.is_empty() || v.iter().any(|p| !p.is_finite()) {
        return 0;
    }
    let tri = |k: usize| f[k].map(|i| v[i as usize]);
    let boxes: Vec<(Vec3, Vec3)> = (0..f.len())
        .map(|k| {
            let [a, b, c] = tri(k);
            (a.min(b).min(c), a.max(b).max(c))
        })
        .collect();
    let mean_edge = f
        .iter()
        .map(|t| (v[t[0] as usize] - v[t[1] as usize]).length() as f64)
        .sum::<f64>()
        / f.len() as f64;
    let h = (2.0 * mean_edge).max(1e-9) as f32;
    let cell = |p: Vec3| (p / h).floor().as_ivec3();
    let mut grid: HashMap<glam::IVec3, Vec<u32>> = HashMap::new();
    for (k, (lo, hi)) in boxes.iter().enumerate() {
        let (l, u) = (cell(*lo), cell(*hi));
        // A face spanning a huge box (a sliver across the body) is listed in every cell it
        // covers; cap the span so one bad face cannot blow up the grid.
        if (u - l).max_element() > 64 {
            continue;
        }
        for x in l.x..=u.x {
            for y in l.y..=u.y {
                for z in l.z..=u.z {
                    grid.entry(glam::IVec3::new(x, y, z))
                        .or_default()
                        .push(k as u32);
                }
            }
        }
    }
    let mut hit = vec![false; f.len()];
    for (key, faces) in &grid {
        for (i, &a) in faces.iter().enumerate() {
            for &b in &faces[i + 1..] {
                let (a, b) = (a as usize, b as usize);
                let (la, ua) = boxes[a];
                let (lb, ub) = boxes[b];
                let (lo, hi) = (la.max(lb), ua.min(ub));
                if lo.cmpgt(hi).any() || cell(lo) != *key {
                    continue;
                }
                if f[a].iter().any(|i| f[b].contains(i)) {
                    continue;
                }
                if triangles_cross(tri(a), tri(b)) {
                    hit[a] = true;
                    hit[b] = true;
                }
            }
        }
    }
    hit.iter().filter(|&&x| x).count()
}

/// Per-face expected normals `cof(M_f) n_rest_f` for per-vertex linear parts `m`.
pub fn expected_normals(rest: &[Vec3], f: &[[u32; 3]], m: &[Mat3]) -> Vec<Vec3> {
    f.iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| i as usize);
            let n = (rest[b] - rest[a]).cross(rest[c] - rest[a]);
            let mf = (m[a] + m[b] + m[c]) * (1.0 / 3.0);
            // cof(M) = det(M) M^{-T}; use the adjugate form to avoid dividing by det.
            let cof = Mat3::from_cols(
                mf.y_axis.cross(mf.z_axis),
                mf.z_axis.cross(mf.x_axis),
                mf.x_axis.cross(mf.y_axis),
            );
            cof * n
        })
        .collect()
}

/// Quality statistics of `(v, f)`; `expected` (one normal per face, e.g. from
/// [`expected_normals`]) enables the flipped-face count.
pub fn quality_report(v: &[Vec3], f: &[[u32; 3]], expected: Option<&[Vec3]>) -> QualityReport {
    let non_finite_vertices = v.iter().filter(|p| !p.is_finite()).count();
    let (lo, hi) = v.iter().filter(|p| p.is_finite()).fold(
        (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
        |(l, h), p| (l.min(*p), h.max(*p)),
    );
    let diag2 = if lo.x <= hi.x {
        (hi - lo).length_squared()
    } else {
        0.0
    };
    let mut r = QualityReport {
        n_vertices: v.len(),
        n_faces: f.len(),
        non_finite_vertices,
        min_quality: 1.0,
        min_angle_deg: 180.0,
        ..Default::default()
    };
    let mut sum_q = 0.0f64;
    for (k, t) in f.iter().enumerate() {
        let [a, b, c] = t.map(|i| v[i as usize]);
        let n = (b - a).cross(c - a);
        let area = 0.5 * n.length();
        let repeated = t[0] == t[1] || t[1] == t[2] || t[0] == t[2];
        // NaN areas count as degenerate.
        if repeated || area.is_nan() || area <= 1e-12 * diag2 {
            r.degenerate_faces += 1;
        }
        let q = triangle_quality(a, b, c);
        let ang = min_angle(a, b, c).to_degrees();
        if ang < 1.0 {
            r.sliver_faces += 1;
        }
        r.min_quality = r.min_quality.min(q);
        r.min_angle_deg = r.min_angle_deg.min(ang);
        sum_q += q as f64;
        if let Some(e) = expected
            && (n.dot(e[k]).is_nan() || n.dot(e[k]) <= 0.0)
        {
            r.flipped_faces += 1;
        }
    }
    r.mean_quality = if f.is_empty() {
        0.0
    } else {
        (sum_q / f.len() as f64) as f32
    };
    r.self_intersecting_faces = self_intersecting_faces(v, f);
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quality_of_known_triangles() {
        let h = 3f32.sqrt() / 2.0;
        let q = triangle_quality(Vec3::ZERO, Vec3::X, Vec3::new(0.5, h, 0.0));
        assert!((q - 1.0).abs() < 1e-5, "{q}");
        // Right isoceles: A = 1/2, sum of squares = 4: q = 2 sqrt(3) / 4.
        let q = triangle_quality(Vec3::ZERO, Vec3::X, Vec3::Y);
        assert!((q - 3f32.sqrt() / 2.0).abs() < 1e-5);
        assert_eq!(triangle_quality(Vec3::ZERO, Vec3::X, 2.0 * Vec3::X), 0.0);
        let a = min_angle(Vec3::ZERO, Vec3::X, Vec3::Y);
        assert!((a - std::f32::consts::FRAC_PI_4).abs() < 1e-5);
    }

    #[test]
    fn flipped_faces_are_detected() {
        let v = vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)];
        let f = vec![[0, 1, 2], [1, 3, 2]];
        let id = vec![Mat3::IDENTITY; 4];
        let e = expected_normals(&v, &f, &id);
        let r = quality_report(&v, &f, Some(&e));
        assert_eq!(r.flipped_faces, 0);
        assert!(r.is_clean());
        // Fold vertex 3 over the shared edge: face 1 flips.
        let mut w = v.clone();
        w[3] = Vec3::new(0.2, 0.2, 0.0);
        let r = quality_report(&w, &f, Some(&e));
        assert_eq!(r.flipped_faces, 1);
        // A rotation of everything flips nothing when M is that rotation.
        let rot = Mat3::from_rotation_y(2.0);
        let w: Vec<Vec3> = v.iter().map(|p| rot * *p).collect();
        let e = expected_normals(&v, &f, &[rot; 4]);
        assert_eq!(quality_report(&w, &f, Some(&e)).flipped_faces, 0);
        // A mirror (det < 0) flips orientation consistently: expected normals follow it.
        let mirror = Mat3::from_diagonal(Vec3::new(-1.0, 1.0, 1.0));
        let w: Vec<Vec3> = v.iter().map(|p| mirror * *p).collect();
        let e = expected_normals(&v, &f, &[mirror; 4]);
        assert_eq!(quality_report(&w, &f, Some(&e)).flipped_faces, 0);
    }

    #[test]
    fn crossing_triangles_are_counted() {
        // Two unit triangles in perpendicular planes, one poking through the other.
        let v = vec![
            Vec3::new(-1.0, -1.0, 0.0),
            Vec3::new(1.0, -1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, -0.5),
            Vec3::new(0.0, 0.0, 0.5),
            Vec3::new(0.0, 2.0, 0.0),
        ];
        let f = vec![[0, 1, 2], [3, 4, 5]];
        assert_eq!(self_intersecting_faces(&v, &f), 2);
        assert!(triangles_cross([v[0], v[1], v[2]], [v[3], v[4], v[5]]));
        // Moved above the first triangle's plane: the second no longer crosses it.
        let w: Vec<Vec3> = v
            .iter()
            .enumerate()
            .map(|(i, p)| if i >= 3 { *p + Vec3::Z } else { *p })
            .collect();
        assert_eq!(self_intersecting_faces(&w, &f), 0);
        // Neighbours sharing a vertex are not counted, even when folded onto each other.
        let g = vec![[0, 1, 2], [0, 4, 5]];
        assert_eq!(self_intersecting_faces(&v, &g), 0);
        // A closed convex mesh (octahedron) has none; two of them overlapping do (their
        // surfaces meet along a closed curve), two apart do not.
        let o = [Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
        let of: Vec<[u32; 3]> = vec![
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ];
        assert_eq!(self_intersecting_faces(&o, &of), 0);
        let pair = |shift: Vec3| {
            let v: Vec<Vec3> = o
                .iter()
                .copied()
                .chain(o.iter().map(|p| *p + shift))
                .collect();
            let f: Vec<[u32; 3]> = of
                .iter()
                .copied()
                .chain(of.iter().map(|t| t.map(|i| i + 6)))
                .collect();
            (v, f)
        };
        let (v2, f2) = pair(Vec3::new(0.7, 0.2, 0.1));
        let n = self_intersecting_faces(&v2, &f2);
        assert!((4..=16).contains(&n), "{n}");
        assert_eq!(quality_report(&v2, &f2, None).self_intersecting_faces, n);
        let (v3, f3) = pair(Vec3::new(3.0, 0.0, 0.0));
        assert_eq!(self_intersecting_faces(&v3, &f3), 0);
    }

    #[test]
    fn nan_and_degenerate_counted() {
        let v = vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(f32::NAN, 0.0, 0.0)];
        let f = vec![[0, 1, 2], [0, 1, 1]];
        let r = quality_report(&v, &f, None);
        assert_eq!(r.non_finite_vertices, 1);
        assert_eq!(r.degenerate_faces, 1);
        assert!(!r.is_clean());
    }
}
