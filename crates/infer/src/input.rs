//! Model input: a rendered view (normal map or RGB) with its foreground mask, resampled to
//! the model's square input size and encoded as 4 channels.

use burn::config::Config;

/// What the three colour channels of a [`ViewImage`] hold.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum ImageKind {
    /// Unit normals with components in `[-1, 1]` (the paper's "Normal" variant).
    Normal,
    /// Colours in `[0, 1]`.
    Rgb,
}

/// How the characters a model was trained on stand in its renders (the registration's
/// frame stage reads it: `--up auto` turns a mesh's long axis to the vertical only for an
/// upright model).
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum BodyFrame {
    /// Long axis vertical: humans, bipeds (the template's frame).
    Upright,
    /// Long axis horizontal, `+Y` up: quadrupeds (a collection's frame, see
    /// `stablescore_data_gen::collection`).
    Level,
}

/// A rendered view: row-major pixels (`y * width + x`) and the foreground mask.
#[derive(Clone, Debug, Default)]
pub struct ViewImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[f32; 3]>,
    pub mask: Vec<bool>,
}

impl ViewImage {
    /// Checks the buffers match `width * height` and the image is not empty.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.width * self.height;
        if n == 0 {
            return Err(format!("empty image {}x{}", self.width, self.height));
        }
        if self.pixels.len() != n || self.mask.len() != n {
            return Err(format!(
                "image {}x{} needs {n} pixels and mask entries, got {} and {}",
                self.width,
                self.height,
                self.pixels.len(),
                self.mask.len()
            ));
        }
        Ok(())
    }

    /// Number of foreground pixels.
    pub fn foreground(&self) -> usize {
        self.mask.iter().filter(|m| **m).count()
    }
}

/// Index range `[lo, hi)` of source pixels whose centres fall in output cell `i` when
/// `n_in` pixels are reduced to `n_out` (box filter), never empty.
fn box_range(i: usize, n_in: usize, n_out: usize) -> (usize, usize) {
    let s = n_in as f64 / n_out as f64;
    let lo = ((i as f64 * s).floor() as usize).min(n_in - 1);
    let hi = (((i + 1) as f64 * s).floor() as usize).clamp(lo + 1, n_in);
    (lo, hi)
}

/// Encodes `view` as a `[4, size, size]` channel-major buffer.
///
/// Channels: the three colour channels (normals as is, RGB mapped `c -> 2c - 1`) times the
/// mask, then the mask itself. Resampling is a box filter over the view (nearest when
/// upsampling); a cell is foreground when at least half its pixels are, and its colour is
/// the mean over its foreground pixels, so a downsampled render looks like a render made
/// at the small size (no blurred silhouette).
pub fn encode_view(view: &ViewImage, kind: ImageKind, size: usize) -> Vec<f32> {
    let (w, h) = (view.width, view.height);
    let plane = size * size;
    let mut out = vec![0.0f32; 4 * plane];
    for oy in 0..size {
        let (y0, y1) = box_range(oy, h, size);
        for ox in 0..size {
            let (x0, x1) = box_range(ox, w, size);
            let mut acc = [0.0f64; 3];
            let mut fg = 0usize;
            for y in y0..y1 {
                for x in x0..x1 {
                    let i = y * w + x;
                    if view.mask[i] {
                        fg += 1;
                        for (a, &p) in acc.iter_mut().zip(&view.pixels[i]) {
                            *a += p as f64;
                        }
                    }
                }
            }
            let total = (y1 - y0) * (x1 - x0);
            if fg == 0 || 2 * fg < total {
                continue;
            }
            let o = oy * size + ox;
            for (c, a) in acc.iter().enumerate() {
                let mean = a / fg as f64;
                out[c * plane + o] = match kind {
                    ImageKind::Normal => mean as f32,
                    ImageKind::Rgb => (2.0 * mean - 1.0) as f32,
                };
            }
            out[3 * plane + o] = 1.0;
        }
    }
    out
}

/// The foreground mask of an encoded input (channel 3 > 0.5).
pub fn encoded_mask(encoded: &[f32], size: usize) -> Vec<bool> {
    let plane = size * size;
    encoded[3 * plane..4 * plane]
        .iter()
        .map(|&m| m > 0.5)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(w: usize, h: usize, f: impl Fn(usize, usize) -> Option<[f32; 3]>) -> ViewImage {
        let mut v = ViewImage {
            width: w,
            height: h,
            pixels: vec![[0.0; 3]; w * h],
            mask: vec![false; w * h],
        };
        for y in 0..h {
            for x in 0..w {
                if let Some(p) = f(x, y) {
                    v.pixels[y * w + x] = p;
                    v.mask[y * w + x] = true;
                }
            }
        }
        v
    }

    #[test]
    fn box_ranges_tile_the_input() {
        for (n_in, n_out) in [(512, 128), (100, 128), (7, 3), (128, 128)] {
            let mut covered = vec![0; n_in];
            for i in 0..n_out {
                let (lo, hi) = box_range(i, n_in, n_out);
                assert!(lo < hi && hi <= n_in);
                if n_in >= n_out {
                    for c in &mut covered[lo..hi] {
                        *c += 1;
                    }
                }
            }
            if n_in >= n_out {
                assert!(covered.iter().all(|&c| c == 1), "{n_in}->{n_out}");
            }
        }
    }

    #[test]
    fn identity_size_keeps_values_and_mask() {
        let v = view(4, 4, |x, y| (x > 0 && y < 3).then_some([0.5, -0.25, 1.0]));
        let e = encode_view(&v, ImageKind::Normal, 4);
        let p = 16;
        for i in 0..16 {
            let fg = v.mask[i];
            assert_eq!(e[3 * p + i], fg as u8 as f32);
            assert_eq!(e[i], if fg { 0.5 } else { 0.0 });
            assert_eq!(e[p + i], if fg { -0.25 } else { 0.0 });
        }
        assert_eq!(encoded_mask(&e, 4), v.mask);
    }

    #[test]
    fn downsampling_averages_foreground_and_thresholds_coverage() {
        // 4x4 -> 2x2: top-left cell fully fg with values 0 and 1 (mean 0.5); top-right cell
        // 1 of 4 fg (below half: background); bottom cells 2 of 4 fg (exactly half: fg).
        let v = view(4, 4, |x, y| match (x, y) {
            (0 | 1, 0 | 1) => Some([(x as f32), 0.0, 0.0]),
            (2, 0) => Some([1.0, 1.0, 1.0]),
            (_, 2) => Some([0.25, 0.0, 0.0]),
            _ => None,
        });
        let e = encode_view(&v, ImageKind::Rgb, 2);
        let p = 4;
        assert_eq!(&e[3 * p..], &[1.0, 0.0, 1.0, 1.0]);
        // RGB mapping 2c-1: mean 0.5 -> 0.0; 0.25 -> -0.5; bg -> 0.
        assert!((e[0] - 0.0).abs() < 1e-6);
        assert_eq!(e[1], 0.0);
        assert!((e[2] + 0.5).abs() < 1e-6);
        assert!((e[p] + 1.0).abs() < 1e-6, "green 0 -> -1 inside fg");
    }

    #[test]
    fn validate_reports_size_mismatch() {
        let mut v = view(3, 2, |_, _| None);
        assert!(v.validate().is_ok());
        v.mask.pop();
        assert!(v.validate().unwrap_err().contains("6"));
    }
}
