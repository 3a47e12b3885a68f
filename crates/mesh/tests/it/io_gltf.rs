//! glTF reader on hand-written documents: node transforms, data URIs, external
//! buffers, strips / fans, normalized colours, sparse accessors, skins.

use glam::{DMat4, DQuat, DVec3, Vec2, Vec3};
use stablescore_mesh::MeshErrorKind;
use stablescore_mesh::io::{self, base64, parse_gltf};

/// Binary blob: positions of a right triangle (3 x vec3 f32, bytes 0..36), u16 indices
/// (36..42, padded to 44), TEXCOORD_0 (44..68), COLOR_0 as normalized u8 vec4 (68..80).
fn triangle_blob() -> Vec<u8> {
    let mut b = Vec::new();
    for p in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for x in p {
            b.extend_from_slice(&x.to_le_bytes());
        }
    }
    for i in [0u16, 1, 2, 0] {
        b.extend_from_slice(&i.to_le_bytes());
    }
    for t in [[0.0f32, 0.0], [1.0, 0.0], [0.0, 0.25]] {
        for x in t {
            b.extend_from_slice(&x.to_le_bytes());
        }
    }
    b.extend_from_slice(&[255, 0, 0, 255, 0, 255, 0, 255, 0, 0, 51, 255]);
    b
}

fn accessors_json() -> &'static str {
    r#""bufferViews": [
        {"buffer": 0, "byteOffset": 0, "byteLength": 36},
        {"buffer": 0, "byteOffset": 36, "byteLength": 6},
        {"buffer": 0, "byteOffset": 44, "byteLength": 24},
        {"buffer": 0, "byteOffset": 68, "byteLength": 12}
    ],
    "accessors": [
        {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"},
        {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"},
        {"bufferView": 2, "componentType": 5126, "count": 3, "type": "VEC2"},
        {"bufferView": 3, "componentType": 5121, "normalized": true, "count": 3, "type": "VEC4"}
    ],
    "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 2, "COLOR_0": 3}, "indices": 1}]}]"#
}

fn document(buffer_uri: &str, nodes: &str, scenes: &str) -> String {
    format!(
        r#"{{"asset": {{"version": "2.0"}},
    "buffers": [{{"byteLength": 80, "uri": "{buffer_uri}"}}],
    {},
    "nodes": {nodes},
    {scenes}}}"#,
        accessors_json()
    )
}

fn data_uri(bytes: &[u8]) -> String {
    format!(
        "data:application/octet-stream;base64,{}",
        base64::encode(bytes)
    )
}

#[test]
fn node_transforms_are_applied_and_primitives_merged() {
    // Node 0: translated copy. Node 1: scaled parent of node 2, a rotated + translated copy.
    let nodes = r#"[
        {"mesh": 0, "translation": [10, 0, 0]},
        {"scale": [2, 2, 2], "children": [2]},
        {"mesh": 0, "rotation": [0, 0, 0.7071067811865476, 0.7071067811865476], "translation": [0, 0, 1]},
        {"mesh": 0, "translation": [99, 99, 99]}
    ]"#;
    let scenes = r#""scene": 0, "scenes": [{"nodes": [0, 1]}, {"nodes": [3]}]"#;
    let json = document(&data_uri(&triangle_blob()), nodes, scenes);
    let m = parse_gltf(json.as_bytes(), None).unwrap();
    // Only the default scene: node 3 is not drawn.
    assert_eq!(m.n_vertices(), 6);
    assert_eq!(m.f, vec![[0, 1, 2], [3, 4, 5]]);
    let expect = [
        DVec3::new(10.0, 0.0, 0.0),
        DVec3::new(11.0, 0.0, 0.0),
        DVec3::new(10.0, 1.0, 0.0),
        // W = S(2) * (T(0,0,1) R_z(90)): (x, y, z) -> 2 * (-y, x, z + 1)
        DVec3::new(0.0, 0.0, 2.0),
        DVec3::new(0.0, 2.0, 2.0),
        DVec3::new(-2.0, 0.0, 2.0),
    ];
    for (a, b) in m.v.iter().zip(&expect) {
        assert!(a.distance(*b) < 1e-6, "{a} vs {b}");
    }
    // UVs flipped to v-up, colours normalized.
    let uv = m.uv.as_ref().unwrap();
    assert_eq!(uv[2], Vec2::new(0.0, 0.75));
    assert_eq!(uv[5], Vec2::new(0.0, 0.75));
    assert_eq!(m.f_uv.as_ref().unwrap(), &m.f);
    let c = m.color.as_ref().unwrap();
    assert_eq!(c[1], Vec3::new(0.0, 1.0, 0.0));
    assert!((c[2].z - 0.2).abs() < 1e-6);

    // Without a default scene all scenes are drawn.
    let json = document(
        &data_uri(&triangle_blob()),
        nodes,
        r#""scenes": [{"nodes": [0, 1]}, {"nodes": [3]}]"#,
    );
    assert_eq!(parse_gltf(json.as_bytes(), None).unwrap().n_faces(), 3);
}

