//! Looking at semantic flows: colour coding, a side-by-side match drawing, and a raw
//! `.npy` file (float32 `H x W x 4`: flow x, flow y, confidence, valid) that other tools
//! (and [`read_flow_npy`]) read back.

use std::path::Path;

use anyhow::{Context, bail};
use image::{Rgb, RgbImage};
use num_traits::Float;

use crate::flow::SemanticFlow;

/// HSV (`h` in turns, `s`, `v` in `[0, 1]`) to RGB bytes.
pub fn hsv_to_rgb(h: f32, s: f32, v: f32) -> [u8; 3] {
    let h = h.rem_euclid(1.0) * 6.0;
    let i = h.floor() as i32;
    let f = h - i as f32;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    let (r, g, b) = stablescore_render::shade::hsv_sector(i as u32, v, p, q, t);
    [r, g, b].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Flow colour coding: hue = direction (`atan2(dy, dx)`; red = right, then counter-clockwise
/// in image coordinates), saturation = `|S| / max` (`max` = the largest valid magnitude
/// unless given); invalid pixels black.
pub fn flow_color_image(f: &SemanticFlow, max_magnitude: Option<f32>) -> RgbImage {
    let mag = |v: [f32; 2]| (v[0] * v[0] + v[1] * v[1]).sqrt();
    let max = max_magnitude.unwrap_or_else(|| {
        f.flow
            .iter()
            .zip(&f.valid)
            .filter(|(_, ok)| **ok)
            .map(|(v, _)| mag(*v))
            .fold(0.0f32, f32::max)
    });
    let max = max.max(1e-6);
    let mut img = RgbImage::new(f.width as u32, f.height as u32);
    for (i, px) in img.pixels_mut().enumerate() {
        if f.valid[i] {
            let v = f.flow[i];
            let h = v[1].atan2(v[0]) / std::f32::consts::TAU;
            px.0 = hsv_to_rgb(h, (mag(v) / max).min(1.0), 1.0);
        }
    }
    img
}

/// Sets a pixel if inside the image.
pub fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

/// Straight 1-px line (DDA), in `f32` or `f64` pixel coordinates (computed in that type).
pub fn draw_line<T: Float>(img: &mut RgbImage, a: (T, T), b: (T, T), c: [u8; 3]) {
    let n = (b.0 - a.0)
        .abs()
        .max((b.1 - a.1).abs())
        .ceil()
        .max(T::one());
    let n = n.to_usize().unwrap_or(0);
    let to_t = |k: usize| T::from(k).expect("a count is a float");
    // Off every image when out of the i64 range.
    let px = |v: T| v.round().to_i64().unwrap_or(-1);
    for i in 0..=n {
        let t = to_t(i) / to_t(n);
        put(img, px(a.0 + t * (b.0 - a.0)), px(a.1 + t * (b.1 - a.1)), c);
    }
}

/// Source and target images side by side with up to `n_lines` matches drawn as lines from
/// source pixel `p` to target pixel `p + S(p)`; the valid pixels are sampled on a regular
/// stride so the lines cover the body evenly. Line colour encodes the source height (hue)
/// so crossings (e.g. a left/right swap) stand out.
pub fn matches_image(src: &RgbImage, tgt: &RgbImage, f: &SemanticFlow, n_lines: usize) -> RgbImage {
    let (w1, h1) = src.dimensions();
    let (w2, h2) = tgt.dimensions();
    let mut img = RgbImage::from_pixel(w1 + w2, h1.max(h2), Rgb([255, 255, 255]));
    image::imageops::replace(&mut img, src, 0, 0);
    image::imageops::replace(&mut img, tgt, w1 as i64, 0);
    let valid: Vec<usize> = (0..f.valid.len()).filter(|&i| f.valid[i]).collect();
    if valid.is_empty() || n_lines == 0 {
        return img;
    }
    let stride = (valid.len() / n_lines).max(1);
    // Offset the sampling phase so a row-major stride does not pick one column only.
    let picks = valid.iter().skip(stride / 2).step_by(stride).take(n_lines);
    let (ymin, ymax) = valid.iter().fold((usize::MAX, 0), |(a, b), &i| {
        (a.min(i / f.width), b.max(i / f.width))
    });
    for &i in picks {
        let (x, y) = ((i % f.width) as f32 + 0.5, (i / f.width) as f32 + 0.5);
        let v = f.flow[i];
        let hue = 0.8 * ((i / f.width) - ymin) as f32 / (ymax - ymin).max(1) as f32;
        let c = hsv_to_rgb(hue, 1.0, 0.9);
        let q = (x + v[0] + w1 as f32, y + v[1]);
        draw_line(&mut img, (x, y), q, c);
        for (dx, dy) in [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)] {
            put(&mut img, x as i64 + dx, y as i64 + dy, c);
            put(&mut img, q.0 as i64 + dx, q.1 as i64 + dy, c);
        }
    }
    img
}

/// Encodes the flow as NumPy `.npy` (v1.0, little-endian float32, C order, shape
/// `(H, W, 4)`: flow x, flow y, confidence, valid as 0/1).
pub fn flow_to_npy(f: &SemanticFlow) -> Vec<u8> {
    let header = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, {}, 4), }}",
        f.height, f.width
    );
    // Magic (6) + version (2) + header length (2) + header + '\n', padded to 64 bytes.
    let unpadded = 10 + header.len() + 1;
    let pad = unpadded.div_ceil(64) * 64 - unpadded;
    let mut out = Vec::with_capacity(unpadded + pad + f.flow.len() * 16);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&((header.len() + pad + 1) as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend(std::iter::repeat_n(b' ', pad));
    out.push(b'\n');
    for i in 0..f.flow.len() {
        for v in [
            f.flow[i][0],
            f.flow[i][1],
            f.confidence[i],
            f.valid[i] as u8 as f32,
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Writes [`flow_to_npy`] atomically.
pub fn write_flow_npy(path: &Path, f: &SemanticFlow) -> anyhow::Result<()> {
    Ok(stablescore_mesh::io::atomic_write_creating_dir(
        path,
        &flow_to_npy(f),
    )?)
}

/// Reads a flow written by [`write_flow_npy`].
pub fn read_flow_npy(path: &Path) -> anyhow::Result<SemanticFlow> {
    let b = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let what = path.display();
    if b.len() < 10 || &b[..8] != b"\x93NUMPY\x01\x00" {
        bail!("{what}: not a version 1.0 .npy file");
    }
    let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
    let header = std::str::from_utf8(b.get(10..10 + hlen).context("truncated header")?)
        .with_context(|| format!("{what}: header is not text"))?;
    if !header.contains("'<f4'") || header.contains("'fortran_order': True") {
        bail!("{what}: expected little-endian float32 in C order");
    }
    let shape = header
        .split("'shape': (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .with_context(|| format!("{what}: no shape in header"))?;
    let dims: Vec<usize> = shape
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{what}: bad shape ({shape})"))?;
    if dims.len() != 3 || dims[2] != 4 {
        bail!("{what}: expected shape (H, W, 4), got ({shape})");
    }
    let (h, w) = (dims[0], dims[1]);
    let data = &b[10 + hlen..];
    if data.len() != h * w * 16 {
        bail!("{what}: {} data bytes, expected {}", data.len(), h * w * 16);
    }
    let val = |k: usize| {
        f32::from_le_bytes([
            data[4 * k],
            data[4 * k + 1],
            data[4 * k + 2],
            data[4 * k + 3],
        ])
    };
    let n = h * w;
    Ok(SemanticFlow {
        width: w,
        height: h,
        flow: (0..n).map(|i| [val(4 * i), val(4 * i + 1)]).collect(),
        confidence: (0..n).map(|i| val(4 * i + 2)).collect(),
        valid: (0..n).map(|i| val(4 * i + 3) > 0.5).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_flow() -> SemanticFlow {
        SemanticFlow {
            width: 3,
            height: 2,
            flow: vec![
                [1.0, 0.0],
                [0.0, 2.0],
                [-1.5, 0.0],
                [0.0, 0.0],
                [0.5, -0.5],
                [0.0, -3.0],
            ],
            confidence: vec![0.9, 0.8, 0.7, 0.0, 0.6, 0.5],
            valid: vec![true, true, true, false, true, true],
        }
    }

    #[test]
    fn npy_round_trip_and_header_alignment() {
        let f = sample_flow();
        let bytes = flow_to_npy(&f);
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0, "data starts 64-byte aligned");
        assert_eq!(bytes.len(), 10 + hlen + 6 * 16);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.npy");
        write_flow_npy(&p, &f).unwrap();
        assert_eq!(read_flow_npy(&p).unwrap(), f);
        std::fs::write(&p, b"garbage").unwrap();
        assert!(format!("{:#}", read_flow_npy(&p).unwrap_err()).contains("f.npy"));
    }

    #[test]
    fn colour_coding_follows_direction_and_magnitude() {
        let img = flow_color_image(&sample_flow(), Some(2.0));
        // Right, magnitude 1 of 2: hue 0 (red) at half saturation.
        assert_eq!(img.get_pixel(0, 0).0, [255, 128, 128]);
        // Down (+y), full magnitude: hue 1/4 -> chartreuse-green (127, 255, 0).
        assert_eq!(img.get_pixel(1, 0).0, [128, 255, 0]);
        // Invalid pixel black.
        assert_eq!(img.get_pixel(0, 1).0, [0, 0, 0]);
        assert_eq!(hsv_to_rgb(0.5, 1.0, 1.0), [0, 255, 255]);
    }

    #[test]
    fn match_lines_end_at_the_target_pixel() {
        let src = RgbImage::from_pixel(3, 2, Rgb([0, 0, 0]));
        let tgt = RgbImage::from_pixel(3, 2, Rgb([0, 0, 0]));
        let mut f = sample_flow();
        f.valid = vec![false; 6];
        f.valid[0] = true;
        f.flow[0] = [1.0, 1.0];
        let img = matches_image(&src, &tgt, &f, 10);
        assert_eq!(img.dimensions(), (6, 2));
        // Source pixel (0,0) centre (0.5,0.5) + (1,1) -> (1.5,1.5) in the target -> x 3+1.
        assert_ne!(img.get_pixel(4, 1).0, [0, 0, 0]);
        assert_ne!(img.get_pixel(0, 0).0, [0, 0, 0]);
    }
}
