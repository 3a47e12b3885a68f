//! Small dense 3x3 kernels shared by the registration (shear and ARAP rotations) and the
//! applications (rig refitting): the symmetric eigen-decomposition and the closest
//! rotation (polar decomposition). One home for both, so every caller agrees on the
//! conventions below.

use glam::{DMat3, DVec3};

/// Frobenius norm `||m||_F = sqrt(sum_ij m_ij^2)`.
pub fn frobenius(m: &DMat3) -> f64 {
    (m.x_axis.length_squared() + m.y_axis.length_squared() + m.z_axis.length_squared()).sqrt()
}

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations:
/// `m = Q diag(lambda) Q^T`. Returns eigenvalues in decreasing order and the matching
/// unit eigenvectors as the columns of `Q` (right-handed: `det Q = +1`).
#[allow(clippy::needless_range_loop)] // index-based Jacobi updates read like the formulas
pub fn sym_eigen3(m: DMat3) -> ([f64; 3], DMat3) {
    let mut a = m.to_cols_array_2d(); // a[col][row]; symmetric, so a[i][j] = a[j][i]
    let mut q = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..50 {
        let off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
        let scale = a[0][0] * a[0][0] + a[1][1] * a[1][1] + a[2][2] * a[2][2];
        if off <= 1e-30 * scale.max(1e-300) {
            break;
        }
        for (p, r) in [(0usize, 1usize), (0, 2), (1, 2)] {
            if a[p][r].abs() < 1e-300 {
                continue;
            }
            // Rotation in the (p, r) plane that zeroes a[p][r].
            let theta = (a[r][r] - a[p][p]) / (2.0 * a[p][r]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // a <- J^T a J with J = rotation (c, s) in plane (p, r).
            for k in 0..3 {
                let akp = a[k][p];
                let akr = a[k][r];
                a[k][p] = c * akp - s * akr;
                a[k][r] = s * akp + c * akr;
            }
            for k in 0..3 {
                let apk = a[p][k];
                let ark = a[r][k];
                a[p][k] = c * apk - s * ark;
                a[r][k] = s * apk + c * ark;
            }
            for row in &mut q {
                let qp = row[p];
                let qr = row[r];
                row[p] = c * qp - s * qr;
                row[r] = s * qp + c * qr;
            }
        }
    }
    // q[row][col] holds eigenvector `col` in its column.
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    let vals = idx.map(|i| a[i][i]);
    let col = |i: usize| DVec3::new(q[0][i], q[1][i], q[2][i]);
    let (e0, e1) = (col(idx[0]), col(idx[1]));
    let e2 = e0.cross(e1);
    (vals, DMat3::from_cols(e0, e1, e2))
}

/// The shortest rotation taking unit `a` onto unit `b` (a half turn about an axis
/// perpendicular to `a` when they are opposite).
pub fn rotation_between(a: DVec3, b: DVec3) -> DMat3 {
    let c = a.cross(b);
    let d = a.dot(b).clamp(-1.0, 1.0);
    if c.length() < 1e-9 {
        if d > 0.0 {
            return DMat3::IDENTITY;
        }
        let p = if a.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
        return DMat3::from_axis_angle(a.cross(p).normalize(), std::f64::consts::PI);
    }
    DMat3::from_axis_angle(c.normalize(), d.acos())
}

/// The rotation closest to `m` in the Frobenius norm, `argmin_{R in SO(3)} ||m - R||_F`:
/// the orthogonal polar factor `Q` of `m = Q S` (scaled Newton iteration
/// `X <- (g X + X^-T / g) / 2`, `g = sqrt(||X^-1|| / ||X||)`), corrected to
/// `Q (I - 2 v v^T)` when `det m < 0`, where `v` is the eigenvector of `S` with the
/// smallest eigenvalue. Singular or non-finite input gives the identity.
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
        // Eigenvalues come in decreasing order: the last column is the smallest.
        let (_, vecs) = sym_eigen3(s);
        let v = vecs.col(2);
        let householder = DMat3::IDENTITY - 2.0 * DMat3::from_cols(v * v.x, v * v.y, v * v.z);
        x *= householder;
    }
    x
}