#[test]
fn node_matrix_and_external_buffer() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("tri angle.bin"), triangle_blob()).unwrap();
    // Column-major matrix: translation (1, 2, 3), scale 3 on x.
    let nodes = r#"[{"mesh": 0, "matrix": [3,0,0,0, 0,1,0,0, 0,0,1,0, 1,2,3,1]}]"#;
    let json = document("tri%20angle.bin", nodes, r#""scenes": [{"nodes": [0]}]"#);
    let path = d.path().join("scene.GLTF");
    std::fs::write(&path, &json).unwrap();
    let m = io::load(&path).unwrap();
    assert!(m.v[1].distance(DVec3::new(4.0, 2.0, 3.0)) < 1e-6);
    // From bytes without a base directory the external buffer cannot be found.
    let err = parse_gltf(json.as_bytes(), None).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::Invalid(_)));
    // A buffer shorter than its byteLength is truncated.
    std::fs::write(d.path().join("tri angle.bin"), &triangle_blob()[..50]).unwrap();
    let err = io::load(&path).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::Truncated(_)), "{err}");
    assert!(err.to_string().contains("scene.GLTF"));
}

#[test]
fn strips_fans_and_non_triangle_modes() {
    // Four positions of a unit square (strip order), no indices.
    let mut b = Vec::new();
    for p in [
        [0.0f32, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [1.0, 1.0, 0.0],
    ] {
        for x in p {
            b.extend_from_slice(&x.to_le_bytes());
        }
    }
    let json = format!(
        r#"{{"asset": {{"version": "2.0"}},
        "buffers": [{{"byteLength": 48, "uri": "{}"}}],
        "bufferViews": [{{"buffer": 0, "byteLength": 48}}],
        "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3"}}],
        "meshes": [{{"primitives": [
            {{"attributes": {{"POSITION": 0}}, "mode": 5}},
            {{"attributes": {{"POSITION": 0}}, "mode": 6}},
            {{"attributes": {{"POSITION": 0}}, "mode": 1}}
        ]}}],
        "nodes": [{{"mesh": 0}}]}}"#,
        data_uri(&b)
    );
    let m = parse_gltf(json.as_bytes(), None).unwrap();
    // Strip (spec: p_i = v_i, v_{i+1+i%2}, v_{i+2-i%2}): (0,1,2), (1,3,2); fan: (0,1,2), (0,2,3); lines skipped. No scenes: root nodes.
    assert_eq!(m.f, vec![[0, 1, 2], [1, 3, 2], [4, 5, 6], [4, 6, 7]]);
    // Strip triangles keep a consistent (counter-clockwise, +z) orientation.
    for i in 0..2 {
        let [a, bb, c] = m.tri(i);
        assert!((bb - a).cross(c - a).z > 0.0);
    }
}

