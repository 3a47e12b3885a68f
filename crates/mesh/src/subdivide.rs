//! Midpoint (1-to-4) subdivision: every triangle is split into four at its edge midpoints and
//! no vertex moves, so the surface is unchanged (no Loop smoothing).
//!
//! For `n` input vertices and the unique undirected edges `E = ops::edges(f)` (sorted, `a < b`),
//! the output has `n + |E|` vertices:
//!
//! - vertex `i < n` is input vertex `i` (same index, same position);
//! - vertex `n + k` is the midpoint `(v_a + v_b) / 2` of edge `E[k] = [a, b]`.
//!
//! Face `(i, j, k)` with edge vertices `m_ij`, `m_jk`, `m_ki` becomes, in this order,
//! `(i, m_ij, m_ki)`, `(m_ij, j, m_jk)`, `(m_ki, m_jk, k)` and `(m_ij, m_jk, m_ki)`: four faces
//! with the parent's orientation and a quarter of its area each, so the total area is kept
//! (exactly in exact arithmetic), closed meshes stay closed and manifold meshes manifold.
//! A face with a repeated corner (`i == j`) uses `m_ii = i`.

use glam::DVec3;

use crate::ops::edges;

/// The topology of one midpoint subdivision of `n` vertices and faces `f`: the edges
/// `E = ops::edges(f)` (new vertex `n + k` sits on `E[k]`) and the `4 |f|` new faces (see the
/// module documentation). Works for any per-vertex attribute (UVs with their own faces too).
///
/// Panics if a face index is `>= n` (see [`crate::ops::check_indices`]).
pub fn subdivide_topology(n: usize, f: &[[u32; 3]]) -> (Vec<[u32; 2]>, Vec<[u32; 3]>) {
    let e = edges(f);
    assert!(
        n + e.len() <= u32::MAX as usize,
        "subdivision would exceed u32 vertex indices"
    );
    let mid = |a: u32, b: u32| -> u32 {
        assert!(
            (a as usize) < n && (b as usize) < n,
            "face index out of range"
        );
        if a == b {
            return a;
        }
        let key = [a.min(b), a.max(b)];
        let k = e
            .binary_search(&key)
            .expect("every face edge is in ops::edges");
        (n + k) as u32
    };
    let mut out = Vec::with_capacity(4 * f.len());
    for &[i, j, k] in f {
        let (ij, jk, ki) = (mid(i, j), mid(j, k), mid(k, i));
        out.push([i, ij, ki]);
        out.push([ij, j, jk]);
        out.push([ki, jk, k]);
        out.push([ij, jk, ki]);
    }
    (e, out)
}

/// Appends the midpoint of each edge to `values` (`values[n + k] = (values[a] + values[b]) / 2`
/// for `edges[k] = [a, b]`), for positions or any attribute of [`subdivide_topology`].
pub fn append_midpoints<T>(values: &mut Vec<T>, edges: &[[u32; 2]])
where
    T: Copy + std::ops::Add<Output = T> + std::ops::Mul<f64, Output = T>,
{
    values.reserve(edges.len());
    for &[a, b] in edges {
        let m = (values[a as usize] + values[b as usize]) * 0.5;
        values.push(m);
    }
}

