//! Rasterizer checks against hand-computed pixels.
#![allow(clippy::needless_range_loop)] // pixel-index loops read best in tests

use crate::common;

use std::collections::BTreeSet;

use common::{Rng, SphereScene, ortho_front, persp_origin, sphere_scene, uv_sphere};
use glam::DVec3;
use stablescore_render::{BACKGROUND, Camera, Projection, Raster, rasterize, rasterize_views};

fn covered(r: &Raster, face: u32) -> BTreeSet<(u32, u32)> {
    let mut s = BTreeSet::new();
    for y in 0..r.height {
        for x in 0..r.width {
            if r.face[r.index(x, y)] == face {
                s.insert((x, y));
            }
        }
    }
    s
}

/// The unit test scene of the brief: an orthographic 8x8 camera with 4 pixels per
/// unit (`x = 4 + 4X`, `y = 4 - 4Y`) and a square whose corners sit on pixel
/// centres (4.5, 0.5) .. (7.5, 3.5), split along the TL-BR diagonal.
fn square_scene() -> (Vec<DVec3>, Vec<[u32; 3]>, Camera) {
    let cam = ortho_front(1.0, 8, 8);
    let v = vec![
        DVec3::new(0.125, 0.875, 0.0), // 0: TL, pixel (4.5, 0.5)
        DVec3::new(0.875, 0.875, 0.0), // 1: TR, pixel (7.5, 0.5)
        DVec3::new(0.875, 0.125, 0.0), // 2: BR, pixel (7.5, 3.5)
        DVec3::new(0.125, 0.125, 0.0), // 3: BL, pixel (4.5, 3.5)
    ];
    // Face 0 (upper right) and face 1 (lower left), both CCW seen from +Z.
    let f = vec![[0, 2, 1], [0, 3, 2]];
    (v, f, cam)
}

#[test]
fn orthographic_square_exact_pixels_and_fill_rule() {
    let (v, f, cam) = square_scene();
    for (k, p) in v.iter().enumerate() {
        let q = cam.project(*p);
        let want = [(4.5, 0.5), (7.5, 0.5), (7.5, 3.5), (4.5, 3.5)][k];
        assert!(
            (q.x - want.0).abs() < 1e-12 && (q.y - want.1).abs() < 1e-12,
            "{q:?}"
        );
        assert!((q.depth - 5.0).abs() < 1e-12);
    }
    let r = rasterize(&v, &f, &cam);
    // Left and top edges (x = 4.5, y = 0.5) are in, right and bottom (x = 7.5,
    // y = 3.5) are out; the diagonal is a left edge of face 0, so its centres
    // (4.5,0.5), (5.5,1.5), (6.5,2.5) belong to face 0.
    let upper: BTreeSet<_> = [(4, 0), (5, 0), (6, 0), (5, 1), (6, 1), (6, 2)].into();
    let lower: BTreeSet<_> = [(4, 1), (4, 2), (5, 2)].into();
    assert_eq!(covered(&r, 0), upper);
    assert_eq!(covered(&r, 1), lower);
    assert_eq!(r.n_covered(), 9);
    for i in 0..r.len() {
        if r.is_covered(i) {
            assert!(r.front[i], "square faces the camera");
            assert!((r.depth[i] - 5.0).abs() < 1e-6);
        } else {
            assert_eq!(r.depth[i], f32::INFINITY);
        }
    }
    // Each face alone covers the same pixels (no pixel depends on the other face),
    // and with the corners listed clockwise the fill rule gives the same result.
    for (k, face) in f.iter().enumerate() {
        let alone = rasterize(&v, &[*face], &cam);
        assert_eq!(
            covered(&alone, 0),
            if k == 0 { upper.clone() } else { lower.clone() }
        );
        let flipped = rasterize(&v, &[[face[0], face[2], face[1]]], &cam);
        assert_eq!(covered(&flipped, 0), covered(&alone, 0));
        assert!(
            flipped.front.iter().all(|&b| !b),
            "clockwise corners are the back side"
        );
    }
}

