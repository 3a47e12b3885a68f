//! Normalisation frames and the 3x3 closest-rotation (polar decomposition) used by the
//! shear term.

use glam::{DMat3, DVec3};
use serde::Serialize;

/// `p -> (p - center) / scale`: maps a mesh to its unit frame (area-weighted centroid at
/// the origin, total area 1). Registration runs with both meshes in their unit frames,
/// which is the rough initial alignment (centroid and scale only).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Similarity {
    pub center: [f64; 3],
    pub scale: f64,
}

impl Similarity {
    /// Unit frame of the surface `(v, f)`: `center = sum_f |t_f| c_f / A`, `scale = sqrt(A)`.
    /// Falls back to the vertex mean and scale 1 for a zero-area input.
    pub fn unit_frame(v: &[DVec3], f: &[[u32; 3]]) -> Self {
        let mut area = 0.0;
        let mut c = DVec3::ZERO;
        for t in f {
            let [a, b, d] = t.map(|i| v[i as usize]);
            let w = 0.5 * (b - a).cross(d - a).length();
            area += w;
            c += w * (a + b + d) / 3.0;
        }
        if area > 0.0 && area.is_finite() {
            Self {
                center: (c / area).to_array(),
                scale: area.sqrt(),
            }
        } else {
            let mean = v.iter().copied().sum::<DVec3>() / v.len().max(1) as f64;
            Self {
                center: mean.to_array(),
                scale: 1.0,
            }
        }
    }

    pub fn center(&self) -> DVec3 {
        DVec3::from_array(self.center)
    }

    /// World -> unit frame.
    pub fn to_unit(&self, p: DVec3) -> DVec3 {
        (p - self.center()) / self.scale
    }

    /// Unit frame -> world.
    pub fn from_unit(&self, p: DVec3) -> DVec3 {
        p * self.scale + self.center()
    }
}

fn frobenius(m: &DMat3) -> f64 {
    (m.x_axis.length_squared() + m.y_axis.length_squared() + m.z_axis.length_squared()).sqrt()
}

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations:
/// returns `(eigenvalues, eigenvectors as columns)`, unsorted.
pub fn symmetric_eigen(m: DMat3) -> (DVec3, DMat3) {
    let mut a = m.to_cols_array_2d(); // a[col][row]; symmetric so a[i][j] = A_ij
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..50 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        let diag = a[0][0].powi(2) + a[1][1].powi(2) + a[2][2].powi(2);
        if off <= 1e-30 * diag.max(1e-300) {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A' = J^T A J with J the rotation in the (p, q) plane.
            for col in a.iter_mut() {
                let (x, y) = (col[p], col[q]);
                col[p] = c * x - s * y;
                col[q] = s * x + c * y;
            }
            let (ap, aq) = (a[p], a[q]);
            a[p] = std::array::from_fn(|k| c * ap[k] - s * aq[k]);
            a[q] = std::array::from_fn(|k| s * ap[k] + c * aq[k]);
            for row in &mut v {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    // v[row][col] holds eigenvector `col` in component `row`.
    let vecs = DMat3::from_cols(
        DVec3::new(v[0][0], v[1][0], v[2][0]),
        DVec3::new(v[0][1], v[1][1], v[2][1]),
        DVec3::new(v[0][2], v[1][2], v[2][2]),
    );
    (DVec3::new(a[0][0], a[1][1], a[2][2]), vecs)
}

/// The rotation closest to `m` in the Frobenius norm, `argmin_{R in SO(3)} ||m - R||_F`:
/// the orthogonal polar factor `Q` of `m = Q S` (scaled Newton iteration
/// `X <- (g X + X^-T / g) / 2`), corrected to `Q (I - 2 v v^T)` when `det m < 0`, where `v`
/// is the eigenvector of `S` with the smallest eigenvalue. Singular or non-finite input
/// gives the identity.
pub fn closest_rotation(m: DMat3) -> DMat3 {
    let det = m.determinant();
    if !det.is_finite() || det.abs() < 1e-12 * frobenius(&m).powi(3).max(1e-300) {
        return DMat3::IDENTITY;
    }
    let mut x = m;
    for _ in 0..30 {
        let inv = x.inverse();
        let g = (frobenius(&inv) / frobenius(&x)).sqrt();
        let next = (x * g + inv.transpose() / g) * 0.5;
        let delta = frobenius(&(next - x));
        x = next;
        if delta < 1e-13 {
            break;
        }
    }
    if x.determinant() < 0.0 {
        let s = x.transpose() * m;
        let s = (s + s.transpose()) * 0.5;
        let (vals, vecs) = symmetric_eigen(s);
        let k = if vals.x <= vals.y && vals.x <= vals.z {
            0
        } else if vals.y <= vals.z {
            1
        } else {
            2
        };
        let v = vecs.col(k);
        let householder = DMat3::IDENTITY - 2.0 * DMat3::from_cols(v * v.x, v * v.y, v * v.z);
        x *= householder;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot(axis: DVec3, angle: f64) -> DMat3 {
        DMat3::from_axis_angle(axis.normalize(), angle)
    }

    #[test]
    fn polar_recovers_rotation_of_stretch() {
        let r = rot(DVec3::new(1.0, 2.0, -0.5), 0.9);
        let q = rot(DVec3::new(-0.3, 0.1, 1.0), 0.4);
        let s = q * DMat3::from_diagonal(DVec3::new(2.0, 0.5, 1.3)) * q.transpose();
        let got = closest_rotation(r * s);
        assert!(frobenius(&(got - r)) < 1e-10);
    }

    #[test]
    fn reflection_input_gives_best_rotation() {
        let m =
            DMat3::from_diagonal(DVec3::new(1.0, 2.0, -0.5)) * rot(DVec3::new(0.2, 1.0, 0.3), 0.7);
        assert!(m.determinant() < 0.0);
        let r = closest_rotation(m);
        assert!((r.determinant() - 1.0).abs() < 1e-10);
        assert!(frobenius(&(r.transpose() * r - DMat3::IDENTITY)) < 1e-10);
        let best = frobenius(&(m - r));
        // No rotation from a dense sample does better.
        for i in 0..2000 {
            let a = DVec3::new(
                (i as f64 * 0.37).sin(),
                (i as f64 * 0.71).cos(),
                (i as f64 * 1.13).sin(),
            );
            let cand = rot(a, (i as f64 * 0.013) % std::f64::consts::PI);
            assert!(frobenius(&(m - cand)) >= best - 1e-9);
        }
    }

    #[test]
    fn jacobi_eigen_reconstructs() {
        let q = rot(DVec3::new(1.0, -1.0, 0.5), 1.1);
        let a = q * DMat3::from_diagonal(DVec3::new(3.0, -1.0, 0.25)) * q.transpose();
        let (l, v) = symmetric_eigen(a);
        let back = v * DMat3::from_diagonal(l) * v.transpose();
        assert!(frobenius(&(back - a)) < 1e-10);
    }

    #[test]
    fn unit_frame_of_scaled_sphere() {
        let (v, f) = crate::shapes::icosphere(3);
        let v2: Vec<DVec3> = v
            .iter()
            .map(|p| *p * 3.0 + DVec3::new(1.0, 2.0, 3.0))
            .collect();
        let a = Similarity::unit_frame(&v, &f);
        let b = Similarity::unit_frame(&v2, &f);
        assert!((b.scale / a.scale - 3.0).abs() < 1e-12);
        assert!((b.center() - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-9);
        let p = DVec3::new(0.3, -0.2, 5.0);
        assert!((b.from_unit(b.to_unit(p)) - p).length() < 1e-12);
    }
}
