use crate::common;

use glam::{DMat3, DMat4, DQuat, DVec3};
use stablescore_apply::rig::{
    RigTransferConfig, forward_kinematics, joint_positions, pose_with_rotations, rest_world,
    rig_registered, rig_target, skin_vertices, transfer_weights,
};
use stablescore_apply::{ApplyError, Correspondence, Role};
use stablescore_mesh::{Mesh, Skin, io};

use common::{LENGTH, arm_weights, max_abs_diff, rigged_arm};

const QUARTER: f64 = std::f64::consts::FRAC_PI_2;

/// Hand computation of LBS with the elbow turned 90 degrees about +x: the shoulder
/// does not move; the elbow and the wrist (its child) both move by
/// `p -> e + R_x(90)(p - e)` with `R_x(90)(x, y, z) = (x, -z, y)` and `e = (0, 0, e_z)`,
/// i.e. `(x, y, z) -> (x, e_z - z, e_z + y)`; so `p' = w_s p + (w_e + w_w) moved(p)`.
fn hand_pose(p: DVec3) -> DVec3 {
    let w = arm_weights(p.z);
    let ez = LENGTH / 2.0;
    let moved = DVec3::new(p.x, ez - p.z, ez + p.y);
    p * w[0] + moved * (w[1] + w[2])
}

fn elbow_quarter_turn() -> Vec<(usize, DMat3)> {
    vec![(1, DMat3::from_rotation_x(QUARTER))]
}

/// Skins `v` with the joint matrices `posed` (the elbow quarter turn) and asserts that
/// the result is the hand-computed pose within `tol`; returns it.
fn assert_hand_posed(v: &[DVec3], skin: &Skin, posed: &[DMat4], tol: f64) -> Vec<DVec3> {
    let got = skin_vertices(v, skin, posed);
    let want: Vec<DVec3> = v.iter().map(|&p| hand_pose(p)).collect();
    let err = max_abs_diff(&got, &want);
    assert!(err < tol, "{err}");
    got
}

#[test]
fn lbs_with_one_rotated_joint_matches_hand_computation() {
    let arm = rigged_arm(12, 8);
    let skin = arm.skin.as_ref().unwrap();
    let posed = pose_with_rotations(skin, &elbow_quarter_turn()).unwrap();
    // The wrist joint itself follows its parent: e + R (w - e) = (0, -L/2, L/2).
    let wrist = posed[2].transform_point3(DVec3::ZERO);
    assert!(
        (wrist - DVec3::new(0.0, -LENGTH / 2.0, LENGTH / 2.0)).length() < 1e-12,
        "{wrist}"
    );
    let got = assert_hand_posed(&arm.v, skin, &posed, 1e-6);
    // Some vertices really moved, and rest pose is the identity.
    assert!(max_abs_diff(&got, &arm.v) > 0.5);
    let rest = skin_vertices(&arm.v, skin, &rest_world(skin));
    assert!(max_abs_diff(&rest, &arm.v) < 1e-12);
}

#[test]
fn posing_the_written_glb_reproduces_hand_computed_lbs() {
    let arm = rigged_arm(12, 8);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("arm.glb");
    io::save(&path, &arm).unwrap();
    let back = io::load(&path).unwrap();
    let skin = back
        .skin
        .as_ref()
        .expect("skin survives the GLB round trip");
    assert_eq!(skin.joint_names, ["shoulder", "elbow", "wrist"]);
    assert_eq!(skin.parents, [None, Some(0), Some(1)]);
    // Seam vertices were split (UV seam at u = 1), the first n keep their numbers.
    assert!(back.v.len() > arm.v.len());
    assert!(max_abs_diff(&back.v[..arm.v.len()], &arm.v) < 1e-6);
    let posed = pose_with_rotations(skin, &elbow_quarter_turn()).unwrap();
    assert_hand_posed(&back.v, skin, &posed, 1e-5);
}

fn affine() -> (DMat3, DVec3) {
    let rot = DMat3::from_quat(DQuat::from_axis_angle(
        DVec3::new(1.0, -2.0, 0.5).normalize(),
        0.8,
    ));
    let stretch = DMat3::from_cols(
        DVec3::new(1.3, 0.1, 0.0),
        DVec3::new(0.0, 0.8, 0.2),
        DVec3::new(0.15, 0.0, 1.1),
    );
    (rot * stretch, DVec3::new(0.4, -1.0, 2.5))
}

/// `mesh` (geometry only) moved by `p -> m p + t`.
fn affine_copy(mesh: &Mesh, m: DMat3, t: DVec3) -> Mesh {
    Mesh::new(mesh.v.iter().map(|&p| m * p + t).collect(), mesh.f.clone())
}

