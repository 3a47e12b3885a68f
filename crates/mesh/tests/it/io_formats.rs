//! Hand-written files of every format, and bad inputs giving the right error kind.

use std::path::Path;

use glam::{DVec3, Vec2, Vec3};
use stablescore_mesh::io::{self, parse_obj, parse_obj_group, parse_off, parse_ply};
use stablescore_mesh::{Mesh, MeshErrorKind};

fn area(m: &Mesh) -> f64 {
    (0..m.n_faces())
        .map(|i| {
            let [a, b, c] = m.tri(i);
            0.5 * (b - a).cross(c - a).length()
        })
        .sum()
}

#[test]
fn obj_quads_negative_indices_and_uv_forms() {
    // A unit square as one quad with v/vt, then a triangle with negative indices and
    // v//vn, then a pentagon with v/vt/vn.
    let text = "\
# comment
mtllib missing.mtl
o thing
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
usemtl skin
f 1/1 2/2 3/3 4/4
v 0 0 1
v 1 0 1
v 1 1 1
f -3//1 -2//1 -1//1
v 2 0 0
v 3 0 0
v 3 1 0
v 2.5 2 0
v 2 1 0
f 8/1/1 9/2/1 10/3/1 11/4/1 12/1/1
";
    let m = parse_obj(text).unwrap();
    assert_eq!(m.n_vertices(), 12);
    // quad -> 2, triangle -> 1, pentagon -> 3
    assert_eq!(m.n_faces(), 6);
    assert_eq!(m.f[2], [4, 5, 6]);
    // Pentagon fan around its first corner.
    assert_eq!(&m.f[3..], &[[7, 8, 9], [7, 9, 10], [7, 10, 11]]);
    // Quad split along its shorter diagonal: both equal here, so 0-2.
    assert_eq!(&m.f[..2], &[[0, 1, 2], [0, 2, 3]]);
    let uv = m.uv.as_ref().unwrap();
    let f_uv = m.f_uv.as_ref().unwrap();
    assert_eq!(f_uv[0], [0, 1, 2]);
    assert_eq!(uv[f_uv[1][2] as usize], Vec2::new(0.0, 1.0));
    // The triangle without vt points at an extra (0, 0) UV.
    assert_eq!(uv[f_uv[2][0] as usize], Vec2::ZERO);
    // Total area: square 1 + triangle 0.5 + pentagon (1 + 0.5).
    assert!((area(&m) - 3.0).abs() < 1e-12, "area {}", area(&m));
    assert!(m.texture.is_none());
}

#[test]
fn obj_quad_splits_along_shorter_diagonal() {
    // Kite: diagonal 0-2 has length 3, diagonal 1-3 has length 1.
    let text = "v 0 0 0\nv 1.5 -0.5 0\nv 3 0 0\nv 1.5 0.5 0\nf 1 2 3 4\n";
    let m = parse_obj(text).unwrap();
    assert_eq!(m.f, vec![[0, 1, 3], [1, 2, 3]]);
}

#[test]
fn obj_vertex_colours() {
    let text = "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nf 1 2 3\n";
    let m = parse_obj(text).unwrap();
    assert_eq!(m.color.as_ref().unwrap()[1], Vec3::new(0.0, 1.0, 0.0));
    // 0..255 colours are rescaled.
    let text = "v 0 0 0 255 0 0\nv 1 0 0 0 255 0\nv 0 1 0 0 0 51\nf 1 2 3\n";
    let m = parse_obj(text).unwrap();
    let c = m.color.unwrap();
    assert_eq!(c[0], Vec3::new(1.0, 0.0, 0.0));
    assert!((c[2].z - 0.2).abs() < 1e-6);
}

#[test]
fn obj_group_filter_drops_unused_vertices() {
    let text = "\
v 9 9 9
v 0 0 0
v 1 0 0
v 0 1 0
v 5 5 5
v 6 5 5
v 5 6 5
vt 0.1 0.1
vt 0.2 0.2
vt 0.3 0.3
vt 0.9 0.9
g helper
f 5/4 6/4 7/4
g body
f 2/1 3/2 4/3
o eyes
f 5 6 7
";
    let body = parse_obj_group(text, "body").unwrap();
    assert_eq!(body.n_vertices(), 3);
    assert_eq!(body.v[0], DVec3::ZERO);
    assert_eq!(body.f, vec![[0, 1, 2]]);
    assert_eq!(
        body.uv.as_ref().unwrap(),
        &vec![Vec2::splat(0.1), Vec2::splat(0.2), Vec2::splat(0.3)]
    );
    assert_eq!(body.f_uv.as_ref().unwrap(), &vec![[0, 1, 2]]);
    // `o` names work too.
    let eyes = parse_obj_group(text, "eyes").unwrap();
    assert_eq!(eyes.n_faces(), 1);
    assert_eq!(eyes.v[0], DVec3::splat(5.0));
    // Unknown group: an error listing the groups.
    let err = parse_obj_group(text, "hair").unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::Invalid(_)));
    assert!(err.to_string().contains("body"), "{err}");
    let names = io::obj_group_names(text).unwrap();
    let names: Vec<&str> = names.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, vec!["helper", "body", "eyes"]);
}