#[test]
fn sparse_accessor_and_strided_view() {
    // Interleaved positions (stride 16: xyz + 4 bytes padding), base all zero except the
    // sparse override that moves vertex 2.
    let mut b = Vec::new();
    for p in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0]] {
        for x in p {
            b.extend_from_slice(&x.to_le_bytes());
        }
        b.extend_from_slice(&[0xAA; 4]);
    }
    // sparse indices (u8 [2], padded to 4) at 48, values (vec3 f32) at 52.
    b.extend_from_slice(&[2, 0, 0, 0]);
    for x in [0.0f32, 1.0, 0.0] {
        b.extend_from_slice(&x.to_le_bytes());
    }
    let json = format!(
        r#"{{"asset": {{"version": "2.0"}},
        "buffers": [{{"byteLength": {}, "uri": "{}"}}],
        "bufferViews": [{{"buffer": 0, "byteLength": 48, "byteStride": 16}},
                        {{"buffer": 0, "byteOffset": 48, "byteLength": 1}},
                        {{"buffer": 0, "byteOffset": 52, "byteLength": 12}}],
        "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
            "sparse": {{"count": 1, "indices": {{"bufferView": 1, "componentType": 5121}},
                       "values": {{"bufferView": 2}}}}}}],
        "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}}}]}}],
        "nodes": [{{"mesh": 0}}], "scenes": [{{"nodes": [0]}}], "scene": 0}}"#,
        b.len(),
        data_uri(&b)
    );
    let m = parse_gltf(json.as_bytes(), None).unwrap();
    assert_eq!(m.v, vec![DVec3::ZERO, DVec3::X, DVec3::Y]);
}

#[test]
fn skinned_mesh_is_posed_at_rest_and_skin_is_kept() {
    // Joint node 1 (root, translated) with child joint node 2. The mesh node has a
    // transform that must be ignored for the skinned primitive. IBMs are the inverses
    // of the joint world matrices times a mesh-space offset M (T(0,0,5)), so the rest
    // pose is p_rest = W_j IBM_j p = M^-1 p... use IBM_j = W_j^-1 * M.
    let w1 = DMat4::from_translation(DVec3::new(1.0, 0.0, 0.0));
    let w2 = w1
        * DMat4::from_rotation_translation(DQuat::from_rotation_z(0.5), DVec3::new(0.0, 2.0, 0.0));
    let m_off = DMat4::from_translation(DVec3::new(0.0, 0.0, 5.0));
    let ibm = [w1.inverse() * m_off, w2.inverse() * m_off];
    let mut b = triangle_blob();
    b.truncate(44); // positions + indices
    // JOINTS_0 u8 vec4 at 44 (12 bytes), WEIGHTS_0 f32 vec4 at 56 (48 bytes), IBM at 104.
    b.extend_from_slice(&[0, 1, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0]);
    for w in [
        [0.5f32, 0.5, 0.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [0.25, 0.75, 0.0, 0.0],
    ] {
        for x in w {
            b.extend_from_slice(&x.to_le_bytes());
        }
    }
    for m in &ibm {
        for x in m.as_mat4().to_cols_array() {
            b.extend_from_slice(&x.to_le_bytes());
        }
    }
    let json = format!(
        r#"{{"asset": {{"version": "2.0"}},
        "buffers": [{{"byteLength": {}, "uri": "{}"}}],
        "bufferViews": [{{"buffer": 0, "byteLength": 36}}, {{"buffer": 0, "byteOffset": 36, "byteLength": 6}},
            {{"buffer": 0, "byteOffset": 44, "byteLength": 12}}, {{"buffer": 0, "byteOffset": 56, "byteLength": 48}},
            {{"buffer": 0, "byteOffset": 104, "byteLength": 128}}],
        "accessors": [
            {{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}},
            {{"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}},
            {{"bufferView": 2, "componentType": 5121, "count": 3, "type": "VEC4"}},
            {{"bufferView": 3, "componentType": 5126, "count": 3, "type": "VEC4"}},
            {{"bufferView": 4, "componentType": 5126, "count": 2, "type": "MAT4"}}],
        "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0, "JOINTS_0": 2, "WEIGHTS_0": 3}}, "indices": 1}}]}}],
        "skins": [{{"joints": [1, 2], "inverseBindMatrices": 4}}],
        "nodes": [{{"mesh": 0, "skin": 0, "translation": [100, 0, 0]}},
                  {{"name": "root", "translation": [1, 0, 0], "children": [2]}},
                  {{"name": "tip", "rotation": [0, 0, {}, {}], "translation": [0, 2, 0]}}],
        "scenes": [{{"nodes": [0, 1]}}], "scene": 0}}"#,
        b.len(),
        data_uri(&b),
        (0.25f64).sin(),
        (0.25f64).cos(),
    );
    let m = parse_gltf(json.as_bytes(), None).unwrap();
    // W_j IBM_j = M for both joints: every vertex is moved by +5 in z, and the mesh
    // node's translation is ignored.
    let expect = [
        DVec3::new(0.0, 0.0, 5.0),
        DVec3::new(1.0, 0.0, 5.0),
        DVec3::new(0.0, 1.0, 5.0),
    ];
    for (a, e) in m.v.iter().zip(&expect) {
        assert!(a.distance(*e) < 1e-5, "{a} vs {e}");
    }
    let s = m.skin.as_ref().unwrap();
    assert_eq!(s.joint_names, vec!["root".to_string(), "tip".to_string()]);
    assert_eq!(s.parents, vec![None, Some(0)]);
    assert_eq!(s.joints[1], [1, 0, 0, 0]);
    assert_eq!(s.weights[2], [0.25, 0.75, 0.0, 0.0]);
    // Stored inverse binds are the inverse joint rest world matrices.
    assert!(s.inverse_bind[1].abs_diff_eq(w2.inverse(), 1e-5));
}

#[test]
fn glb_binary_chunk_is_used() {
    // A GLB assembled by hand around the triangle blob.
    let json = format!(
        r#"{{"asset": {{"version": "2.0"}}, "buffers": [{{"byteLength": 80}}], {},
        "nodes": [{{"mesh": 0}}], "scenes": [{{"nodes": [0]}}]}}"#,
        accessors_json()
    );
    let glb = crate::common::glb(json, &triangle_blob());
    // The padded JSON chunk's length.
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let m = parse_gltf(&glb, None).unwrap();
    assert_eq!(m.n_faces(), 1);
    assert_eq!(m.v[2], DVec3::Y);
    // Dropping the BIN chunk: the buffer has no data.
    let mut no_bin = glb[..12 + 8 + json_len].to_vec();
    no_bin[8..12].copy_from_slice(&((12 + 8 + json_len) as u32).to_le_bytes());
    let err = parse_gltf(&no_bin, None).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::Invalid(_)), "{err}");
}

