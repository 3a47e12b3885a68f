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
pub mod untrusted;

use std::path::Path;

use glam::DVec3;

use crate::error::{MeshError, MeshErrorKind, Result};
use crate::mesh::Mesh;

pub use atomic::{atomic_write, atomic_write_creating_dir};
pub use gltf::{
    glb_to_bytes, parse_gltf, parse_gltf_with_options, parse_gltf_with_warnings, write_glb,
};
pub use obj::{
    load_obj_group, obj_group_names, obj_to_string, parse_obj, parse_obj_group, write_obj,
};
pub use off::parse_off;
pub use ply::{parse_ply, ply_to_bytes, write_ply};
pub use untrusted::{LoadOptions, output_path};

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
/// case-insensitive). OBJ files pick up a `map_Kd` texture through `mtllib`;
/// glTF files resolve external buffers and images relative to the file. Textures may be
/// PNG, JPEG, WebP, BMP or TGA.
///
/// A texture that is referenced but cannot be used (missing file, unsupported or
/// corrupt data) does not fail the load: the mesh loads without it and a warning naming
/// the file is printed on stderr ([`load_with_warnings`] returns them instead).
///
/// Errors: `UnsupportedFormat` for other extensions, `Io` when the file cannot be
/// read, `Empty` for an empty (or whitespace-only) file, and the reader's / [`validate`]'s
/// errors otherwise; each carries `path`.
pub fn load(path: &Path) -> Result<Mesh> {
    let (mesh, warnings) = load_with_warnings(path)?;
    print_warnings(&warnings);
    Ok(mesh)
}

/// [`load`], returning the warnings (textures that could not be used, each naming the
/// mesh file and the texture) instead of printing them.
pub fn load_with_warnings(path: &Path) -> Result<(Mesh, Vec<String>)> {
    load_with_options(path, &LoadOptions::default())
}

/// [`load_with_warnings`] with the rules for the files a mesh names given by `opts`. The
/// mesh file itself must be a regular file of at most
/// [`untrusted::MAX_MESH_FILE_BYTES`]; referenced files must by default stay in its
/// folder (a refused texture is a warning, a refused glTF buffer an error).
pub fn load_with_options(path: &Path, opts: &LoadOptions) -> Result<(Mesh, Vec<String>)> {
    let format = Format::from_path(path).map_err(|k| MeshError::at(path, k))?;
    let bytes = untrusted::read_regular_file(path, untrusted::MAX_MESH_FILE_BYTES)
        .map_err(|e| MeshError::at(path, MeshErrorKind::Io(e)))?;
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Err(MeshError::at(path, MeshErrorKind::Empty));
    }
    let base_dir = path.parent();
    let mut warnings = Vec::new();
    let mesh = match format {
        Format::Obj => obj::parse_obj_bytes(&bytes, base_dir, None, opts, &mut warnings),
        Format::Off => parse_off(&String::from_utf8_lossy(&bytes)),
        Format::Ply => parse_ply(&bytes),
        Format::Gltf | Format::Glb => {
            gltf::parse_gltf_with_options(&bytes, base_dir, opts, &mut warnings)
        }
    };
    let mesh = mesh.map_err(|e| e.with_path(path))?;
    let warnings = warnings
        .into_iter()
        .map(|w| format!("{}: {w}", path.display()))
        .collect();
    Ok((mesh, warnings))
}

/// [`load`] with the rules for referenced files given by `opts` (warnings printed).
pub fn load_with(path: &Path, opts: &LoadOptions) -> Result<Mesh> {
    let (mesh, warnings) = load_with_options(path, opts)?;
    print_warnings(&warnings);
    Ok(mesh)
}

/// Print loader warnings on stderr, one `warning: ...` line each.
pub(crate) fn print_warnings(warnings: &[String]) {
    for w in warnings {
        eprintln!("warning: {w}");
    }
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

/// Largest texture side accepted, and the most memory a texture decode may allocate
/// (at most `MAX_TEXTURE_ALLOC`, and at most `TEXTURE_EXPANSION` times the file size
/// above `MIN_TEXTURE_ALLOC`): a corrupt header claiming a huge image is an error, not
/// an allocation blow-up.
const MAX_TEXTURE_SIDE: u32 = 16384;
const MAX_TEXTURE_ALLOC: u64 = 1 << 30;
const MIN_TEXTURE_ALLOC: u64 = 64 << 20;
const TEXTURE_EXPANSION: u64 = 4096;

/// Decode an image file's bytes (PNG, JPEG, WebP, BMP, TGA) into RGBA8; the error says
/// why it cannot be decoded (unknown or unsupported format, corrupt data, too large).
/// The format comes from the data's signature, else from `hint` (a file name's
/// extension or a MIME type; TGA has no signature).
pub(crate) fn decode_texture(
    bytes: &[u8],
    hint: Option<&str>,
) -> std::result::Result<image::RgbaImage, String> {
    use image::ImageFormat;
    if bytes.is_empty() {
        return Err("the image is empty".into());
    }
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("cannot read the image: {e}"))?;
    if reader.format().is_none()
        && let Some(hint) = hint
    {
        let by_hint = ImageFormat::from_mime_type(hint).or_else(|| {
            Path::new(hint)
                .extension()
                .and_then(ImageFormat::from_extension)
        });
        if let Some(format) = by_hint {
            reader.set_format(format);
        }
    }
    match reader.format() {
        None => {
            return Err(
                "unknown or unsupported image format (supported: PNG, JPEG, WebP, BMP, TGA)".into(),
            );
        }
        Some(f)
            if !matches!(
                f,
                ImageFormat::Png
                    | ImageFormat::Jpeg
                    | ImageFormat::WebP
                    | ImageFormat::Bmp
                    | ImageFormat::Tga
            ) =>
        {
            return Err(format!(
                "unsupported image format {f:?} (supported: PNG, JPEG, WebP, BMP, TGA)"
            ));
        }
        Some(_) => {}
    }
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_TEXTURE_SIDE);
    limits.max_image_height = Some(MAX_TEXTURE_SIDE);
    limits.max_alloc = Some(
        (bytes.len() as u64)
            .saturating_mul(TEXTURE_EXPANSION)
            .clamp(MIN_TEXTURE_ALLOC, MAX_TEXTURE_ALLOC),
    );
    reader.limits(limits);
    let img = reader.decode().map_err(|e| e.to_string())?;
    if img.width() == 0 || img.height() == 0 {
        return Err("the image has no pixels".into());
    }
    Ok(img.to_rgba8())
}

/// Encode a texture as PNG bytes.
pub(crate) fn encode_png(img: &image::RgbaImage) -> std::result::Result<Vec<u8>, MeshErrorKind> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| MeshErrorKind::Io(format!("cannot encode texture as PNG: {e}")))?;
    Ok(out.into_inner())
}
