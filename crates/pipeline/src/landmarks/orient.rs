//! The turn between the meshes that the landmarks show: the rotation of the least-squares
//! similarity (Umeyama) that carries the source landmarks onto the target ones, in the
//! meshes' unit frames. The orientation stage takes it when there is no 2D model, and
//! uses it to overrule the search when the two disagree (a body taken front to back).

use glam::{DMat3, DVec3};
use stablescore_mesh::linalg::{fit_similarity, sym_eigen3};

use crate::orientation::{OrientationChoice, angle_deg, rows};

/// Fewer landmarks, or landmarks closer to a line than this (the second principal
/// spread over the first), fix no rotation.
const MIN_LANDMARKS: usize = 3;
const MIN_SPREAD_RATIO: f64 = 1e-3;

/// What the landmarks say about the turn.
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkTurn {
    /// Turns the source (unit frame) to face like the target, as the orientation search's
    /// rotations do.
    pub rotation: DMat3,
    /// Its angle from the identity, degrees.
    pub angle_deg: f64,
    /// Root mean square distance of the fitted source landmarks from the target ones, over
    /// the RMS spread of the target landmarks (0: a rigid copy; near 1: no fit).
    pub residual: f64,
    /// Landmarks the fit used (weight 1: not found wrong).
    pub used: usize,
}

/// The turn from the landmark pairs `source[i] -> target[i]` (both in their mesh's unit
/// frame) with `weights` (only those `>= 1`, the ones the check kept, are used); `None`
/// with fewer than three such landmarks or with landmarks on a line.
pub fn landmark_turn(source: &[DVec3], target: &[DVec3], weights: &[f64]) -> Option<LandmarkTurn> {
    let (p, q): (Vec<DVec3>, Vec<DVec3>) = source
        .iter()
        .zip(target)
        .zip(weights)
        .filter(|(_, w)| **w >= 1.0)
        .map(|((a, b), _)| (*a, *b))
        .unzip();
    if p.len() < MIN_LANDMARKS || !spread_in_a_plane(&p) || !spread_in_a_plane(&q) {
        return None;
    }
    let w = vec![1.0; p.len()];
    let fit = fit_similarity(&p, &q, &w, None);
    let qc = q.iter().sum::<DVec3>() / q.len() as f64;
    let spread = q.iter().map(|x| x.distance_squared(qc)).sum::<f64>();
    let miss = p
        .iter()
        .zip(&q)
        .map(|(a, b)| fit.apply(*a).distance_squared(*b))
        .sum::<f64>();
    Some(LandmarkTurn {
        rotation: fit.rotation,
        angle_deg: angle_deg(fit.rotation),
        residual: (miss / spread.max(1e-300)).sqrt(),
        used: p.len(),
    })
}

/// The orientation stage's choice `r` made from the landmarks' turn `t` (`path` says how):
/// its score is `1 - t.residual` (1: the landmarks are a rigid copy), no margin.
pub fn choice_from_landmarks(r: DMat3, path: &str, t: &LandmarkTurn) -> OrientationChoice {
    OrientationChoice {
        kind: "landmarks".to_string(),
        rotation: rows(r),
        angle_deg: angle_deg(r),
        score: 1.0 - t.residual,
        margin: 0.0,
        thin: false,
        path: path.to_string(),
        elongation: [0.0; 2],
        long_axis_tilt_deg: [0.0; 2],
        source_up: "+y".to_string(),
        candidates: Vec::new(),
        proposals_best_distortion: None,
        proposal_sure: None,
        proposal_extremities: Vec::new(),
    }
}

/// Whether points span a plane: the second eigenvalue of their scatter is not negligible
/// against the first.
fn spread_in_a_plane(p: &[DVec3]) -> bool {
    let c = p.iter().sum::<DVec3>() / p.len() as f64;
    let mut m = DMat3::ZERO;
    for x in p {
        let d = *x - c;
        m += DMat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    let (l, _) = sym_eigen3(m);
    l[0] > 0.0 && l[1] > MIN_SPREAD_RATIO * l[0]
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    fn points() -> Vec<DVec3> {
        // Head, hands, feet of a standing body, roughly.
        vec![
            DVec3::new(0.0, 0.9, 0.05),
            DVec3::new(-0.8, 0.2, 0.1),
            DVec3::new(0.8, 0.2, 0.0),
            DVec3::new(-0.15, -0.9, 0.1),
            DVec3::new(0.15, -0.9, 0.12),
        ]
    }

    #[test]
    fn a_turned_scaled_moved_copy_gives_its_turn() {
        let r = DMat3::from_quat(DQuat::from_axis_angle(
            DVec3::new(0.2, 1.0, 0.1).normalize(),
            2.5,
        ));
        let p = points();
        let q: Vec<DVec3> = p
            .iter()
            .map(|x| r * *x * 1.3 + DVec3::new(0.1, -0.2, 0.3))
            .collect();
        let t = landmark_turn(&p, &q, &[1.0; 5]).unwrap();
        assert!(
            (t.rotation - r)
                .to_cols_array()
                .iter()
                .all(|d| d.abs() < 1e-9)
        );
        assert!(
            (t.angle_deg - 2.5f64.to_degrees()).abs() < 1e-6,
            "{}",
            t.angle_deg
        );
        assert!(t.residual < 1e-9);
        assert_eq!(t.used, 5);
        // The turn back: the same angle.
        assert!((angle_deg(r.transpose()) - t.angle_deg).abs() < 1e-9);
    }

    #[test]
    fn down_weighted_collinear_or_too_few_landmarks_fix_nothing() {
        let p = points();
        // Only two landmarks kept by the check.
        assert!(landmark_turn(&p, &p, &[1.0, 1.0, 0.05, 0.05, 0.05]).is_none());
        let line: Vec<DVec3> = (0..5).map(|i| DVec3::new(0.0, i as f64, 0.0)).collect();
        assert!(landmark_turn(&line, &line, &[1.0; 5]).is_none());
        // A wrong landmark down-weighted is left out of the fit: the rest still fix it.
        let mut q = p.clone();
        q[1] = DVec3::new(5.0, 5.0, 5.0);
        let t = landmark_turn(&p, &q, &[1.0, 0.05, 1.0, 1.0, 1.0]).unwrap();
        assert!(t.angle_deg < 1e-6 && t.used == 4);
    }

    #[test]
    fn a_body_taken_front_to_back_shows_a_half_turn() {
        // The target is the source turned 180 degrees about +Y, with the arms raised: not
        // a rigid copy, but the turn is still about a half turn about the vertical.
        let half = DMat3::from_rotation_y(std::f64::consts::PI);
        let p = points();
        let mut q: Vec<DVec3> = p.iter().map(|x| half * *x).collect();
        q[1] = half * DVec3::new(-0.5, 1.1, 0.1);
        q[2] = half * DVec3::new(0.5, 1.1, 0.0);
        let t = landmark_turn(&p, &q, &[1.0; 5]).unwrap();
        assert!(t.angle_deg > 150.0, "{}", t.angle_deg);
        assert!((t.rotation * DVec3::Y).y > 0.9, "the vertical kept");
        assert!(t.residual > 0.05 && t.residual < 0.6, "{}", t.residual);
    }
}
