//! glTF 2.0 / GLB reader and GLB writer.
//!
//! Reading: the JSON is deserialized with `gltf-json` and walked with bounds-checked
//! look-ups (no `unwrap` on file data), with our own accessor decoder (all component
//! types, `normalized`, strides, sparse accessors). Buffers come from the GLB `BIN`
//! chunk, `data:` URIs (base64) or files next to the asset. Every triangle primitive
//! (`TRIANGLES`, `TRIANGLE_STRIP`, `TRIANGLE_FAN`; other modes skipped) of every node
//! of the default scene (all scenes when none is marked default; all root nodes when
//! there are no scenes) is merged into one mesh, with node world matrices applied:
//! `p_world = W_node p`.
//!
//! Skinned primitives are put in their rest pose the way a viewer draws them,
//! `p = sum_k w_k (W_{j_k} IBM_{j_k}) p_mesh` (the skinned node's own transform is
//! ignored, per the spec), and the stored inverse bind matrices become
//! `IBM'_j = W_j^{-1}`, so that `W_j IBM'_j = I` maps the loaded positions to
//! themselves. Only a single skin is kept (when primitives use several, the skin is
//! dropped); joint indices refer to `skin.joints` order.
//!
//! UVs: glTF's `v` points down the image; we store `1 - v` (see [`super`]).

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use ::gltf::json;
use glam::{DMat4, DQuat, DVec3, DVec4, Vec2, Vec3};
use json::Index;
use json::accessor::{ComponentType, GenericComponentType, Type};
use json::validation::{Checked, USize64};

use super::untrusted::{
    LoadOptions, MAX_BUFFER_BYTES, MAX_TEXTURE_FILE_BYTES, PrefixError, read_regular_file,
    read_regular_prefix, resolve_reference,
};
use super::{atomic_write, obj::validate_for_write, validated};
use crate::error::{MeshError, MeshErrorKind, Result};
use crate::mesh::{Mesh, Skin};

mod data;
mod write;
use data::*;
pub use write::{glb_to_bytes, write_glb};

fn invalid(msg: impl Into<String>) -> MeshError {
    MeshError::new(MeshErrorKind::Invalid(msg.into()))
}

/// Entry `index` of the file's list `items` of `what` (`accessor`, `skin`, ...), or an error
/// saying it does not exist.
fn entry<'a, T>(items: &'a [T], what: &str, index: usize) -> Result<&'a T> {
    items
        .get(index)
        .ok_or_else(|| invalid(format!("{what} {index} does not exist")))
}

fn truncated(msg: impl Into<String>) -> MeshError {
    MeshError::new(MeshErrorKind::Truncated(msg.into()))
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at + 4)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// Split a GLB container into its JSON chunk and optional BIN chunk.
fn split_glb(bytes: &[u8]) -> Result<(&[u8], Option<&[u8]>)> {
    let (Some(version), Some(length)) = (read_u32(bytes, 4), read_u32(bytes, 8)) else {
        return Err(truncated("GLB header is shorter than 12 bytes"));
    };
    if version != 2 {
        return Err(invalid(format!(
            "GLB version {version} (only 2 is supported)"
        )));
    }
    let length = length as usize;
    if length > bytes.len() {
        return Err(truncated(format!(
            "GLB header declares {length} bytes, file has {}",
            bytes.len()
        )));
    }
    let bytes = &bytes[..length];
    let mut pos = 12;
    let mut json_chunk = None;
    let mut bin_chunk = None;
    while pos < bytes.len() {
        let (Some(len), Some(ty)) = (read_u32(bytes, pos), read_u32(bytes, pos + 4)) else {
            return Err(truncated(format!(
                "GLB chunk header at byte {pos} is cut off"
            )));
        };
        let start = pos + 8;
        let end = start
            .checked_add(len as usize)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| truncated(format!("GLB chunk at byte {pos} declares {len} bytes")))?;
        let data = &bytes[start..end];
        match &ty.to_le_bytes() {
            b"JSON" if json_chunk.is_none() => json_chunk = Some(data),
            b"BIN\0" if bin_chunk.is_none() => bin_chunk = Some(data),
            _ => {} // unknown chunks are skipped, as the spec asks
        }
        pos = end.next_multiple_of(4);
    }
    let json_chunk = json_chunk.ok_or_else(|| invalid("GLB has no JSON chunk"))?;
    Ok((json_chunk, bin_chunk))
}