#[test]
fn bad_gltf_references_are_errors() {
    let blob = data_uri(&triangle_blob());
    // Index out of range in the index buffer: make the index accessor read u16 [0,1,2,0]
    // with a primitive of only... use a triangle referencing vertex 3 instead.
    let mut b = triangle_blob();
    b[40..42].copy_from_slice(&7u16.to_le_bytes());
    let json = document(
        &data_uri(&b),
        r#"[{"mesh": 0}]"#,
        r#""scenes": [{"nodes": [0]}]"#,
    );
    let err = parse_gltf(json.as_bytes(), None).unwrap_err();
    assert!(
        matches!(
            err.kind,
            MeshErrorKind::IndexOutOfRange { index: 7, n: 3, .. }
        ),
        "{err}"
    );
    // A mesh index that does not exist.
    let json = document(&blob, r#"[{"mesh": 4}]"#, r#""scenes": [{"nodes": [0]}]"#);
    assert!(matches!(
        parse_gltf(json.as_bytes(), None).unwrap_err().kind,
        MeshErrorKind::Invalid(_)
    ));
    // A node cycle.
    let json = document(
        &blob,
        r#"[{"mesh": 0, "children": [1]}, {"children": [0]}]"#,
        r#""scenes": [{"nodes": [0]}]"#,
    );
    assert!(matches!(
        parse_gltf(json.as_bytes(), None).unwrap_err().kind,
        MeshErrorKind::Invalid(_)
    ));
    // Accessor reading past its view.
    let json = document(&blob, r#"[{"mesh": 0}]"#, r#""scenes": [{"nodes": [0]}]"#).replace(
        r#""count": 3, "type": "VEC3""#,
        r#""count": 4, "type": "VEC3""#,
    );
    assert!(matches!(
        parse_gltf(json.as_bytes(), None).unwrap_err().kind,
        MeshErrorKind::Truncated(_)
    ));
}