#[test]
fn joints_move_exactly_with_an_affine_deformation() {
    let source = rigged_arm(16, 8);
    let (m, t) = affine();
    let registered = affine_copy(&source, m, t);
    for rotate_frames in [true, false] {
        let config = RigTransferConfig {
            rotate_frames,
            ..RigTransferConfig::default()
        };
        let (rigged, refit) = rig_registered(&source, &registered, &config).unwrap();
        let skin = rigged.skin.as_ref().unwrap();
        let before = joint_positions(source.skin.as_ref().unwrap());
        let after = joint_positions(skin);
        for (j, (b, a)) in before.iter().zip(&after).enumerate() {
            let want = m * *b + t;
            assert!((*a - want).length() < 1e-9, "joint {j}: {a} vs {want}");
            assert!(
                (refit.maps[j].linear - m)
                    .to_cols_array()
                    .iter()
                    .all(|x| x.abs() < 1e-9)
            );
        }
        // Frames: rotated by the rotation factor of m, or kept.
        let r = stablescore_apply::linalg::polar_rotation(m).unwrap();
        for w in rest_world(skin) {
            let basis = DMat3::from_mat4(w);
            let want = if rotate_frames { r } else { DMat3::IDENTITY };
            assert!(
                (basis - want)
                    .to_cols_array()
                    .iter()
                    .all(|x| x.abs() < 1e-9)
            );
        }
        // Same weights; the new bind pose is the identity on the registered mesh.
        assert_eq!(skin.weights, source.skin.as_ref().unwrap().weights);
        let rest = skin_vertices(&rigged.v, skin, &rest_world(skin));
        assert!(max_abs_diff(&rest, &registered.v) < 1e-9);
        // Texture and UVs come along.
        assert!(rigged.texture.is_some() && rigged.uv == source.uv);
    }
}

#[test]
fn bent_arm_keeps_rigid_parts_exact_and_elbow_inside() {
    let source = rigged_arm(16, 8);
    let e = DVec3::new(0.0, 0.0, LENGTH / 2.0);
    let r = DMat3::from_rotation_y(QUARTER);
    // Everything beyond the elbow ring (with a margin: anchors of the wrist are
    // all there) turns 90 degrees about the elbow; the rest stays.
    let registered = Mesh::new(
        source
            .v
            .iter()
            .map(|&p| if p.z > e.z + 1e-9 { e + r * (p - e) } else { p })
            .collect(),
        source.f.clone(),
    );
    let (rigged, _) = rig_registered(&source, &registered, &RigTransferConfig::default()).unwrap();
    let after = joint_positions(rigged.skin.as_ref().unwrap());
    assert!(after[0].length() < 1e-9, "shoulder moved to {}", after[0]);
    let wrist = e + r * (DVec3::new(0.0, 0.0, LENGTH) - e);
    assert!(
        (after[2] - wrist).length() < 1e-9,
        "wrist {} vs {wrist}",
        after[2]
    );
    eprintln!("bent arm: elbow refit {} (rest {e})", after[1]);
    assert!(
        (after[1] - e).length() < 0.1,
        "elbow drifted to {}",
        after[1]
    );
}

#[test]
fn weights_on_a_finer_target_match_the_source() {
    // The finer tube contains every source vertex ((r, s) -> (2r, 2s)); its other
    // vertices project onto source facets at the same z, where the hat weights are
    // linear (the elbow is a source ring).
    let source = rigged_arm(8, 4);
    let target = common::arm(16, 8);
    let corr = Correspondence::from_closest_points(&target.v, &source).unwrap();
    let skin = source.skin.as_ref().unwrap();
    let (joints, weights) = transfer_weights(skin, &source.f, &corr).unwrap();
    for (i, p) in target.v.iter().enumerate() {
        let want = arm_weights(p.z);
        let mut got = [0.0f64; 3];
        for k in 0..4 {
            got[joints[i][k] as usize] += f64::from(weights[i][k]);
        }
        for j in 0..3 {
            assert!(
                (got[j] - want[j]).abs() < 1e-6,
                "vertex {i} z {} joint {j}: {got:?} vs {want:?}",
                p.z
            );
        }
        let sum: f32 = weights[i].iter().sum();
        assert!((sum - 1.0).abs() < 1e-6);
    }
    // Shared points: exactly the source's rows.
    for r in 0..=4 {
        for s in 0..8 {
            let (sv, tv) = (r * 8 + s, (2 * r) * 16 + 2 * s);
            assert!((source.v[sv] - target.v[tv]).length() < 1e-12);
            let mut a = [0.0f32; 3];
            let mut b = [0.0f32; 3];
            for k in 0..4 {
                a[skin.joints[sv][k] as usize] += skin.weights[sv][k];
                b[joints[tv][k] as usize] += weights[tv][k];
            }
            assert!(
                a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-6),
                "{a:?} vs {b:?}"
            );
        }
    }
}

