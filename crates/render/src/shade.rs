//! Images computed from a [`Raster`]: camera-space normals, masks, depth, and
//! Lambert-shaded colour (vertex colours or UV texture).
//!
//! All per-pixel outputs are row-major like the raster; background pixels get
//! zeros (normals, colour) or `false` (mask).

use glam::{DVec3, Vec3};
use rayon::prelude::*;
use stablescore_mesh::Mesh;

use crate::camera::Camera;
use crate::raster::{BACKGROUND, Raster};

/// Area-weighted face normals `n_f = (v1 - v0) x (v2 - v0)` (length = twice the
/// area); zero for faces with an out-of-range index.
fn face_normals_unnormalized(v: &[DVec3], f: &[[u32; 3]]) -> Vec<DVec3> {
    f.par_iter()
        .with_min_len(4096)
        .map(|t| {
            match (
                v.get(t[0] as usize),
                v.get(t[1] as usize),
                v.get(t[2] as usize),
            ) {
                (Some(a), Some(b), Some(c)) => (*b - *a).cross(*c - *a),
                _ => DVec3::ZERO,
            }
        })
        .collect()
}

/// Unit vertex normals `n_i = normalize(sum_{f ni i} (v1 - v0) x (v2 - v0))`
/// (area weighted); zero for isolated vertices.
fn vertex_normals(v: &[DVec3], f: &[[u32; 3]], face_n: &[DVec3]) -> Vec<DVec3> {
    let mut n = vec![DVec3::ZERO; v.len()];
    for (t, fnrm) in f.iter().zip(face_n) {
        for &i in t {
            if let Some(ni) = n.get_mut(i as usize) {
                *ni += *fnrm;
            }
        }
    }
    n.iter().map(|x| x.normalize_or_zero()).collect()
}

/// Camera-space unit normal per pixel (`[0; 3]` on background).
///
/// `smooth`: `n = normalize(sum_k b_k n_{f_k})` from area-weighted vertex normals
/// and the pixel's barycentrics `b`; otherwise the flat face normal
/// `normalize((v1 - v0) x (v2 - v0))`. The world normal is rotated by the view
/// rotation, so a face looking straight at the camera gets `(0, 0, 1)`.
/// Back-facing pixels keep the geometric normal (pointing away from the camera);
/// see [`face_camera`] for two-sided normals.
///
/// `v`, `f` must be the rasterized geometry (or a deformation of it with the same
/// faces).
pub fn normal_map(
    raster: &Raster,
    v: &[DVec3],
    f: &[[u32; 3]],
    cam: &Camera,
    smooth: bool,
) -> Vec<[f32; 3]> {
    let face_n = face_normals_unnormalized(v, f);
    let vert_n = if smooth {
        vertex_normals(v, f, &face_n)
    } else {
        Vec::new()
    };
    let rot = cam.rotation();
    raster
        .face
        .par_iter()
        .zip(raster.bary.par_iter())
        .with_min_len(4096)
        .map(|(&face, b)| {
            if face == BACKGROUND {
                return [0.0; 3];
            }
            let n = if smooth {
                let t = f[face as usize];
                vert_n[t[0] as usize] * b[0] as f64
                    + vert_n[t[1] as usize] * b[1] as f64
                    + vert_n[t[2] as usize] * b[2] as f64
            } else {
                face_n[face as usize]
            };
            let nc = (rot * n).normalize_or_zero();
            [nc.x as f32, nc.y as f32, nc.z as f32]
        })
        .collect()
}

/// Negate the normals of back-facing pixels (`raster.front == false`), giving
/// two-sided normals that point towards the camera side that is seen.
pub fn face_camera(normals: &mut [[f32; 3]], raster: &Raster) {
    for ((n, &front), &face) in normals.iter_mut().zip(&raster.front).zip(&raster.face) {
        if face != BACKGROUND && !front {
            *n = [-n[0], -n[1], -n[2]];
        }
    }
}

