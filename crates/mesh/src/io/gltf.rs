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

fn invalid(msg: impl Into<String>) -> MeshError {
    MeshError::new(MeshErrorKind::Invalid(msg.into()))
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

/// Minimal percent-decoding for relative URIs (`my%20file.bin`).
fn percent_decode(uri: &str) -> String {
    let b = uri.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%'
            && i + 2 < b.len()
            && let Some(v) = std::str::from_utf8(&b[i + 1..i + 3])
                .ok()
                .and_then(|h| u8::from_str_radix(h, 16).ok())
        {
            out.push(v);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Where a non-`data:` URI may be read from: the folder of the file that names it, and
/// whether references may leave it.
#[derive(Clone, Copy)]
struct Refs<'p> {
    base_dir: Option<&'p Path>,
    opts: &'p LoadOptions,
}

/// The file an external URI names, checked by [`resolve_reference`] (percent-decoded
/// first, as the glTF spec asks); the error says why it is refused. Nothing is read.
fn external_file(uri: &str, refs: Refs, what: &str) -> Result<PathBuf> {
    let Some(dir) = refs.base_dir else {
        return Err(invalid(format!(
            "{what} refers to external file '{uri}', but no base directory was given"
        )));
    };
    resolve_reference(dir, &percent_decode(uri), refs.opts).map_err(|why| {
        MeshError::new(MeshErrorKind::Io(format!(
            "{what}: reference '{uri}' refused: {why}"
        )))
    })
}

/// Decode a base64 `data:` URI (`rest` is what follows `data:`).
fn data_uri(rest: &str, what: &str) -> Result<Vec<u8>> {
    let Some((_, payload)) = rest.split_once(";base64,") else {
        return Err(invalid(format!(
            "{what}: only base64 data URIs are supported"
        )));
    };
    super::base64::decode(payload).map_err(|e| invalid(format!("{what}: {e}")))
}

/// The bytes an image URI points to: a base64 `data:` URI or a texture file beside the
/// asset (at most [`MAX_TEXTURE_FILE_BYTES`]).
fn image_bytes(uri: &str, refs: Refs, what: &str) -> Result<Vec<u8>> {
    if let Some(rest) = uri.strip_prefix("data:") {
        return data_uri(rest, what);
    }
    let file = external_file(uri, refs, what)?;
    read_regular_file(&file, MAX_TEXTURE_FILE_BYTES).map_err(|e| {
        MeshError::new(MeshErrorKind::Io(format!(
            "{what}: cannot read '{}': {e}",
            file.display()
        )))
    })
}

/// The data of every buffer (GLB BIN chunk, data URI or external file), each checked
/// to be at least `byteLength` long; an external file is read up to `byteLength` only.
fn load_buffers<'a>(
    root: &json::Root,
    bin: Option<&'a [u8]>,
    refs: Refs,
) -> Result<Vec<Cow<'a, [u8]>>> {
    let mut out = Vec::with_capacity(root.buffers.len());
    for (i, buffer) in root.buffers.iter().enumerate() {
        let what = format!("buffer {i}");
        let need = buffer.byte_length.0;
        let data: Cow<[u8]> =
            match &buffer.uri {
                None => Cow::Borrowed(bin.ok_or_else(|| {
                    invalid(format!("{what} has no uri and there is no GLB BIN chunk"))
                })?),
                Some(uri) => match uri.strip_prefix("data:") {
                    Some(rest) => Cow::Owned(data_uri(rest, &what)?),
                    None => {
                        let file = external_file(uri, refs, &what)?;
                        let at = |e: String| format!("{what}: '{}': {e}", file.display());
                        Cow::Owned(read_regular_prefix(&file, need, MAX_BUFFER_BYTES).map_err(
                            |e| match e {
                                PrefixError::Short(e) => truncated(at(e)),
                                PrefixError::Refused(e) => MeshError::new(MeshErrorKind::Io(
                                    format!("cannot read {}", at(e)),
                                )),
                            },
                        )?)
                    }
                },
            };
        if (data.len() as u64) < need {
            return Err(truncated(format!(
                "{what} has {} bytes, but its byteLength is {need}",
                data.len()
            )));
        }
        out.push(data);
    }
    Ok(out)
}