#[test]
fn obj_texture_through_mtllib() {
    let dir = tempfile::tempdir().unwrap();
    let tex = image::RgbaImage::from_fn(4, 2, |x, y| {
        image::Rgba([x as u8 * 60, y as u8 * 100, 7, 255])
    });
    tex.save(dir.path().join("skin.png")).unwrap();
    std::fs::write(
        dir.path().join("m.mtl"),
        "newmtl other\nKd 1 1 1\nnewmtl skinmat\nmap_Kd -s 1 1 1 skin.png\n",
    )
    .unwrap();
    let obj = "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl skinmat\nf 1/1 2/2 3/3\n";
    let path = dir.path().join("a.OBJ");
    std::fs::write(&path, obj).unwrap();
    let m = io::load(&path).unwrap();
    let t = m.texture.expect("texture loaded");
    assert_eq!(t.dimensions(), (4, 2));
    assert_eq!(t.get_pixel(3, 1).0, [180, 100, 7, 255]);
    // Missing texture: no error, no texture.
    std::fs::remove_file(dir.path().join("skin.png")).unwrap();
    assert!(io::load(&path).unwrap().texture.is_none());
}

#[test]
fn load_obj_group_from_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("base.obj");
    std::fs::write(
        &path,
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\ng body\nf 1 2 3\ng joint-x\nf 1 2 4\n",
    )
    .unwrap();
    let m = io::load_obj_group(&path, "body").unwrap();
    assert_eq!((m.n_vertices(), m.n_faces()), (3, 1));
    let err = io::load_obj_group(&path, "nope").unwrap_err();
    assert!(err.to_string().contains("base.obj"), "{err}");
}

#[test]
fn off_plain_coff_comments_polygons() {
    let text = "\
OFF # a cube's bottom and one side
# comment line
6 2 0

0 0 0
1 0 0
1 1 0
0 1 0
1 0 1
1 1 1
4 0 1 2 3
4 1 4 5 2 255 0 0
";
    let m = parse_off(text).unwrap();
    assert_eq!(m.n_vertices(), 6);
    assert_eq!(m.n_faces(), 4);
    assert!((area(&m) - 2.0).abs() < 1e-12);
    let coff = "COFF\n3 1 0\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n3 0 1 2\n";
    let m = parse_off(coff).unwrap();
    assert_eq!(m.color.as_ref().unwrap()[2], Vec3::new(0.0, 0.0, 1.0));
    let coff_float = "COFF\n3 1 0\n0 0 0 0.5 0 0\n1 0 0 0 0.25 0\n0 1 0 0 0 1\n3 0 1 2\n";
    let m = parse_off(coff_float).unwrap();
    assert_eq!(m.color.as_ref().unwrap()[1], Vec3::new(0.0, 0.25, 0.0));
}

#[test]
fn ply_ascii_with_colours_uvs_and_extra_elements() {
    let text = "\
ply
format ascii 1.0
comment hand written
element material 1
property float shininess
element vertex 4
property float x
property float y
property float z
property float confidence
property uchar red
property uchar green
property uchar blue
property float s
property float t
element face 1
property uchar flags
property list uchar int vertex_indices
property list uchar float junk
end_header
0.5
0 0 0 1 255 0 0 0 0
1 0 0 1 0 255 0 1 0
1 1 0 1 0 0 255 1 1
0 1 0 1 51 51 51 0 1
7 4 0 1 2 3 2 9 9
";
    let m = parse_ply(text.as_bytes()).unwrap();
    assert_eq!(m.n_vertices(), 4);
    assert_eq!(m.n_faces(), 2);
    assert_eq!(m.v[2], DVec3::new(1.0, 1.0, 0.0));
    let c = m.color.as_ref().unwrap();
    assert_eq!(c[1], Vec3::new(0.0, 1.0, 0.0));
    assert!((c[3].x - 0.2).abs() < 1e-6);
    let uv = m.uv.as_ref().unwrap();
    assert_eq!(uv[2], Vec2::new(1.0, 1.0));
    assert_eq!(m.f_uv.as_ref().unwrap(), &m.f);
    assert!((area(&m) - 1.0).abs() < 1e-12);
}

