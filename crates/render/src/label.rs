//! Text labels on preview images: a built-in 5x7 pixel font (upper-case letters, digits
//! and a little punctuation; lower case is drawn as upper case, unknown characters as
//! a box), drawn in dark grey on a light box so that it reads on any tile.

use image::RgbImage;

/// Glyph rows, top to bottom, 5 bits each (bit 4 = leftmost column).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        ' ' => [0; 7],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '/' => [0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '|' => [0x04; 7],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 0x1F],
        '>' => [0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08],
        '<' => [0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02],
        _ => [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F],
    }
}

/// Colour of the label text and of its box.
pub const LABEL_INK: [u8; 3] = [20, 20, 20];
pub const LABEL_BOX: [u8; 3] = [235, 235, 235];

/// Pixel scale of labels on a tile of `tile` pixels: 1 up to 191 px, 2 up to 383, then 3...
pub fn label_scale(tile: u32) -> u32 {
    (tile / 192).clamp(1, 4)
}

/// Height in pixels of a label box drawn at `scale` (glyphs plus a 1-unit margin).
pub fn label_height(scale: u32) -> u32 {
    9 * scale
}

/// Draw `text` at `(x, y)` (top-left of its box) at integer `scale`, clipped to the
/// image and to `max_width` pixels. Returns the box width drawn.
pub fn draw_label(
    img: &mut RgbImage,
    x: u32,
    y: u32,
    text: &str,
    scale: u32,
    max_width: u32,
) -> u32 {
    let s = scale.max(1);
    let n = text.chars().count() as u32;
    let width = (n * 6 + 1).saturating_mul(s).min(max_width);
    let height = label_height(s);
    let (w, h) = img.dimensions();
    for py in y..(y + height).min(h) {
        for px in x..(x + width).min(w) {
            img.put_pixel(px, py, image::Rgb(LABEL_BOX));
        }
    }
    for (k, c) in text.chars().enumerate() {
        let rows = glyph(c);
        let gx = x + (1 + 6 * k as u32) * s;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..5u32 {
                if bits & (0x10 >> col) == 0 {
                    continue;
                }
                for dy in 0..s {
                    for dx in 0..s {
                        let (px, py) = (gx + col * s + dx, y + (1 + r as u32) * s + dy);
                        if px < (x + width).min(w) && py < h {
                            img.put_pixel(px, py, image::Rgb(LABEL_INK));
                        }
                    }
                }
            }
        }
    }
    width
}

/// The label of a view: `az 30 el 10` (degrees, rounded).
pub fn view_label(view: (f64, f64)) -> String {
    format!("az {:.0} el {:.0}", view.0, view.1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_draw_ink_inside_their_box_only() {
        let mut img = RgbImage::from_pixel(200, 40, image::Rgb([255, 255, 255]));
        let w = draw_label(&mut img, 3, 4, "SOURCE az 0", 2, 200);
        assert_eq!(w, (11 * 6 + 1) * 2);
        let ink = img.pixels().filter(|p| p.0 == LABEL_INK).count();
        // 'S' alone has 15 lit cells; the label has far more, each 2x2 pixels.
        assert!(ink > 4 * 60, "{ink} ink pixels");
        for (x, y, p) in img.enumerate_pixels() {
            let inside = (3..3 + w).contains(&x) && (4..4 + label_height(2)).contains(&y);
            if !inside {
                assert_eq!(p.0, [255, 255, 255], "pixel ({x}, {y}) outside the box");
            }
        }
        // Different texts give different pixels; lower case is upper case.
        let mut a = RgbImage::new(80, 20);
        let mut b = RgbImage::new(80, 20);
        let mut c = RgbImage::new(80, 20);
        draw_label(&mut a, 0, 0, "SOURCE", 1, 80);
        draw_label(&mut b, 0, 0, "TARGET", 1, 80);
        draw_label(&mut c, 0, 0, "source", 1, 80);
        assert_ne!(a, b);
        assert_eq!(a, c);
        // Clipped at the image border without panicking.
        let mut small = RgbImage::new(10, 5);
        draw_label(&mut small, 8, 3, "WIDE LABEL", 3, 1000);
    }
}