#[test]
fn orthographic_square_barycentrics_reproduce_pixel_centres() {
    let (v, f, cam) = square_scene();
    let r = rasterize(&v, &f, &cam);
    for i in 0..r.len() {
        if let Some(p) = r.surface_point(i, &v, &f) {
            let q = cam.project(p);
            let (x, y) = ((i % 8) as f64 + 0.5, (i / 8) as f64 + 0.5);
            assert!(
                (q.x - x).abs() < 1e-5 && (q.y - y).abs() < 1e-5,
                "pixel {i}: {q:?}"
            );
            let b = r.bary[i];
            assert!((b[0] + b[1] + b[2] - 1.0).abs() < 1e-6);
            assert!(b.iter().all(|&w| w >= -1e-6));
        }
    }
}

/// Jittered planar grid (some vertices snapped onto pixel centres): every pixel of
/// the interior is covered by exactly one triangle, checked by rasterizing each
/// triangle alone and counting.
#[test]
fn shared_edges_cover_each_pixel_exactly_once() {
    let (w, h) = (48u32, 40u32);
    let cam = ortho_front(2.0, w, h); // 10 pixels per unit
    let n = 6;
    let mut rng = Rng(0x9e3779b97f4a7c15);
    let mut v = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let (mut x, mut y) = (
                -2.0 + 4.0 * i as f64 / n as f64,
                -1.8 + 3.6 * j as f64 / n as f64,
            );
            if i > 0 && i < n && j > 0 && j < n {
                x += 0.2 * (rng.next() - 0.5);
                y += 0.2 * (rng.next() - 0.5);
                if (i + j) % 2 == 0 {
                    // Snap onto a pixel centre: x_px = 24 + 10 X must be k + 0.5.
                    x = ((24.0 + 10.0 * x).floor() + 0.5 - 24.0) / 10.0;
                    y = (20.0 - ((20.0 - 10.0 * y).floor() + 0.5)) / 10.0;
                }
            }
            v.push(DVec3::new(x, y, 0.0));
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut f = Vec::new();
    for j in 0..n {
        for i in 0..n {
            // Alternate diagonals and windings.
            if (i + j) % 2 == 0 {
                f.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                f.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            } else {
                f.push([id(i, j), id(i, j + 1), id(i + 1, j)]);
                f.push([id(i + 1, j), id(i, j + 1), id(i + 1, j + 1)]);
            }
        }
    }
    let mut count = vec![0u32; (w * h) as usize];
    for t in &f {
        let r = rasterize(&v, &[*t], &cam);
        for (c, &face) in count.iter_mut().zip(&r.face) {
            if face != BACKGROUND {
                *c += 1;
            }
        }
    }
    let all = rasterize(&v, &f, &cam);
    let mut interior = 0;
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            assert!(count[i] <= 1, "pixel ({x},{y}) covered {} times", count[i]);
            // The grid spans x_px in [4, 44], y_px in [2, 38] (boundary is on the grid lines).
            let inside = (4..44).contains(&x) && (2..38).contains(&y);
            if inside {
                assert_eq!(count[i], 1, "gap at pixel ({x},{y})");
                interior += 1;
            }
            assert_eq!(all.face[i] != BACKGROUND, count[i] == 1);
        }
    }
    assert_eq!(interior, 40 * 36);
}

