//! Visibility of 3D points against a rasterized depth buffer.

use glam::DVec3;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::raster::{BACKGROUND, Raster};

/// Whether the world point `p` is seen by `cam`: it projects inside the image,
/// its depth `d` lies in the camera's `[near, far]`, and it is not behind the
/// surface recorded at its pixel, `d <= depth[pixel] + eps` (`eps` in world units,
/// absorbing the depth difference between the point and the pixel centre; a few
/// percent of the mean edge length works for vertices). Pixels showing background
/// do not occlude.
///
/// `raster` must come from `cam`.
pub fn is_visible(raster: &Raster, cam: &Camera, p: DVec3, eps: f64) -> bool {
    let q = cam.project(p);
    let in_depth_range = q.depth >= cam.projection.near() && q.depth <= cam.projection.far();
    let same_size = raster.width == cam.width && raster.height == cam.height;
    if !(in_depth_range && same_size && cam.contains(q.x, q.y)) {
        return false;
    }
    let i = raster.index(q.x as u32, q.y as u32);
    q.depth <= raster.depth[i] as f64 + eps
}

/// [`is_visible`] for every vertex of `v`.
pub fn visible_vertices(raster: &Raster, cam: &Camera, v: &[DVec3], eps: f64) -> Vec<bool> {
    v.par_iter()
        .with_min_len(4096)
        .map(|p| is_visible(raster, cam, *p, eps))
        .collect()
}

/// Faces owning at least one pixel of `raster` (`n_faces` entries).
pub fn visible_faces(raster: &Raster, n_faces: usize) -> Vec<bool> {
    let mut seen = vec![false; n_faces];
    for &f in &raster.face {
        if f != BACKGROUND
            && let Some(s) = seen.get_mut(f as usize)
        {
            *s = true;
        }
    }
    seen
}