/// Foreground mask: `true` where some face is visible.
pub fn mask(raster: &Raster) -> Vec<bool> {
    raster.face.iter().map(|&f| f != BACKGROUND).collect()
}

/// View depth per pixel (`-z_cam`, `+inf` on background), a copy of `raster.depth`.
pub fn depth_image(raster: &Raster) -> Vec<f32> {
    raster.depth.clone()
}

/// Depth normalized over the covered pixels: `(d - d_min) / (d_max - d_min)`
/// (0 nearest, 1 farthest; 0 everywhere if the range is below f32 resolution,
/// `1e-5 max(|d_min|, |d_max|)`), NaN on background.
pub fn normalized_depth(raster: &Raster) -> Vec<f32> {
    let (lo, hi) = raster
        .depth
        .iter()
        .zip(&raster.face)
        .filter(|(_, f)| **f != BACKGROUND)
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), (&d, _)| {
            (lo.min(d), hi.max(d))
        });
    let range = hi - lo;
    let range = if range > 1e-5 * lo.abs().max(hi.abs()) {
        range
    } else {
        0.0
    };
    raster
        .depth
        .iter()
        .zip(&raster.face)
        .map(|(&d, &f)| {
            if f == BACKGROUND {
                f32::NAN
            } else if range > 0.0 {
                (d - lo) / range
            } else {
                0.0
            }
        })
        .collect()
}

/// A directional light for [`rgb`]: intensity `ambient + diffuse max(0, n . l)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Direction towards the light, in camera space (normalized on use).
    /// `(0, 0, 1)` is a headlight.
    pub direction: Vec3,
    pub ambient: f32,
    pub diffuse: f32,
}

impl Default for Light {
    /// A headlight slightly from the upper left: ambient 0.35, diffuse 0.65.
    fn default() -> Self {
        Self {
            direction: Vec3::new(-0.3, 0.4, 1.0),
            ambient: 0.35,
            diffuse: 0.65,
        }
    }
}

/// Grey used when a mesh has neither texture nor vertex colours (linear RGB).
pub const DEFAULT_ALBEDO: [f32; 3] = [0.6, 0.6, 0.6];

/// Where the surface colour of a mesh comes from.
enum Albedo<'a> {
    Texture {
        uv: &'a [glam::Vec2],
        f_uv: &'a [[u32; 3]],
        tex: &'a image::RgbaImage,
        lut: Box<[f32; 256]>,
    },
    Vertex(&'a [Vec3]),
    Constant,
}