/// Little-endian helpers for the hand-built binary PLY.
fn push_f32(out: &mut Vec<u8>, x: f32) {
    out.extend_from_slice(&x.to_le_bytes());
}

#[test]
fn ply_binary_written_by_hand() {
    let header = "\
ply
format binary_little_endian 1.0
element vertex 3
property double x
property double y
property double z
property short skipme
property float red
property float green
property float blue
element edge 1
property int vertex1
property int vertex2
element face 1
property list uint uint vertex_index
end_header
";
    let mut b = header.as_bytes().to_vec();
    let pts = [[0.0f64, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]];
    for (i, p) in pts.iter().enumerate() {
        for x in p {
            b.extend_from_slice(&x.to_le_bytes());
        }
        b.extend_from_slice(&(-7i16).to_le_bytes());
        for c in 0..3 {
            push_f32(&mut b, if c == i { 1.0 } else { 0.0 });
        }
    }
    b.extend_from_slice(&0i32.to_le_bytes());
    b.extend_from_slice(&1i32.to_le_bytes());
    b.extend_from_slice(&3u32.to_le_bytes());
    for k in [0u32, 1, 2] {
        b.extend_from_slice(&k.to_le_bytes());
    }
    let m = parse_ply(&b).unwrap();
    assert_eq!(
        m.v,
        pts.iter()
            .map(|p| DVec3::from_array(*p))
            .collect::<Vec<_>>()
    );
    assert_eq!(m.f, vec![[0, 1, 2]]);
    assert_eq!(m.color.as_ref().unwrap()[2], Vec3::Z);
    assert!((area(&m) - 2.0).abs() < 1e-12);

    // Same file, big endian.
    let mut be = header
        .replace("binary_little_endian", "binary_big_endian")
        .into_bytes();
    for p in &pts {
        for x in p {
            be.extend_from_slice(&x.to_be_bytes());
        }
        be.extend_from_slice(&(-7i16).to_be_bytes());
        for _ in 0..3 {
            be.extend_from_slice(&0.5f32.to_be_bytes());
        }
    }
    be.extend_from_slice(&[0; 8]);
    be.extend_from_slice(&3u32.to_be_bytes());
    for k in [0u32, 1, 2] {
        be.extend_from_slice(&k.to_be_bytes());
    }
    let m2 = parse_ply(&be).unwrap();
    assert_eq!(m2.v, m.v);
    assert_eq!(m2.color.unwrap()[0], Vec3::splat(0.5));
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Load `bytes` saved as `name`; the error must be `want` and name the file.
fn expect_error(dir: &Path, name: &str, bytes: &[u8], want: fn(&MeshErrorKind) -> bool) {
    let path = write(dir, name, bytes);
    let err = io::load(&path).expect_err(name);
    assert!(want(&err.kind), "{name}: unexpected error {err}");
    assert!(
        err.to_string().contains(name),
        "{name}: message lacks file name: {err}"
    );
    assert_eq!(err.path.as_deref(), Some(path.as_path()));
}

#[test]
fn bad_inputs_give_the_right_error_kinds() {
    use MeshErrorKind as K;
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    expect_error(d, "empty.obj", b"", |k| *k == K::Empty);
    expect_error(d, "blank.off", b"  \n\n", |k| *k == K::Empty);
    expect_error(d, "empty.ply", b"", |k| *k == K::Empty);
    expect_error(d, "empty.glb", b"", |k| *k == K::Empty);
    expect_error(
        d,
        "mesh.stl",
        b"solid x",
        |k| matches!(k, K::UnsupportedFormat(e) if e == "stl"),
    );
    expect_error(d, "points.obj", b"v 0 0 0\nv 1 0 0\n", |k| *k == K::NoFaces);
    expect_error(
        d,
        "nan.obj",
        b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
        |k| *k == K::NonFinite(1),
    );
    expect_error(
        d,
        "inf.off",
        b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 inf 0\n3 0 1 2\n",
        |k| *k == K::NonFinite(2),
    );
    expect_error(
        d,
        "range.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n",
        |k| matches!(k, K::IndexOutOfRange { index: 3, n: 3, .. }),
    );
    expect_error(
        d,
        "range.off",
        b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 -1\n",
        |k| {
            matches!(
                k,
                K::IndexOutOfRange {
                    index: -1,
                    n: 3,
                    ..
                }
            )
        },
    );
    let ply_range = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n";
    expect_error(d, "range.ply", ply_range, |k| {
        matches!(k, K::IndexOutOfRange { index: 3, .. })
    });
    expect_error(
        d,
        "zero.obj",
        b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n",
        |k| *k == K::ZeroArea,
    );
    expect_error(
        d,
        "zero.off",
        b"OFF\n3 1 0\n1 1 1\n1 1 1\n1 1 1\n3 0 1 2\n",
        |k| *k == K::ZeroArea,
    );
    expect_error(d, "short.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n", |k| {
        matches!(k, K::Truncated(_))
    });
    let ply_short = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0";
    expect_error(d, "short.ply", ply_short, |k| matches!(k, K::Truncated(_)));
    expect_error(
        d,
        "noend.ply",
        b"ply\nformat ascii 1.0\nelement vertex 3\n",
        |k| matches!(k, K::Truncated(_)),
    );
    expect_error(d, "short.glb", b"glTF\x02\0\0\0\xff\0\0\0JSON", |k| {
        matches!(k, K::Truncated(_))
    });
    expect_error(d, "bad.obj", b"v 0 0 zero\n", |k| {
        matches!(k, K::Parse { line: 1, .. })
    });
    expect_error(
        d,
        "bad2.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2\n",
        |k| matches!(k, K::Parse { line: 5, .. }),
    );
    expect_error(
        d,
        "bad.gltf",
        b"{\"asset\": {\"version\": \"2.0\"}, \"nodes\": [}",
        |k| matches!(k, K::Parse { .. }),
    );
    expect_error(d, "notply.ply", b"hello\n", |k| {
        matches!(k, K::Parse { .. })
    });
    // A glTF without any triangles.
    expect_error(d, "nomesh.gltf", br#"{"asset": {"version": "2.0"}}"#, |k| {
        *k == K::NoFaces
    });
    // External buffer that does not exist: an I/O error naming both files.
    let gltf = br#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":36,"uri":"gone.bin"}]}"#;
    let path = write(d, "ext.gltf", gltf);
    let err = io::load(&path).unwrap_err();
    assert!(matches!(err.kind, K::Io(_)), "{err}");
    assert!(
        err.to_string().contains("ext.gltf") && err.to_string().contains("gone.bin"),
        "{err}"
    );
    // Missing file.
    let err = io::load(&d.join("nope.ply")).unwrap_err();
    assert!(matches!(err.kind, K::Io(_)) && err.to_string().contains("nope.ply"));
}

