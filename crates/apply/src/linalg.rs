//! Small dense 3x3 helpers: symmetric eigen-decomposition and polar decomposition.

use glam::{DMat3, DVec3};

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

/// Rotation factor `R` of the polar decomposition `m = R S` (`S` symmetric positive
/// definite), by the Newton iteration `R <- (R + R^{-T}) / 2` from `R = m`.
/// `None` when `det m <= 0` (a reflection or a collapse has no rotation factor).
pub fn polar_rotation(m: DMat3) -> Option<DMat3> {
    let det = m.determinant();
    if det.is_nan() || det <= 1e-300 {
        return None;
    }
    let mut r = m;
    for _ in 0..100 {
        let next = (r + r.inverse().transpose()) * 0.5;
        let diff = (next - r)
            .to_cols_array()
            .iter()
            .map(|x| x.abs())
            .fold(0.0, f64::max);
        r = next;
        if diff < 1e-15 {
            break;
        }
    }
    Some(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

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
    }

    #[test]
    fn polar_recovers_rotation_of_stretch() {
        let r = DMat3::from_quat(DQuat::from_axis_angle(
            DVec3::new(1.0, 2.0, 3.0).normalize(),
            0.9,
        ));
        let s = DMat3::from_cols_array(&[2.0, 0.3, 0.0, 0.3, 1.0, 0.1, 0.0, 0.1, 0.5]);
        let got = polar_rotation(r * s).expect("positive determinant");
        assert!((got - r).to_cols_array().iter().all(|x| x.abs() < 1e-10));
        assert!(polar_rotation(DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0))).is_none());
    }
}