/// A node's local matrix: `matrix`, or `T R S`.
fn local_matrix(node: &json::Node) -> DMat4 {
    if let Some(m) = node.matrix {
        return DMat4::from_cols_array(&m.map(f64::from));
    }
    let t = node.translation.unwrap_or([0.0; 3]).map(f64::from);
    let s = node.scale.unwrap_or([1.0; 3]).map(f64::from);
    let r = node
        .rotation
        .map_or([0.0, 0.0, 0.0, 1.0], |q| q.0)
        .map(f64::from);
    let q = DQuat::from_xyzw(r[0], r[1], r[2], r[3]);
    let q = if q.length_squared() > 0.0 {
        q.normalize()
    } else {
        DQuat::IDENTITY
    };
    DMat4::from_scale_rotation_translation(DVec3::from(s), q, DVec3::from(t))
}

/// Parent of every node (`None` for roots); rejects nodes with two parents.
fn node_parents(root: &json::Root) -> Result<Vec<Option<usize>>> {
    let mut parent = vec![None; root.nodes.len()];
    for (i, node) in root.nodes.iter().enumerate() {
        for child in node.children.iter().flatten() {
            let c = child.value();
            let slot = parent
                .get_mut(c)
                .ok_or_else(|| invalid(format!("node {i} has missing child {c}")))?;
            if slot.is_some_and(|p| p != i) || c == i {
                return Err(invalid(format!("node {c} has more than one parent")));
            }
            *slot = Some(i);
        }
    }
    Ok(parent)
}

/// World matrix of every node, `W_n = W_parent L_n`; rejects cycles.
fn world_matrices(root: &json::Root, parent: &[Option<usize>]) -> Result<Vec<DMat4>> {
    let n = root.nodes.len();
    let mut world: Vec<Option<DMat4>> = vec![None; n];
    for start in 0..n {
        let mut chain = Vec::new();
        let mut cur = Some(start);
        while let Some(c) = cur {
            if world[c].is_some() {
                break;
            }
            chain.push(c);
            if chain.len() > n {
                return Err(invalid("node hierarchy has a cycle"));
            }
            cur = parent[c];
        }
        let mut acc = cur.and_then(|c| world[c]).unwrap_or(DMat4::IDENTITY);
        for &c in chain.iter().rev() {
            acc *= local_matrix(&root.nodes[c]);
            world[c] = Some(acc);
        }
    }
    Ok(world
        .into_iter()
        .map(|m| m.unwrap_or(DMat4::IDENTITY))
        .collect())
}

/// Nodes to draw: reachable from the default scene (all scenes, or all roots).
fn drawn_nodes(root: &json::Root, parent: &[Option<usize>]) -> Vec<usize> {
    let roots: Vec<usize> = match (root.scene, root.scenes.is_empty()) {
        (Some(s), _) if s.value() < root.scenes.len() => root.scenes[s.value()]
            .nodes
            .iter()
            .map(|n| n.value())
            .collect(),
        (_, false) => root
            .scenes
            .iter()
            .flat_map(|s| s.nodes.iter().map(|n| n.value()))
            .collect(),
        (_, true) => (0..root.nodes.len())
            .filter(|&i| parent[i].is_none())
            .collect(),
    };
    let mut seen = vec![false; root.nodes.len()];
    let mut order = Vec::new();
    let mut stack: Vec<usize> = roots.into_iter().rev().collect();
    while let Some(n) = stack.pop() {
        if n >= seen.len() || seen[n] {
            continue;
        }
        seen[n] = true;
        order.push(n);
        if let Some(children) = &root.nodes[n].children {
            stack.extend(children.iter().rev().map(|c| c.value()));
        }
    }
    order
}

