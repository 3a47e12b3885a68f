//! Preview image of a correspondence: the source coloured by position next to the target
//! coloured through the map (each target vertex takes the colour of the source point it
//! maps to), each seen from a few views.

use std::path::Path;

use glam::{DVec3, Vec3};
use image::RgbImage;
use stablescore_mesh::Mesh;
use stablescore_render::{BACKGROUND, RigConfig, ViewRig, rasterize};

use crate::correspond::SurfacePoint;
use crate::error::{RegisterError, Result};

/// Colour of each vertex from its position: the bounding box mapped to the RGB cube.
pub fn position_colors(v: &[DVec3]) -> Vec<Vec3> {
    let (lo, hi) = v.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    let ext = (hi - lo).max(DVec3::splat(1e-12));
    v.iter()
        .map(|p| {
            let c = (*p - lo) / ext;
            Vec3::new(c.x as f32, c.y as f32, c.z as f32)
        })
        .collect()
}

/// Colours carried through a map: `colors` on the source, `map[j]` the source point of
/// target vertex `j`.
pub fn transfer_colors(source_f: &[[u32; 3]], colors: &[Vec3], map: &[SurfacePoint]) -> Vec<Vec3> {
    map.iter()
        .map(|(face, b)| {
            let t = source_f[*face as usize];
            colors[t[0] as usize] * b[0] as f32
                + colors[t[1] as usize] * b[1] as f32
                + colors[t[2] as usize] * b[2] as f32
        })
        .collect()
}

/// Renders `mesh` with per-vertex `colors` (flat Lambert-ish shading so the shape reads)
/// from `views`, tiles side by side: returns an image `views.len() * size` wide.
pub fn render_colored(
    mesh: &Mesh,
    colors: &[Vec3],
    views: &[(f64, f64)],
    size: u32,
) -> Result<RgbImage> {
    let cfg = RigConfig {
        width: size,
        height: size,
        ..RigConfig::default()
    };
    let rig = ViewRig::for_meshes(&[mesh], views, &cfg)
        .map_err(|e| RegisterError::bad_mesh("preview", e.to_string()))?;
    let mut img =
        RgbImage::from_pixel(size * views.len() as u32, size, image::Rgb([255, 255, 255]));
    let normals = stablescore_mesh::ops::face_normals(&mesh.v, &mesh.f);
    for (k, cam) in rig.cameras.iter().enumerate() {
        let r = rasterize(&mesh.v, &mesh.f, cam);
        for y in 0..size {
            for x in 0..size {
                let i = (y * size + x) as usize;
                let f = r.face[i];
                if f == BACKGROUND {
                    continue;
                }
                let t = mesh.f[f as usize];
                let b = r.bary[i];
                let c = colors[t[0] as usize] * b[0]
                    + colors[t[1] as usize] * b[1]
                    + colors[t[2] as usize] * b[2];
                let p = mesh.v[t[0] as usize] * b[0] as f64
                    + mesh.v[t[1] as usize] * b[1] as f64
                    + mesh.v[t[2] as usize] * b[2] as f64;
                let view_dir = (cam.eye - p).normalize_or_zero();
                let shade = 0.45 + 0.55 * normals[f as usize].dot(view_dir).abs() as f32;
                let c = (c * shade).clamp(Vec3::ZERO, Vec3::ONE) * 255.0;
                img.put_pixel(
                    k as u32 * size + x,
                    y,
                    image::Rgb([c.x as u8, c.y as u8, c.z as u8]),
                );
            }
        }
    }
    Ok(img)
}

/// The preview: top row the source coloured by position, bottom row the target coloured
/// through `target_to_source`; columns are `views`. Each tile is labelled at its top-left
/// corner (`SOURCE` / `TARGET VIA MAP` and the view's azimuth and elevation).
pub fn preview(
    source: &Mesh,
    target: &Mesh,
    target_to_source: &[SurfacePoint],
    views: &[(f64, f64)],
    size: u32,
) -> Result<RgbImage> {
    let colors = position_colors(&source.v);
    let top = render_colored(source, &colors, views, size)?;
    let tcol = transfer_colors(&source.f, &colors, target_to_source);
    let bottom = render_colored(target, &tcol, views, size)?;
    let mut img = RgbImage::new(top.width(), 2 * size);
    image::imageops::replace(&mut img, &top, 0, 0);
    image::imageops::replace(&mut img, &bottom, 0, size as i64);
    let scale = stablescore_render::label_scale(size);
    for (k, view) in views.iter().enumerate() {
        let view = stablescore_render::view_label(*view);
        let x = k as u32 * size;
        for (row, name) in ["SOURCE", "TARGET VIA MAP"].iter().enumerate() {
            stablescore_render::draw_label(
                &mut img,
                x,
                row as u32 * size,
                &format!("{name} {view}"),
                scale,
                size,
            );
        }
    }
    Ok(img)
}

/// Writes an RGB image as PNG atomically.
pub fn save_png(path: &Path, img: &RgbImage) -> Result<()> {
    stablescore_render::write_png_atomic(
        path,
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| RegisterError::Io {
        path: path.display().to_string(),
        msg: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_map_preview_rows_match() {
        let (v, f) = crate::shapes::icosphere(2);
        let m = Mesh::new(v.clone(), f.clone());
        // Identity map: every vertex onto itself (as a corner of some face).
        let map = crate::shapes::identity_corner_map(v.len(), &f);
        let img = preview(&m, &m, &map, &[(0.0, 0.0), (90.0, 10.0)], 32).unwrap();
        assert_eq!((img.width(), img.height()), (64, 64));
        // Below the labels, the rows match.
        let band = stablescore_render::label_height(stablescore_render::label_scale(32));
        let mut colored = 0;
        for y in band..32 {
            for x in 0..64 {
                let a = img.get_pixel(x, y);
                let b = img.get_pixel(x, y + 32);
                assert_eq!(a, b);
                if a.0 != [255, 255, 255] {
                    colored += 1;
                }
            }
        }
        assert!(colored > 400, "{colored}");
        // The labels are drawn, and say which row is which.
        let ink = |y0: u32| {
            (y0..y0 + band)
                .flat_map(|y| (0..64).map(move |x| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0 == stablescore_render::label::LABEL_INK)
                .count()
        };
        assert!(ink(0) > 40 && ink(32) > 40, "{} {}", ink(0), ink(32));
        let row_band = |y0: u32| {
            (y0..y0 + band)
                .flat_map(|y| (0..32).map(move |x| (x, y)))
                .map(|(x, y)| img.get_pixel(x, y).0)
                .collect::<Vec<_>>()
        };
        assert_ne!(
            row_band(0),
            row_band(32),
            "source and target labels are the same"
        );
    }
}
