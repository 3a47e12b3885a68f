//! Mesh file I/O: OBJ, OFF, PLY (ascii / binary), glTF / GLB readers and OBJ, PLY,
//! GLB writers, all validated and all writing atomically.
//!
//! Conventions shared by every reader and writer:
//! - Texture coordinates follow the OBJ convention: `(0, 0)` is the bottom-left corner of
//!   the texture image and `v` grows upwards, so texel `(u * w, (1 - v) * h)` (image row 0
//!   at the top) is the colour at `(u, v)`. glTF stores `v` downwards; its reader and
//!   writer flip `v` (`v_mesh = 1 - v_gltf`).
//! - Vertex colours are stored as read (no sRGB <-> linear conversion); 8-bit and
//!   16-bit integer colours are scaled to 0..1.
//! - Polygons are triangulated: quads along their shorter diagonal, larger polygons as a
//!   fan around their first corner.
//! - Every loaded mesh goes through [`validate`]; every error names the file.

pub mod atomic;
pub mod base64;
pub mod gltf;
pub mod obj;
pub mod off;
pub mod ply;

use std::path::Path;

use glam::DVec3;

use crate::error::{MeshError, MeshErrorKind, Result};
use crate::mesh::Mesh;

pub use atomic::atomic_write;
pub use gltf::{glb_to_bytes, parse_gltf, write_glb};
pub use obj::{
    load_obj_group, obj_group_names, obj_to_string, parse_obj, parse_obj_group, write_obj,
};
pub use off::parse_off;
pub use ply::{parse_ply, ply_to_bytes, write_ply};

/// The file formats known to [`load`] / [`save`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Obj,
    Off,
    Ply,
    Gltf,
    Glb,
}

impl Format {
    /// The format of `path` from its extension (case-insensitive).
    pub fn from_path(path: &Path) -> std::result::Result<Self, MeshErrorKind> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        match ext.as_str() {
            "obj" => Ok(Self::Obj),
            "off" => Ok(Self::Off),
            "ply" => Ok(Self::Ply),
            "gltf" => Ok(Self::Gltf),
            "glb" => Ok(Self::Glb),
            _ => Err(MeshErrorKind::UnsupportedFormat(if ext.is_empty() {
                "<no extension>".into()
            } else {
                ext
            })),
        }
    }
}

/// Load a mesh, choosing the reader from the extension (obj, off, ply, gltf, glb;
/// case-insensitive). OBJ files pick up a `map_Kd` PNG texture through `mtllib`;
/// glTF files resolve external buffers and images relative to the file.
///
/// Errors: `UnsupportedFormat` for other extensions, `Io` when the file cannot be
/// read, `Empty` for an empty (or whitespace-only) file, and the reader's / [`validate`]'s
/// errors otherwise; each carries `path`.
pub fn load(path: &Path) -> Result<Mesh> {
    let format = Format::from_path(path).map_err(|k| MeshError::at(path, k))?;
    let bytes = std::fs::read(path)
        .map_err(|e| MeshError::at(path, MeshErrorKind::Io(format!("cannot read file: {e}"))))?;
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Err(MeshError::at(path, MeshErrorKind::Empty));
    }
    let base_dir = path.parent();
    let mesh = match format {
        Format::Obj => obj::parse_obj_bytes(&bytes, base_dir, None),
        Format::Off => parse_off(&String::from_utf8_lossy(&bytes)),
        Format::Ply => parse_ply(&bytes),
        Format::Gltf | Format::Glb => parse_gltf(&bytes, base_dir),
    };
    mesh.map_err(|e| e.with_path(path))
}

/// Save a mesh, choosing the writer from the extension: obj ([`write_obj`]), ply
/// ([`write_ply`], binary little endian), glb ([`write_glb`]); anything else is
/// `UnsupportedFormat`. The mesh is validated first; files are written atomically.
pub fn save(path: &Path, mesh: &Mesh) -> Result<()> {
    match Format::from_path(path).map_err(|k| MeshError::at(path, k))? {
        Format::Obj => write_obj(path, mesh),
        Format::Ply => write_ply(path, mesh),
        Format::Glb => write_glb(path, mesh),
        Format::Off | Format::Gltf => {
            let ext = path
                .extension()
                .map(|e| e.to_string_lossy().into_owned())
                .unwrap_or_default();
            Err(MeshError::at(
                path,
                MeshErrorKind::UnsupportedFormat(format!("{ext} (writers: obj, ply, glb)")),
            ))
        }
    }
}

/// Twice the area of triangle `(a, b, c)`: `|(b - a) x (c - a)|`.
#[inline]
pub(crate) fn double_area(a: DVec3, b: DVec3, c: DVec3) -> f64 {
    (b - a).cross(c - a).length()
}