#[test]
fn perspective_triangle_known_pixels_and_depth() {
    // fov 90 on 100x100: s = 50 / tan(45) = 50, x = 50 + 50 X/d, y = 50 - 50 Y/d.
    let cam = persp_origin(90.0, 100, 100);
    assert!((cam.focal_px() - 50.0).abs() < 1e-12);
    let v = vec![
        DVec3::new(0.0, 0.0, -2.0),
        DVec3::new(1.0, 0.0, -2.0),
        DVec3::new(0.0, 1.0, -2.0),
    ];
    let want = [(50.0, 50.0), (75.0, 50.0), (50.0, 25.0)];
    for (p, w) in v.iter().zip(want) {
        let q = cam.project(*p);
        assert!(
            (q.x - w.0).abs() < 1e-12 && (q.y - w.1).abs() < 1e-12 && (q.depth - 2.0).abs() < 1e-12
        );
    }
    let r = rasterize(&v, &[[0, 1, 2]], &cam);
    // Pixel (i, j) is in iff its centre is right of x = 50, above y = 50 and left of
    // the hypotenuse x - y = 25; centres on the hypotenuse (i - j = 25) are out (it
    // is a right edge).
    let mut want = BTreeSet::new();
    for j in 0..100u32 {
        for i in 0..100u32 {
            if i >= 50 && j <= 49 && (i as i64 - j as i64) < 25 {
                want.insert((i, j));
            }
        }
    }
    assert_eq!(covered(&r, 0), want);
    for i in 0..r.len() {
        if r.is_covered(i) {
            assert!((r.depth[i] - 2.0).abs() < 1e-5, "depth {}", r.depth[i]);
            assert!(r.front[i]);
        }
    }
}

#[test]
fn perspective_correct_barycentrics_on_slanted_triangle() {
    let cam = persp_origin(60.0, 128, 96);
    let v = vec![
        DVec3::new(-1.0, -1.0, -2.0),
        DVec3::new(1.5, -0.8, -6.0),
        DVec3::new(0.0, 1.0, -3.0),
    ];
    let f = [[0u32, 1, 2]];
    let r = rasterize(&v, &f, &cam);
    assert!(r.n_covered() > 500, "covered {}", r.n_covered());
    let proj: Vec<_> = v.iter().map(|p| cam.project(*p)).collect();
    let mut max_affine_err: f64 = 0.0;
    for i in 0..r.len() {
        let Some(p) = r.surface_point(i, &v, &f) else {
            continue;
        };
        let (px, py) = ((i % 128) as f64 + 0.5, (i / 128) as f64 + 0.5);
        // The surface point projects back to the pixel centre ...
        let q = cam.project(p);
        assert!(
            (q.x - px).abs() < 0.01 && (q.y - py).abs() < 0.01,
            "pixel {i}: {q:?}"
        );
        // ... and its depth is the recorded one.
        assert!(
            (q.depth - r.depth[i] as f64).abs() < 1e-4 * q.depth,
            "{} vs {}",
            q.depth,
            r.depth[i]
        );
        // It lies on the ray through the pixel centre.
        let (o, d) = cam.ray(px, py);
        assert!((p - o).cross(d).length() < 2e-3);
        // Affine (screen-space) interpolation would give another point.
        let (a, b, c) = (proj[0], proj[1], proj[2]);
        let area = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
        let l1 = ((px - a.x) * (c.y - a.y) - (py - a.y) * (c.x - a.x)) / area;
        let l2 = ((b.x - a.x) * (py - a.y) - (b.y - a.y) * (px - a.x)) / area;
        let affine = v[0] * (1.0 - l1 - l2) + v[1] * l1 + v[2] * l2;
        max_affine_err = max_affine_err.max((affine - p).length());
    }
    assert!(
        max_affine_err > 0.05,
        "test triangle is not slanted enough: {max_affine_err}"
    );
}