#[test]
fn validate_checks_attributes() {
    let mut m = Mesh::new(vec![DVec3::ZERO, DVec3::X, DVec3::Y], vec![[0, 1, 2]]);
    assert!(io::validate(&m).is_ok());
    m.color = Some(vec![Vec3::ONE; 2]);
    assert!(matches!(io::validate(&m), Err(MeshErrorKind::Invalid(_))));
    m.color = None;
    m.uv = Some(vec![Vec2::ZERO]);
    m.f_uv = Some(vec![[0, 0, 1]]);
    assert!(matches!(io::validate(&m), Err(MeshErrorKind::Invalid(_))));
    assert_eq!(io::validate(&Mesh::default()), Err(MeshErrorKind::Empty));
}

#[test]
fn save_rejects_unknown_extensions() {
    let d = tempfile::tempdir().unwrap();
    let m = Mesh::new(vec![DVec3::ZERO, DVec3::X, DVec3::Y], vec![[0, 1, 2]]);
    for name in ["a.stl", "a.off", "a.gltf", "a"] {
        let err = io::save(&d.path().join(name), &m).unwrap_err();
        assert!(
            matches!(err.kind, MeshErrorKind::UnsupportedFormat(_)),
            "{name}: {err}"
        );
        assert!(err.to_string().contains(name));
    }
    // Invalid meshes are refused, not written.
    let bad = Mesh::new(vec![DVec3::ZERO], vec![[0, 1, 2]]);
    let err = io::save(&d.path().join("bad.ply"), &bad).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::IndexOutOfRange { .. }));
    assert!(!d.path().join("bad.ply").exists());
}

#[test]
fn atomic_write_replaces_and_leaves_no_temp_files() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("x.bin");
    io::atomic_write(&p, b"first").unwrap();
    io::atomic_write(&p, b"second").unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"second");
    let names: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
    // Missing directory: an I/O error naming the file.
    let err = io::atomic_write(&d.path().join("no/such/dir.bin"), b"x").unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::Io(_)) && err.to_string().contains("dir.bin"));
}
