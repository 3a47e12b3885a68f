//! Wavefront OBJ reader and writer.
//!
//! Reads `v x y z [r g b]`, `vt u v`, `f` with `v`, `v/vt`, `v//vn`, `v/vt/vn` corners
//! (1-based, negative = relative to the end of the list so far), `g` / `o` groups,
//! `usemtl` / `mtllib` (a material's `map_Kd` PNG becomes the texture when it exists),
//! and `\` line continuations; normals, curves, lines and points are ignored.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{DVec3, Vec2, Vec3};

use super::untrusted::{
    LoadOptions, MAX_MESH_FILE_BYTES, MAX_MTL_FILE_BYTES, MAX_TEXTURE_FILE_BYTES,
    read_regular_file, resolve_reference,
};
use super::{atomic_write, parse_error, triangulate_polygon, validated};
use crate::error::{MeshError, MeshErrorKind, Result};
use crate::mesh::Mesh;

/// One `f` line before triangulation.
struct Polygon {
    line: usize,
    v: Vec<usize>,
    vt: Option<Vec<usize>>,
}

/// Everything the parser keeps from an OBJ file.
struct ObjFile {
    v: Vec<DVec3>,
    color: Vec<Option<Vec3>>,
    vt: Vec<Vec2>,
    polygons: Vec<Polygon>,
    mtllibs: Vec<String>,
    /// `usemtl` names in order of first use.
    materials_used: Vec<String>,
    /// Group / object names with their face counts, in order of first appearance.
    groups: Vec<(String, usize)>,
}

/// Resolve an OBJ index (1-based, or negative relative to `count`) to 0-based.
fn resolve_index(token: &str, count: usize, line: usize, what: &str) -> Result<usize> {
    let k: i64 = token
        .parse()
        .map_err(|_| parse_error(line, format!("bad {what} index '{token}'")))?;
    let resolved = match k {
        0 => {
            return Err(parse_error(
                line,
                format!("{what} index 0 (OBJ indices start at 1)"),
            ));
        }
        k if k > 0 => k - 1,
        k => count as i64 + k,
    };
    if resolved < 0 {
        return Err(parse_error(
            line,
            format!("relative {what} index {k} reaches before the first {what} ({count} so far)"),
        ));
    }
    Ok(resolved as usize)
}

fn parse_floats<'a>(
    tokens: impl Iterator<Item = &'a str>,
    line: usize,
    keyword: &str,
) -> Result<Vec<f64>> {
    tokens
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| parse_error(line, format!("bad number '{t}' in '{keyword}' line")))
        })
        .collect()
}

/// Parse OBJ text; `group` keeps only faces under `g <group>` / `o <group>`.
fn parse_file(text: &str, group: Option<&str>) -> Result<ObjFile> {
    let mut obj = ObjFile {
        v: Vec::new(),
        color: Vec::new(),
        vt: Vec::new(),
        polygons: Vec::new(),
        mtllibs: Vec::new(),
        materials_used: Vec::new(),
        groups: Vec::new(),
    };
    let mut group_index: HashMap<String, usize> = HashMap::new();
    let mut current_groups: Vec<String> = vec!["default".into()];
    let mut current_object: Option<String> = None;
    let mut pending = String::new();
    let mut pending_start = 0;
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        // `\` at the end of a line continues it on the next one.
        if let Some(stripped) = raw.strip_suffix('\\') {
            if pending.is_empty() {
                pending_start = line_no;
            }
            pending.push_str(stripped);
            pending.push(' ');
            continue;
        }
        let (line, line_no) = if pending.is_empty() {
            (raw.to_string(), line_no)
        } else {
            pending.push_str(raw);
            (std::mem::take(&mut pending), pending_start)
        };
        let content = line.split('#').next().unwrap_or("");
        let mut tokens = content.split_whitespace();
        let Some(keyword) = tokens.next() else {
            continue;
        };
        match keyword {
            "v" => {
                let x = parse_floats(tokens, line_no, "v")?;
                if x.len() < 3 {
                    return Err(parse_error(line_no, "vertex with fewer than 3 coordinates"));
                }
                obj.v.push(DVec3::new(x[0], x[1], x[2]));
                // `v x y z r g b`: colour columns (a 4th value alone is a weight `w`).
                obj.color
                    .push((x.len() >= 6).then(|| Vec3::new(x[3] as f32, x[4] as f32, x[5] as f32)));
            }
            "vt" => {
                let x = parse_floats(tokens, line_no, "vt")?;
                if x.is_empty() {
                    return Err(parse_error(line_no, "texture coordinate without values"));
                }
                obj.vt.push(Vec2::new(
                    x[0] as f32,
                    x.get(1).copied().unwrap_or(0.0) as f32,
                ));
            }
            "f" | "fo" => {
                let mut vs = Vec::new();
                let mut vts = Vec::new();
                let mut all_vt = true;
                for corner in tokens {
                    let mut parts = corner.split('/');
                    let vi = parts.next().unwrap_or("");
                    vs.push(resolve_index(vi, obj.v.len(), line_no, "vertex")?);
                    match parts.next() {
                        Some(t) if !t.is_empty() => {
                            vts.push(resolve_index(t, obj.vt.len(), line_no, "texture")?)
                        }
                        _ => all_vt = false,
                    }
                }
                if vs.len() < 3 {
                    return Err(parse_error(
                        line_no,
                        format!("face with {} corners (need at least 3)", vs.len()),
                    ));
                }
                let mut member = group.is_none();
                for name in current_groups.iter().chain(current_object.iter()) {
                    member |= group == Some(name.as_str());
                    let gi = *group_index.entry(name.clone()).or_insert_with(|| {
                        obj.groups.push((name.clone(), 0));
                        obj.groups.len() - 1
                    });
                    obj.groups[gi].1 += 1;
                }
                if member {
                    obj.polygons.push(Polygon {
                        line: line_no,
                        v: vs,
                        vt: all_vt.then_some(vts),
                    });
                }
            }
            "g" => {
                current_groups = tokens.map(str::to_string).collect();
                if current_groups.is_empty() {
                    current_groups.push("default".into());
                }
            }
            "o" => {
                // A new object starts without groups (its faces belong to the object).
                let name = tokens.collect::<Vec<_>>().join(" ");
                current_object = (!name.is_empty()).then_some(name);
                current_groups.clear();
            }
            "usemtl" => {
                let name = tokens.collect::<Vec<_>>().join(" ");
                if !name.is_empty() && !obj.materials_used.contains(&name) {
                    obj.materials_used.push(name);
                }
            }
            "mtllib" => {
                let rest = content.trim_start()["mtllib".len()..].trim();
                if !rest.is_empty() {
                    obj.mtllibs.push(rest.to_string());
                }
            }
            // Normals, parameter-space vertices, smoothing groups, lines, points,
            // free-form geometry: not needed for triangle meshes.
            _ => {}
        }
    }
    Ok(obj)
}

