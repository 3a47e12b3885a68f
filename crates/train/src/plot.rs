//! Loss and validation curves drawn straight into an RGB image (no plotting crate).

use image::{Rgb, RgbImage};
pub use stablescore_infer::viz::draw_line;
use stablescore_infer::viz::put;

/// One curve: `(x, y)` points and a colour.
pub struct Series<'a> {
    pub points: &'a [(f64, f64)],
    pub color: [u8; 3],
}

/// 3x5 bitmap digits (and `.`, `-`, `e`) for axis labels; bit 2 is the left column.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'e' => [0, 7, 7, 4, 7],
        _ => [0; 5],
    }
}

/// Draws `text` with its top-left corner at `(x, y)`, scaled by `s`.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, s: i64, color: [u8; 3]) {
    for (k, c) in text.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    for dy in 0..s {
                        for dx in 0..s {
                            put(
                                img,
                                x + (k as i64 * 4 + col) * s + dx,
                                y + row as i64 * s + dy,
                                color,
                            );
                        }
                    }
                }
            }
        }
    }
}

fn label(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e4 || v.abs() < 1e-2) {
        format!("{v:.1e}")
    } else {
        format!("{v:.3}")
    }
}

/// Draws `series` into the panel `[x0, x0 + w) x [y0, y0 + h)` with a frame, faint grid and
/// the y range and last x labelled. `y_range` fixes the axis, else it spans the data.
pub fn draw_panel(
    img: &mut RgbImage,
    (x0, y0, w, h): (i64, i64, i64, i64),
    series: &[Series],
    y_range: Option<(f64, f64)>,
) {
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|p| p.0.is_finite() && p.1.is_finite());
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        xmin = xmin.min(x);
        xmax = xmax.max(x);
        ymin = ymin.min(y);
        ymax = ymax.max(y);
    }
    if let Some((a, b)) = y_range {
        ymin = a;
        ymax = b;
    }
    if xmin > xmax {
        (xmin, xmax, ymin, ymax) = (0.0, 1.0, 0.0, 1.0);
    }
    if xmax - xmin < 1e-12 {
        xmax = xmin + 1.0;
    }
    if ymax - ymin < 1e-12 {
        ymax = ymin + 1.0;
    }
    let grid = [225, 225, 225];
    for k in 1..4 {
        let y = y0 + h * k / 4;
        draw_line(
            img,
            (x0 as f64, y as f64),
            ((x0 + w) as f64, y as f64),
            grid,
        );
    }
    let frame = [80, 80, 80];
    for (a, b) in [
        ((x0, y0), (x0 + w, y0)),
        ((x0, y0 + h), (x0 + w, y0 + h)),
        ((x0, y0), (x0, y0 + h)),
        ((x0 + w, y0), (x0 + w, y0 + h)),
    ] {
        draw_line(
            img,
            (a.0 as f64, a.1 as f64),
            (b.0 as f64, b.1 as f64),
            frame,
        );
    }
    let to_px = |x: f64, y: f64| {
        (
            x0 as f64 + (x - xmin) / (xmax - xmin) * w as f64,
            y0 as f64 + (1.0 - (y.clamp(ymin, ymax) - ymin) / (ymax - ymin)) * h as f64,
        )
    };
    for s in series {
        for win in s.points.windows(2) {
            let (a, b) = (win[0], win[1]);
            if a.1.is_finite() && b.1.is_finite() {
                draw_line(img, to_px(a.0, a.1), to_px(b.0, b.1), s.color);
            }
        }
        if s.points.len() == 1 {
            let p = to_px(s.points[0].0, s.points[0].1);
            draw_line(img, (p.0 - 2.0, p.1), (p.0 + 2.0, p.1), s.color);
        }
    }
    draw_text(img, x0 + 4, y0 + 4, &label(ymax), 2, frame);
    draw_text(img, x0 + 4, y0 + h - 14, &label(ymin), 2, frame);
    draw_text(img, x0 + w - 60, y0 + h + 6, &label(xmax), 2, frame);
}

/// Exponential moving average `m_k = a m_{k-1} + (1 - a) y_k` (bias-corrected start).
pub fn smooth(points: &[(f64, f64)], a: f64) -> Vec<(f64, f64)> {
    let mut m = 0.0;
    let mut wsum = 0.0;
    points
        .iter()
        .map(|&(x, y)| {
            m = a * m + (1.0 - a) * y;
            wsum = a * wsum + (1.0 - a);
            (x, m / wsum)
        })
        .collect()
}

/// Training curves: losses (smoothed; total black, contrastive blue, weighted negative red)
/// on top, validation PCK@5% (green), PCK@10% (dark green) and flip rate (orange) in `[0, 1]`
/// below.
pub fn training_plot(
    total: &[(f64, f64)],
    con: &[(f64, f64)],
    neg_weighted: &[(f64, f64)],
    pck05: &[(f64, f64)],
    pck10: &[(f64, f64)],
    flip: &[(f64, f64)],
) -> RgbImage {
    let (w, h) = (960u32, 640u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let (t, c, n) = (
        smooth(total, 0.95),
        smooth(con, 0.95),
        smooth(neg_weighted, 0.95),
    );
    draw_panel(
        &mut img,
        (50, 20, w as i64 - 80, 330),
        &[
            Series {
                points: &t,
                color: [0, 0, 0],
            },
            Series {
                points: &c,
                color: [30, 80, 220],
            },
            Series {
                points: &n,
                color: [220, 40, 40],
            },
        ],
        None,
    );
    draw_panel(
        &mut img,
        (50, 390, w as i64 - 80, 210),
        &[
            Series {
                points: pck05,
                color: [40, 180, 60],
            },
            Series {
                points: pck10,
                color: [0, 100, 30],
            },
            Series {
                points: flip,
                color: [240, 140, 0],
            },
        ],
        Some((0.0, 1.0)),
    );
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothing_of_a_constant_is_the_constant() {
        let s = smooth(&[(0.0, 2.0), (1.0, 2.0), (2.0, 2.0)], 0.9);
        assert!(s.iter().all(|p| (p.1 - 2.0).abs() < 1e-12));
        let s = smooth(&[(0.0, 0.0), (1.0, 1.0)], 0.5);
        // m1 = 0, m2 = 0.5; weights 0.5, 0.75 -> 0, 0.6667.
        assert!((s[1].1 - 2.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn plot_draws_curves_in_their_colours() {
        let line: Vec<(f64, f64)> = (0..50).map(|i| (i as f64, 5.0 - i as f64 * 0.05)).collect();
        let pck: Vec<(f64, f64)> = vec![(0.0, 0.1), (49.0, 0.8)];
        let flip: Vec<(f64, f64)> = vec![(0.0, 0.9), (49.0, 0.5)];
        let img = training_plot(&line, &line, &line, &flip, &pck, &flip);
        let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
        assert!(count([0, 100, 30]) > 100, "validation curve drawn");
        // Losses overlap (same data): the last drawn (red) is visible.
        assert!(count([220, 40, 40]) > 100);
        assert!(count([80, 80, 80]) > 1000, "frames drawn");
    }

    #[test]
    fn lines_connect_endpoints() {
        let mut img = RgbImage::new(10, 10);
        draw_line(&mut img, (1.0, 1.0), (8.0, 5.0), [255, 0, 0]);
        assert_eq!(img.get_pixel(1, 1).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(8, 5).0, [255, 0, 0]);
        assert_eq!(img.pixels().filter(|p| p.0[0] == 255).count(), 8);
    }
}
