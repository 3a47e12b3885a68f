//! Preview images: normal renders of template meshes, side-by-side panels and match lines.

use glam::DVec3;
use image::{Rgb, RgbImage};
use stablescore_render::{
    Background, Camera, RigConfig, RigProjection, ViewRig, face_camera, normal_image, normal_map,
    rasterize,
};

/// A perspective camera framing the joint bounding sphere of the vertex sets, from
/// `(azimuth, elevation)` in degrees, with a square `size`-pixel image.
pub fn framing_camera(
    vertex_sets: &[&[DVec3]],
    azimuth: f64,
    elevation: f64,
    size: u32,
) -> anyhow::Result<Camera> {
    let meshes: Vec<stablescore_mesh::Mesh> = vertex_sets
        .iter()
        .map(|v| stablescore_mesh::Mesh::new(v.to_vec(), Vec::new()))
        .collect();
    let refs: Vec<&stablescore_mesh::Mesh> = meshes.iter().collect();
    let config = RigConfig {
        projection: RigProjection::Perspective { fov_y_deg: 40.0 },
        width: size,
        height: size,
        margin: 1.05,
    };
    let rig = ViewRig::for_meshes(&refs, &[(azimuth, elevation)], &config)?;
    rig.cameras
        .into_iter()
        .next()
        .ok_or_else(|| anyhow::anyhow!("no camera"))
}

/// Two-sided smooth normal image of a mesh seen by `cam` (white background).
pub fn normal_render(v: &[DVec3], f: &[[u32; 3]], cam: &Camera) -> anyhow::Result<RgbImage> {
    let raster = rasterize(v, f, cam);
    let mut n = normal_map(&raster, v, f, cam, true);
    face_camera(&mut n, &raster);
    Ok(normal_image(&raster, &n, Background::White)?)
}

/// A preview of a pair: source and target normal renders side by side (front view, each
/// framed on its own, labelled `SOURCE` / `TARGET` and the view), with up to `n_lines`
/// ground-truth matches drawn as lines between vertices visible in both renders.
pub fn pair_preview(
    pair: &crate::pairs::Pair,
    size: u32,
    n_lines: usize,
    seed: u64,
) -> anyhow::Result<RgbImage> {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let sv = &pair.source.v;
    let tv = &pair.target.v;
    let cs = framing_camera(&[sv], 20.0, 10.0, size)?;
    let ct = framing_camera(&[tv], 20.0, 10.0, size)?;
    let rs = rasterize(sv, &pair.source.f, &cs);
    let rt = rasterize(tv, &pair.target.f, &ct);
    let eps_s = 0.01;
    let vis_s = stablescore_render::visible_vertices(&rs, &cs, sv, eps_s);
    let vis_t = stablescore_render::visible_vertices(&rt, &ct, tv, eps_s);
    let mut img = hstack(&[
        normal_render(sv, &pair.source.f, &cs)?,
        normal_render(tv, &pair.target.f, &ct)?,
    ]);
    let mut cand: Vec<usize> = (0..sv.len())
        .filter(|&i| vis_s[i] && vis_t[pair.gt[i] as usize])
        .collect();
    cand.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed));
    cand.truncate(n_lines);
    let (lo, hi) = sv
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), p| (l.min(p.y), h.max(p.y)));
    for &i in &cand {
        let a = cs.project(sv[i]);
        let b = ct.project(tv[pair.gt[i] as usize]);
        let color = hue_color(((sv[i].y - lo) / (hi - lo).max(1e-9)) as f32 * 0.8);
        draw_line(
            &mut img,
            (a.x as f32, a.y as f32),
            (b.x as f32 + size as f32, b.y as f32),
            color,
        );
        draw_dot(&mut img, (a.x as f32, a.y as f32), 1, color);
        draw_dot(&mut img, (b.x as f32 + size as f32, b.y as f32), 1, color);
    }
    let scale = stablescore_render::label_scale(size);
    let view = stablescore_render::view_label((20.0, 10.0));
    for (k, name) in ["SOURCE", "TARGET"].iter().enumerate() {
        stablescore_render::draw_label(
            &mut img,
            k as u32 * size,
            0,
            &format!("{name} {view}"),
            scale,
            size,
        );
    }
    Ok(img)
}