/// sRGB-encoded byte -> linear value.
fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// The RGB of HSV sector `sector` (`floor(6 h)`, 0 red to 5 magenta; 6 and above as 5)
/// from its levels: `v` the value, `p = v (1 - s)`, `q = v (1 - s f)`, `t = v (1 - s (1 - f))`
/// with `f` the position in the sector.
pub fn hsv_sector<T: Copy>(sector: u32, v: T, p: T, q: T, t: T) -> (T, T, T) {
    match sector {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

/// Linear value -> sRGB-encoded value, both in 0..1.
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Bilinear, repeating texture lookup at `uv` (OBJ/libigl convention: `v = 0` is
/// the bottom row of the image), returning linear RGB.
fn sample_texture(tex: &image::RgbaImage, lut: &[f32; 256], u: f32, v: f32) -> [f32; 3] {
    let (w, h) = (tex.width() as i64, tex.height() as i64);
    if w == 0 || h == 0 {
        return DEFAULT_ALBEDO;
    }
    let x = u.rem_euclid(1.0) * w as f32 - 0.5;
    let y = (1.0 - v.rem_euclid(1.0)) * h as f32 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (tx, ty) = (x - x0, y - y0);
    let texel = |xi: i64, yi: i64| -> [f32; 3] {
        let p = tex.get_pixel(xi.rem_euclid(w) as u32, yi.rem_euclid(h) as u32);
        [lut[p[0] as usize], lut[p[1] as usize], lut[p[2] as usize]]
    };
    bilerp_texels(texel, x0 as i64, y0 as i64, tx, ty)
}

/// Bilinear blend of the texels `c00 = texel(x0, y0)`, `c10`, `c01`, `c11` (fetched in that
/// order) at fractions `(tx, ty)`, per channel as nested lerps `a + (b - a) t` (exact on
/// constant regions): `top = c00 + (c10 - c00) tx`, `bot = c01 + (c11 - c01) tx`,
/// `top + (bot - top) ty`.
pub fn bilerp_texels<const N: usize>(
    texel: impl Fn(i64, i64) -> [f32; N],
    x0: i64,
    y0: i64,
    tx: f32,
    ty: f32,
) -> [f32; N] {
    let (a, b, c, d) = (
        texel(x0, y0),
        texel(x0 + 1, y0),
        texel(x0, y0 + 1),
        texel(x0 + 1, y0 + 1),
    );
    let mut out = [0.0; N];
    for k in 0..N {
        let top = a[k] + (b[k] - a[k]) * tx;
        let bot = c[k] + (d[k] - c[k]) * tx;
        out[k] = top + (bot - top) * ty;
    }
    out
}

/// Lambert-shaded linear RGB per pixel (`[0; 3]` on background).
///
/// Albedo: the UV texture (bilinear, per-corner UVs `uv[f_uv[face][k]]`
/// interpolated with the pixel's barycentrics) when `mesh` has `texture`, `uv` and
/// `f_uv`; else the interpolated vertex colours; else [`DEFAULT_ALBEDO`]. Texture
/// bytes are taken as sRGB and decoded to linear. Shading uses two-sided smooth
/// normals: `albedo (ambient + diffuse max(0, n . l))`.
pub fn rgb(raster: &Raster, mesh: &Mesh, cam: &Camera, light: &Light) -> Vec<[f32; 3]> {
    let mut normals = normal_map(raster, &mesh.v, &mesh.f, cam, true);
    face_camera(&mut normals, raster);
    let albedo = match (&mesh.texture, &mesh.uv, &mesh.f_uv, &mesh.color) {
        (Some(tex), Some(uv), Some(f_uv), _) if mesh.has_texture_layout() => {
            let mut lut = Box::new([0.0f32; 256]);
            for (i, l) in lut.iter_mut().enumerate() {
                *l = srgb_to_linear(i as f32 / 255.0);
            }
            Albedo::Texture { uv, f_uv, tex, lut }
        }
        (_, _, _, Some(c)) if mesh.has_vertex_colors() => Albedo::Vertex(c),
        _ => Albedo::Constant,
    };
    let l = light.direction.normalize_or_zero();
    raster
        .face
        .par_iter()
        .zip(raster.bary.par_iter())
        .zip(normals.par_iter())
        .with_min_len(4096)
        .map(|((&face, b), n)| {
            if face == BACKGROUND {
                return [0.0; 3];
            }
            let a = match &albedo {
                Albedo::Texture { uv, f_uv, tex, lut } => {
                    let t = f_uv[face as usize];
                    let p = uv[t[0] as usize] * b[0]
                        + uv[t[1] as usize] * b[1]
                        + uv[t[2] as usize] * b[2];
                    sample_texture(tex, lut, p.x, p.y)
                }
                Albedo::Vertex(c) => {
                    let t = mesh.f[face as usize];
                    let p =
                        c[t[0] as usize] * b[0] + c[t[1] as usize] * b[1] + c[t[2] as usize] * b[2];
                    [p.x, p.y, p.z]
                }
                Albedo::Constant => DEFAULT_ALBEDO,
            };
            let ndl = (n[0] * l.x + n[1] * l.y + n[2] * l.z).max(0.0);
            let k = light.ambient + light.diffuse * ndl;
            [a[0] * k, a[1] * k, a[2] * k]
        })
        .collect()
}