#[test]
fn z_buffer_nearer_triangle_wins_in_either_order() {
    let cam = persp_origin(60.0, 64, 64);
    let near = [
        DVec3::new(-1.0, -1.0, -3.0),
        DVec3::new(1.0, -1.0, -3.0),
        DVec3::new(0.0, 1.0, -3.0),
    ];
    let far = [
        DVec3::new(-2.0, -0.5, -5.0),
        DVec3::new(2.0, -0.5, -5.0),
        DVec3::new(0.0, 2.0, -5.0),
    ];
    for near_first in [true, false] {
        let v: Vec<DVec3> = if near_first {
            [near, far].concat()
        } else {
            [far, near].concat()
        };
        let (near_id, far_id) = if near_first { (0u32, 1u32) } else { (1, 0) };
        let f = [[0u32, 1, 2], [3, 4, 5]];
        let r = rasterize(&v, &f, &cam);
        let only_near = rasterize(&near, &[[0, 1, 2]], &cam);
        let only_far = rasterize(&far, &[[0, 1, 2]], &cam);
        let mut overlap = 0;
        for i in 0..r.len() {
            let (n, fa) = (only_near.is_covered(i), only_far.is_covered(i));
            if n {
                assert_eq!(r.face[i], near_id);
                assert!((r.depth[i] - 3.0).abs() < 1e-5);
                overlap += usize::from(fa);
            } else if fa {
                assert_eq!(r.face[i], far_id);
                assert!((r.depth[i] - 5.0).abs() < 1e-5);
            } else {
                assert_eq!(r.face[i], BACKGROUND);
            }
        }
        assert!(overlap > 100, "triangles must overlap ({overlap})");
    }
}

/// A floor triangle reaching behind the camera is clipped at the near plane: the
/// visible part is drawn with barycentrics of the original face.
#[test]
fn near_plane_clipping_keeps_original_face_barycentrics() {
    let cam = Camera::look_at(
        DVec3::ZERO,
        DVec3::new(0.0, 0.0, -1.0),
        DVec3::Y,
        Projection::Perspective {
            fov_y_deg: 90.0,
            near: 0.5,
            far: 100.0,
        },
        64,
        64,
    )
    .unwrap();
    let v = vec![
        DVec3::new(-20.0, -1.0, 5.0),
        DVec3::new(20.0, -1.0, 5.0),
        DVec3::new(0.0, -1.0, -60.0),
    ];
    let f = [[0u32, 1, 2]];
    let r = rasterize(&v, &f, &cam);
    // The floor fills (most of) the lower half of the image and nothing above the horizon.
    for i in 0..r.len() {
        let (x, y) = (i % 64, i / 64);
        if y < 32 {
            assert!(!r.is_covered(i));
        }
        if y >= 40 && (20..44).contains(&x) {
            assert!(r.is_covered(i), "pixel ({x},{y})");
        }
        if let Some(p) = r.surface_point(i, &v, &f) {
            assert!((p.y + 1.0).abs() < 1e-4, "{p}");
            assert!(r.depth[i] >= 0.5 - 1e-5);
            let q = cam.project(p);
            assert!((q.x - (x as f64 + 0.5)).abs() < 0.02 && (q.y - (y as f64 + 0.5)).abs() < 0.02);
            let b = r.bary[i];
            assert!((b[0] + b[1] + b[2] - 1.0).abs() < 1e-5 && b.iter().all(|&w| w > -1e-5));
        }
    }
    // The bottom row sees the floor at depth 1 / tan(angle below axis) ~ 1.03.
    let i = r.index(32, 63);
    let d = 1.0 / (31.5f64 / 32.0);
    assert!(
        (r.depth[i] as f64 - d).abs() < 1e-3,
        "{} vs {d}",
        r.depth[i]
    );
}

/// A triangle far beyond the guard band is clipped and still fills the image
/// with the right depth.
#[test]
fn huge_triangle_is_guard_band_clipped() {
    let cam = ortho_front(1.0, 32, 24);
    // 1e5 units at 12 pixels per unit is beyond the 2^20 pixel guard band.
    let v = vec![
        DVec3::new(-1e5, -1e5, -1.0),
        DVec3::new(1e5, -1e5, -1.0),
        DVec3::new(0.0, 1e5, -1.0),
    ];
    assert!(cam.project(v[1]).x > (1u64 << 20) as f64);
    let r = rasterize(&v, &[[0, 1, 2]], &cam);
    assert_eq!(r.n_covered(), 32 * 24);
    assert!(r.depth.iter().all(|&d| (d - 6.0).abs() < 1e-4));
    let p = r.surface_point(r.index(5, 7), &v, &[[0, 1, 2]]).unwrap();
    let q = cam.project(p);
    // f32 barycentrics of a 2e5-unit triangle resolve ~1e-2 units (0.1 pixel).
    assert!((q.x - 5.5).abs() < 0.3 && (q.y - 7.5).abs() < 0.3, "{q:?}");
}

