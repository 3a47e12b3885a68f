//! A programmatic glTF-like character for the tests: a UV-mapped open tube "arm"
//! along +z with a procedural texture and a three-joint skin with smooth weights.
#![allow(dead_code)]

use glam::{DMat4, DVec3, Vec2};
use image::RgbaImage;
use stablescore_mesh::{Mesh, Skin};

pub const LENGTH: f64 = 2.0;
pub const RADIUS: f64 = 0.3;

/// Open tube of `segments` around and `rings` quad rows along z in `[0, LENGTH]`.
/// Vertex `r * segments + s` sits at angle `2 pi s / segments`; UVs are per corner,
/// `u = s / segments` (a seam column at `u = 1`), `v = z / LENGTH`, inset into
/// `[0.02, 0.98]` so that islands do not touch the atlas border.
pub fn arm(segments: usize, rings: usize) -> Mesh {
    let (v, f) =
        stablescore_mesh::ops::primitives::cylinder(RADIUS, LENGTH, segments, rings, false);
    let inset = |x: f64| (0.02 + 0.96 * x) as f32;
    let mut uv = Vec::new();
    for r in 0..=rings {
        for s in 0..=segments {
            uv.push(Vec2::new(
                inset(s as f64 / segments as f64),
                inset(r as f64 / rings as f64),
            ));
        }
    }
    let uv_id = |r: usize, s: usize| (r * (segments + 1) + s) as u32;
    let mut f_uv = Vec::with_capacity(f.len());
    for r in 0..rings {
        for s in 0..segments {
            let (a, b, c, d) = (
                uv_id(r, s),
                uv_id(r, s + 1),
                uv_id(r + 1, s + 1),
                uv_id(r + 1, s),
            );
            f_uv.push([a, b, c]);
            f_uv.push([a, c, d]);
        }
    }
    Mesh {
        uv: Some(uv),
        f_uv: Some(f_uv),
        ..Mesh::new(v, f)
    }
}

/// A checker of `cell`-texel squares in two colours that vary with position.
pub fn checker(size: u32, cell: u32) -> RgbaImage {
    RgbaImage::from_fn(size, size, |x, y| {
        if ((x / cell) + (y / cell)).is_multiple_of(2) {
            image::Rgba([230, (x * 255 / size) as u8, 40, 255])
        } else {
            image::Rgba([20, 60, (y * 255 / size) as u8, 255])
        }
    })
}

/// A smooth texture: `r = 255 u`, `g = 255 v` (image rows top down), `b` constant.
pub fn gradient(size: u32) -> RgbaImage {
    RgbaImage::from_fn(size, size, |x, y| {
        let u = (x as f64 + 0.5) / size as f64;
        let v = 1.0 - (y as f64 + 0.5) / size as f64;
        image::Rgba([
            (255.0 * u).round() as u8,
            (255.0 * v).round() as u8,
            128,
            255,
        ])
    })
}

/// Smooth hat weights along the arm, `t = z / LENGTH`:
/// shoulder `max(0, 1 - 2t)`, elbow `1 - |2t - 1|`, wrist `max(0, 2t - 1)`.
pub fn arm_weights(z: f64) -> [f64; 3] {
    let t = (z / LENGTH).clamp(0.0, 1.0);
    [
        (1.0 - 2.0 * t).max(0.0),
        1.0 - (2.0 * t - 1.0).abs(),
        (2.0 * t - 1.0).max(0.0),
    ]
}

/// Joint rest positions: shoulder at z = 0, elbow at the middle, wrist at the end.
pub fn joint_rest() -> [DVec3; 3] {
    [
        DVec3::ZERO,
        DVec3::new(0.0, 0.0, LENGTH / 2.0),
        DVec3::new(0.0, 0.0, LENGTH),
    ]
}

/// A chain skin with axis-aligned joint frames (`IBM_j = T(-J_j)`).
pub fn arm_skin(v: &[DVec3]) -> Skin {
    let mut joints = Vec::with_capacity(v.len());
    let mut weights = Vec::with_capacity(v.len());
    for p in v {
        let w = arm_weights(p.z);
        let mut js = [0u16; 4];
        let mut ws = [0f32; 4];
        let mut k = 0;
        for (j, &wj) in w.iter().enumerate() {
            if wj > 0.0 {
                js[k] = j as u16;
                ws[k] = wj as f32;
                k += 1;
            }
        }
        joints.push(js);
        weights.push(ws);
    }
    Skin {
        joint_names: vec!["shoulder".into(), "elbow".into(), "wrist".into()],
        parents: vec![None, Some(0), Some(1)],
        inverse_bind: joint_rest()
            .iter()
            .map(|j| DMat4::from_translation(-*j))
            .collect(),
        joints,
        weights,
    }
}

/// The textured, rigged arm.
pub fn rigged_arm(segments: usize, rings: usize) -> Mesh {
    let mut m = arm(segments, rings);
    m.texture = Some(checker(64, 8));
    m.skin = Some(arm_skin(&m.v));
    m
}

pub fn max_abs_diff(a: &[DVec3], b: &[DVec3]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (*p - *q).abs().max_element())
        .fold(0.0, f64::max)
}
