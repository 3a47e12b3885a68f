use crate::common;

use glam::DVec3;
use stablescore_apply::ApplyError;
use stablescore_apply::interpolate::{blend, blend_frames, frame_times};
use stablescore_mesh::Mesh;

fn pair() -> (Mesh, Mesh) {
    let src = common::arm(10, 4);
    let a = Mesh {
        v: src
            .v
            .iter()
            .map(|p| DVec3::new(1.3 * p.x, p.y, 0.7 * p.z + 0.1))
            .collect(),
        ..src.clone()
    };
    let b = Mesh {
        v: src
            .v
            .iter()
            .map(|p| DVec3::new(p.x - 0.2 * p.z * p.z, 0.6 * p.y, p.z))
            .collect(),
        ..src
    };
    (a, b)
}

#[test]
fn ends_are_exact_and_middle_is_the_midpoint() {
    let (a, b) = pair();
    assert_eq!(blend(&a, &b, 0.0).unwrap().v, a.v);
    assert_eq!(blend(&a, &b, 1.0).unwrap().v, b.v);
    let mid = blend(&a, &b, 0.5).unwrap();
    for ((m, pa), pb) in mid.v.iter().zip(&a.v).zip(&b.v) {
        assert_eq!(*m, (*pa + *pb) / 2.0);
    }
    // UVs are kept from A.
    assert_eq!(mid.uv, a.uv);
    assert_eq!(mid.f, a.f);
}

#[test]
fn frames_are_evenly_spaced_and_linear() {
    assert_eq!(frame_times(5).unwrap(), [0.0, 0.25, 0.5, 0.75, 1.0]);
    assert_eq!(frame_times(1).unwrap(), [0.5]);
    assert!(frame_times(0).is_err());
    let (a, b) = pair();
    let frames = blend_frames(&a, &b, &frame_times(5).unwrap()).unwrap();
    assert_eq!(frames[0].v, a.v);
    assert_eq!(frames[4].v, b.v);
    // Linear in t: frame 1 is 3/4 A + 1/4 B.
    for i in 0..a.v.len() {
        let want = a.v[i] * 0.75 + b.v[i] * 0.25;
        assert!((frames[1].v[i] - want).length() < 1e-15);
    }
}

#[test]
fn mismatched_meshes_are_errors() {
    let (a, _) = pair();
    let other = common::arm(10, 5);
    let e = blend(&a, &other, 0.5).unwrap_err();
    assert!(matches!(e, ApplyError::Mismatch(_)));
    assert!(e.to_string().contains("vertices"), "{e}");
    // Same counts, different faces.
    let mut flipped = a.clone();
    flipped.f[3] = [flipped.f[3][0], flipped.f[3][2], flipped.f[3][1]];
    let e = blend(&a, &flipped, 0.5).unwrap_err().to_string();
    assert!(e.contains("face 3 differs"), "{e}");
    assert!(blend(&a, &a, f64::NAN).is_err());
}