/// The bytes of a buffer view and its stride.
fn view_bytes<'b>(
    root: &json::Root,
    buffers: &'b [Cow<[u8]>],
    view: usize,
) -> Result<(&'b [u8], Option<usize>)> {
    let v = root
        .buffer_views
        .get(view)
        .ok_or_else(|| invalid(format!("buffer view {view} does not exist")))?;
    let data = buffers.get(v.buffer.value()).ok_or_else(|| {
        invalid(format!(
            "buffer view {view} uses missing buffer {}",
            v.buffer.value()
        ))
    })?;
    let start = v.byte_offset.map_or(0, |o| o.0);
    let end = start.checked_add(v.byte_length.0);
    let slice = end
        .and_then(|end| data.get(usize::try_from(start).ok()?..usize::try_from(end).ok()?))
        .ok_or_else(|| {
            truncated(format!(
                "buffer view {view} reaches past the end of its buffer"
            ))
        })?;
    Ok((slice, v.byte_stride.map(|s| s.0)))
}

fn component(bytes: &[u8], at: usize, ct: ComponentType, normalized: bool) -> Option<f64> {
    let b = bytes.get(at..at.checked_add(ct.size())?)?;
    Some(match ct {
        ComponentType::I8 => {
            let x = f64::from(b[0] as i8);
            if normalized { (x / 127.0).max(-1.0) } else { x }
        }
        ComponentType::U8 => {
            let x = f64::from(b[0]);
            if normalized { x / 255.0 } else { x }
        }
        ComponentType::I16 => {
            let x = f64::from(i16::from_le_bytes([b[0], b[1]]));
            if normalized {
                (x / 32767.0).max(-1.0)
            } else {
                x
            }
        }
        ComponentType::U16 => {
            let x = f64::from(u16::from_le_bytes([b[0], b[1]]));
            if normalized { x / 65535.0 } else { x }
        }
        ComponentType::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        ComponentType::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
    })
}

/// Largest element count we decode from an accessor without a buffer view (zeros +
/// sparse), to keep corrupt counts from allocating unbounded memory; it is also capped
/// by the size of the file's buffers.
const MAX_VIRTUAL_COUNT: usize = 1 << 26;

/// Decoded accessor: `count` elements of `comps` components each, row-major.
struct Decoded {
    comps: usize,
    data: Vec<f64>,
}

impl Decoded {
    fn count(&self) -> usize {
        self.data.len() / self.comps.max(1)
    }
    fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.comps..(i + 1) * self.comps]
    }
}