/// Build the triangle mesh from parsed polygons (checks indices, triangulates).
fn build_mesh(obj: &ObjFile) -> Result<Mesh> {
    let n = obj.v.len();
    let any_vt = obj.polygons.iter().any(|p| p.vt.is_some());
    let mut uv = obj.vt.clone();
    // Faces without texture coordinates (when others have them) get a UV at the origin.
    let missing_uv = uv.len();
    if any_vt && obj.polygons.iter().any(|p| p.vt.is_none()) {
        uv.push(Vec2::ZERO);
    }
    let mut f = Vec::new();
    let mut f_uv = Vec::new();
    for poly in &obj.polygons {
        if let Some(&bad) = poly.v.iter().find(|&&k| k >= n) {
            return Err(MeshError::new(MeshErrorKind::IndexOutOfRange {
                face: f.len(),
                index: bad as i64,
                n,
            }));
        }
        if let Some(vt) = &poly.vt
            && let Some(&bad) = vt.iter().find(|&&k| k >= obj.vt.len())
        {
            return Err(parse_error(
                poly.line,
                format!(
                    "texture index {} out of range ({} texture coordinates)",
                    bad + 1,
                    obj.vt.len()
                ),
            ));
        }
        for [a, b, c] in triangulate_polygon(poly.v.len(), |k| obj.v[poly.v[k]]) {
            f.push([poly.v[a] as u32, poly.v[b] as u32, poly.v[c] as u32]);
            if any_vt {
                f_uv.push(match &poly.vt {
                    Some(vt) => [vt[a] as u32, vt[b] as u32, vt[c] as u32],
                    None => [missing_uv as u32; 3],
                });
            }
        }
    }
    let mut mesh = Mesh::new(obj.v.clone(), f);
    if any_vt {
        mesh.uv = Some(uv);
        mesh.f_uv = Some(f_uv);
    }
    // Colours only when every vertex has them; 0..255 values are rescaled.
    if n > 0 && obj.color.iter().all(Option::is_some) {
        let mut colors: Vec<Vec3> = obj.color.iter().flatten().copied().collect();
        if colors.iter().any(|c| c.max_element() > 1.0) {
            colors.iter_mut().for_each(|c| *c /= 255.0);
        }
        mesh.color = Some(colors);
    }
    Ok(mesh)
}

