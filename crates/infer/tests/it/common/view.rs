//! Synthetic views for the tests and benches of this package.

use stablescore_infer::ViewImage;

/// An `n x n` view of an ellipse of semi-axes `radii` around `centre` in pixels (sampled
/// at `offset` into each pixel: 0.5 for its centre), shaded with the normals of the
/// ellipsoid it bounds, on an empty background.
pub fn ellipse_view(n: usize, centre: [f32; 2], radii: [f32; 2], offset: f32) -> ViewImage {
    let mut v = ViewImage {
        width: n,
        height: n,
        pixels: vec![[0.0; 3]; n * n],
        mask: vec![false; n * n],
    };
    for (i, (px, m)) in v.pixels.iter_mut().zip(&mut v.mask).enumerate() {
        let u = ((i % n) as f32 + offset - centre[0]) / radii[0];
        let w = ((i / n) as f32 + offset - centre[1]) / radii[1];
        if u * u + w * w < 1.0 {
            *px = [u, -w, (1.0 - u * u - w * w).sqrt()];
            *m = true;
        }
    }
    v
}