fn attribute(prim: &json::mesh::Primitive, semantic: json::mesh::Semantic) -> Option<usize> {
    prim.attributes
        .get(&Checked::Valid(semantic))
        .map(|i| i.value())
}

/// Triangles (local vertex numbers) of a primitive from its index list and mode.
fn primitive_triangles(mode: json::mesh::Mode, idx: &[u32]) -> Vec<[u32; 3]> {
    use json::mesh::Mode;
    match mode {
        Mode::Triangles => idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        // p_i = (v_i, v_{i+1+i%2}, v_{i+2-i%2}) keeps the winding consistent.
        Mode::TriangleStrip => (0..idx.len().saturating_sub(2))
            .map(|i| {
                let o = i % 2;
                [idx[i], idx[i + 1 + o], idx[i + 2 - o]]
            })
            .collect(),
        Mode::TriangleFan => (1..idx.len().saturating_sub(1))
            .map(|i| [idx[0], idx[i], idx[i + 1]])
            .collect(),
        _ => Vec::new(),
    }
}

/// Accumulated output while walking primitives.
#[derive(Default)]
struct Builder {
    v: Vec<DVec3>,
    f: Vec<[u32; 3]>,
    uv: Vec<Option<Vec2>>,
    color: Vec<Option<Vec3>>,
    joints: Vec<Option<([u16; 4], [f32; 4])>>,
    skins_used: Vec<usize>,
    materials: Vec<usize>,
}

struct SkinInfo {
    joints: Vec<usize>,
    /// `W_j IBM_j` per joint.
    skin_matrix: Vec<DMat4>,
}

fn skin_info(
    root: &json::Root,
    buffers: &[Cow<[u8]>],
    world: &[DMat4],
    skin: usize,
) -> Result<SkinInfo> {
    let s = entry(&root.skins, "skin", skin)?;
    let joints: Vec<usize> = s.joints.iter().map(|j| j.value()).collect();
    if let Some(&bad) = joints.iter().find(|&&j| j >= world.len()) {
        return Err(invalid(format!("skin {skin} uses missing node {bad}")));
    }
    let ibm: Vec<DMat4> = match s.inverse_bind_matrices {
        Some(a) => {
            let d = read_attr(root, buffers, a.value(), "inverseBindMatrices", &[16])?;
            if d.count() < joints.len() {
                return Err(invalid(format!(
                    "skin {skin} has {} inverse bind matrices for {} joints",
                    d.count(),
                    joints.len()
                )));
            }
            (0..joints.len())
                .map(|j| DMat4::from_cols_slice(d.row(j)))
                .collect()
        }
        None => vec![DMat4::IDENTITY; joints.len()],
    };
    let skin_matrix = joints
        .iter()
        .zip(&ibm)
        .map(|(&j, m)| world[j] * *m)
        .collect();
    Ok(SkinInfo {
        joints,
        skin_matrix,
    })
}

