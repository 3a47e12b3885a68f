//! The glTF / GLB writer: one mesh node with its UV seams split, an embedded PNG
//! base-colour texture and the skin as a joint-node hierarchy (see [`glb_to_bytes`]).

use super::*;
use json::mesh::Semantic;

/// Growing binary buffer with 4-byte aligned buffer views.
struct BinBuilder {
    bytes: Vec<u8>,
    root: json::Root,
}

/// `(component type, element type)` of an accessor: three floats per vertex.
const F32_VEC3: (ComponentType, Type) = (ComponentType::F32, Type::Vec3);

/// The vertex attributes of the one primitive, `count` vertices each.
struct VertexAttributes {
    map: BTreeMap<Checked<Semantic>, Index<json::Accessor>>,
    count: usize,
}

impl VertexAttributes {
    /// Adds `data` (one element of `layout` per vertex, in a vertex buffer view) as
    /// `semantic`, with the accessor bounds `min_max` when given.
    fn add(
        &mut self,
        b: &mut BinBuilder,
        semantic: Semantic,
        data: &[u8],
        (ct, ty): (ComponentType, Type),
        min_max: Option<(Vec<f32>, Vec<f32>)>,
    ) {
        let a = b.accessor(
            data,
            self.count,
            ct,
            ty,
            Some(json::buffer::Target::ArrayBuffer),
            min_max,
        );
        self.map.insert(Checked::Valid(semantic), a);
    }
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
    crate::io::validate(mesh).map_err(MeshError::new)?;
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
    let mut attributes = VertexAttributes {
        map: BTreeMap::new(),
        count: nv,
    };
    let data = f32_bytes(pos.iter().flat_map(|p| p.to_array()));
    let bounds = (lo.to_array().to_vec(), hi.to_array().to_vec());
    attributes.add(&mut b, Semantic::Positions, &data, F32_VEC3, Some(bounds));
    let data = f32_bytes(source.iter().flat_map(|&s| normals[s as usize].to_array()));
    attributes.add(&mut b, Semantic::Normals, &data, F32_VEC3, None);
    if let Some(uvs) = &uvs {
        let data = f32_bytes(uvs.iter().flat_map(|t| [t.x, 1.0 - t.y]));
        let layout = (ComponentType::F32, Type::Vec2);
        attributes.add(&mut b, Semantic::TexCoords(0), &data, layout, None);
    }
    if let Some(color) = &mesh.color {
        if let Some(i) = color.iter().position(|c| !c.is_finite()) {
            return Err(invalid(format!("vertex colour {i} is not finite")));
        }
        // glTF float colours must lie in 0..1 (`ACCESSOR_NON_CLAMPED`).
        let data = f32_bytes(
            source
                .iter()
                .flat_map(|&s| color[s as usize].clamp(Vec3::ZERO, Vec3::ONE).to_array()),
        );
        attributes.add(&mut b, Semantic::Colors(0), &data, F32_VEC3, None);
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
        let layout = (ComponentType::U16, Type::Vec4);
        attributes.add(&mut b, Semantic::Joints(0), &joints, layout, None);
        let weights = f32_bytes(rows.iter().flat_map(|r| r.1));
        let layout = (ComponentType::F32, Type::Vec4);
        attributes.add(&mut b, Semantic::Weights(0), &weights, layout, None);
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
            let png = crate::io::encode_png(tex).map_err(MeshError::new)?;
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
            attributes: attributes.map,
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