#[test]
fn triangles_behind_camera_or_beyond_far_are_not_drawn() {
    let cam = persp_origin(60.0, 32, 32); // near 0.1, far 100
    let behind = [
        DVec3::new(-1.0, -1.0, 3.0),
        DVec3::new(1.0, -1.0, 3.0),
        DVec3::new(0.0, 1.0, 3.0),
    ];
    assert_eq!(rasterize(&behind, &[[0, 1, 2]], &cam).n_covered(), 0);
    let beyond = behind.map(|p| DVec3::new(p.x * 100.0, p.y * 100.0, -200.0));
    assert_eq!(rasterize(&beyond, &[[0, 1, 2]], &cam).n_covered(), 0);
    // Bad faces (index out of range, NaN vertex) are skipped without panicking.
    let v = vec![
        DVec3::new(-1.0, -1.0, -3.0),
        DVec3::new(1.0, -1.0, -3.0),
        DVec3::new(0.0, f64::NAN, -3.0),
    ];
    assert_eq!(rasterize(&v, &[[0, 1, 2], [0, 1, 7]], &cam).n_covered(), 0);
}

/// A closed sphere seen from outside: every covered pixel sees the front side, the
/// covered area matches the projected disc, and the depth equals the ray-sphere
/// intersection.
#[test]
fn sphere_front_faces_area_and_depth() {
    let SphereScene { c, cam, r, .. } = sphere_scene(96, 48, 160);
    assert!(
        r.front
            .iter()
            .zip(&r.face)
            .all(|(&fr, &fa)| fa == BACKGROUND || fr)
    );
    // Angular radius of the sphere: asin(1/4); disc radius in pixels on the image plane
    // is s tan(asin(1/4)) (the disc is centred at the principal point).
    let s = cam.focal_px();
    let rad = s * (0.25f64).asin().tan();
    let area = std::f64::consts::PI * rad * rad;
    let n = r.n_covered() as f64;
    assert!((n - area).abs() < 0.02 * area, "covered {n} vs disc {area}");
    for i in (0..r.len()).step_by(7) {
        if !r.is_covered(i) {
            continue;
        }
        let (o, d) = cam.ray((i % 160) as f64 + 0.5, (i / 160) as f64 + 0.5);
        let b = d.dot(o - c);
        let disc = b * b - ((o - c).length_squared() - 1.0);
        if disc < 0.05 {
            continue; // polygonal silhouette differs from the sphere near the rim
        }
        let t = -b - disc.sqrt();
        let depth = t * d.dot(cam.forward());
        // The polygon lies inside the sphere: up to the sagitta of a facet.
        assert!(
            (r.depth[i] as f64 - depth).abs() < 0.01,
            "{} vs {depth}",
            r.depth[i]
        );
    }
}

#[test]
fn rasterize_views_matches_single_views_and_is_deterministic() {
    let (v, f) = uv_sphere(DVec3::ZERO, 1.0, 40, 20);
    let rig = stablescore_render::ViewRig::orbit(
        &stablescore_render::default_views(),
        DVec3::ZERO,
        1.0,
        &stablescore_render::RigConfig {
            width: 96,
            height: 64,
            ..Default::default()
        },
    )
    .unwrap();
    let all = rasterize_views(&v, &f, &rig.cameras);
    assert_eq!(all.len(), 8);
    for (r, cam) in all.iter().zip(&rig.cameras) {
        assert_eq!(*r, rasterize(&v, &f, cam));
        assert!(r.n_covered() > 1000);
    }
}