#[allow(clippy::too_many_arguments)]
fn add_primitive(
    root: &json::Root,
    buffers: &[Cow<[u8]>],
    world: &[DMat4],
    node: usize,
    prim: &json::mesh::Primitive,
    skins: &mut HashMap<usize, SkinInfo>,
    out: &mut Builder,
) -> Result<()> {
    use json::mesh::Semantic;
    let Checked::Valid(mode) = prim.mode else {
        return Ok(());
    };
    let Some(pos_acc) = attribute(prim, Semantic::Positions) else {
        return Ok(());
    };
    let positions = read_attr(root, buffers, pos_acc, "POSITION", &[3])?;
    let n = positions.count();
    let indices: Vec<u32> = match prim.indices {
        Some(a) => {
            let d = read_attr(root, buffers, a.value(), "indices", &[1])?;
            d.data.iter().map(|&x| x as u32).collect()
        }
        None => (0..n as u32).collect(),
    };
    let tris = primitive_triangles(mode, &indices);
    if tris.is_empty() {
        return Ok(());
    }
    if let Some(&bad) = tris.iter().flatten().find(|&&k| k as usize >= n) {
        return Err(MeshError::new(MeshErrorKind::IndexOutOfRange {
            face: out.f.len(),
            index: i64::from(bad),
            n,
        }));
    }
    let per_vertex = |name: &str, d: &Decoded| -> Result<()> {
        if d.count() < n {
            Err(invalid(format!(
                "{name} has {} entries for {n} vertices",
                d.count()
            )))
        } else {
            Ok(())
        }
    };
    let uv = match attribute(prim, Semantic::TexCoords(0)) {
        Some(a) => {
            let d = read_attr(root, buffers, a, "TEXCOORD_0", &[2])?;
            per_vertex("TEXCOORD_0", &d)?;
            Some(d)
        }
        None => None,
    };
    let color = match attribute(prim, Semantic::Colors(0)) {
        Some(a) => {
            let d = read_attr(root, buffers, a, "COLOR_0", &[3, 4])?;
            per_vertex("COLOR_0", &d)?;
            Some(d)
        }
        None => None,
    };
    let skin_index = root.nodes[node].skin.map(|s| s.value());
    let skinning = match (
        skin_index,
        attribute(prim, Semantic::Joints(0)),
        attribute(prim, Semantic::Weights(0)),
    ) {
        (Some(s), Some(j), Some(w)) => {
            let j = read_attr(root, buffers, j, "JOINTS_0", &[4])?;
            let w = read_attr(root, buffers, w, "WEIGHTS_0", &[4])?;
            per_vertex("JOINTS_0", &j)?;
            per_vertex("WEIGHTS_0", &w)?;
            if let std::collections::hash_map::Entry::Vacant(e) = skins.entry(s) {
                e.insert(skin_info(root, buffers, world, s)?);
            }
            Some((s, j, w))
        }
        _ => None,
    };
    let w_node = world[node];
    let offset = out.v.len() as u32;
    for i in 0..n {
        let p = DVec3::from_slice(positions.row(i));
        let mut world_p = w_node.transform_point3(p);
        let mut joint_row = None;
        if let Some((s, j, w)) = &skinning {
            let info = &skins[s];
            let mut js = [0u16; 4];
            let mut ws = [0f32; 4];
            for k in 0..4 {
                let jk = j.row(i)[k];
                let wk = w.row(i)[k];
                if wk != 0.0 && (jk < 0.0 || jk as usize >= info.joints.len()) {
                    return Err(invalid(format!(
                        "vertex {i} is weighted to joint {jk}, but skin {s} has {} joints",
                        info.joints.len()
                    )));
                }
                js[k] = if wk != 0.0 { jk as u16 } else { 0 };
                ws[k] = wk.max(0.0) as f32;
            }
            let total: f32 = ws.iter().sum();
            if total > 0.0 {
                ws.iter_mut().for_each(|x| *x /= total);
                let mut acc = DVec4::ZERO;
                for k in 0..4 {
                    if ws[k] > 0.0 {
                        acc +=
                            f64::from(ws[k]) * (info.skin_matrix[js[k] as usize] * p.extend(1.0));
                    }
                }
                world_p = if acc.w.abs() > 1e-12 {
                    acc.truncate() / acc.w
                } else {
                    acc.truncate()
                };
            }
            joint_row = Some((js, ws));
        }
        out.v.push(world_p);
        out.uv.push(uv.as_ref().map(|d| {
            let r = d.row(i);
            Vec2::new(r[0] as f32, 1.0 - r[1] as f32)
        }));
        out.color.push(color.as_ref().map(|d| {
            let r = d.row(i);
            Vec3::new(r[0] as f32, r[1] as f32, r[2] as f32)
        }));
        out.joints.push(joint_row);
    }
    out.f.extend(
        tris.iter()
            .map(|t| [t[0] + offset, t[1] + offset, t[2] + offset]),
    );
    if let Some((s, _, _)) = skinning
        && !out.skins_used.contains(&s)
    {
        out.skins_used.push(s);
    }
    if let Some(m) = prim.material {
        out.materials.push(m.value());
    }
    Ok(())
}

