//! The patch fit ([`fit_patches`]): a registration that slid along the target, or left a
//! hand turned about its forearm, is brought back to the true correspondence; an exact one
//! stays; bad input is an error.

use glam::{DMat3, DQuat, DVec3};
use stablescore_data_gen::rig::BodyPart;
use stablescore_data_gen::{Pose, ShapeParams, TemplateModel};
use stablescore_mesh::Mesh;
use stablescore_mesh::ops::face_areas;
use stablescore_pipeline::{PatchFitConfig, fit_patches};
use stablescore_register::correspond::{eval_point, project_onto};

/// The body, and a rigid copy of it (turned, moved, scaled): the truth is the identity map.
fn bodies(shape: &ShapeParams) -> (TemplateModel, Mesh, Mesh) {
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let source = model.mesh(&ShapeParams::default(), &Pose::rest());
    let other = model.mesh(shape, &Pose::rest());
    let r = DMat3::from_quat(DQuat::from_euler(glam::EulerRot::YXZ, 0.7, 0.2, -0.1));
    let target = Mesh::new(
        other
            .v
            .iter()
            .map(|p| r * *p * 1.7 + DVec3::new(0.3, -1.0, 2.0))
            .collect(),
        other.f.clone(),
    );
    (model, source, target)
}

fn sqrt_area(m: &Mesh) -> f64 {
    face_areas(&m.v, &m.f).iter().sum::<f64>().sqrt()
}

/// Mean distance to the true positions over `which`, as a fraction of `sqrt(area)`.
fn error(v: &[DVec3], truth: &[DVec3], which: &[usize], scale: f64) -> f64 {
    which.iter().map(|&i| v[i].distance(truth[i])).sum::<f64>() / which.len() as f64 / scale
}

/// `points` moved onto the target's surface (a registration's output lies on it).
fn on_surface(target: &Mesh, points: &[DVec3]) -> Vec<DVec3> {
    project_onto(&target.v, &target.f, points, "target")
        .unwrap()
        .iter()
        .map(|p| eval_point(&target.v, &target.f, p))
        .collect()
}

#[test]
fn a_registration_that_slid_along_the_target_is_pulled_back() {
    for shape in [
        ShapeParams::default(),
        ShapeParams {
            weight: 0.9,
            muscle: 0.8,
            ..ShapeParams::default()
        },
    ] {
        let (_, source, target) = bodies(&shape);
        let scale = sqrt_area(&target);
        // A smooth slide of ~2.5% of the body's size, then back onto the surface.
        let slid: Vec<DVec3> = target
            .v
            .iter()
            .map(|p| {
                let s = 0.025 * scale;
                *p + DVec3::new(s * (p.y * 2.0).sin(), 0.3 * s, s * (p.x * 3.0).cos())
            })
            .collect();
        let registered = on_surface(&target, &slid);
        let all: Vec<usize> = (0..source.v.len()).collect();
        let before = error(&registered, &target.v, &all, scale);
        let fit = fit_patches(&source, &target, &registered, &PatchFitConfig::default()).unwrap();
        let after = error(&fit.vertices, &target.v, &all, scale);
        assert!(before > 0.015, "the slide is too small to test: {before}");
        // Same body: the source's own shape locks onto the target; another body: closer.
        let bound = if shape == ShapeParams::default() {
            0.15
        } else {
            0.5
        };
        assert!(
            after < bound * before,
            "{shape:?}: mean error {before:.4} -> {after:.4}"
        );
        assert!(fit.report.patches > 20, "{:?}", fit.report);
        assert!(fit.report.mean_shift > 0.0 && fit.report.mean_shift.is_finite());
    }
}

#[test]
fn a_hand_turned_about_its_forearm_is_turned_back() {
    let (model, source, target) = bodies(&ShapeParams::default());
    let scale = sqrt_area(&target);
    let parts = model.body_parts();
    let hand: Vec<usize> = (0..parts.len())
        .filter(|&i| parts[i] == BodyPart::RightHand)
        .collect();
    assert!(hand.len() > 500);
    // The registration's hand: the true one turned half a turn about its long axis (the
    // direction from the hand's centroid to its farthest point), through its centroid.
    let c = hand.iter().map(|&i| target.v[i]).sum::<DVec3>() / hand.len() as f64;
    let tip = hand
        .iter()
        .map(|&i| target.v[i])
        .max_by(|a, b| a.distance(c).total_cmp(&b.distance(c)))
        .unwrap();
    let turn = DMat3::from_quat(DQuat::from_axis_angle((tip - c).normalize(), 3.0));
    let mut turned = target.v.clone();
    for &i in &hand {
        turned[i] = turn * (target.v[i] - c) + c;
    }
    let registered = on_surface(&target, &turned);
    let before = error(&registered, &target.v, &hand, scale);
    let with_turns =
        fit_patches(&source, &target, &registered, &PatchFitConfig::default()).unwrap();
    let no_turns = fit_patches(
        &source,
        &target,
        &registered,
        &PatchFitConfig {
            turns: 1,
            ..PatchFitConfig::default()
        },
    )
    .unwrap();
    let (a, b) = (
        error(&with_turns.vertices, &target.v, &hand, scale),
        error(&no_turns.vertices, &target.v, &hand, scale),
    );
    assert!(before > 0.02, "{before}");
    assert!(with_turns.report.turned >= 1, "{:?}", with_turns.report);
    assert_eq!(no_turns.report.turned, 0);
    assert!(
        a < 0.2 * before && a < 0.5 * b,
        "hand error {before:.4}: with turns {a:.4}, without {b:.4}"
    );
}

