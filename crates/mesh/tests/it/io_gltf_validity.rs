//! GLB writer output against the glTF 2.0 rules that the Khronos glTF-Validator
//! (`scripts/validate-gltf.sh`) reported as errors on meshes the writer accepted: each
//! test writes a GLB and checks the property on the written file itself (JSON chunk and
//! binary chunk decoded here, independently of the crate's reader).
//!
//! - `ACCESSOR_WEIGHTS_NON_NORMALIZED` (sum 0 on unskinned vertices, sums != 1),
//!   `ACCESSOR_WEIGHTS_NEGATIVE`, `ACCESSOR_JOINTS_INDEX_DUPLICATE`;
//! - `SKIN_NO_COMMON_ROOT` (several root joints);
//! - `ACCESSOR_NON_CLAMPED` (float COLOR_0 outside 0..1);
//! - rest pose: inverse bind matrices consistent with the written joint nodes
//!   (`W_j IBM_j = I`) also when the input IBMs hold shear, which TRS nodes cannot.

use glam::{DMat4, DQuat, DVec3, Mat4, Quat, Vec3};
use serde_json::Value;
use stablescore_mesh::io;
use stablescore_mesh::{Mesh, Skin};

/// An `n x n` grid of unit squares in the z = 0 plane, two triangles each.
fn grid(n: usize) -> Mesh {
    let mut v = Vec::new();
    let mut f = Vec::new();
    for i in 0..=n {
        for j in 0..=n {
            v.push(DVec3::new(i as f64, j as f64, 0.0));
        }
    }
    let id = |i: usize, j: usize| (i * (n + 1) + j) as u32;
    for i in 0..n {
        for j in 0..n {
            f.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            f.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    Mesh::new(v, f)
}

/// A skin with the given parents (joint `j` at x = j), and per-vertex rows from `row`.
fn skin(
    m: &Mesh,
    parents: Vec<Option<usize>>,
    row: impl Fn(usize) -> ([u16; 4], [f32; 4]),
) -> Skin {
    let nj = parents.len();
    Skin {
        joint_names: (0..nj).map(|j| format!("joint{j}")).collect(),
        parents,
        inverse_bind: (0..nj)
            .map(|j| DMat4::from_translation(DVec3::new(-(j as f64), 0.0, 0.0)))
            .collect(),
        joints: (0..m.v.len()).map(|i| row(i).0).collect(),
        weights: (0..m.v.len()).map(|i| row(i).1).collect(),
    }
}

/// A written GLB, decoded: its JSON and its BIN chunk.
struct Glb {
    json: Value,
    bin: Vec<u8>,
}

impl Glb {
    fn parse(bytes: &[u8]) -> Glb {
        assert_eq!(&bytes[..4], b"glTF");
        let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let json_len = u32_at(12);
        assert_eq!(&bytes[16..20], b"JSON");
        let json = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
        let bin_at = 20 + json_len;
        assert_eq!(&bytes[bin_at + 4..bin_at + 8], b"BIN\0");
        let bin = bytes[bin_at + 8..bin_at + 8 + u32_at(bin_at)].to_vec();
        Glb { json, bin }
    }

    fn of(mesh: &Mesh) -> Glb {
        Glb::parse(&io::glb_to_bytes(mesh).unwrap())
    }

    /// Raw bytes of accessor `a` (tightly packed views, as the writer makes them).
    fn accessor_bytes(&self, a: usize) -> &[u8] {
        let acc = &self.json["accessors"][a];
        let view = &self.json["bufferViews"][acc["bufferView"].as_u64().unwrap() as usize];
        assert!(view.get("byteStride").is_none());
        let start = view["byteOffset"].as_u64().unwrap_or(0) as usize;
        &self.bin[start..start + view["byteLength"].as_u64().unwrap() as usize]
    }

    fn attribute(&self, name: &str) -> usize {
        self.json["meshes"][0]["primitives"][0]["attributes"][name]
            .as_u64()
            .unwrap_or_else(|| panic!("no {name} attribute")) as usize
    }

    /// The components of accessor `a`, which must be of `component_type`, decoded from
    /// `N` little-endian bytes each.
    fn components<T, const N: usize>(
        &self,
        a: usize,
        component_type: u32,
        decode: fn([u8; N]) -> T,
    ) -> Vec<T> {
        assert_eq!(self.json["accessors"][a]["componentType"], component_type);
        self.accessor_bytes(a)
            .chunks_exact(N)
            .map(|b| decode(b.try_into().unwrap()))
            .collect()
    }

    fn f32s(&self, a: usize) -> Vec<f32> {
        self.components(a, 5126, f32::from_le_bytes)
    }

    fn u16s(&self, a: usize) -> Vec<u16> {
        self.components(a, 5123, u16::from_le_bytes)
    }

    /// `(JOINTS_0, WEIGHTS_0)` rows per written vertex.
    fn skin_rows(&self) -> Vec<([u16; 4], [f32; 4])> {
        let j = self.u16s(self.attribute("JOINTS_0"));
        let w = self.f32s(self.attribute("WEIGHTS_0"));
        j.chunks_exact(4)
            .zip(w.chunks_exact(4))
            .map(|(j, w)| (j.try_into().unwrap(), w.try_into().unwrap()))
            .collect()
    }

    fn nodes(&self) -> &Vec<Value> {
        self.json["nodes"].as_array().unwrap()
    }

    /// Parent node of every node.
    fn node_parents(&self) -> Vec<Option<usize>> {
        let mut parent = vec![None; self.nodes().len()];
        for (i, n) in self.nodes().iter().enumerate() {
            for c in n["children"].as_array().into_iter().flatten() {
                parent[c.as_u64().unwrap() as usize] = Some(i);
            }
        }
        parent
    }

    /// Local matrix of a node, `T R S` (the writer uses TRS only).
    fn local(&self, i: usize) -> Mat4 {
        let n = &self.nodes()[i];
        assert!(n.get("matrix").is_none());
        let arr = |key: &str, default: &[f32]| -> Vec<f32> {
            n.get(key).map_or(default.to_vec(), |v| {
                v.as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap() as f32)
                    .collect()
            })
        };
        let (t, r, s) = (
            arr("translation", &[0.0; 3]),
            arr("rotation", &[0.0, 0.0, 0.0, 1.0]),
            arr("scale", &[1.0; 3]),
        );
        Mat4::from_scale_rotation_translation(
            Vec3::from_slice(&s),
            Quat::from_slice(&r),
            Vec3::from_slice(&t),
        )
    }

    fn world(&self, i: usize) -> Mat4 {
        match self.node_parents()[i] {
            Some(p) => self.world(p) * self.local(i),
            None => self.local(i),
        }
    }

    fn skin_joints(&self) -> Vec<usize> {
        self.json["skins"][0]["joints"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| j.as_u64().unwrap() as usize)
            .collect()
    }

    fn inverse_bind(&self) -> Vec<Mat4> {
        let a = self.json["skins"][0]["inverseBindMatrices"]
            .as_u64()
            .unwrap() as usize;
        self.f32s(a)
            .chunks_exact(16)
            .map(Mat4::from_cols_slice)
            .collect()
    }
}

/// The glTF rules for one skin row: non-negative weights summing to 1, no joint index used
/// twice with a non-zero weight, indices below the joint count.
fn assert_conformant(row: ([u16; 4], [f32; 4]), nj: usize, vertex: usize) {
    let (j, w) = row;
    assert!(
        w.iter().all(|&x| x >= 0.0),
        "vertex {vertex}: negative weight {w:?}"
    );
    let sum: f32 = w.iter().sum();
    assert!(
        (sum - 1.0).abs() < 1e-6,
        "vertex {vertex}: weights {w:?} sum to {sum}"
    );
    for a in 0..4 {
        assert!(
            (j[a] as usize) < nj,
            "vertex {vertex}: joint {} of {nj}",
            j[a]
        );
        for b in a + 1..4 {
            assert!(
                !(j[a] == j[b] && w[a] > 0.0 && w[b] > 0.0),
                "vertex {vertex}: joint {} used twice {j:?} {w:?}",
                j[a]
            );
        }
    }
}

/// Weight of joint `joint` in a row.
fn weight_of(row: ([u16; 4], [f32; 4]), joint: u16) -> f32 {
    (0..4)
        .filter(|&k| row.0[k] == joint)
        .map(|k| row.1[k])
        .sum()
}

#[test]
fn skin_rows_are_normalised_non_negative_and_unique() {
    let mut m = grid(3);
    let chain = vec![None, Some(0), Some(1)];
    // Per vertex (mod 4): scaled sum 0.8, duplicate joint 2, negative weights, valid row.
    m.skin = Some(skin(&m, chain, |i| match i % 4 {
        0 => ([0, 1, 0, 0], [0.5, 0.3, 0.0, 0.0]),
        1 => ([2, 2, 1, 0], [0.25, 0.25, 0.5, 0.0]),
        2 => ([0, 1, 2, 0], [1.2, -0.1, -0.1, 0.0]),
        _ => ([1, 2, 0, 0], [0.75, 0.25, 0.0, 0.0]),
    }));
    let rows = Glb::of(&m).skin_rows();
    assert_eq!(rows.len(), m.v.len());
    for (i, &row) in rows.iter().enumerate() {
        assert_conformant(row, 3, i);
        // Renormalised: w' = w / sum of the kept positive weights.
        let expect: &[(u16, f32)] = match i % 4 {
            0 => &[(0, 0.625), (1, 0.375)],
            1 => &[(2, 0.5), (1, 0.5)],
            2 => &[(0, 1.0)],
            _ => &[(1, 0.75), (2, 0.25)],
        };
        for &(j, w) in expect {
            assert!((weight_of(row, j) - w).abs() < 1e-6, "vertex {i}: {row:?}");
        }
    }
}

#[test]
fn unskinned_vertices_are_bound_to_the_root_joint() {
    // The root is joint 1 (not joint 0); even vertices have no weights at all.
    let mut m = grid(3);
    m.skin = Some(skin(&m, vec![Some(1), None, Some(0)], |i| {
        if i % 2 == 0 {
            ([0; 4], [0.0; 4])
        } else {
            ([2, 0, 0, 0], [1.0, 0.0, 0.0, 0.0])
        }
    }));
    let rows = Glb::of(&m).skin_rows();
    for (i, &row) in rows.iter().enumerate() {
        assert_conformant(row, 3, i);
        let (joint, other) = if i % 2 == 0 { (1, 2) } else { (2, 1) };
        assert_eq!(weight_of(row, joint), 1.0, "vertex {i}: {row:?}");
        assert_eq!(weight_of(row, other), 0.0);
    }
    // The crate's reader reads the fallback back as a skinned vertex of the root.
    let back = io::parse_gltf(&io::glb_to_bytes(&m).unwrap(), None).unwrap();
    let s = back.skin.unwrap();
    assert_eq!(s.joints[0][0], 1);
    assert_eq!(s.weights[0][0], 1.0);
}

#[test]
fn several_root_joints_share_one_root_node() {
    let mut m = grid(2);
    // Two separate chains: 0 <- 1 and 2 (a second root).
    let parents = vec![None, Some(0), None];
    m.skin = Some(skin(&m, parents.clone(), |_| {
        ([1, 2, 0, 0], [0.5, 0.5, 0.0, 0.0])
    }));
    let glb = Glb::of(&m);
    let node_parent = glb.node_parents();
    let top = |mut n: usize| {
        while let Some(p) = node_parent[n] {
            n = p;
        }
        n
    };
    let joints = glb.skin_joints();
    let root = top(joints[0]);
    assert!(
        joints.iter().all(|&j| top(j) == root),
        "joints have no common root"
    );
    assert!(
        !joints.contains(&root),
        "the added common root is not a joint"
    );
    let scene = &glb.json["scenes"][0]["nodes"];
    assert!(
        scene
            .as_array()
            .unwrap()
            .iter()
            .any(|n| n.as_u64() == Some(root as u64))
    );
    // The added node is an identity: joint world matrices are still W_j = IBM_j^{-1}.
    for (j, ibm) in joints.iter().zip(glb.inverse_bind()) {
        assert!((glb.world(*j) * ibm).abs_diff_eq(Mat4::IDENTITY, 1e-6));
    }
    // Read back: the same joints and parents (the extra node is not a joint).
    let back = io::parse_gltf(&io::glb_to_bytes(&m).unwrap(), None).unwrap();
    assert_eq!(back.skin.unwrap().parents, parents);
}

#[test]
fn colours_are_clamped_to_unit_range() {
    let mut m = grid(2);
    let n = m.v.len();
    m.color = Some(
        (0..n)
            .map(|i| Vec3::new(i as f32 * 0.3 - 0.5, 1.5, 0.25))
            .collect(),
    );
    let glb = Glb::of(&m);
    let c = glb.f32s(glb.attribute("COLOR_0"));
    assert_eq!(c.len(), 3 * n);
    for i in 0..n {
        let want = (i as f32 * 0.3 - 0.5).clamp(0.0, 1.0);
        assert!((c[3 * i] - want).abs() < 1e-6, "vertex {i}: {}", c[3 * i]);
        assert_eq!(c[3 * i + 1], 1.0);
        assert_eq!(c[3 * i + 2], 0.25, "in-range values are kept");
    }
}

#[test]
fn inverse_bind_matrices_match_the_written_joint_nodes() {
    let mut m = grid(2);
    let mut s = skin(&m, vec![None, Some(0)], |_| {
        ([0, 1, 0, 0], [0.5, 0.5, 0.0, 0.0])
    });
    // Joint 0 rigid (rotation + translation), joint 1 with shear, which TRS cannot hold.
    let w0 =
        DMat4::from_rotation_translation(DQuat::from_rotation_z(0.4), DVec3::new(0.5, 0.1, 0.0));
    let shear = DMat4::from_cols_array(&[
        1.0, 0.3, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.1, 0.2, 0.3, 1.0,
    ]);
    s.inverse_bind = vec![w0.inverse(), shear];
    m.skin = Some(s);
    let glb = Glb::of(&m);
    let joints = glb.skin_joints();
    let ibm = glb.inverse_bind();
    for (k, &j) in joints.iter().enumerate() {
        let e = glb.world(j) * ibm[k];
        assert!(
            e.abs_diff_eq(Mat4::IDENTITY, 1e-5),
            "joint {k}: W IBM = {e}"
        );
    }
    // A TRS-representable IBM is written as given.
    assert!(ibm[0].abs_diff_eq(w0.inverse().as_mat4(), 1e-6));
    // So a viewer's rest pose (what the reader computes) is the stored mesh.
    let back = io::parse_gltf(&io::glb_to_bytes(&m).unwrap(), None).unwrap();
    for (a, b) in back.v.iter().zip(&m.v) {
        assert!(a.distance(*b) < 1e-5, "{a} vs {b}");
    }
}

#[test]
fn unwritable_inputs_are_clear_errors() {
    let base = grid(1);
    let row = |_| ([0, 0, 0, 0], [1.0, 0.0, 0.0, 0.0]);

    let mut m = base.clone();
    m.color = Some(vec![Vec3::new(f32::NAN, 0.0, 0.0); m.v.len()]);
    let e = io::glb_to_bytes(&m).unwrap_err().to_string();
    assert!(e.contains("colour 0 is not finite"), "{e}");

    let mut m = base.clone();
    let mut s = skin(&m, vec![None], row);
    s.inverse_bind[0] = DMat4::ZERO;
    m.skin = Some(s);
    let e = io::glb_to_bytes(&m).unwrap_err().to_string();
    assert!(e.contains("joint0") && e.contains("singular"), "{e}");

    let mut m = base.clone();
    m.skin = Some(skin(&m, vec![Some(1), Some(0)], row));
    let e = io::glb_to_bytes(&m).unwrap_err().to_string();
    assert!(e.contains("cycle"), "{e}");

    let mut m = base;
    m.v[0].x = 1e300;
    let e = io::glb_to_bytes(&m).unwrap_err().to_string();
    assert!(e.contains("f32 range"), "{e}");
}