/// Decode the base-colour texture of the first material (in draw order, then any
/// material) that has one; `None` when there is none, and `None` plus a warning naming
/// the image when it is referenced but cannot be read or decoded.
fn base_color_texture(
    root: &json::Root,
    buffers: &[Cow<[u8]>],
    refs: Refs,
    used: &[usize],
    warnings: &mut Vec<String>,
) -> Option<image::RgbaImage> {
    let texture_of = |m: usize| -> Option<(usize, usize)> {
        let info = root
            .materials
            .get(m)?
            .pbr_metallic_roughness
            .base_color_texture
            .as_ref()?;
        Some((m, info.index.value()))
    };
    let (material, texture) = used
        .iter()
        .copied()
        .chain(0..root.materials.len())
        .find_map(texture_of)?;
    let mut warn = |msg: String| {
        warnings.push(format!(
            "base-colour texture of material {material}: {msg}; loaded without a texture"
        ));
    };
    let Some(tex) = root.textures.get(texture) else {
        warn(format!("texture {texture} does not exist"));
        return None;
    };
    let image = tex.source.value();
    let Some(img) = root.images.get(image) else {
        warn(format!("image {image} does not exist"));
        return None;
    };
    let name = match (&img.uri, &img.buffer_view) {
        (Some(uri), _) if !uri.starts_with("data:") => format!("image {image} '{uri}'"),
        (Some(_), _) => format!("image {image} (data URI)"),
        (None, Some(view)) => format!("image {image} (buffer view {})", view.value()),
        (None, None) => format!("image {image}"),
    };
    let bytes: Cow<[u8]> = if let Some(view) = img.buffer_view {
        match view_bytes(root, buffers, view.value()) {
            Ok((bytes, _)) => Cow::Borrowed(bytes),
            Err(e) => {
                warn(format!("{name} cannot be read: {}", e.kind));
                return None;
            }
        }
    } else if let Some(uri) = img.uri.as_deref() {
        match image_bytes(uri, refs, "image") {
            Ok(bytes) => Cow::Owned(bytes),
            Err(e) => {
                warn(format!("{name} cannot be read: {}", e.kind));
                return None;
            }
        }
    } else {
        warn(format!("{name} has neither a URI nor a buffer view"));
        return None;
    };
    let hint = img
        .mime_type
        .as_ref()
        .map(|m| m.0.as_str())
        .or(img.uri.as_deref().filter(|u| !u.starts_with("data:")));
    match super::decode_texture(&bytes, hint) {
        Ok(img) => Some(img),
        Err(e) => {
            warn(format!("{name} cannot be decoded ({e})"));
            None
        }
    }
}

/// Parse glTF JSON or GLB bytes; external buffers / images are read relative to
/// `base_dir` (`None`: only embedded data is allowed). A base-colour texture that cannot
/// be read or decoded is dropped with a warning on stderr.
pub fn parse_gltf(bytes: &[u8], base_dir: Option<&Path>) -> Result<Mesh> {
    let mut warnings = Vec::new();
    let mesh = parse_gltf_with_warnings(bytes, base_dir, &mut warnings)?;
    super::print_warnings(&warnings);
    Ok(mesh)
}

/// [`parse_gltf`], adding the warnings (a texture that cannot be used) to `warnings`
/// instead of printing them.
pub fn parse_gltf_with_warnings(
    bytes: &[u8],
    base_dir: Option<&Path>,
    warnings: &mut Vec<String>,
) -> Result<Mesh> {
    parse_gltf_with_options(bytes, base_dir, &LoadOptions::default(), warnings)
}

