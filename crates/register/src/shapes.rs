//! Small parametric test shapes and smooth deformations of them (for tests, benchmarks and
//! the end-to-end check).

use glam::DVec3;

/// Unit icosphere (`20 * 4^subdiv` faces): the mesh crate's generator.
pub use stablescore_mesh::ops::primitives::icosphere;

/// Closed cylinder of radius 1 along z in `[-h/2, h/2]`: `seg` segments around, `rings`
/// rings along the axis, and a fan cap at each end. `2 * seg * (rings - 1) + 2 * seg` faces.
pub fn closed_cylinder(seg: usize, rings: usize, h: f64) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    assert!(seg >= 3 && rings >= 2);
    let mut v = Vec::new();
    for r in 0..rings {
        let z = -h / 2.0 + h * r as f64 / (rings - 1) as f64;
        for s in 0..seg {
            let a = std::f64::consts::TAU * s as f64 / seg as f64;
            v.push(DVec3::new(a.cos(), a.sin(), z));
        }
    }
    let id = |r: usize, s: usize| (r * seg + s % seg) as u32;
    let mut f = Vec::new();
    for r in 0..rings - 1 {
        for s in 0..seg {
            f.push([id(r, s), id(r, s + 1), id(r + 1, s + 1)]);
            f.push([id(r, s), id(r + 1, s + 1), id(r + 1, s)]);
        }
    }
    let bottom = v.len() as u32;
    v.push(DVec3::new(0.0, 0.0, -h / 2.0));
    let top = v.len() as u32;
    v.push(DVec3::new(0.0, 0.0, h / 2.0));
    for s in 0..seg {
        f.push([bottom, id(0, s + 1), id(0, s)]);
        f.push([top, id(rings - 1, s), id(rings - 1, s + 1)]);
    }
    (v, f)
}

/// A smooth, non-isometric deformation: stretch along z by `stretch`, bend the z axis into
/// an arc of curvature `bend` (in the x-z plane) and add a gentle bulge. Maps a point of the
/// undeformed shape to its deformed position.
pub fn bend_stretch(p: DVec3, stretch: f64, bend: f64) -> DVec3 {
    let z = p.z * stretch;
    let bulge = 1.0 + 0.15 * (-(p.z * p.z) * 2.0).exp();
    let x = p.x * bulge;
    let y = p.y * bulge;
    if bend.abs() < 1e-12 {
        return DVec3::new(x, y, z);
    }
    // Bend: the line x = 0 becomes a circle of radius 1/bend centred at (1/bend, 0, 0).
    let r = 1.0 / bend;
    let theta = z * bend;
    let (s, c) = theta.sin_cos();
    DVec3::new(r - (r - x) * c, y, (r - x) * s)
}

/// A grid of `nx x ny` cells on `[0,1]^2` at z = 0, two triangles per cell: the mesh
/// crate's [`primitives::grid`](stablescore_mesh::ops::primitives::grid) with `(nx+1) x (ny+1)`
/// vertices.
pub fn grid(nx: usize, ny: usize) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    stablescore_mesh::ops::primitives::grid(nx + 1, ny + 1, 1.0 / nx as f64, 1.0 / ny as f64)
}

/// The identity map of a mesh with `n_vertices` vertices and faces `f` as points on faces:
/// every vertex as a corner of a face containing it (the last such face).
#[cfg(test)]
pub(crate) fn identity_corner_map(n_vertices: usize, f: &[[u32; 3]]) -> Vec<(u32, [f64; 3])> {
    let mut map = vec![(0u32, [1.0, 0.0, 0.0]); n_vertices];
    for (fi, t) in f.iter().enumerate() {
        for (k, &c) in t.iter().enumerate() {
            let mut b = [0.0; 3];
            b[k] = 1.0;
            map[c as usize] = (fi as u32, b);
        }
    }
    map
}

#[cfg(test)]
mod tests {
    use super::*;

    fn euler(v: &[DVec3], f: &[[u32; 3]]) -> i64 {
        let mut edges = std::collections::HashSet::new();
        for t in f {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                edges.insert((a.min(b), a.max(b)));
            }
        }
        v.len() as i64 - edges.len() as i64 + f.len() as i64
    }

    #[test]
    fn shapes_are_closed_and_outward() {
        for (v, f) in [icosphere(2), closed_cylinder(12, 5, 2.0)] {
            assert_eq!(euler(&v, &f), 2);
            // Signed volume positive <=> counter-clockwise seen from outside.
            let vol: f64 = f
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| v[i as usize]);
                    a.dot(b.cross(c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0, "volume {vol}");
        }
        assert_eq!(icosphere(3).1.len(), 1280);
    }

    #[test]
    fn bend_stretch_identity_when_trivial_far_from_bulge() {
        let p = DVec3::new(0.3, -0.2, 3.0);
        let q = bend_stretch(p, 1.0, 0.0);
        assert!((q - p).length() < 1e-6);
    }
}