/// Rotation factor `R` of the polar decomposition `m = R S` with `S` symmetric positive
/// definite: [`closest_rotation`] when `det m > 0`, `None` otherwise (a reflection or a
/// collapse has no rotation factor).
pub fn polar_rotation(m: DMat3) -> Option<DMat3> {
    let det = m.determinant();
    if det.is_nan() || det <= 1e-300 {
        return None;
    }
    Some(closest_rotation(m))
}

/// A similarity transform `x -> s R x + t` (`R` a rotation, `s > 0`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimilarityFit {
    pub rotation: DMat3,
    pub scale: f64,
    pub translation: DVec3,
}

impl SimilarityFit {
    pub const IDENTITY: Self = Self {
        rotation: DMat3::IDENTITY,
        scale: 1.0,
        translation: DVec3::ZERO,
    };

    pub fn apply(&self, x: DVec3) -> DVec3 {
        self.rotation * x * self.scale + self.translation
    }
}

/// Weighted least-squares similarity `argmin sum_i w_i |s R p_i + t - q_i|^2` (Umeyama
/// 1991): with the weighted centroids `p~`, `q~`, the cross-covariance
/// `H = sum_i w_i (q_i - q~)(p_i - p~)^T` gives `R = closest_rotation(H)` (a reflection is
/// corrected to the nearest rotation), `s = tr(R^T H) / sum_i w_i |p_i - p~|^2` and
/// `t = q~ - s R p~`. With `fixed_scale = Some(s)` the scale is not fitted. Degenerate input
/// (no weight, all `p` at one point) gives the translation of the centroids alone.
pub fn fit_similarity(
    p: &[DVec3],
    q: &[DVec3],
    w: &[f64],
    fixed_scale: Option<f64>,
) -> SimilarityFit {
    let sw: f64 = w.iter().sum();
    if p.is_empty() || p.len() != q.len() || p.len() != w.len() || sw <= 0.0 || !sw.is_finite() {
        return SimilarityFit::IDENTITY;
    }
    let pc = p.iter().zip(w).map(|(a, w)| *a * *w).sum::<DVec3>() / sw;
    let qc = q.iter().zip(w).map(|(a, w)| *a * *w).sum::<DVec3>() / sw;
    let mut h = DMat3::ZERO;
    let mut var = 0.0;
    for ((a, b), w) in p.iter().zip(q).zip(w) {
        let (a, b) = (*a - pc, *b - qc);
        h += DMat3::from_cols(b * (a.x * w), b * (a.y * w), b * (a.z * w));
        var += a.length_squared() * w;
    }
    if var <= 1e-300 {
        return SimilarityFit {
            translation: qc - pc,
            ..SimilarityFit::IDENTITY
        };
    }
    let rotation = closest_rotation(h);
    let rh = rotation.transpose() * h;
    let scale = fixed_scale
        .unwrap_or_else(|| (rh.x_axis.x + rh.y_axis.y + rh.z_axis.z) / var)
        .max(1e-9);
    SimilarityFit {
        rotation,
        scale,
        translation: qc - rotation * pc * scale,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    #[test]
    fn rotation_between_maps_a_onto_b_by_the_smallest_turn() {
        let a = DVec3::new(1.0, 2.0, -0.5).normalize();
        for b in [DVec3::new(-0.3, 0.1, 0.9).normalize(), a, -a, DVec3::Y] {
            let r = rotation_between(a, b);
            assert!((r * a - b).length() < 1e-12, "{b}");
            assert!((r.determinant() - 1.0).abs() < 1e-12);
            assert!((r * r.transpose() - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-12));
            // The turn angle is the angle between a and b: tr R = 1 + 2 cos(theta).
            let cos = (r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) / 2.0;
            assert!((cos - a.dot(b)).abs() < 1e-9, "{cos} vs {}", a.dot(b));
        }
    }

    fn rot(axis: DVec3, angle: f64) -> DMat3 {
        DMat3::from_axis_angle(axis.normalize(), angle)
    }

    #[test]
    fn eigen_reconstructs_symmetric_matrix() {
        let q = DMat3::from_quat(DQuat::from_euler(glam::EulerRot::XYZ, 0.3, -0.7, 1.1));
        let d = DMat3::from_diagonal(DVec3::new(0.5, 3.0, 1e-4));
        let m = q * d * q.transpose();
        let (vals, v) = sym_eigen3(m);
        assert!((vals[0] - 3.0).abs() < 1e-12 && (vals[1] - 0.5).abs() < 1e-12);
        assert!((vals[2] - 1e-4).abs() < 1e-12);
        let rec = v * DMat3::from_diagonal(DVec3::from(vals)) * v.transpose();
        assert!((rec - m).to_cols_array().iter().all(|x| x.abs() < 1e-12));
        assert!((v.determinant() - 1.0).abs() < 1e-12);
        // Negative eigenvalues sort last.
        let a = q * DMat3::from_diagonal(DVec3::new(3.0, -1.0, 0.25)) * q.transpose();
        let (l, v) = sym_eigen3(a);
        assert_eq!(l.map(|x| (x * 1e9).round() / 1e9), [3.0, 0.25, -1.0]);
        let back = v * DMat3::from_diagonal(DVec3::from(l)) * v.transpose();
        assert!(frobenius(&(back - a)) < 1e-10);
    }

    #[test]
    fn fit_similarity_recovers_a_known_transform() {
        let r = rot(DVec3::new(0.2, -1.0, 0.5), 2.1);
        let truth = SimilarityFit {
            rotation: r,
            scale: 0.37,
            translation: DVec3::new(1.0, -2.0, 0.5),
        };
        let p: Vec<DVec3> = (0..20)
            .map(|i| {
                let x = i as f64;
                DVec3::new((x * 0.7).sin(), (x * 1.3).cos(), x * 0.05)
            })
            .collect();
        let mut q: Vec<DVec3> = p.iter().map(|x| truth.apply(*x)).collect();
        let mut w = vec![1.0; p.len()];
        // An outlier with no weight changes nothing.
        q[3] += DVec3::splat(10.0);
        w[3] = 0.0;
        let fit = fit_similarity(&p, &q, &w, None);
        assert!(frobenius(&(fit.rotation - r)) < 1e-9);
        assert!((fit.scale - 0.37).abs() < 1e-9);
        assert!((fit.translation - truth.translation).length() < 1e-9);
        // A fixed scale is kept, the rotation still found.
        let fixed = fit_similarity(&p, &q, &w, Some(0.37));
        assert!(frobenius(&(fixed.rotation - r)) < 1e-9);
        // Reflected data gives a proper rotation, not a mirror.
        let mirrored: Vec<DVec3> = p.iter().map(|x| DVec3::new(-x.x, x.y, x.z)).collect();
        let m = fit_similarity(&p, &mirrored, &vec![1.0; p.len()], None);
        assert!((m.rotation.determinant() - 1.0).abs() < 1e-9);
        // No weight: identity.
        assert_eq!(
            fit_similarity(&p, &q, &vec![0.0; p.len()], None),
            SimilarityFit::IDENTITY
        );
    }

    #[test]
    fn closest_rotation_recovers_rotation_of_stretch() {
        let r = rot(DVec3::new(1.0, 2.0, -0.5), 0.9);
        let q = rot(DVec3::new(-0.3, 0.1, 1.0), 0.4);
        let s = q * DMat3::from_diagonal(DVec3::new(2.0, 0.5, 1.3)) * q.transpose();
        assert!(frobenius(&(closest_rotation(r * s) - r)) < 1e-10);
        let got = polar_rotation(r * s).expect("positive determinant");
        assert!(frobenius(&(got - r)) < 1e-10);
        assert!(polar_rotation(DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0))).is_none());
        assert_eq!(closest_rotation(DMat3::ZERO), DMat3::IDENTITY);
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
}
