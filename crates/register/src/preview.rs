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
    render_marked(mesh, colors, views, size, &[])
}

/// A point drawn on a preview: a dot with its label, where the surface does not hide it.
#[derive(Clone, Debug, PartialEq)]
pub struct Mark {
    /// On the mesh's surface, in its frame.
    pub point: DVec3,
    /// Drawn next to the dot (e.g. the landmark's number).
    pub label: String,
    /// Drawn in [`MARK_HIGHLIGHT`] instead of [`MARK_COLOR`] (e.g. a large residual).
    pub highlight: bool,
}

/// Colours of a mark's dot: usual, and highlighted.
pub const MARK_COLOR: [u8; 3] = [0, 60, 255];
pub const MARK_HIGHLIGHT: [u8; 3] = [255, 0, 0];

/// [`render_colored`] with `marks` drawn as numbered dots on every view that sees them.
pub fn render_marked(
    mesh: &Mesh,
    colors: &[Vec3],
    views: &[(f64, f64)],
    size: u32,
    marks: &[Mark],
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
        for m in marks {
            draw_mark(&mut img, cam, &r, m, k as u32 * size, size);
        }
    }
    Ok(img)
}

/// Draws `m` on the tile at column `x0` when the raster `r` of `cam` sees it (its depth
/// within 2% of the surface's at its pixel): a dot with a white rim, its label beside it.
fn draw_mark(
    img: &mut RgbImage,
    cam: &stablescore_render::Camera,
    r: &stablescore_render::Raster,
    m: &Mark,
    x0: u32,
    size: u32,
) {
    let p = cam.project(m.point);
    if !(p.x.is_finite() && p.y.is_finite()) || p.x < 0.0 || p.y < 0.0 {
        return;
    }
    let (px, py) = (p.x as u32, p.y as u32);
    if px >= size || py >= size {
        return;
    }
    let seen = r.depth[(py * size + px) as usize] as f64;
    if !(seen.is_finite() && p.depth <= seen * 1.02) {
        return;
    }
    let radius = (size / 64).max(3) as i64;
    let color = if m.highlight {
        MARK_HIGHLIGHT
    } else {
        MARK_COLOR
    };
    for dy in -radius - 1..=radius + 1 {
        for dx in -radius - 1..=radius + 1 {
            let d2 = dx * dx + dy * dy;
            let (x, y) = (px as i64 + dx, py as i64 + dy);
            if d2 > (radius + 1) * (radius + 1) || x < 0 || y < 0 || x >= size as i64 {
                continue;
            }
            if y >= img.height() as i64 {
                continue;
            }
            let c = if d2 <= radius * radius {
                color
            } else {
                [255, 255, 255]
            };
            img.put_pixel(x0 + x as u32, y as u32, image::Rgb(c));
        }
    }
    let scale = stablescore_render::label_scale(size);
    let lx = px + radius as u32 + 2;
    if lx < size {
        stablescore_render::draw_label(
            img,
            x0 + lx,
            py.saturating_sub(radius as u32),
            &m.label,
            scale,
            size - lx,
        );
    }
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
    preview_marked(source, target, target_to_source, views, size, (&[], &[]))
}

/// [`preview`] with `marks.0` drawn on the source row and `marks.1` on the target row
/// (e.g. landmarks, numbered).
pub fn preview_marked(
    source: &Mesh,
    target: &Mesh,
    target_to_source: &[SurfacePoint],
    views: &[(f64, f64)],
    size: u32,
    marks: (&[Mark], &[Mark]),
) -> Result<RgbImage> {
    let colors = position_colors(&source.v);
    let top = render_marked(source, &colors, views, size, marks.0)?;
    let tcol = transfer_colors(&source.f, &colors, target_to_source);
    let bottom = render_marked(target, &tcol, views, size, marks.1)?;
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

    #[test]
    fn marks_are_drawn_where_seen_and_highlighted_in_their_colour() {
        let (v, f) = crate::shapes::icosphere(3);
        let m = Mesh::new(v.clone(), f.clone());
        let map = crate::shapes::identity_corner_map(v.len(), &f);
        // The vertex nearest the viewer of the front view (+Z) and the one opposite.
        let front = (0..v.len())
            .max_by(|&a, &b| v[a].z.total_cmp(&v[b].z))
            .unwrap();
        let back = (0..v.len())
            .min_by(|&a, &b| v[a].z.total_cmp(&v[b].z))
            .unwrap();
        let mark = |i: usize, highlight: bool| Mark {
            point: v[i],
            label: "1".to_string(),
            highlight,
        };
        let count = |img: &RgbImage, c: [u8; 3], y0: u32| {
            (y0..y0 + 64)
                .flat_map(|y| (0..64).map(move |x| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0 == c)
                .count()
        };
        let img = preview_marked(
            &m,
            &m,
            &map,
            &[(0.0, 0.0)],
            64,
            (&[mark(front, false)], &[mark(front, true)]),
        )
        .unwrap();
        // A dot of radius 3: about 29 pixels, in each row's own colour.
        assert!(
            count(&img, MARK_COLOR, 0) > 20,
            "{}",
            count(&img, MARK_COLOR, 0)
        );
        assert_eq!(count(&img, MARK_HIGHLIGHT, 0), 0);
        assert!(count(&img, MARK_HIGHLIGHT, 64) > 20);
        // The far side's point is hidden by the sphere.
        let hidden =
            preview_marked(&m, &m, &map, &[(0.0, 0.0)], 64, (&[mark(back, false)], &[])).unwrap();
        assert_eq!(count(&hidden, MARK_COLOR, 0), 0);
    }
}