/// Images side by side (heights may differ; the panel is as tall as the tallest).
pub fn hstack(images: &[RgbImage]) -> RgbImage {
    let w: u32 = images.iter().map(|i| i.width()).sum();
    let h: u32 = images.iter().map(|i| i.height()).max().unwrap_or(0);
    let mut out = RgbImage::from_pixel(w.max(1), h.max(1), Rgb([255, 255, 255]));
    let mut x0 = 0;
    for img in images {
        image::imageops::replace(&mut out, img, x0 as i64, 0);
        x0 += img.width();
    }
    out
}

/// Rows of images stacked vertically.
pub fn vstack(images: &[RgbImage]) -> RgbImage {
    let w: u32 = images.iter().map(|i| i.width()).max().unwrap_or(0);
    let h: u32 = images.iter().map(|i| i.height()).sum();
    let mut out = RgbImage::from_pixel(w.max(1), h.max(1), Rgb([255, 255, 255]));
    let mut y0 = 0;
    for img in images {
        image::imageops::replace(&mut out, img, 0, y0 as i64);
        y0 += img.height();
    }
    out
}

/// Draw a line segment (DDA, clipped to the image).
pub fn draw_line(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), color: [u8; 3]) {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let n = dx.abs().max(dy.abs()).ceil().max(1.0) as usize;
    for k in 0..=n {
        let t = k as f32 / n as f32;
        let (x, y) = (a.0 + t * dx, a.1 + t * dy);
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, Rgb(color));
        }
    }
}

/// Draw a filled square dot of half-size `r`.
pub fn draw_dot(img: &mut RgbImage, p: (f32, f32), r: i32, color: [u8; 3]) {
    for dy in -r..=r {
        for dx in -r..=r {
            let (x, y) = (p.0 as i32 + dx, p.1 as i32 + dy);
            if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                img.put_pixel(x as u32, y as u32, Rgb(color));
            }
        }
    }
}

/// A bright colour from a hue in `[0, 1)`.
pub fn hue_color(h: f32) -> [u8; 3] {
    let h = h.rem_euclid(1.0) * 6.0;
    let x = 1.0 - ((h % 2.0) - 1.0).abs();
    let (r, g, b) = stablescore_render::shade::hsv_sector(h as u32, 1.0, 0.0, x, x);
    [(r * 230.0) as u8, (g * 230.0) as u8, (b * 230.0) as u8]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_endpoints_and_clipping() {
        let mut img = RgbImage::from_pixel(10, 10, Rgb([0, 0, 0]));
        draw_line(&mut img, (1.0, 1.0), (8.0, 5.0), [255, 0, 0]);
        assert_eq!(img.get_pixel(1, 1).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(8, 5).0, [255, 0, 0]);
        // Off-image segments do not panic.
        draw_line(&mut img, (-5.0, -5.0), (20.0, 3.0), [0, 255, 0]);
        draw_dot(&mut img, (0.0, 9.0), 2, [0, 0, 255]);
        assert_eq!(img.get_pixel(0, 9).0, [0, 0, 255]);
    }

    #[test]
    fn stacking_sizes() {
        let a = RgbImage::new(3, 4);
        let b = RgbImage::new(5, 2);
        let h = hstack(&[a.clone(), b.clone()]);
        assert_eq!((h.width(), h.height()), (8, 4));
        let v = vstack(&[a, b]);
        assert_eq!((v.width(), v.height()), (5, 6));
        assert_ne!(hue_color(0.0), hue_color(0.5));
    }
}
