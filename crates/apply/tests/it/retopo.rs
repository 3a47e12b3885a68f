use crate::common;

use glam::DVec3;
use stablescore_apply::retopo::{RetopoConfig, corner_angles, retopo_report};
use stablescore_mesh::Mesh;

#[test]
fn uniform_scale_has_no_distortion_and_no_deviation() {
    let source = common::arm(16, 6);
    let registered = Mesh::new(
        source.v.iter().map(|p| *p * 1.7).collect(),
        source.f.clone(),
    );
    let report =
        retopo_report(&registered, &source, &registered, &RetopoConfig::default()).unwrap();
    assert!(report.chamfer < 1e-12 && report.registered_to_target.max < 1e-12);
    assert!(report.vertex_to_target.max < 1e-12);
    assert_eq!(report.flipped_faces, 0);
    assert_eq!(report.degenerate_faces, 0);
    assert!(
        report.angle_distortion.max_deg < 1e-9,
        "{:?}",
        report.angle_distortion
    );
    assert!(report.area_distortion_log2 < 1e-12);
    let table = report.to_table();
    assert!(table.contains("| flipped faces | 0 (0.00%) |"), "{table}");
}

#[test]
fn coaxial_tubes_are_one_apothem_difference_apart() {
    // Registered: radius 0.3; target: the same tube scaled by 1.5 in x and y. Facets
    // are parallel, so every registered point is (1.5 - 1) r cos(pi / n) from the target.
    let n = 12;
    let registered = common::arm(n, 4);
    let target = Mesh::new(
        registered
            .v
            .iter()
            .map(|p| DVec3::new(1.5 * p.x, 1.5 * p.y, p.z))
            .collect(),
        registered.f.clone(),
    );
    let report =
        retopo_report(&registered, &registered, &target, &RetopoConfig::default()).unwrap();
    let d = 0.5 * common::RADIUS * (std::f64::consts::PI / n as f64).cos();
    assert!(
        (report.registered_to_target.mean - d).abs() < 1e-9,
        "{:?}",
        report.registered_to_target
    );
    assert!((report.registered_to_target.max - d).abs() < 1e-9);
    assert!(report.target_to_registered.max >= d - 1e-9);
    assert_eq!(report.flipped_faces, 0);
}

#[test]
fn mirrored_registration_flips_every_face() {
    let source = common::arm(12, 4);
    let mirrored: Vec<DVec3> = source
        .v
        .iter()
        .map(|p| DVec3::new(-p.x, p.y, p.z))
        .collect();
    let registered = Mesh::new(mirrored.clone(), source.f.clone());
    // The target is the same surface with consistent (outward) winding.
    let target = Mesh::new(
        mirrored,
        source.f.iter().map(|t| [t[0], t[2], t[1]]).collect(),
    );
    let report = retopo_report(&registered, &source, &target, &RetopoConfig::default()).unwrap();
    assert_eq!(report.flipped_faces, report.n_faces);
    assert!((report.flipped_fraction - 1.0).abs() < 1e-15);
}

#[test]
fn angle_distortion_matches_a_hand_computed_shear() {
    // One right isosceles triangle sheared: angles (90, 45, 45) -> (45, 90, 45)
    // by moving (0, 1) to (1, 1).
    let source = Mesh::new(vec![DVec3::ZERO, DVec3::X, DVec3::Y], vec![[0, 1, 2]]);
    let registered = Mesh::new(
        vec![DVec3::ZERO, DVec3::X, DVec3::new(1.0, 1.0, 0.0)],
        vec![[0, 1, 2]],
    );
    let a = corner_angles(&registered.v, &registered.f)[0].map(f64::to_degrees);
    assert!(
        (a[0] - 45.0).abs() < 1e-12 && (a[1] - 90.0).abs() < 1e-12 && (a[2] - 45.0).abs() < 1e-12
    );
    let report =
        retopo_report(&registered, &source, &registered, &RetopoConfig::default()).unwrap();
    // |90-45| + |45-90| + |45-45| over three corners.
    assert!((report.angle_distortion.mean_deg - 30.0).abs() < 1e-9);
    assert!((report.angle_distortion.max_deg - 45.0).abs() < 1e-9);
}

#[test]
fn degenerate_faces_are_counted() {
    let source = common::arm(8, 2);
    let mut v = source.v.clone();
    // Collapse the diagonal a-c shared by faces 0 = [a, b, c] and 1 = [a, c, d].
    let [a, _, c] = source.f[0];
    assert_eq!(source.f[1][..2], [a, c]);
    v[c as usize] = v[a as usize];
    let registered = Mesh::new(v, source.f.clone());
    let report = retopo_report(&registered, &source, &source, &RetopoConfig::default()).unwrap();
    assert_eq!(report.degenerate_faces, 2);
    assert_eq!(report.degenerate_faces_source, 0);
}
