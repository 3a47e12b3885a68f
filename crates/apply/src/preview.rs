//! Side-by-side preview renders: one column per mesh, one row per view.

use std::path::Path;

use glam::DVec3;
use image::RgbImage;
use stablescore_mesh::Mesh;
use stablescore_render::{
    Background, Light, RigConfig, ViewRig, bounding_sphere, face_camera, normal_image, normal_map,
    rasterize, rgb, rgb_image, write_png_atomic,
};

use crate::error::{ApplyError, Result};

/// How preview pixels are coloured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Shading {
    /// Lambert-shaded texture / vertex colours / grey.
    #[default]
    Rgb,
    /// Camera-space normals.
    Normal,
}

/// Options of [`preview_strip`].
#[derive(Clone, Debug, PartialEq)]
pub struct PreviewConfig {
    /// Width and height of each tile in pixels.
    pub tile: u32,
    /// `(azimuth, elevation)` in degrees, one row each (see the render crate's rig).
    pub views: Vec<(f64, f64)>,
    /// Frame all meshes with one bounding sphere (same scale and placement, for
    /// animations) instead of each mesh on its own.
    pub shared_framing: bool,
    pub shading: Shading,
    pub background: Background,
}

impl Default for PreviewConfig {
    /// 384-pixel tiles, front and back views from 10 degrees up, each mesh framed on
    /// its own, RGB shading on white.
    fn default() -> Self {
        Self {
            tile: 384,
            views: vec![(0.0, 10.0), (180.0, 10.0)],
            shared_framing: false,
            shading: Shading::Rgb,
            background: Background::White,
        }
    }
}

fn render_tile(
    mesh: &Mesh,
    rig: &ViewRig,
    view: usize,
    config: &PreviewConfig,
) -> Result<RgbImage> {
    let cam = &rig.cameras[view];
    let raster = rasterize(&mesh.v, &mesh.f, cam);
    let img = match config.shading {
        Shading::Rgb => {
            let colours = rgb(&raster, mesh, cam, &Light::default());
            rgb_image(&raster, &colours, config.background)?
        }
        Shading::Normal => {
            let mut normals = normal_map(&raster, &mesh.v, &mesh.f, cam, true);
            face_camera(&mut normals, &raster);
            normal_image(&raster, &normals, config.background)?
        }
    };
    Ok(img)
}

/// Render every mesh from every view into one image: tile `(column i, row r)` is mesh
/// `i` seen from `views[r]`, labelled with the view (azimuth, elevation).
pub fn preview_strip(meshes: &[&Mesh], config: &PreviewConfig) -> Result<RgbImage> {
    preview_strip_labelled(meshes, &[], config)
}

/// [`preview_strip`] with a name per column (`names[i]` for mesh `i`; missing names are
/// left out): each tile is labelled `NAME az A el E` at its top-left corner.
pub fn preview_strip_labelled(
    meshes: &[&Mesh],
    names: &[&str],
    config: &PreviewConfig,
) -> Result<RgbImage> {
    if meshes.is_empty() || config.views.is_empty() || config.tile == 0 {
        return Err(ApplyError::Invalid(
            "a preview needs at least one mesh, one view and a tile size > 0".into(),
        ));
    }
    let rig_config = RigConfig {
        width: config.tile,
        height: config.tile,
        ..RigConfig::default()
    };
    let shared = if config.shared_framing {
        Some(bounding_sphere(meshes).ok_or_else(|| {
            ApplyError::Invalid("preview: the meshes have no finite vertices".into())
        })?)
    } else {
        None
    };
    let t = config.tile;
    let mut out = RgbImage::new(t * meshes.len() as u32, t * config.views.len() as u32);
    for (col, mesh) in meshes.iter().enumerate() {
        let rig = match shared {
            Some((c, r)) => ViewRig::orbit(&config.views, c, r.max(1e-9), &rig_config)?,
            None => ViewRig::for_meshes(&[mesh], &config.views, &rig_config)?,
        };
        for row in 0..config.views.len() {
            let mut tile = render_tile(mesh, &rig, row, config)?;
            let view = stablescore_render::view_label(config.views[row]);
            let label = match names.get(col) {
                Some(name) => format!("{name} {view}"),
                None => view,
            };
            stablescore_render::draw_label(
                &mut tile,
                0,
                0,
                &label,
                stablescore_render::label_scale(t),
                t,
            );
            image::imageops::replace(
                &mut out,
                &tile,
                i64::from(col as u32 * t),
                i64::from(row as u32 * t),
            );
        }
    }
    Ok(out)
}

/// Write an RGB image as PNG atomically.
pub fn save_png(path: &Path, img: &RgbImage) -> Result<()> {
    write_png_atomic(
        path,
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::Rgb8,
    )
    .map_err(ApplyError::from)
}

/// `n` well-separated colours (linear RGB): golden-angle hues at full saturation.
pub fn palette(n: usize) -> Vec<glam::Vec3> {
    (0..n)
        .map(|i| {
            let h = (i as f64 * 0.618_033_988_75).fract() * 6.0;
            let x = 1.0 - ((h % 2.0) - 1.0).abs();
            let (r, g, b) = stablescore_render::shade::hsv_sector(h as u32, 1.0, 0.0, x, x);
            // Slightly desaturate so shading stays readable; square for linear RGB.
            let c = DVec3::new(r, g, b) * 0.8 + DVec3::splat(0.15);
            (c * c).as_vec3()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablescore_render::label::LABEL_INK;

    #[test]
    fn every_tile_is_labelled_with_its_mesh_and_view() {
        let (v, f) = stablescore_mesh::ops::primitives::icosphere(2);
        let m = Mesh::new(v, f);
        let config = PreviewConfig {
            tile: 192,
            ..PreviewConfig::default()
        };
        let img = preview_strip_labelled(&[&m, &m], &["DONOR", "RESULT"], &config).unwrap();
        assert_eq!(img.dimensions(), (384, 384));
        let band = stablescore_render::label_height(stablescore_render::label_scale(192));
        let tile_band = |col: u32, row: u32| -> Vec<[u8; 3]> {
            (row * 192..row * 192 + band)
                .flat_map(|y| (col * 192..col * 192 + 192).map(move |x| (x, y)))
                .map(|(x, y)| img.get_pixel(x, y).0)
                .collect()
        };
        for col in 0..2 {
            for row in 0..2 {
                let ink = tile_band(col, row)
                    .iter()
                    .filter(|p| **p == LABEL_INK)
                    .count();
                assert!(ink > 100, "tile ({col}, {row}): {ink} ink pixels");
            }
        }
        // The same mesh in both columns: only the labels tell them apart.
        assert_ne!(tile_band(0, 0), tile_band(1, 0), "column labels");
        assert_ne!(tile_band(0, 0), tile_band(0, 1), "view labels");
        // Below the label band the two columns are the same render.
        for y in band..192 {
            for x in 0..192 {
                assert_eq!(img.get_pixel(x, y), img.get_pixel(x + 192, y));
            }
        }
        // Without names, tiles still carry their view.
        let plain = preview_strip(&[&m], &config).unwrap();
        let ink = plain.pixels().filter(|p| p.0 == LABEL_INK).count();
        assert!(ink > 100, "{ink}");
    }
}
