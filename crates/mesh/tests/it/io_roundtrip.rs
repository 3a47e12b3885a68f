//! Every writer followed by its reader gives the mesh back.

use glam::{DMat4, DQuat, DVec3, Vec2, Vec3};
use stablescore_mesh::io;
use stablescore_mesh::{Mesh, Skin};

/// A unit cube with per-face UV charts (24 UV points, so every edge is a seam).
fn textured_cube() -> Mesh {
    let v: Vec<DVec3> = (0..8)
        .map(|i| DVec3::new((i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64))
        .collect();
    // Quads (counter-clockwise from outside).
    let quads = [
        [0, 2, 3, 1], // z = 0
        [4, 5, 7, 6], // z = 1
        [0, 1, 5, 4], // y = 0
        [2, 6, 7, 3], // y = 1
        [0, 4, 6, 2], // x = 0
        [1, 3, 7, 5], // x = 1
    ];
    let mut f = Vec::new();
    let mut f_uv = Vec::new();
    let mut uv = Vec::new();
    for (q, quad) in quads.iter().enumerate() {
        let base = uv.len() as u32;
        let (ox, oy) = ((q % 3) as f32 / 3.0, (q / 3) as f32 / 2.0);
        for c in [[0.0, 0.0], [0.3, 0.0], [0.3, 0.45], [0.0, 0.45]] {
            uv.push(Vec2::new(ox + c[0], oy + c[1]));
        }
        f.push([quad[0], quad[1], quad[2]]);
        f.push([quad[0], quad[2], quad[3]]);
        f_uv.push([base, base + 1, base + 2]);
        f_uv.push([base, base + 2, base + 3]);
    }
    let mut m = Mesh::new(v, f);
    m.uv = Some(uv);
    m.f_uv = Some(f_uv);
    m
}

fn coloured(mut m: Mesh) -> Mesh {
    m.color = Some(
        m.v.iter()
            .map(|p| Vec3::new(p.x as f32, p.y as f32 * 0.5, 1.0 - p.z as f32))
            .collect(),
    );
    m
}

/// The UV of every corner, for comparing meshes whose UV lists differ in order.
fn corner_uvs(m: &Mesh) -> Vec<Vec2> {
    let (uv, f_uv) = (m.uv.as_ref().unwrap(), m.f_uv.as_ref().unwrap());
    f_uv.iter().flatten().map(|&k| uv[k as usize]).collect()
}

fn corner_positions(m: &Mesh) -> Vec<DVec3> {
    m.f.iter().flatten().map(|&k| m.v[k as usize]).collect()
}

#[test]
fn obj_round_trip_with_uvs_colours_and_texture() {
    let d = tempfile::tempdir().unwrap();
    let mut m = coloured(textured_cube());
    m.v.iter_mut()
        .for_each(|p| *p = *p * 0.1 + DVec3::new(1.0 / 3.0, -2.5e-7, 1e5));
    m.texture = Some(image::RgbaImage::from_fn(8, 4, |x, y| {
        image::Rgba([x as u8, y as u8, 200, 255])
    }));
    let path = d.path().join("cube.obj");
    io::save(&path, &m).unwrap();
    assert!(d.path().join("cube.mtl").exists());
    assert!(d.path().join("cube_texture.png").exists());
    let back = io::load(&path).unwrap();
    // Positions are written losslessly (shortest round-trip formatting).
    assert_eq!(back.v, m.v);
    assert_eq!(back.f, m.f);
    assert_eq!(back.uv, m.uv);
    assert_eq!(back.f_uv, m.f_uv);
    assert_eq!(back.color, m.color);
    assert_eq!(back.texture, m.texture);
}

#[test]
fn ply_binary_round_trip_with_colours() {
    let d = tempfile::tempdir().unwrap();
    let mut m = coloured(textured_cube());
    m.uv = None;
    m.f_uv = None;
    // Colours that survive 8-bit quantisation exactly.
    m.color = Some(
        (0..8)
            .map(|i| Vec3::new(i as f32 * 30.0 / 255.0, 1.0, 0.0))
            .collect(),
    );
    let path = d.path().join("cube.ply");
    io::save(&path, &m).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.starts_with(b"ply\nformat binary_little_endian 1.0\n"));
    let back = io::load(&path).unwrap();
    assert_eq!(back.v, m.v);
    assert_eq!(back.f, m.f);
    assert_eq!(back.color, m.color);
    assert!(back.uv.is_none());
}