/// Find the `map_Kd` texture of the first used material (or the first material with
/// one) in the `mtllib` files next to the OBJ, and decode it. Textures are optional: a
/// material library or texture that cannot be read, decoded or is refused (it leaves the
/// OBJ's folder, is not a regular file or is over the size cap; see
/// [`super::untrusted`]) gives `None` and a warning naming the file.
fn load_texture(
    obj: &ObjFile,
    base_dir: &Path,
    opts: &LoadOptions,
    warnings: &mut Vec<String>,
) -> Option<image::RgbaImage> {
    // (material, map_Kd reference, folder of the MTL that names it)
    let mut maps: Vec<(String, String, PathBuf)> = Vec::new();
    for lib in &obj.mtllibs {
        let read = resolve_reference(base_dir, lib, opts)
            .and_then(|p| read_regular_file(&p, MAX_MTL_FILE_BYTES).map(|b| (p, b)));
        let (lib_dir, bytes) = match read {
            Ok((p, bytes)) => (p.parent().unwrap_or(base_dir).to_path_buf(), bytes),
            Err(e) => {
                warnings.push(format!(
                    "material library '{lib}' cannot be used ({e}); its textures are not loaded"
                ));
                continue;
            }
        };
        let text = String::from_utf8_lossy(&bytes);
        let mut current = String::new();
        for line in text.lines() {
            let line = line.trim();
            if let Some(name) = line.strip_prefix("newmtl") {
                current = name.trim().to_string();
            } else if let Some(rest) = line.strip_prefix("map_Kd") {
                let rest = rest.trim();
                // Options (`-s 1 1 1 file.png`) come first; the file name is last.
                let file = if rest.starts_with('-') {
                    rest.split_whitespace().last().unwrap_or("")
                } else {
                    rest
                };
                if !file.is_empty() {
                    maps.push((current.clone(), file.replace('\\', "/"), lib_dir.clone()));
                }
            }
        }
    }
    let (material, reference, lib_dir) = obj
        .materials_used
        .iter()
        .find_map(|m| maps.iter().find(|(name, _, _)| name == m))
        .or(maps.first())?;
    // The reference as written, against the folder of the MTL that names it; then its
    // file name there and beside the OBJ (exporters often write the absolute path of the
    // artist's machine).
    let mut candidates = vec![(lib_dir.as_path(), reference.clone())];
    if let Some(name) = Path::new(reference).file_name().and_then(|n| n.to_str())
        && name != reference
    {
        candidates.push((lib_dir.as_path(), name.to_string()));
        candidates.push((base_dir, name.to_string()));
    }
    let mut first_error = None;
    let found = candidates.iter().find_map(|(dir, c)| {
        match resolve_reference(dir, c, opts)
            .and_then(|p| read_regular_file(&p, MAX_TEXTURE_FILE_BYTES).map(|b| (p, b)))
        {
            Ok(hit) => Some(hit),
            Err(e) => {
                first_error.get_or_insert(e);
                None
            }
        }
    });
    let Some((path, bytes)) = found else {
        warnings.push(format!(
            "texture '{reference}' (map_Kd of material '{material}') cannot be used: {}; loaded without a texture",
            first_error.unwrap_or_default()
        ));
        return None;
    };
    match super::decode_texture(&bytes, path.to_str()) {
        Ok(img) => Some(img),
        Err(e) => {
            warnings.push(format!(
                "texture '{}' cannot be decoded ({e}); loaded without a texture",
                path.display()
            ));
            None
        }
    }
}

/// Parse OBJ bytes (lossy UTF-8); `base_dir` enables texture lookup, `group` filters.
pub(crate) fn parse_obj_bytes(
    bytes: &[u8],
    base_dir: Option<&Path>,
    group: Option<&str>,
    opts: &LoadOptions,
    warnings: &mut Vec<String>,
) -> Result<Mesh> {
    let text = String::from_utf8_lossy(bytes);
    if text.trim().is_empty() {
        return Err(MeshError::new(MeshErrorKind::Empty));
    }
    let obj = parse_file(&text, group)?;
    let mut mesh = build_mesh(&obj)?;
    if let Some(group) = group {
        if mesh.f.is_empty() {
            let names: Vec<&str> = obj.groups.iter().map(|(n, _)| n.as_str()).collect();
            return Err(MeshError::new(MeshErrorKind::Invalid(format!(
                "no faces in group '{group}' (groups: {})",
                names.join(", ")
            ))));
        }
        mesh = crate::clean::remove_unreferenced(&mesh).0;
    }
    if let Some(dir) = base_dir
        && mesh.uv.is_some()
    {
        mesh.texture = load_texture(&obj, dir, opts, warnings);
    }
    validated(mesh)
}

/// Parse OBJ text (no texture lookup: there is no directory to look in).
pub fn parse_obj(text: &str) -> Result<Mesh> {
    parse_obj_bytes(
        text.as_bytes(),
        None,
        None,
        &LoadOptions::default(),
        &mut Vec::new(),
    )
}

