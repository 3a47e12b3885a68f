//! Unit tests of `orientation.rs` (a file of their own to keep that one short).
use super::*;
use crate::orientation_scorer::shared_views;

#[test]
fn the_cube_group_has_24_distinct_proper_rotations() {
    let rs = axis_aligned_rotations();
    assert_eq!(rs.len(), 24);
    assert_eq!(rs[0], DMat3::IDENTITY);
    for (i, a) in rs.iter().enumerate() {
        assert!((a.determinant() - 1.0).abs() < 1e-12);
        assert!((*a * a.transpose() - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-12));
        for b in &rs[i + 1..] {
            assert!(angle_deg(a.transpose() * *b) > 80.0);
        }
    }
}

#[test]
fn principal_rotations_undo_a_turn_of_an_elongated_shape() {
    // A box-like ellipsoid with distinct axes, turned by an arbitrary rotation: one of the
    // 4 candidates is that rotation.
    let (v, f) = stablescore_mesh::ops::primitives::icosphere(3);
    let src = Mesh::new(
        v.iter().map(|p| *p * DVec3::new(3.0, 2.0, 1.0)).collect(),
        f.clone(),
    );
    let turn = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 0.8);
    let tgt = Mesh::new(src.v.iter().map(|p| turn * *p).collect(), f);
    let cands = principal_rotations(&src, &tgt);
    assert_eq!(cands.len(), 4);
    let best = cands
        .iter()
        .map(|r| angle_deg(r.transpose() * turn))
        .fold(f64::INFINITY, f64::min);
    assert!(best < 1e-6, "{best}");
    assert!(cands.iter().all(|r| (r.determinant() - 1.0).abs() < 1e-9));
}

#[test]
fn quarter_yaws_share_the_views_of_a_quarter_rig() {
    let cfg = stablescore_render::RigConfig {
        width: 16,
        height: 16,
        ..Default::default()
    };
    let views = [(0.0, 0.0), (90.0, 0.0), (180.0, 0.0), (270.0, 0.0)];
    let rig = stablescore_render::ViewRig::orbit(&views, DVec3::ZERO, 1.0, &cfg).unwrap();
    let pi = std::f64::consts::PI;
    let yaws: Vec<DMat3> = (0..4)
        .map(|k| DMat3::from_rotation_y(k as f64 * pi / 2.0))
        .collect();
    let (unique, slots) = shared_views(&rig.cameras, &yaws);
    assert_eq!(unique.len(), 4, "4 yaws x 4 views are 4 distinct cameras");
    assert_eq!(slots[0], vec![0, 1, 2, 3]);
    // Each yaw sees the same cameras in another order.
    for row in &slots {
        let mut sorted = row.clone();
        sorted.sort();
        assert_eq!(sorted, vec![0, 1, 2, 3]);
    }
    // A turned camera sees the mesh as the original camera sees the turned mesh.
    let p = DVec3::new(0.3, -0.2, 0.1);
    let r = yaws[1];
    let turned_cam = &unique[slots[1][2]];
    let a = turned_cam.project(p);
    let b = rig.cameras[2].project(r.transpose() * p);
    let d = (a.x - b.x).abs() + (a.y - b.y).abs() + (a.depth - b.depth).abs();
    assert!(d < 1e-9, "{a:?} vs {b:?}");
    // A turn off the yaw axis shares nothing.
    let tilt = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 0.7);
    let (unique, _) = shared_views(&rig.cameras, &[DMat3::IDENTITY, tilt]);
    assert_eq!(unique.len(), 8);
}

#[test]
fn shared_views_score_as_the_turned_target_does() {
    let device = Device::flex();
    let model = stablescore_infer::model::load_default_model(&device).unwrap();
    let (v, f) = stablescore_mesh::ops::primitives::icosphere(3);
    let shape = |s: DVec3| Mesh::new(v.iter().map(|p| *p * s).collect(), f.clone());
    let src = shape(DVec3::new(0.4, 1.0, 0.25));
    let tgt = shape(DVec3::new(0.45, 1.0, 0.3));
    let cfg = Plan::shipped();
    let search = OrientationSearch::default();
    let scorer = Scorer::new(
        &src,
        &tgt,
        &model,
        &cfg,
        &search.coarse_views,
        64,
        32,
        &search.consensus,
        &device,
    )
    .unwrap();
    let pi = std::f64::consts::PI;
    let rs = [
        DMat3::IDENTITY,
        DMat3::from_rotation_y(pi / 2.0),
        DMat3::from_rotation_y(pi),
        DMat3::from_rotation_x(pi),
        DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 0.7),
    ];
    let shared = scorer.score_many(&rs).unwrap();
    for (r, s) in rs.iter().zip(&shared) {
        let own = scorer.score_turned(*r).unwrap();
        assert!((own - s).abs() < 1e-6, "{own} vs {s}");
    }
    assert!(shared[0] > 0.0, "identity keeps some pixels: {}", shared[0]);
}

#[test]
fn a_map_is_read_at_a_vertex_through_its_nearest_mapped_vertex() {
    // Vertices on a line at x = 0..5; the map covers 0, 2 and 4.
    let v: Vec<DVec3> = (0..6).map(|i| DVec3::new(i as f64, 0.0, 0.0)).collect();
    let map = [(0u32, 10u32), (2, 12), (4, 14)];
    // 2 is mapped itself; 3 is nearest 2 (a tie with 4 goes to the first pair); 5 to 4.
    assert_eq!(
        map_at(&map, &[2, 3, 5], &v),
        vec![(2, 12), (3, 12), (5, 14)]
    );
    assert!(map_at(&[], &[1], &v).is_empty());
}