/// Decode accessor `index` into f64 values (normalized integers mapped to 0..1 / -1..1).
fn read_accessor(root: &json::Root, buffers: &[Cow<[u8]>], index: usize) -> Result<Decoded> {
    let acc = root
        .accessors
        .get(index)
        .ok_or_else(|| invalid(format!("accessor {index} does not exist")))?;
    let what = || format!("accessor {index}");
    let Checked::Valid(GenericComponentType(ct)) = acc.component_type else {
        return Err(invalid(format!("{} has an invalid componentType", what())));
    };
    let Checked::Valid(ty) = acc.type_ else {
        return Err(invalid(format!("{} has an invalid type", what())));
    };
    let comps = ty.multiplicity();
    if matches!(ty, Type::Mat2 | Type::Mat3) && ct.size() < 4 {
        return Err(invalid(format!(
            "{}: padded 8/16-bit matrices are not supported",
            what()
        )));
    }
    let csize = ct.size();
    let elem = comps * csize;
    let count =
        usize::try_from(acc.count.0).map_err(|_| invalid(format!("{}: bad count", what())))?;
    let mut data;
    match acc.buffer_view {
        Some(view) => {
            let (bytes, stride) = view_bytes(root, buffers, view.value())?;
            let stride = stride.unwrap_or(elem);
            if stride < elem {
                return Err(invalid(format!(
                    "{}: byteStride {stride} < element size {elem}",
                    what()
                )));
            }
            let offset = usize::try_from(acc.byte_offset.map_or(0, |o| o.0)).unwrap_or(usize::MAX);
            if count > 0 {
                let end = (count - 1)
                    .checked_mul(stride)
                    .and_then(|x| x.checked_add(offset))
                    .and_then(|x| x.checked_add(elem));
                if end.is_none_or(|e| e > bytes.len()) {
                    return Err(truncated(format!(
                        "{}: {count} elements do not fit in buffer view {} ({} bytes)",
                        what(),
                        view.value(),
                        bytes.len()
                    )));
                }
            }
            data = Vec::with_capacity(count * comps);
            for i in 0..count {
                let base = offset + i * stride;
                for c in 0..comps {
                    let x = component(bytes, base + c * csize, ct, acc.normalized)
                        .ok_or_else(|| truncated(format!("{} is cut off", what())))?;
                    data.push(x);
                }
            }
        }
        None => {
            // All zeros (plus sparse values): a count beyond what the file's buffers
            // could describe is corrupt, and would allocate `count * comps * 8` bytes.
            let buffer_bytes: usize = buffers.iter().map(|b| b.len()).sum();
            if count > MAX_VIRTUAL_COUNT || count > buffer_bytes.saturating_add(1 << 16) {
                return Err(invalid(format!(
                    "{}: count {count} without a buffer view (the buffers hold {buffer_bytes} bytes)",
                    what()
                )));
            }
            data = vec![0.0; count * comps];
        }
    }
    if let Some(sparse) = &acc.sparse {
        let n = usize::try_from(sparse.count.0).unwrap_or(usize::MAX);
        let Checked::Valid(json::accessor::IndexComponentType(ict)) = sparse.indices.component_type
        else {
            return Err(invalid(format!("{}: invalid sparse index type", what())));
        };
        let (ibytes, _) = view_bytes(root, buffers, sparse.indices.buffer_view.value())?;
        let (vbytes, _) = view_bytes(root, buffers, sparse.values.buffer_view.value())?;
        let ioff = usize::try_from(sparse.indices.byte_offset.0).unwrap_or(usize::MAX);
        let voff = usize::try_from(sparse.values.byte_offset.0).unwrap_or(usize::MAX);
        if n > count {
            return Err(invalid(format!(
                "{}: sparse count {n} > count {count}",
                what()
            )));
        }
        for s in 0..n {
            let target = component(ibytes, ioff.saturating_add(s * ict.size()), ict, false)
                .ok_or_else(|| truncated(format!("{}: sparse indices are cut off", what())))?
                as usize;
            if target >= count {
                return Err(invalid(format!(
                    "{}: sparse index {target} >= count {count}",
                    what()
                )));
            }
            for c in 0..comps {
                let at = voff.saturating_add(s * elem + c * csize);
                data[target * comps + c] = component(vbytes, at, ct, acc.normalized)
                    .ok_or_else(|| truncated(format!("{}: sparse values are cut off", what())))?;
            }
        }
    }
    Ok(Decoded { comps, data })
}

