//! Shared test geometry.
#![allow(dead_code)]

use glam::DVec3;
use stablescore_render::{Camera, Projection, Raster, rasterize};

/// UV sphere of radius `r` around `c` (`n_lon` x `n_lat` segments), outward CCW faces.
pub fn uv_sphere(c: DVec3, r: f64, n_lon: usize, n_lat: usize) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    let mut v = vec![c + DVec3::new(0.0, r, 0.0)];
    for i in 1..n_lat {
        let theta = std::f64::consts::PI * i as f64 / n_lat as f64;
        for j in 0..n_lon {
            let phi = 2.0 * std::f64::consts::PI * j as f64 / n_lon as f64;
            v.push(
                c + r * DVec3::new(
                    theta.sin() * phi.sin(),
                    theta.cos(),
                    theta.sin() * phi.cos(),
                ),
            );
        }
    }
    v.push(c + DVec3::new(0.0, -r, 0.0));
    let south = (v.len() - 1) as u32;
    let ring = |i: usize, j: usize| (1 + (i - 1) * n_lon + j % n_lon) as u32;
    let mut f = Vec::new();
    for j in 0..n_lon {
        f.push([0, ring(1, j), ring(1, j + 1)]);
    }
    for i in 1..n_lat - 1 {
        for j in 0..n_lon {
            let (a, b, c2, d) = (
                ring(i, j),
                ring(i, j + 1),
                ring(i + 1, j),
                ring(i + 1, j + 1),
            );
            f.push([a, c2, d]);
            f.push([a, d, b]);
        }
    }
    for j in 0..n_lon {
        f.push([south, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)]);
    }
    (v, f)
}

/// Orthographic camera at `(0, 0, 5)` looking down `-Z`, showing `[-hh, hh]` vertically.
pub fn ortho_front(hh: f64, w: u32, h: u32) -> Camera {
    Camera::look_at(
        DVec3::new(0.0, 0.0, 5.0),
        DVec3::ZERO,
        DVec3::Y,
        Projection::Orthographic {
            half_height: hh,
            near: 0.1,
            far: 100.0,
        },
        w,
        h,
    )
    .unwrap()
}

/// Perspective camera at the origin looking down `-Z`.
pub fn persp_origin(fov: f64, w: u32, h: u32) -> Camera {
    Camera::look_at(
        DVec3::ZERO,
        DVec3::new(0.0, 0.0, -1.0),
        DVec3::Y,
        Projection::Perspective {
            fov_y_deg: fov,
            near: 0.1,
            far: 100.0,
        },
        w,
        h,
    )
    .unwrap()
}

/// A unit sphere in front of the origin, its camera and raster (see [`sphere_scene`]).
pub struct SphereScene {
    pub c: DVec3,
    pub v: Vec<DVec3>,
    pub f: Vec<[u32; 3]>,
    pub cam: Camera,
    pub r: Raster,
}

/// The unit UV sphere (`n_lon` x `n_lat` segments) at `(0, 0, -4)`, seen by a 40-degree
/// [`persp_origin`] camera of `size` x `size` pixels, and its raster.
pub fn sphere_scene(n_lon: usize, n_lat: usize, size: u32) -> SphereScene {
    let c = DVec3::new(0.0, 0.0, -4.0);
    let (v, f) = uv_sphere(c, 1.0, n_lon, n_lat);
    let cam = persp_origin(40.0, size, size);
    let r = rasterize(&v, &f, &cam);
    SphereScene { c, v, f, cam, r }
}

/// Tiny deterministic PRNG (xorshift) in [0, 1).
pub struct Rng(pub u64);
impl Rng {
    pub fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}
