//! Reading a mesh's surface colour at a surface point (face + barycentrics).
//!
//! Colours are handled as 8-bit-scaled sRGB RGBA (`0..=255` as `f32`), the space
//! texture bytes live in; vertex colours (linear RGB in 0..1, as the renderer reads
//! them) are encoded to sRGB on read.

use glam::{Vec2, Vec3};
use image::RgbaImage;
use stablescore_mesh::Mesh;
use stablescore_render::shade::linear_to_srgb;

use crate::error::{ApplyError, Result, Role};

/// sRGB-encoded value in 0..1 -> linear.
pub fn srgb_to_linear(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Bilinear lookup with repeat wrapping (the glTF default sampler) at `(u, v)`, OBJ
/// convention (`v = 0` is the bottom image row): texel centres sit at
/// `x = u W - 1/2`, `y = (1 - v) H - 1/2`, and
/// `c = (1-tx)(1-ty) c00 + tx (1-ty) c10 + (1-tx) ty c01 + tx ty c11` (evaluated as
/// nested lerps `a + (b - a) t`, exact on constant regions).
/// Returns RGBA in `0..=255`. At a texel centre this is exactly that texel.
pub fn sample_bilinear(tex: &RgbaImage, uv: Vec2) -> [f32; 4] {
    let (w, h) = (i64::from(tex.width()), i64::from(tex.height()));
    if w == 0 || h == 0 {
        return [0.0; 4];
    }
    let x = f64::from(uv.x).rem_euclid(1.0) * w as f64 - 0.5;
    let y = (1.0 - f64::from(uv.y).rem_euclid(1.0)) * h as f64 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (tx, ty) = ((x - x0) as f32, (y - y0) as f32);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let texel = |xi: i64, yi: i64| -> [f32; 4] {
        let p = tex.get_pixel(xi.rem_euclid(w) as u32, yi.rem_euclid(h) as u32);
        p.0.map(f32::from)
    };
    stablescore_render::shade::bilerp_texels(texel, x0, y0, tx, ty)
}

/// Where a mesh's colour comes from.
#[derive(Clone, Copy)]
pub enum Appearance<'a> {
    /// Base-colour texture sampled through per-corner UVs.
    Texture {
        f: &'a [[u32; 3]],
        uv: &'a [Vec2],
        f_uv: &'a [[u32; 3]],
        tex: &'a RgbaImage,
    },
    /// Per-vertex linear RGB.
    Vertex {
        f: &'a [[u32; 3]],
        color: &'a [Vec3],
    },
}

impl<'a> Appearance<'a> {
    /// The texture when the mesh has one (with UVs), else its vertex colours; an error
    /// naming `role` when it has neither.
    pub fn of(mesh: &'a Mesh, role: Role) -> Result<Self> {
        match (&mesh.texture, &mesh.uv, &mesh.f_uv, &mesh.color) {
            (Some(tex), Some(uv), Some(f_uv), _) if f_uv.len() == mesh.f.len() => {
                Ok(Self::Texture {
                    f: &mesh.f,
                    uv,
                    f_uv,
                    tex,
                })
            }
            (_, _, _, Some(color)) if color.len() == mesh.v.len() => {
                Ok(Self::Vertex { f: &mesh.f, color })
            }
            (Some(_), None, _, None) => Err(ApplyError::missing(
                role,
                "UV coordinates for its texture",
                "an OBJ needs 'vt' and 'f v/vt' entries, a glTF TEXCOORD_0",
            )),
            _ => Err(ApplyError::missing(
                role,
                "texture and no vertex colours",
                "nothing to transfer: give an OBJ with an mtllib map_Kd PNG, a glTF with a base-colour texture, or a PLY/OBJ with vertex colours",
            )),
        }
    }

    /// RGBA (`0..=255`, sRGB) at barycentrics `b` of face `face`.
    pub fn sample(&self, face: u32, b: [f64; 3]) -> [f32; 4] {
        match *self {
            Self::Texture { uv, f_uv, tex, .. } => {
                let t = f_uv[face as usize];
                let p = uv[t[0] as usize] * b[0] as f32
                    + uv[t[1] as usize] * b[1] as f32
                    + uv[t[2] as usize] * b[2] as f32;
                sample_bilinear(tex, p)
            }
            Self::Vertex { f, color } => {
                let t = f[face as usize];
                let c = color[t[0] as usize] * b[0] as f32
                    + color[t[1] as usize] * b[1] as f32
                    + color[t[2] as usize] * b[2] as f32;
                [
                    linear_to_srgb(c.x) * 255.0,
                    linear_to_srgb(c.y) * 255.0,
                    linear_to_srgb(c.z) * 255.0,
                    255.0,
                ]
            }
        }
    }

    /// Face count of the mesh this reads from.
    pub fn n_faces(&self) -> usize {
        match self {
            Self::Texture { f, .. } | Self::Vertex { f, .. } => f.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_hits_texel_centres_and_interpolates_between() {
        let mut tex = RgbaImage::new(4, 2);
        for (x, y, p) in tex.enumerate_pixels_mut() {
            p.0 = [(x * 10) as u8, (y * 100) as u8, 7, 255];
        }
        // Texel (1, 0) centre: u = 1.5/4, image row 0 is the top: v = 1 - 0.5/2.
        let c = sample_bilinear(&tex, Vec2::new(1.5 / 4.0, 0.75));
        assert_eq!(c, [10.0, 0.0, 7.0, 255.0]);
        // Halfway between texel (1,0) and (2,1) centres.
        let c = sample_bilinear(&tex, Vec2::new(2.0 / 4.0, 0.5));
        assert!(
            (c[0] - 15.0).abs() < 1e-4 && (c[1] - 50.0).abs() < 1e-4,
            "{c:?}"
        );
        // Repeat wrapping: u + 1 gives the same colour.
        let (p, q) = (
            sample_bilinear(&tex, Vec2::new(0.3, 0.2)),
            sample_bilinear(&tex, Vec2::new(1.3, 0.2)),
        );
        assert!(
            p.iter().zip(&q).all(|(x, y)| (x - y).abs() < 1e-3),
            "{p:?} {q:?}"
        );
        // A constant region stays exactly constant.
        assert_eq!(sample_bilinear(&tex, Vec2::new(0.3, 0.2))[2], 7.0);
    }

    #[test]
    fn srgb_round_trip() {
        for i in 0..=20 {
            let c = i as f32 / 20.0;
            assert!((linear_to_srgb(srgb_to_linear(c)) - c).abs() < 1e-5);
        }
    }
}
