//! BVH closest point (Voronoi regions by hand, brute force) and ray casting.

use glam::DVec3;

use crate::common::lcg;
use stablescore_mesh::bvh::{Bvh, closest_point_triangle, ray_triangle};
use stablescore_mesh::ops::{self, primitives};

fn close(a: DVec3, b: DVec3) -> bool {
    (a - b).length() < 1e-12
}

fn close3(a: [f64; 3], b: [f64; 3]) -> bool {
    a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12)
}

#[test]
fn point_triangle_every_voronoi_region() {
    let (a, b, c) = (DVec3::ZERO, DVec3::X, DVec3::Y);
    let cases = [
        // (query, expected point, expected barycentrics)
        (DVec3::new(-1.0, -1.0, 2.0), a, [1.0, 0.0, 0.0]), // vertex a
        (DVec3::new(2.0, -0.5, 1.0), b, [0.0, 1.0, 0.0]),  // vertex b
        (DVec3::new(-0.5, 2.0, -1.0), c, [0.0, 0.0, 1.0]), // vertex c
        (
            DVec3::new(0.3, -1.0, 0.5),
            DVec3::new(0.3, 0.0, 0.0),
            [0.7, 0.3, 0.0],
        ), // edge ab
        (
            DVec3::new(-2.0, 0.4, 1.0),
            DVec3::new(0.0, 0.4, 0.0),
            [0.6, 0.0, 0.4],
        ), // edge ac
        (
            DVec3::new(1.0, 1.0, 3.0),
            DVec3::new(0.5, 0.5, 0.0),
            [0.0, 0.5, 0.5],
        ), // edge bc
        (
            DVec3::new(0.2, 0.3, -4.0),
            DVec3::new(0.2, 0.3, 0.0),
            [0.5, 0.2, 0.3],
        ), // face
    ];
    for (p, q, w) in cases {
        let (got, bary) = closest_point_triangle(p, a, b, c);
        assert!(close(got, q), "query {p}: got {got}, expected {q}");
        assert!(close3(bary, w), "query {p}: bary {bary:?}, expected {w:?}");
        assert!(close(a * bary[0] + b * bary[1] + c * bary[2], got));
    }
    // Degenerate (collinear) triangle: closest point on the segment.
    let (got, bary) = closest_point_triangle(DVec3::new(1.5, 1.0, 0.0), a, b, DVec3::X * 2.0);
    assert!(close(got, DVec3::new(1.5, 0.0, 0.0)));
    assert!(close(
        a * bary[0] + b * bary[1] + DVec3::X * 2.0 * bary[2],
        got
    ));
    // Fully collapsed triangle: the point itself.
    let (got, _) = closest_point_triangle(DVec3::ONE, b, b, b);
    assert!(close(got, b));
}