/// Parse OBJ text keeping only the faces of group / object `group` (`g group` or
/// `o group`; `o` resets the current groups), with unused vertices and UVs dropped.
pub fn parse_obj_group(text: &str, group: &str) -> Result<Mesh> {
    parse_obj_bytes(
        text.as_bytes(),
        None,
        Some(group),
        &LoadOptions::default(),
        &mut Vec::new(),
    )
}

/// Load the faces of group / object `group` of an OBJ file (e.g. `body` of MakeHuman's
/// `base.obj`), dropping vertices and UVs no kept face uses; the texture is looked up
/// as in [`super::load`].
pub fn load_obj_group(path: &Path, group: &str) -> Result<Mesh> {
    let bytes = read_regular_file(path, MAX_MESH_FILE_BYTES)
        .map_err(|e| MeshError::at(path, MeshErrorKind::Io(e)))?;
    let mut warnings = Vec::new();
    let opts = LoadOptions::default();
    let mesh = parse_obj_bytes(&bytes, path.parent(), Some(group), &opts, &mut warnings)
        .map_err(|e| e.with_path(path))?;
    let warnings: Vec<String> = warnings
        .into_iter()
        .map(|w| format!("{}: {w}", path.display()))
        .collect();
    super::print_warnings(&warnings);
    Ok(mesh)
}

/// Group and object names of an OBJ file with the number of faces under each, in order
/// of first appearance (faces before any `g` count under `default`).
pub fn obj_group_names(text: &str) -> Result<Vec<(String, usize)>> {
    // Filtering on a name no file uses keeps the parse cheap (no polygons kept).
    Ok(parse_file(text, Some("\u{0}"))?.groups)
}

/// The OBJ text of a mesh: `v x y z [r g b]`, `vt u v`, `f a/ta b/tb c/tc` (1-based).
/// `mtllib` names a material library whose material `material0` is used.
/// Coordinates are written with Rust's shortest round-trip formatting (lossless).
pub fn obj_to_string(mesh: &Mesh, mtllib: Option<&str>) -> String {
    use std::fmt::Write;
    let mut s = String::with_capacity(mesh.v.len() * 40 + mesh.f.len() * 30);
    s.push_str("# written by stablescore-mesh\n");
    if let Some(lib) = mtllib {
        let _ = writeln!(s, "mtllib {lib}");
    }
    for (i, p) in mesh.v.iter().enumerate() {
        let _ = write!(s, "v {} {} {}", p.x, p.y, p.z);
        if let Some(c) = mesh.color.as_ref().and_then(|c| c.get(i)) {
            let _ = write!(s, " {} {} {}", c.x, c.y, c.z);
        }
        s.push('\n');
    }
    let uv = mesh.uv.as_ref().zip(mesh.f_uv.as_ref());
    if let Some((uv, _)) = uv {
        for t in uv {
            let _ = writeln!(s, "vt {} {}", t.x, t.y);
        }
    }
    if mtllib.is_some() {
        s.push_str("usemtl material0\n");
    }
    for (i, tri) in mesh.f.iter().enumerate() {
        s.push('f');
        for k in 0..3 {
            match uv.and_then(|(_, f_uv)| f_uv.get(i)) {
                Some(t) => {
                    let _ = write!(s, " {}/{}", tri[k] + 1, t[k] + 1);
                }
                None => {
                    let _ = write!(s, " {}", tri[k] + 1);
                }
            }
        }
        s.push('\n');
    }
    s
}

/// Write a mesh as OBJ (atomically). When it has a texture (and UVs), also writes
/// `<stem>.mtl` and `<stem>_texture.png` beside it, referenced through `mtllib` /
/// `map_Kd`.
pub fn write_obj(path: &Path, mesh: &Mesh) -> Result<()> {
    validate_for_write(path, mesh)?;
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".into());
    let dir = path.parent().unwrap_or(Path::new(""));
    let mtl_name = match (&mesh.texture, &mesh.uv) {
        (Some(tex), Some(_)) => {
            let png_name = format!("{stem}_texture.png");
            let mtl_name = format!("{stem}.mtl");
            let png = super::encode_png(tex).map_err(|k| MeshError::at(path, k))?;
            atomic_write(&dir.join(&png_name), &png)?;
            let mtl = format!(
                "# written by stablescore-mesh\nnewmtl material0\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd {png_name}\n"
            );
            atomic_write(&dir.join(&mtl_name), mtl.as_bytes())?;
            Some(mtl_name)
        }
        _ => None,
    };
    atomic_write(path, obj_to_string(mesh, mtl_name.as_deref()).as_bytes())
}

/// Writers refuse meshes that [`super::validate`] rejects (they would index out of
/// bounds or write NaN).
pub(crate) fn validate_for_write(path: &Path, mesh: &Mesh) -> Result<()> {
    super::validate(mesh).map_err(|k| MeshError::at(path, k))
}