/// Read an accessor that must have `comps` components (or one of `alt`).
fn read_attr(
    root: &json::Root,
    buffers: &[Cow<[u8]>],
    index: usize,
    name: &str,
    comps: &[usize],
) -> Result<Decoded> {
    let d = read_accessor(root, buffers, index)?;
    if !comps.contains(&d.comps) {
        return Err(invalid(format!(
            "{name} accessor {index} has {} components (expected {comps:?})",
            d.comps
        )));
    }
    Ok(d)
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
    let s = root
        .skins
        .get(skin)
        .ok_or_else(|| invalid(format!("skin {skin} does not exist")))?;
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

// ---------------------------------------------------------------------------------
// Writer

/// Growing binary buffer with 4-byte aligned buffer views.
struct BinBuilder {
    bytes: Vec<u8>,
    root: json::Root,
}

impl BinBuilder {
    fn view(
        &mut self,
        data: &[u8],
        target: Option<json::buffer::Target>,
    ) -> Index<json::buffer::View> {
        while !self.bytes.len().is_multiple_of(4) {
            self.bytes.push(0);
        }
        let offset = self.bytes.len();
        self.bytes.extend_from_slice(data);
        self.root.push(json::buffer::View {
            buffer: Index::new(0),
            byte_length: USize64::from(data.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: Default::default(),
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn accessor(
        &mut self,
        data: &[u8],
        count: usize,
        ct: ComponentType,
        ty: Type,
        target: Option<json::buffer::Target>,
        min_max: Option<(Vec<f32>, Vec<f32>)>,
    ) -> Index<json::Accessor> {
        let view = self.view(data, target);
        let (min, max) = match min_max {
            Some((lo, hi)) => (Some(json::Value::from(lo)), Some(json::Value::from(hi))),
            None => (None, None),
        };
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Checked::Valid(GenericComponentType(ct)),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(ty),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }
}

fn f32_bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

/// Split vertices at UV seams: output vertex `i < n` is input vertex `i` (with the
/// UV of its first corner); other (vertex, UV) pairs are appended. Returns
/// `(source vertex per output vertex, UV per output vertex, faces)`.
fn split_uv_seams(mesh: &Mesh) -> (Vec<u32>, Option<Vec<Vec2>>, Vec<[u32; 3]>) {
    let n = mesh.v.len();
    let (Some(uv), Some(f_uv)) = (&mesh.uv, &mesh.f_uv) else {
        return ((0..n as u32).collect(), None, mesh.f.clone());
    };
    let mut source: Vec<u32> = (0..n as u32).collect();
    let mut out_uv: Vec<Option<u32>> = vec![None; n];
    let mut extra: HashMap<(u32, u32), u32> = HashMap::new();
    let mut faces = Vec::with_capacity(mesh.f.len());
    for (tri, tuv) in mesh.f.iter().zip(f_uv) {
        let mut new = [0u32; 3];
        for k in 0..3 {
            let (vi, ti) = (tri[k], tuv[k]);
            new[k] = match out_uv[vi as usize] {
                None => {
                    out_uv[vi as usize] = Some(ti);
                    vi
                }
                Some(t) if t == ti || uv[t as usize] == uv[ti as usize] => vi,
                Some(_) => *extra.entry((vi, ti)).or_insert_with(|| {
                    source.push(vi);
                    out_uv.push(Some(ti));
                    (source.len() - 1) as u32
                }),
            };
        }
        faces.push(new);
    }
    let uvs = out_uv
        .iter()
        .map(|t| t.map_or(Vec2::ZERO, |t| uv[t as usize]))
        .collect();
    (source, Some(uvs), faces)
}

/// Area-weighted vertex normals `n_i = normalize(sum_{f ni i} (b - a) x (c - a))`.
fn vertex_normals(mesh: &Mesh) -> Vec<Vec3> {
    let mut acc = vec![DVec3::ZERO; mesh.v.len()];
    for &[a, b, c] in &mesh.f {
        let (pa, pb, pc) = (mesh.v[a as usize], mesh.v[b as usize], mesh.v[c as usize]);
        let n = (pb - pa).cross(pc - pa);
        for k in [a, b, c] {
            acc[k as usize] += n;
        }
    }
    acc.iter()
        .map(|n| {
            let l = n.length();
            if l > 0.0 && l.is_finite() {
                (*n / l).as_vec3()
            } else {
                Vec3::Z
            }
        })
        .collect()
}

/// One vertex's skin row made glTF-conformant (the validator's `ACCESSOR_WEIGHTS_*` /
/// `ACCESSOR_JOINTS_*` rules): weights of the same joint are merged, negative weights
/// (which glTF cannot store) and weights of joints `>= nj` are dropped, and the rest is
/// renormalised, `w'_k = w_k / sum_l w_l` over the kept `w_k > 0`. A vertex with no
/// positive weight left is bound to `fallback` (the skeleton's root) with weight 1, since
/// glTF requires every skinned vertex's weights to sum to 1. Unused slots are joint 0 with
/// weight 0.
fn gltf_skin_row(
    joints: [u16; 4],
    weights: [f32; 4],
    nj: usize,
    fallback: u16,
) -> ([u16; 4], [f32; 4]) {
    let mut kept: Vec<(u16, f64)> = Vec::with_capacity(4);
    for (&j, &w) in joints.iter().zip(&weights) {
        if w > 0.0 && (j as usize) < nj {
            match kept.iter_mut().find(|(k, _)| *k == j) {
                Some((_, x)) => *x += f64::from(w),
                None => kept.push((j, f64::from(w))),
            }
        }
    }
    let total: f64 = kept.iter().map(|x| x.1).sum();
    let mut out_j = [0u16; 4];
    let mut out_w = [0f32; 4];
    if !(total > 0.0 && total.is_finite()) {
        out_j[0] = fallback;
        out_w[0] = 1.0;
        return (out_j, out_w);
    }
    for (s, &(j, w)) in kept.iter().enumerate() {
        out_j[s] = j;
        out_w[s] = (w / total) as f32;
    }
    (out_j, out_w)
}

/// The joint nodes of a skin: local `(translation, rotation, scale)` per joint and the
/// inverse bind matrices that match them. The rest world matrices `W_j = IBM_j^{-1}` give
/// locals `L_j = W_parent^{-1} W_j` (`W_j` for roots), written as TRS; glTF nodes cannot
/// hold shear (`NODE_MATRIX_NON_TRS`), so the IBMs written are recomputed from the TRS
/// actually written, `IBM'_j = (prod_{a in root..j} T_a R_a S_a)^{-1}`, which makes
/// `W'_j IBM'_j = I`: the mesh is drawn at its stored positions. (For rigid or scaled
/// IBMs, as this project writes, `IBM' = IBM` up to f32 rounding.) Errors on a parent
/// cycle or a singular (non-invertible) inverse bind matrix.
#[allow(clippy::type_complexity)]
fn joint_rest_transforms(skin: &Skin) -> Result<(Vec<([f32; 3], [f32; 4], [f32; 3])>, Vec<DMat4>)> {
    let nj = skin.joint_names.len();
    // Depth of each joint (parents first when sorted by it); a walk longer than nj is a cycle.
    let mut depth = vec![0usize; nj];
    for (j, d) in depth.iter_mut().enumerate() {
        let mut cur = skin.parents[j];
        while let Some(p) = cur {
            *d += 1;
            if *d > nj {
                return Err(invalid(format!(
                    "skin joint '{}' is its own ancestor (cycle in the joint parents)",
                    skin.joint_names[j]
                )));
            }
            cur = skin.parents[p];
        }
    }
    let rest_world: Vec<DMat4> = skin.inverse_bind.iter().map(DMat4::inverse).collect();
    for (j, (w, ibm)) in rest_world.iter().zip(&skin.inverse_bind).enumerate() {
        if !w.is_finite() || !ibm.is_finite() {
            return Err(invalid(format!(
                "skin joint '{}': the inverse bind matrix is singular or not finite",
                skin.joint_names[j]
            )));
        }
    }
    let mut order: Vec<usize> = (0..nj).collect();
    order.sort_by_key(|&j| depth[j]);
    let mut trs = vec![([0f32; 3], [0f32; 4], [0f32; 3]); nj];
    let mut written_world = vec![DMat4::IDENTITY; nj];
    for j in order {
        let local = match skin.parents[j] {
            Some(p) => rest_world[p].inverse() * rest_world[j],
            None => rest_world[j],
        };
        let (s, r, t) = local.to_scale_rotation_translation();
        let (s, r, t) = (s.as_vec3(), r.as_quat().normalize(), t.as_vec3());
        if !(s.is_finite() && r.is_finite() && t.is_finite()) {
            return Err(invalid(format!(
                "skin joint '{}': its rest transform has no finite TRS decomposition",
                skin.joint_names[j]
            )));
        }
        let written_local =
            DMat4::from_scale_rotation_translation(s.as_dvec3(), r.as_dquat(), t.as_dvec3());
        written_world[j] = match skin.parents[j] {
            Some(p) => written_world[p] * written_local,
            None => written_local,
        };
        trs[j] = (t.to_array(), r.to_array(), s.to_array());
    }
    let ibm = written_world.iter().map(DMat4::inverse).collect();
    Ok((trs, ibm))
}

/// The GLB bytes of a mesh: one node with one primitive (POSITION with min/max,
/// NORMAL, TEXCOORD_0, COLOR_0, JOINTS_0 / WEIGHTS_0, u32 indices), the texture as an
/// embedded PNG base-colour material, and the skin as a joint-node hierarchy whose rest
/// world matrices are `W_j = IBM_j^{-1}` (local `L_j = W_parent^{-1} W_j`, written as
/// TRS, and the IBMs recomputed from the TRS written). glTF stores UVs per vertex, so
/// vertices on UV seams are duplicated (positions, colours and skin weights copied);
/// vertices keep their numbers otherwise. The mesh is validated first.
///
/// What glTF 2.0 forbids is made conformant (checked with the Khronos glTF-Validator,
/// `scripts/validate-gltf.sh`): colours are clamped to 0..1, skin rows merged, made
/// non-negative and renormalised to sum 1 (unskinned vertices bound to the root joint,
/// rather than left with no weight), and several root joints get one common (non-joint)
/// parent.
pub fn glb_to_bytes(mesh: &Mesh) -> Result<Vec<u8>> {
    use json::buffer::Target;
    super::validate(mesh).map_err(MeshError::new)?;
    let (source, uvs, faces) = split_uv_seams(mesh);
    let normals = vertex_normals(mesh);
    let mut b = BinBuilder {
        bytes: Vec::new(),
        root: json::Root::default(),
    };
    b.root.asset.generator = Some("stablescore-mesh".into());
    let nv = source.len();

    let pos: Vec<Vec3> = source
        .iter()
        .map(|&s| mesh.v[s as usize].as_vec3())
        .collect();
    if let Some(i) = pos.iter().position(|p| !p.is_finite()) {
        return Err(invalid(format!(
            "vertex {i} is outside the f32 range glTF stores"
        )));
    }
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for p in &pos {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    let mut attributes = BTreeMap::new();
    let a = b.accessor(
        &f32_bytes(pos.iter().flat_map(|p| p.to_array())),
        nv,
        ComponentType::F32,
        Type::Vec3,
        Some(Target::ArrayBuffer),
        Some((lo.to_array().to_vec(), hi.to_array().to_vec())),
    );
    attributes.insert(Checked::Valid(json::mesh::Semantic::Positions), a);
    let a = b.accessor(
        &f32_bytes(source.iter().flat_map(|&s| normals[s as usize].to_array())),
        nv,
        ComponentType::F32,
        Type::Vec3,
        Some(Target::ArrayBuffer),
        None,
    );
    attributes.insert(Checked::Valid(json::mesh::Semantic::Normals), a);
    if let Some(uvs) = &uvs {
        let a = b.accessor(
            &f32_bytes(uvs.iter().flat_map(|t| [t.x, 1.0 - t.y])),
            nv,
            ComponentType::F32,
            Type::Vec2,
            Some(Target::ArrayBuffer),
            None,
        );
        attributes.insert(Checked::Valid(json::mesh::Semantic::TexCoords(0)), a);
    }
    if let Some(color) = &mesh.color {
        if let Some(i) = color.iter().position(|c| !c.is_finite()) {
            return Err(invalid(format!("vertex colour {i} is not finite")));
        }
        // glTF float colours must lie in 0..1 (`ACCESSOR_NON_CLAMPED`).
        let a = b.accessor(
            &f32_bytes(
                source
                    .iter()
                    .flat_map(|&s| color[s as usize].clamp(Vec3::ZERO, Vec3::ONE).to_array()),
            ),
            nv,
            ComponentType::F32,
            Type::Vec3,
            Some(Target::ArrayBuffer),
            None,
        );
        attributes.insert(Checked::Valid(json::mesh::Semantic::Colors(0)), a);
    }
    let mut skin_index = None;
    let mut joint_nodes: Vec<json::Node> = Vec::new();
    if let Some(skin) = &mesh.skin
        && !skin.joint_names.is_empty()
    {
        let nj = skin.joint_names.len();
        if nj > usize::from(u16::MAX) + 1 {
            return Err(invalid(format!(
                "skin has {nj} joints; glTF JOINTS_0 holds at most 65536"
            )));
        }
        let (trs, inverse_bind) = joint_rest_transforms(skin)?;
        let fallback = skin.parents.iter().position(Option::is_none).unwrap_or(0) as u16;
        let rows: Vec<([u16; 4], [f32; 4])> = source
            .iter()
            .map(|&s| {
                let s = s as usize;
                gltf_skin_row(skin.joints[s], skin.weights[s], nj, fallback)
            })
            .collect();
        let joints: Vec<u8> = rows
            .iter()
            .flat_map(|r| r.0)
            .flat_map(u16::to_le_bytes)
            .collect();
        let a = b.accessor(
            &joints,
            nv,
            ComponentType::U16,
            Type::Vec4,
            Some(Target::ArrayBuffer),
            None,
        );
        attributes.insert(Checked::Valid(json::mesh::Semantic::Joints(0)), a);
        let weights = f32_bytes(rows.iter().flat_map(|r| r.1));
        let a = b.accessor(
            &weights,
            nv,
            ComponentType::F32,
            Type::Vec4,
            Some(Target::ArrayBuffer),
            None,
        );
        attributes.insert(Checked::Valid(json::mesh::Semantic::Weights(0)), a);
        let ibm = f32_bytes(
            inverse_bind
                .iter()
                .flat_map(|m| m.as_mat4().to_cols_array()),
        );
        let ibm = b.accessor(&ibm, nj, ComponentType::F32, Type::Mat4, None, None);
        for (j, (t, r, s)) in trs.into_iter().enumerate() {
            let children: Vec<Index<json::Node>> = (0..nj)
                .filter(|&c| skin.parents[c] == Some(j))
                .map(|c| Index::new((c + 1) as u32))
                .collect();
            joint_nodes.push(json::Node {
                name: Some(skin.joint_names[j].clone()),
                translation: Some(t),
                rotation: Some(json::scene::UnitQuaternion(r)),
                scale: Some(s),
                children: (!children.is_empty()).then_some(children),
                ..Default::default()
            });
        }
        skin_index = Some((ibm, nj));
    }
    let indices = b.accessor(
        &faces
            .iter()
            .flatten()
            .flat_map(|k| k.to_le_bytes())
            .collect::<Vec<u8>>(),
        faces.len() * 3,
        ComponentType::U32,
        Type::Scalar,
        Some(Target::ElementArrayBuffer),
        None,
    );
    let material = match (&mesh.texture, &uvs) {
        (Some(tex), Some(_)) => {
            let png = super::encode_png(tex).map_err(MeshError::new)?;
            let view = b.view(&png, None);
            let image = b.root.push(json::Image {
                buffer_view: Some(view),
                mime_type: Some(json::image::MimeType("image/png".into())),
                name: None,
                uri: None,
                extensions: None,
                extras: Default::default(),
            });
            let sampler = b.root.push(json::texture::Sampler::default());
            let texture = b.root.push(json::Texture {
                name: None,
                sampler: Some(sampler),
                source: image,
                extensions: None,
                extras: Default::default(),
            });
            let mut m = json::Material::default();
            m.pbr_metallic_roughness.base_color_texture = Some(json::texture::Info {
                index: texture,
                tex_coord: 0,
                extensions: None,
                extras: Default::default(),
            });
            m.pbr_metallic_roughness.metallic_factor = json::material::StrengthFactor(0.0);
            m.pbr_metallic_roughness.roughness_factor = json::material::StrengthFactor(1.0);
            Some(b.root.push(m))
        }
        _ => None,
    };
    let gmesh = b.root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        name: None,
        primitives: vec![json::mesh::Primitive {
            attributes,
            extensions: None,
            extras: Default::default(),
            indices: Some(indices),
            material,
            mode: Checked::Valid(json::mesh::Mode::Triangles),
            targets: None,
        }],
        weights: None,
    });
    // Node 0 is the mesh; joint j is node j + 1.
    let skin = skin_index.map(|(ibm, nj)| {
        b.root.push(json::Skin {
            extensions: None,
            extras: Default::default(),
            inverse_bind_matrices: Some(ibm),
            joints: (0..nj).map(|j| Index::new((j + 1) as u32)).collect(),
            name: None,
            skeleton: None,
        })
    });
    let mesh_node = b.root.push(json::Node {
        mesh: Some(gmesh),
        skin,
        name: Some("mesh".into()),
        ..Default::default()
    });
    let mut scene_nodes = vec![mesh_node];
    if let Some(s) = &mesh.skin {
        let mut roots = Vec::new();
        for (j, node) in joint_nodes.into_iter().enumerate() {
            let idx = b.root.push(node);
            if s.parents[j].is_none() {
                roots.push(idx);
            }
        }
        // A skin's joints must share one root node (`SKIN_NO_COMMON_ROOT`): several root
        // joints go under an identity node, which is not a joint.
        if roots.len() > 1 {
            let root = b.root.push(json::Node {
                name: Some("skeleton".into()),
                children: Some(roots),
                ..Default::default()
            });
            scene_nodes.push(root);
        } else {
            scene_nodes.extend(roots);
        }
    }
    let scene = b.root.push(json::Scene {
        extensions: None,
        extras: Default::default(),
        name: None,
        nodes: scene_nodes,
    });
    b.root.scene = Some(scene);
    while !b.bytes.len().is_multiple_of(4) {
        b.bytes.push(0);
    }
    b.root.push(json::Buffer {
        byte_length: USize64::from(b.bytes.len()),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let mut json_bytes = json::serialize::to_vec(&b.root)
        .map_err(|e| MeshError::new(MeshErrorKind::Invalid(format!("glTF JSON: {e}"))))?;
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    let total = 12 + 8 + json_bytes.len() + 8 + b.bytes.len();
    let total32 = u32::try_from(total).map_err(|_| {
        MeshError::new(MeshErrorKind::Invalid(
            "mesh too large for GLB (4 GiB)".into(),
        ))
    })?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(b.bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b.bytes);
    Ok(out)
}

/// Write a mesh as GLB (atomically); see [`glb_to_bytes`].
pub fn write_glb(path: &Path, mesh: &Mesh) -> Result<()> {
    validate_for_write(path, mesh)?;
    let bytes = glb_to_bytes(mesh).map_err(|e| e.with_path(path))?;
    atomic_write(path, &bytes)
}
