//! 8-bit images from render outputs, and atomic PNG writes.
//!
//! Encodings: normals `n -> round((n + 1) / 2 * 255)`; masks 0/255; depth near
//! bright (255) to far dark (32), background 0; colour linear -> sRGB.

use std::path::Path;

use image::{GrayImage, ImageEncoder, RgbImage};

use crate::error::{RenderError, Result};
use crate::raster::{BACKGROUND, Raster};
use crate::shade::{linear_to_srgb, normalized_depth};

/// Background colour of normal and colour images.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Background {
    #[default]
    Black,
    White,
}

impl Background {
    fn rgb(self) -> [u8; 3] {
        match self {
            Background::Black => [0; 3],
            Background::White => [255; 3],
        }
    }
}

fn check_len(what: &str, got: usize, raster: &Raster) -> Result<()> {
    if got != raster.len() {
        return Err(RenderError::SizeMismatch(format!(
            "{what} has {got} pixels but the raster is {}x{} = {}",
            raster.width,
            raster.height,
            raster.len()
        )));
    }
    Ok(())
}

fn unit_to_byte(x: f32) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Normal image: `round((n + 1) / 2 * 255)` per channel on covered pixels.
pub fn normal_image(raster: &Raster, normals: &[[f32; 3]], bg: Background) -> Result<RgbImage> {
    covered_image("normal map", raster, normals, bg, |n| {
        n.map(|c| unit_to_byte(0.5 * (c + 1.0)))
    })
}

/// Colour image: linear RGB encoded to sRGB on covered pixels.
pub fn rgb_image(raster: &Raster, rgb: &[[f32; 3]], bg: Background) -> Result<RgbImage> {
    covered_image("colour image", raster, rgb, bg, |c| {
        c.map(|c| unit_to_byte(linear_to_srgb(c)))
    })
}

/// `encode(values[i])` on the pixels `raster` covers, `bg` elsewhere; `values` (named
/// `what` in errors) has one entry per pixel.
fn covered_image(
    what: &str,
    raster: &Raster,
    values: &[[f32; 3]],
    bg: Background,
    encode: impl Fn([f32; 3]) -> [u8; 3],
) -> Result<RgbImage> {
    check_len(what, values.len(), raster)?;
    let mut img = RgbImage::new(raster.width, raster.height);
    for (i, px) in img.pixels_mut().enumerate() {
        px.0 = if raster.face[i] == BACKGROUND {
            bg.rgb()
        } else {
            encode(values[i])
        };
    }
    Ok(img)
}

/// Mask image: 255 on covered pixels, 0 elsewhere.
pub fn mask_image(raster: &Raster) -> GrayImage {
    GrayImage::from_fn(raster.width, raster.height, |x, y| {
        image::Luma([if raster.face[raster.index(x, y)] == BACKGROUND {
            0
        } else {
            255
        }])
    })
}

/// Depth image: `255 - 223 t` with `t` the [normalized depth](normalized_depth)
/// (nearest 255, farthest 32), background 0.
pub fn depth_image_u8(raster: &Raster) -> GrayImage {
    let t = normalized_depth(raster);
    GrayImage::from_fn(raster.width, raster.height, |x, y| {
        let v = t[raster.index(x, y)];
        image::Luma([if v.is_nan() {
            0
        } else {
            (255.0 - 223.0 * v).round() as u8
        }])
    })
}

/// Save a camera-space normal map (see [`normal_image`]) as PNG, atomically.
pub fn save_normal_png(
    path: &Path,
    raster: &Raster,
    normals: &[[f32; 3]],
    bg: Background,
) -> Result<()> {
    write_image_png_atomic(path, &normal_image(raster, normals, bg)?)
}

/// Save a linear colour image (see [`rgb_image`]) as PNG, atomically.
pub fn save_rgb_png(path: &Path, raster: &Raster, rgb: &[[f32; 3]], bg: Background) -> Result<()> {
    write_image_png_atomic(path, &rgb_image(raster, rgb, bg)?)
}

/// Save the foreground mask (see [`mask_image`]) as PNG, atomically.
pub fn save_mask_png(path: &Path, raster: &Raster) -> Result<()> {
    write_image_png_atomic(path, &mask_image(raster))
}

/// Save the normalized depth (see [`depth_image_u8`]) as PNG, atomically.
pub fn save_depth_png(path: &Path, raster: &Raster) -> Result<()> {
    write_image_png_atomic(path, &depth_image_u8(raster))
}

/// [`write_png_atomic`] of an 8-bit image (its colour type from its pixel type).
fn write_image_png_atomic<P>(path: &Path, img: &image::ImageBuffer<P, Vec<u8>>) -> Result<()>
where
    P: image::Pixel<Subpixel = u8> + image::PixelWithColorType,
{
    write_png_atomic(path, img.as_raw(), img.width(), img.height(), P::COLOR_TYPE)
}

/// Encode `pixels` as PNG and write them to `path` atomically: the bytes go to a
/// temporary file in the same directory, which is flushed and then renamed over
/// `path`, so readers never see a partial file.
pub fn write_png_atomic(
    path: &Path,
    pixels: &[u8],
    width: u32,
    height: u32,
    color: image::ExtendedColorType,
) -> Result<()> {
    let werr = |message: String| RenderError::Write {
        path: path.to_path_buf(),
        message,
    };
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(pixels, width, height, color)
        .map_err(|e| werr(format!("PNG encoding failed: {e}")))?;
    // The message of a mesh-crate I/O error already names the path; keep only the problem.
    stablescore_mesh::io::atomic_write(path, &bytes).map_err(|e| werr(e.kind.to_string()))
}