#[test]
fn ply_round_trip_uvs_per_vertex_and_per_corner() {
    // Per-corner (seams): written as a face texcoord list.
    let m = textured_cube();
    let back = io::parse_ply(&io::ply_to_bytes(&m).unwrap()).unwrap();
    assert_eq!(back.f, m.f);
    assert_eq!(corner_uvs(&back), corner_uvs(&m));
    // Per-vertex: written as vertex s t.
    let mut m = textured_cube();
    m.uv = Some(
        m.v.iter()
            .map(|p| Vec2::new(p.x as f32, p.y as f32 * 0.5))
            .collect(),
    );
    m.f_uv = Some(m.f.clone());
    let bytes = io::ply_to_bytes(&m).unwrap();
    assert!(String::from_utf8_lossy(&bytes).contains("property float s"));
    let back = io::parse_ply(&bytes).unwrap();
    assert_eq!(back.uv, m.uv);
    assert_eq!(back.f_uv, m.f_uv);
}

/// A two-joint skin over the cube: joint 0 at the origin, joint 1 (child) at z = 1,
/// rotated, with a non-trivial rest transform.
fn skin_for(m: &Mesh) -> Skin {
    let w0 =
        DMat4::from_rotation_translation(DQuat::from_rotation_y(0.3), DVec3::new(0.1, 0.2, 0.0));
    let w1 = w0
        * DMat4::from_scale_rotation_translation(
            DVec3::splat(1.0),
            DQuat::from_rotation_x(-0.4),
            DVec3::new(0.0, 0.0, 1.0),
        );
    Skin {
        joint_names: vec!["hips".into(), "spine".into()],
        parents: vec![None, Some(0)],
        inverse_bind: vec![w0.inverse(), w1.inverse()],
        joints: m.v.iter().map(|_| [0, 1, 0, 0]).collect(),
        weights: m
            .v
            .iter()
            .map(|p| {
                let t = p.z as f32 * 0.5 + 0.25;
                [1.0 - t, t, 0.0, 0.0]
            })
            .collect(),
    }
}

#[test]
fn glb_round_trip_with_uvs_colours_texture_and_skin() {
    let d = tempfile::tempdir().unwrap();
    let mut m = coloured(textured_cube());
    m.texture = Some(image::RgbaImage::from_fn(5, 3, |x, y| {
        image::Rgba([x as u8 * 50, y as u8 * 80, 9, 255])
    }));
    m.skin = Some(skin_for(&m));
    let path = d.path().join("cube.glb");
    io::save(&path, &m).unwrap();
    let back = io::load(&path).unwrap();
    // Seams split vertices (8 corners x 3 charts each = 24), positions per corner kept.
    assert_eq!(back.n_vertices(), 24);
    assert_eq!(back.n_faces(), m.n_faces());
    for (a, b) in corner_positions(&back).iter().zip(corner_positions(&m)) {
        assert!(a.distance(b) < 1e-6, "{a} vs {b}");
    }
    for (a, b) in corner_uvs(&back).iter().zip(corner_uvs(&m)) {
        assert!(a.distance(b) < 1e-6, "{a} vs {b}");
    }
    // The first 8 output vertices are the input vertices.
    for i in 0..8 {
        assert!(back.v[i].distance(m.v[i]) < 1e-6);
        assert!(back.color.as_ref().unwrap()[i].distance(m.color.as_ref().unwrap()[i]) < 1e-6);
    }
    assert_eq!(back.texture, m.texture);
    let (s, s0) = (back.skin.as_ref().unwrap(), m.skin.as_ref().unwrap());
    assert_eq!(s.joint_names, s0.joint_names);
    assert_eq!(s.parents, s0.parents);
    for (a, b) in s.inverse_bind.iter().zip(&s0.inverse_bind) {
        assert!(a.abs_diff_eq(*b, 1e-5), "{a} vs {b}");
    }
    for i in 0..8 {
        assert_eq!(s.joints[i], s0.joints[i]);
        for k in 0..4 {
            assert!((s.weights[i][k] - s0.weights[i][k]).abs() < 1e-6);
        }
    }
}

#[test]
fn glb_without_uvs_keeps_vertex_numbers() {
    let mut m = textured_cube();
    m.uv = None;
    m.f_uv = None;
    let bytes = io::glb_to_bytes(&m).unwrap();
    assert_eq!(&bytes[..4], b"glTF");
    assert_eq!(
        u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
        bytes.len()
    );
    let back = io::parse_gltf(&bytes, None).unwrap();
    assert_eq!(back.f, m.f);
    for (a, b) in back.v.iter().zip(&m.v) {
        assert!(a.distance(*b) < 1e-7);
    }
    assert!(back.uv.is_none() && back.color.is_none() && back.skin.is_none());
}

#[test]
fn gltf_reader_accepts_its_own_json_through_the_crate() {
    // The document written by glb_to_bytes is valid for the gltf crate's validator.
    let mut m = coloured(textured_cube());
    m.skin = Some(skin_for(&m));
    m.texture = Some(image::RgbaImage::new(2, 2));
    let bytes = io::glb_to_bytes(&m).unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).expect("gltf crate validates the GLB");
    assert_eq!(gltf.skins().count(), 1);
    assert_eq!(gltf.nodes().count(), 3);
    assert_eq!(gltf.materials().count(), 1);
}