#[test]
fn an_exact_registration_stays_and_bad_input_is_an_error() {
    let (_, source, target) = bodies(&ShapeParams::default());
    let scale = sqrt_area(&target);
    let fit = fit_patches(&source, &target, &target.v, &PatchFitConfig::default()).unwrap();
    let all: Vec<usize> = (0..source.v.len()).collect();
    let e = error(&fit.vertices, &target.v, &all, scale);
    assert!(e < 1e-3, "{e}");
    assert_eq!(fit.report.turned, 0);
    let short = fit_patches(&source, &target, &target.v[1..], &PatchFitConfig::default());
    assert!(short.is_err());
    let mut nan = target.v.clone();
    nan[7].x = f64::NAN;
    let err = fit_patches(&source, &target, &nan, &PatchFitConfig::default())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("finite"), "{err}");
    let mut broken = target.clone();
    broken.f[0][1] = broken.v.len() as u32;
    let err = fit_patches(&source, &broken, &target.v, &PatchFitConfig::default())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("target"), "{err}");
}

#[test]
fn patches_with_landmarks_keep_them_at_their_targets() {
    use stablescore_pipeline::patch_fit::{PatchAnchor, fit_patches_with};
    let (_, source, target) = bodies(&ShapeParams::default());
    let scale = sqrt_area(&target);
    let slid: Vec<DVec3> = target
        .v
        .iter()
        .map(|p| *p + DVec3::new(0.025 * scale * (p.y * 2.0).sin(), 0.0, 0.0))
        .collect();
    let registered = on_surface(&target, &slid);
    // Landmarks that say "stay where the registration put you" (not the truth): at
    // corners of a few faces spread over the body.
    let anchors: Vec<PatchAnchor> = (0..6)
        .map(|k| {
            let face = k * (source.f.len() - 1) / 5;
            let c = source.f[face];
            let goal = registered[c[0] as usize];
            PatchAnchor {
                point: (face as u32, [1.0, 0.0, 0.0]),
                goal,
            }
        })
        .collect();
    let at = |v: &[DVec3], a: &PatchAnchor| v[source.f[a.point.0 as usize][0] as usize];
    let cfg = PatchFitConfig::default();
    let free = fit_patches(&source, &target, &registered, &cfg).unwrap();
    let moved = anchors
        .iter()
        .map(|a| at(&free.vertices, a).distance(a.goal))
        .fold(0.0, f64::max);
    assert!(
        moved > 0.005 * scale,
        "the free fit keeps the landmarks: {moved}"
    );
    // Pinned but never vetoed (slack 1): the fits hold the landmarks near their targets.
    let pinned = fit_patches_with(&source, &target, &registered, &cfg, &anchors, 1.0).unwrap();
    assert_eq!(pinned.report.landmark_vetoes, 0);
    let off = anchors
        .iter()
        .map(|a| at(&pinned.vertices, a).distance(a.goal))
        .fold(0.0, f64::max);
    assert!(off < 0.5 * moved, "pinned {off}, free {moved}");
    // Vetoed with no slack: not moved at all.
    let held = fit_patches_with(&source, &target, &registered, &cfg, &anchors, 0.0).unwrap();
    assert!(held.report.landmark_vetoes > 0, "{:?}", held.report);
    for a in &anchors {
        let d = at(&held.vertices, a).distance(a.goal);
        assert!(d < 1e-6 * scale, "a landmark moved {d} from its target");
    }
    // The rest of the body is still fitted: most vertices move.
    let shifted = held
        .vertices
        .iter()
        .zip(&registered)
        .filter(|(a, b)| a.distance(**b) > 1e-4 * scale)
        .count();
    assert!(
        shifted > source.v.len() / 2,
        "{shifted} of {}",
        source.v.len()
    );
}