#[test]
fn top_four_weights_are_kept_and_renormalised() {
    // One face whose corners use six different joints.
    let skin = stablescore_mesh::Skin {
        joint_names: (0..6).map(|j| format!("j{j}")).collect(),
        parents: vec![None; 6],
        inverse_bind: vec![DMat4::IDENTITY; 6],
        joints: vec![[0, 1, 0, 0], [2, 3, 0, 0], [4, 5, 0, 0]],
        weights: vec![
            [0.9, 0.1, 0.0, 0.0],
            [0.6, 0.4, 0.0, 0.0],
            [0.7, 0.3, 0.0, 0.0],
        ],
    };
    let corr = Correspondence {
        face: vec![0],
        bary: vec![[1.0 / 3.0; 3]],
    };
    let (j, w) = transfer_weights(&skin, &[[0, 1, 2]], &corr).unwrap();
    // Interpolated: 0.3, 0.0333, 0.2, 0.1333, 0.2333, 0.1 -> keep joints 0, 4, 2, 3.
    assert_eq!(j[0], [0, 4, 2, 3]);
    let total = 0.9 + 0.7 + 0.6 + 0.4;
    let want = [0.9 / total, 0.7 / total, 0.6 / total, 0.4 / total];
    for k in 0..4 {
        assert!((f64::from(w[0][k]) - want[k]).abs() < 1e-6);
    }
}

#[test]
fn rig_glbs_round_trip_skin_joints_and_weights() {
    let source = rigged_arm(16, 8);
    let (m, t) = affine();
    let registered = affine_copy(&source, m, t);
    let (rigged, refit) =
        rig_registered(&source, &registered, &RigTransferConfig::default()).unwrap();
    let target = affine_copy(&common::arm(24, 10), m, t);
    let corr = Correspondence::from_closest_points(&target.v, &registered).unwrap();
    let rigged_target = rig_target(&target, &refit.skin, &registered.f, &corr).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (name, mesh) in [
        ("registered_rigged.glb", &rigged),
        ("target_rigged.glb", &rigged_target),
    ] {
        let path = dir.path().join(name);
        io::save(&path, mesh).unwrap();
        let back = io::load(&path).unwrap();
        let (a, b) = (mesh.skin.as_ref().unwrap(), back.skin.as_ref().unwrap());
        assert_eq!(a.joint_names, b.joint_names, "{name}");
        assert_eq!(a.parents, b.parents, "{name}");
        for (x, y) in a.inverse_bind.iter().zip(&b.inverse_bind) {
            let d = (*x - *y)
                .to_cols_array()
                .iter()
                .map(|v| v.abs())
                .fold(0.0, f64::max);
            assert!(d < 1e-5, "{name}: inverse bind differs by {d}");
        }
        let n = mesh.v.len();
        assert!(back.v.len() >= n);
        assert!(
            max_abs_diff(&back.v[..n], &mesh.v) < 1e-5,
            "{name}: rest positions moved"
        );
        for i in 0..n {
            assert_eq!(a.weights[i], b.weights[i], "{name}: weights of vertex {i}");
            for k in 0..4 {
                if a.weights[i][k] != 0.0 {
                    assert_eq!(
                        a.joints[i][k], b.joints[i][k],
                        "{name}: joints of vertex {i}"
                    );
                }
            }
        }
        // Posing the re-imported file matches posing in memory.
        let rot = vec![
            (1, DMat3::from_rotation_z(0.7)),
            (0, DMat3::from_rotation_x(-0.3)),
        ];
        let pa = skin_vertices(&mesh.v, a, &pose_with_rotations(a, &rot).unwrap());
        let pb = skin_vertices(&back.v[..n], b, &pose_with_rotations(b, &rot).unwrap());
        assert!(
            max_abs_diff(&pa, &pb) < 1e-4,
            "{name}: posed positions differ by {}",
            max_abs_diff(&pa, &pb)
        );
    }
    assert!(rigged.texture.is_some());
}

#[test]
fn missing_skin_and_bad_hierarchy_are_errors() {
    let source = common::arm(8, 2);
    let e = rig_registered(&source, &source, &RigTransferConfig::default()).unwrap_err();
    assert!(matches!(
        e,
        ApplyError::Missing {
            role: Role::Source,
            ..
        }
    ));
    let e = e
        .name_file(Role::Source, std::path::Path::new("arm.obj"))
        .to_string();
    assert!(e.starts_with("arm.obj: source mesh has no skin"), "{e}");

    let e = forward_kinematics(&[Some(1), Some(0)], &[DMat4::IDENTITY; 2]).unwrap_err();
    assert!(e.to_string().contains("cycle"), "{e}");

    let rigged = rigged_arm(8, 2);
    let other = common::arm(8, 3);
    let e = rig_registered(&rigged, &other, &RigTransferConfig::default()).unwrap_err();
    assert!(matches!(e, ApplyError::Mismatch(_)), "{e}");
}