/// Check that a mesh is usable by the rest of the pipeline.
///
/// In order: no vertices and no faces -> `Empty`; no faces -> `NoFaces`; a NaN / inf
/// coordinate -> `NonFinite(vertex)`; a face index `>= n` -> `IndexOutOfRange`;
/// inconsistent attribute arrays (UV / colour / skin lengths or indices) -> `Invalid`;
/// total area `sum_f |f| = 0` -> `ZeroArea`.
pub fn validate(mesh: &Mesh) -> std::result::Result<(), MeshErrorKind> {
    use MeshErrorKind as K;
    let n = mesh.v.len();
    if n == 0 && mesh.f.is_empty() {
        return Err(K::Empty);
    }
    if mesh.f.is_empty() {
        return Err(K::NoFaces);
    }
    if let Some(i) = mesh.v.iter().position(|p| !p.is_finite()) {
        return Err(K::NonFinite(i));
    }
    for (face, tri) in mesh.f.iter().enumerate() {
        for &index in tri {
            if index as usize >= n {
                return Err(K::IndexOutOfRange {
                    face,
                    index: i64::from(index),
                    n,
                });
            }
        }
    }
    match (&mesh.uv, &mesh.f_uv) {
        (None, None) => {}
        (Some(uv), Some(f_uv)) => {
            if f_uv.len() != mesh.f.len() {
                return Err(K::Invalid(format!(
                    "{} UV faces for {} faces",
                    f_uv.len(),
                    mesh.f.len()
                )));
            }
            if let Some(i) = uv.iter().position(|t| !t.is_finite()) {
                return Err(K::Invalid(format!("non-finite UV {i}")));
            }
            for (face, tri) in f_uv.iter().enumerate() {
                if let Some(&k) = tri.iter().find(|&&k| k as usize >= uv.len()) {
                    return Err(K::Invalid(format!(
                        "UV face {face} refers to UV {k}, but there are only {} UVs",
                        uv.len()
                    )));
                }
            }
        }
        _ => {
            return Err(K::Invalid(
                "uv and f_uv must both be present or both absent".into(),
            ));
        }
    }
    if let Some(color) = &mesh.color
        && color.len() != n
    {
        return Err(K::Invalid(format!(
            "{} colours for {n} vertices",
            color.len()
        )));
    }
    if let Some(skin) = &mesh.skin {
        let nj = skin.joint_names.len();
        if skin.parents.len() != nj || skin.inverse_bind.len() != nj {
            return Err(K::Invalid(format!(
                "skin has {nj} joint names, {} parents, {} inverse bind matrices",
                skin.parents.len(),
                skin.inverse_bind.len()
            )));
        }
        if skin.joints.len() != n || skin.weights.len() != n {
            return Err(K::Invalid(format!(
                "skin has {} joint / {} weight rows for {n} vertices",
                skin.joints.len(),
                skin.weights.len()
            )));
        }
        if let Some(j) = skin.parents.iter().flatten().find(|&&p| p >= nj) {
            return Err(K::Invalid(format!(
                "skin parent {j} out of range ({nj} joints)"
            )));
        }
        for (i, (js, ws)) in skin.joints.iter().zip(&skin.weights).enumerate() {
            for (j, w) in js.iter().zip(ws) {
                if !w.is_finite() {
                    return Err(K::Invalid(format!("non-finite skin weight at vertex {i}")));
                }
                if *w != 0.0 && *j as usize >= nj {
                    return Err(K::Invalid(format!(
                        "vertex {i} is weighted to joint {j}, but the skin has {nj} joints"
                    )));
                }
            }
        }
    }
    let total: f64 = mesh
        .f
        .iter()
        .map(|&[a, b, c]| double_area(mesh.v[a as usize], mesh.v[b as usize], mesh.v[c as usize]))
        .sum();
    if total.is_nan() || total <= 0.0 {
        return Err(K::ZeroArea);
    }
    Ok(())
}

/// Validate, turning the error into a path-less [`MeshError`] (the caller adds the path).
pub(crate) fn validated(mesh: Mesh) -> Result<Mesh> {
    validate(&mesh).map_err(MeshError::new)?;
    Ok(mesh)
}

/// A parse error at a 1-based line.
pub(crate) fn parse_error(line: usize, msg: impl Into<String>) -> MeshError {
    MeshError::new(MeshErrorKind::Parse {
        line,
        msg: msg.into(),
    })
}

/// Triangulate a polygon with `n >= 3` corners at positions `pos(k)`, returning triples
/// of corner numbers (not vertex ids). Quads are split along the shorter diagonal
/// (which gives better-shaped triangles), larger polygons are fanned around corner 0.
pub(crate) fn triangulate_polygon(n: usize, pos: impl Fn(usize) -> DVec3) -> Vec<[usize; 3]> {
    match n {
        0..=2 => Vec::new(),
        3 => vec![[0, 1, 2]],
        4 => {
            if pos(0).distance_squared(pos(2)) <= pos(1).distance_squared(pos(3)) {
                vec![[0, 1, 2], [0, 2, 3]]
            } else {
                vec![[0, 1, 3], [1, 2, 3]]
            }
        }
        _ => (1..n - 1).map(|k| [0, k, k + 1]).collect(),
    }
}

/// Decode an image file's bytes (PNG) into RGBA8; `None` when it cannot be decoded.
pub(crate) fn decode_texture(bytes: &[u8]) -> Option<image::RgbaImage> {
    image::load_from_memory(bytes)
        .ok()
        .map(|img| img.to_rgba8())
}

/// Encode a texture as PNG bytes.
pub(crate) fn encode_png(img: &image::RgbaImage) -> std::result::Result<Vec<u8>, MeshErrorKind> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| MeshErrorKind::Io(format!("cannot encode texture as PNG: {e}")))?;
    Ok(out.into_inner())
}