/// [`parse_gltf_with_warnings`] with the rules for referenced files given by `opts`
/// (by default they must stay inside `base_dir`; see [`super::untrusted`]).
pub fn parse_gltf_with_options(
    bytes: &[u8],
    base_dir: Option<&Path>,
    opts: &LoadOptions,
    warnings: &mut Vec<String>,
) -> Result<Mesh> {
    let refs = Refs { base_dir, opts };
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Err(MeshError::new(MeshErrorKind::Empty));
    }
    let (json_bytes, bin) = if bytes.starts_with(b"glTF") {
        split_glb(bytes)?
    } else if b"glTF".starts_with(bytes) {
        return Err(truncated("GLB magic is cut off"));
    } else {
        (bytes, None)
    };
    let root: json::Root = json::deserialize::from_slice(json_bytes).map_err(|e| {
        let kind = if e.is_eof() {
            MeshErrorKind::Truncated(format!("glTF JSON ends early: {e}"))
        } else {
            MeshErrorKind::Parse {
                line: e.line(),
                msg: format!("glTF JSON: {e}"),
            }
        };
        MeshError::new(kind)
    })?;
    let buffers = load_buffers(&root, bin, refs)?;
    let parent = node_parents(&root)?;
    let world = world_matrices(&root, &parent)?;
    let mut out = Builder::default();
    let mut skins = HashMap::new();
    for node in drawn_nodes(&root, &parent) {
        let Some(mesh_index) = root.nodes[node].mesh else {
            continue;
        };
        let mesh = root.meshes.get(mesh_index.value()).ok_or_else(|| {
            invalid(format!(
                "node {node} uses missing mesh {}",
                mesh_index.value()
            ))
        })?;
        for prim in &mesh.primitives {
            add_primitive(&root, &buffers, &world, node, prim, &mut skins, &mut out)?;
        }
    }
    if out.f.is_empty() {
        return Err(MeshError::new(MeshErrorKind::NoFaces));
    }
    let n = out.v.len();
    let mut mesh = Mesh::new(out.v, out.f);
    if out.uv.iter().any(Option::is_some) {
        mesh.uv = Some(out.uv.iter().map(|t| t.unwrap_or(Vec2::ZERO)).collect());
        mesh.f_uv = Some(mesh.f.clone());
        mesh.texture = base_color_texture(&root, &buffers, refs, &out.materials, warnings);
    }
    if out.color.iter().any(Option::is_some) {
        mesh.color = Some(out.color.iter().map(|c| c.unwrap_or(Vec3::ONE)).collect());
    }
    if let [s] = out.skins_used[..] {
        let info = &skins[&s];
        let joint_of_node: HashMap<usize, usize> = info
            .joints
            .iter()
            .enumerate()
            .map(|(j, &node)| (node, j))
            .collect();
        let parents = info
            .joints
            .iter()
            .map(|&node| {
                let mut cur = parent[node];
                let mut steps = 0;
                while let Some(c) = cur {
                    if let Some(&j) = joint_of_node.get(&c) {
                        return Some(j);
                    }
                    steps += 1;
                    if steps > parent.len() {
                        break;
                    }
                    cur = parent[c];
                }
                None
            })
            .collect();
        let names = info
            .joints
            .iter()
            .enumerate()
            .map(|(j, &node)| {
                root.nodes[node]
                    .name
                    .clone()
                    .unwrap_or_else(|| format!("joint{j}"))
            })
            .collect();
        let (joints, weights) = out
            .joints
            .iter()
            .map(|r| r.unwrap_or(([0; 4], [0.0; 4])))
            .unzip();
        debug_assert_eq!(n, out.joints.len());
        mesh.skin = Some(Skin {
            joint_names: names,
            parents,
            inverse_bind: info
                .joints
                .iter()
                .map(|&node| world[node].inverse())
                .collect(),
            joints,
            weights,
        });
    }
    validated(mesh)
}