/// One round of midpoint subdivision of `(v, f)`: `v.len() + |E|` vertices (the input ones
/// first, at their indices, then one per edge of `ops::edges(f)` at its midpoint) and
/// `4 |f|` faces. See the module documentation for the formula.
///
/// Panics if a face index is `>= v.len()`.
pub fn subdivide_midpoint(v: &[DVec3], f: &[[u32; 3]]) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    let (e, faces) = subdivide_topology(v.len(), f);
    let mut out = v.to_vec();
    append_midpoints(&mut out, &e);
    (out, faces)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Mesh;
    use crate::clean::topology_report;
    use crate::ops::face_areas;
    use crate::ops::primitives::{grid, icosphere};

    fn area(v: &[DVec3], f: &[[u32; 3]]) -> f64 {
        face_areas(v, f).iter().sum()
    }

    #[test]
    fn counts_and_original_vertices() {
        let (v, f) = icosphere(2);
        let ne = edges(&f).len();
        let (v2, f2) = subdivide_midpoint(&v, &f);
        assert_eq!(v2.len(), v.len() + ne);
        assert_eq!(f2.len(), 4 * f.len());
        assert_eq!(&v2[..v.len()], &v[..]);
        for (k, [a, b]) in edges(&f).into_iter().enumerate() {
            assert_eq!(v2[v.len() + k], (v[a as usize] + v[b as usize]) * 0.5);
        }
        // Twice: V + E + (E' of the refined mesh), 16 F.
        let (v3, f3) = subdivide_midpoint(&v2, &f2);
        assert_eq!(f3.len(), 16 * f.len());
        assert_eq!(v3.len(), v2.len() + edges(&f2).len());
        assert_eq!(&v3[..v.len()], &v[..]);
    }

    #[test]
    fn area_is_preserved() {
        // Flat grid: exactly (every midpoint is exact in binary for these coordinates).
        let (v, f) = grid(4, 3, 0.5, 0.25);
        let (v2, f2) = subdivide_midpoint(&v, &f);
        assert_eq!(area(&v2, &f2), area(&v, &f));
        // Curved, arbitrary coordinates: up to rounding (the surface does not move).
        let (v, f) = icosphere(2);
        let v: Vec<DVec3> = v
            .iter()
            .map(|p| DVec3::new(p.x * 1.3 + 0.1, p.y * 0.7, p.z + 0.3 * p.x * p.x))
            .collect();
        let (a0, (v2, f2)) = (area(&v, &f), subdivide_midpoint(&v, &f));
        let a1 = area(&v2, &f2);
        assert!((a1 - a0).abs() <= 1e-12 * a0, "{a0} vs {a1}");
        // Each child has a quarter of its parent's area and the parent's orientation.
        let n0 = crate::ops::face_normals(&v, &f);
        let n1 = crate::ops::face_normals(&v2, &f2);
        let (s0, s1) = (face_areas(&v, &f), face_areas(&v2, &f2));
        for k in 0..f.len() {
            for c in 0..4 {
                assert!((s1[4 * k + c] - 0.25 * s0[k]).abs() <= 1e-12 * s0[k]);
                assert!(n1[4 * k + c].dot(n0[k]) > 1.0 - 1e-9);
            }
        }
    }

    #[test]
    fn watertight_stays_watertight() {
        let (v, f) = icosphere(1);
        let (v2, f2) = subdivide_midpoint(&v, &f);
        let (r0, r1) = (
            topology_report(&Mesh::new(v, f)),
            topology_report(&Mesh::new(v2, f2)),
        );
        assert!(r0.is_watertight() && r0.is_manifold());
        assert!(r1.is_watertight() && r1.is_manifold(), "{r1:?}");
        assert_eq!(r1.n_components, 1);
        assert_eq!(r1.euler_characteristic(), r0.euler_characteristic());
        // An open grid keeps one boundary loop and stays manifold.
        let (v, f) = grid(3, 3, 1.0, 1.0);
        let (v2, f2) = subdivide_midpoint(&v, &f);
        let r = topology_report(&Mesh::new(v2, f2));
        assert!(r.is_manifold() && !r.is_watertight());
        assert_eq!(r.euler_characteristic(), 1);
    }

    #[test]
    fn attributes_with_their_own_faces() {
        // UV-like 2D attribute subdivided on its own index faces.
        let uv = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
        let (e, f2) = subdivide_topology(3, &[[0, 1, 2]]);
        let mut vals: Vec<DVec3> = uv.iter().map(|p| DVec3::new(p[0], p[1], 0.0)).collect();
        append_midpoints(&mut vals, &e);
        assert_eq!(vals.len(), 6);
        assert_eq!(f2.len(), 4);
        assert_eq!(vals[3], DVec3::new(0.5, 0.0, 0.0)); // edge [0, 1]
        assert_eq!(vals[5], DVec3::new(0.5, 0.5, 0.0)); // edge [1, 2]
        // A repeated corner uses the vertex itself as the midpoint.
        let (e, f2) = subdivide_topology(2, &[[0, 0, 1]]);
        assert_eq!(e, vec![[0, 1]]);
        assert_eq!(f2[0], [0, 0, 2]);
    }
}
