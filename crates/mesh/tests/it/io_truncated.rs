//! Truncated and corrupted inputs never panic; truncated files with declared sizes
//! (OFF, PLY, GLB) are errors.

use glam::{DVec3, Vec2, Vec3};
use stablescore_mesh::io::{self, parse_gltf, parse_obj, parse_off, parse_ply};
use stablescore_mesh::{Mesh, Skin};

/// A small mesh with every attribute (two triangles of a square), written by our
/// own writers for the binary formats.
fn sample_mesh() -> Mesh {
    let mut m = Mesh::new(
        vec![DVec3::ZERO, DVec3::X, DVec3::new(1.0, 1.0, 0.0), DVec3::Y],
        vec![[0, 1, 2], [0, 2, 3]],
    );
    m.uv = Some(vec![
        Vec2::ZERO,
        Vec2::X,
        Vec2::ONE,
        Vec2::Y,
        Vec2::splat(0.5),
    ]);
    m.f_uv = Some(vec![[0, 1, 2], [4, 2, 3]]);
    m.color = Some(vec![Vec3::X, Vec3::Y, Vec3::Z, Vec3::ONE]);
    m.texture = Some(image::RgbaImage::new(2, 2));
    m.skin = Some(Skin {
        joint_names: vec!["a".into()],
        parents: vec![None],
        inverse_bind: vec![glam::DMat4::IDENTITY],
        joints: vec![[0; 4]; 4],
        weights: vec![[1.0, 0.0, 0.0, 0.0]; 4],
    });
    m
}

/// Ascii files whose last token is a single character (so any shorter prefix loses
/// part of the declared data).
const OFF: &str = "OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3";
const PLY_ASCII: &str = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3";
const OBJ: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\nf 1/1 3/1 4/1\n";

#[test]
fn every_prefix_of_files_with_declared_sizes_is_an_error() {
    let ply_bin = io::ply_to_bytes(&sample_mesh()).unwrap();
    let glb = io::glb_to_bytes(&sample_mesh()).unwrap();
    assert!(parse_off(OFF).is_ok());
    assert!(parse_ply(PLY_ASCII.as_bytes()).is_ok());
    assert!(parse_ply(&ply_bin).is_ok());
    assert!(parse_gltf(&glb, None).is_ok());
    for n in 0..OFF.len() {
        assert!(parse_off(&OFF[..n]).is_err(), "OFF prefix {n} parsed");
    }
    for n in 0..PLY_ASCII.len() {
        assert!(
            parse_ply(&PLY_ASCII.as_bytes()[..n]).is_err(),
            "ascii PLY prefix {n} parsed"
        );
    }
    for n in 0..ply_bin.len() {
        assert!(
            parse_ply(&ply_bin[..n]).is_err(),
            "binary PLY prefix {n} parsed"
        );
    }
    for n in 0..glb.len() {
        assert!(
            parse_gltf(&glb[..n], None).is_err(),
            "GLB prefix {n} parsed"
        );
    }
    // Binary truncations are reported as such once past the header.
    let header_len = ply_bin
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let err = parse_ply(&ply_bin[..header_len + 5]).unwrap_err();
    assert!(
        matches!(err.kind, stablescore_mesh::MeshErrorKind::Truncated(_)),
        "{err}"
    );
    let err = parse_gltf(&glb[..glb.len() - 1], None).unwrap_err();
    assert!(
        matches!(err.kind, stablescore_mesh::MeshErrorKind::Truncated(_)),
        "{err}"
    );
}

#[test]
fn obj_prefixes_never_panic_and_need_a_face() {
    // OBJ has no declared sizes: a prefix ending after a complete face is a valid file.
    let first_face_end = OBJ.find("f 1/1 2/1 3/1").unwrap() + "f 1/1 2/1 3".len();
    for n in 0..OBJ.len() {
        let r = parse_obj(&OBJ[..n]);
        if n < first_face_end {
            assert!(r.is_err(), "OBJ prefix {n} parsed");
        }
    }
}

/// Deterministic xorshift for byte corruption.
fn xorshift(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}

#[test]
fn corrupted_bytes_never_panic() {
    let m = sample_mesh();
    let files: Vec<(&str, Vec<u8>)> = vec![
        ("ply", io::ply_to_bytes(&m).unwrap()),
        ("glb", io::glb_to_bytes(&m).unwrap()),
        ("obj", io::obj_to_string(&m, None).into_bytes()),
        ("off", OFF.as_bytes().to_vec()),
        ("ply", PLY_ASCII.as_bytes().to_vec()),
    ];
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut errors = 0;
    for (format, original) in &files {
        for _ in 0..400 {
            let mut bytes = original.clone();
            let flips = 1 + xorshift(&mut state) % 4;
            for _ in 0..flips {
                let at = (xorshift(&mut state) % bytes.len() as u64) as usize;
                bytes[at] = xorshift(&mut state) as u8;
            }
            let result = match *format {
                "ply" => parse_ply(&bytes),
                "glb" => parse_gltf(&bytes, None),
                "obj" => parse_obj(&String::from_utf8_lossy(&bytes)),
                _ => parse_off(&String::from_utf8_lossy(&bytes)),
            };
            // Whatever came back is either an error or a mesh that validates.
            match result {
                Ok(mesh) => assert!(io::validate(&mesh).is_ok()),
                Err(_) => errors += 1,
            }
        }
    }
    assert!(errors > 0);
}