fn brute_closest(v: &[DVec3], f: &[[u32; 3]], p: DVec3) -> f64 {
    f.iter()
        .map(|t| {
            let (q, _) =
                closest_point_triangle(p, v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
            (q - p).length()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn bvh_matches_brute_force_on_irregular_sphere() {
    let (mut v, f) = primitives::icosphere(3);
    let mut r = lcg(17);
    for p in &mut v {
        *p *= 1.0 + 0.15 * r();
    }
    let bvh = Bvh::new(&v, &f).unwrap();
    assert_eq!(bvh.n_faces(), f.len());
    let queries: Vec<DVec3> = (0..2000).map(|_| DVec3::new(r(), r(), r()) * 1.6).collect();
    let hits = bvh.closest_points(&queries);
    for (p, h) in queries.iter().zip(&hits) {
        let d = brute_closest(&v, &f, *p);
        assert!(
            (h.distance - d).abs() < 1e-12,
            "query {p}: bvh {} vs brute {d}",
            h.distance
        );
        let t = f[h.face as usize];
        let q = v[t[0] as usize] * h.bary[0]
            + v[t[1] as usize] * h.bary[1]
            + v[t[2] as usize] * h.bary[2];
        assert!(close(q, h.point));
        assert!(((h.point - *p).length() - h.distance).abs() < 1e-12);
        assert!(
            h.bary.iter().all(|&x| x >= -1e-12) && (h.bary.iter().sum::<f64>() - 1.0).abs() < 1e-12
        );
        assert_eq!(*h, bvh.closest_point(*p));
    }
    // Points on the surface are their own closest points.
    for (fi, t) in f.iter().enumerate().step_by(37) {
        let c = (v[t[0] as usize] + v[t[1] as usize] + v[t[2] as usize]) / 3.0;
        let h = bvh.closest_point(c);
        assert!(h.distance < 1e-12, "face {fi}");
    }
}

#[test]
fn bvh_on_flat_grid_projects_vertically() {
    let (v, f) = primitives::grid(30, 20, 0.1, 0.1);
    let bvh = Bvh::new(&v, &f).unwrap();
    let (lo, hi) = bvh.bounds();
    assert!(close(lo, DVec3::ZERO) && close(hi, DVec3::new(2.9, 1.9, 0.0)));
    let mut r = lcg(4);
    for _ in 0..500 {
        let p = DVec3::new(1.45 + 1.4 * r(), 0.95 + 0.9 * r(), 3.0 * r());
        let h = bvh.closest_point(p);
        assert!(close(h.point, DVec3::new(p.x, p.y, 0.0)));
        assert!((h.distance - p.z.abs()).abs() < 1e-12);
        // Outside the grid, in x: the closest point is on the x = 0 boundary.
        let q = DVec3::new(-1.0, p.y, p.z);
        let h = bvh.closest_point(q);
        assert!(close(h.point, DVec3::new(0.0, p.y, 0.0)));
    }
}

#[test]
fn rays_hit_the_sphere_like_brute_force() {
    let (v, f) = primitives::icosphere(3);
    let bvh = Bvh::new(&v, &f).unwrap();
    let mut r = lcg(8);
    for _ in 0..500 {
        let dir = DVec3::new(r(), r(), r()).normalize();
        let hit = bvh.ray_intersect(DVec3::ZERO, dir).unwrap();
        let brute = f
            .iter()
            .filter_map(|t| {
                ray_triangle(
                    DVec3::ZERO,
                    dir,
                    v[t[0] as usize],
                    v[t[1] as usize],
                    v[t[2] as usize],
                )
                .filter(|x| x.0 > 0.0)
            })
            .map(|x| x.0)
            .fold(f64::INFINITY, f64::min);
        assert!((hit.t - brute).abs() < 1e-12);
        assert!(hit.t > 0.97 && hit.t <= 1.0 + 1e-12);
        let t = f[hit.face as usize];
        let q = v[t[0] as usize] * hit.bary[0]
            + v[t[1] as usize] * hit.bary[1]
            + v[t[2] as usize] * hit.bary[2];
        assert!(close(q, dir * hit.t));
        // From outside, aimed at the centre: the near side is hit first, at t ≈ 2.
        let out = bvh.ray_intersect(dir * 3.0, -dir).unwrap();
        assert!(out.t > 2.0 - 1e-12 && out.t < 2.03);
    }
    assert!(
        bvh.ray_intersect(DVec3::new(5.0, 0.0, 0.0), DVec3::X)
            .is_none()
    );
    // Range limits exclude hits beyond t_max.
    assert!(
        bvh.ray_intersect_range(DVec3::ZERO, DVec3::X, 0.0, 0.5)
            .is_none()
    );
}

#[test]
fn grid_ray_barycentrics() {
    let (v, f) = primitives::grid(4, 4, 1.0, 1.0);
    let bvh = Bvh::new(&v, &f).unwrap();
    let hit = bvh
        .ray_intersect(DVec3::new(1.7, 0.2, 1.0), -DVec3::Z)
        .unwrap();
    assert!((hit.t - 1.0).abs() < 1e-12);
    // The cell (1,0) lower triangle has corners (1,0), (2,0), (2,1).
    assert_eq!(f[hit.face as usize], [1, 2, 6]);
    assert!(close3(hit.bary, [0.3, 0.5, 0.2]));
}

#[test]
fn construction_errors() {
    let v = vec![DVec3::ZERO, DVec3::X, DVec3::Y];
    assert!(Bvh::new(&v, &[]).is_err());
    assert!(Bvh::new(&v, &[[0, 1, 5]]).is_err());
    let bad = vec![DVec3::ZERO, DVec3::X, DVec3::new(f64::NAN, 0.0, 0.0)];
    assert!(Bvh::new(&bad, &[[0, 1, 2]]).is_err());
    // A single face works and has that face as the answer.
    let b = Bvh::new(&v, &[[0, 1, 2]]).unwrap();
    assert_eq!(b.closest_point(DVec3::ONE).face, 0);
    let _ = ops::face_areas(&v, &[[0, 1, 2]]);
}
