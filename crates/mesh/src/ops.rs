//! Per-face and per-vertex differential operators, libigl style: one function per
//! operator, `V` = `&[DVec3]` (n x 3) and `F` = `&[[u32; 3]]` (m x 3, counter-clockwise).
//!
//! Precondition for every function taking `(v, f)`: all indices in `f` are `< v.len()`
//! (the loaders and [`check_indices`] guarantee this). Degenerate (zero-area) faces are
//! allowed everywhere and contribute nothing to the operators.
//!
//! Sparse matrices are `faer::sparse::SparseColMat<usize, f64>`.

use std::collections::HashMap;

use faer::sparse::{SparseColMat, Triplet};
use glam::DVec3;

use crate::error::{MeshError, MeshErrorKind, Result};

/// A sparse matrix in the convention used across the crate.
pub type SparseMatrix = SparseColMat<usize, f64>;

/// Checks that every face index is `< n`, returning
/// [`MeshErrorKind::IndexOutOfRange`] for the first one that is not.
pub fn check_indices(n: usize, f: &[[u32; 3]]) -> Result<()> {
    for (fi, tri) in f.iter().enumerate() {
        for &i in tri {
            if i as usize >= n {
                return Err(MeshError::new(MeshErrorKind::IndexOutOfRange {
                    face: fi,
                    index: i as i64,
                    n,
                }));
            }
        }
    }
    Ok(())
}

#[inline]
fn corners(v: &[DVec3], t: &[u32; 3]) -> [DVec3; 3] {
    [v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]]
}

/// Face areas `A_i = |(v1 - v0) x (v2 - v0)| / 2`.
pub fn face_areas(v: &[DVec3], f: &[[u32; 3]]) -> Vec<f64> {
    f.iter()
        .map(|t| {
            let [a, b, c] = corners(v, t);
            0.5 * (b - a).cross(c - a).length()
        })
        .collect()
}

/// Unit face normals `n_i = (v1 - v0) x (v2 - v0) / |...|`; zero for degenerate faces.
pub fn face_normals(v: &[DVec3], f: &[[u32; 3]]) -> Vec<DVec3> {
    f.iter()
        .map(|t| {
            let [a, b, c] = corners(v, t);
            (b - a).cross(c - a).normalize_or_zero()
        })
        .collect()
}

/// Area-weighted unit vertex normals `n_v = normalize(sum_{f ∋ v} A_f n_f)`
/// (the sum of the unnormalized cross products); zero for isolated vertices or where
/// the weighted normals cancel.
pub fn vertex_normals(v: &[DVec3], f: &[[u32; 3]]) -> Vec<DVec3> {
    let mut acc = vec![DVec3::ZERO; v.len()];
    for t in f {
        let [a, b, c] = corners(v, t);
        let n2a = (b - a).cross(c - a); // = 2 A n
        for &i in t {
            acc[i as usize] += n2a;
        }
    }
    acc.into_iter().map(|n| n.normalize_or_zero()).collect()
}

/// Cotangent of the interior angle at each corner: for corner `k` with edge vectors
/// `e1 = v_{k+1} - v_k`, `e2 = v_{k+2} - v_k`, `cot θ_k = (e1 · e2) / |e1 x e2|`.
/// Zero for degenerate faces (they carry no stiffness).
pub fn cotangents(v: &[DVec3], f: &[[u32; 3]]) -> Vec<[f64; 3]> {
    f.iter()
        .map(|t| {
            let p = corners(v, t);
            let cross = (p[1] - p[0]).cross(p[2] - p[0]).length();
            if cross <= f64::MIN_POSITIVE {
                return [0.0; 3];
            }
            let mut c = [0.0; 3];
            for (k, ck) in c.iter_mut().enumerate() {
                let e1 = p[(k + 1) % 3] - p[k];
                let e2 = p[(k + 2) % 3] - p[k];
                // |e1 x e2| is twice the area for every corner.
                *ck = e1.dot(e2) / cross;
            }
            c
        })
        .collect()
}

/// Cotangent Laplacian, positive semi-definite convention (n x n):
/// `L_ij = -1/2 (cot α_ij + cot β_ij)` for each edge `ij` (α, β the angles opposite the
/// edge in its one or two faces), `L_ii = -sum_{j≠i} L_ij`, zero elsewhere.
/// `L` is symmetric and `L 1 = 0`; `u^T L u = ∫ |∇u|^2` for the piecewise-linear `u`.
pub fn cotan_laplacian(v: &[DVec3], f: &[[u32; 3]]) -> SparseMatrix {
    let cots = cotangents(v, f);
    let mut trip = Vec::with_capacity(f.len() * 12);
    for (t, c) in f.iter().zip(&cots) {
        for k in 0..3 {
            // Edge (i, j) is opposite corner k.
            let i = t[(k + 1) % 3] as usize;
            let j = t[(k + 2) % 3] as usize;
            let w = 0.5 * c[k];
            trip.push(Triplet::new(i, j, -w));
            trip.push(Triplet::new(j, i, -w));
            trip.push(Triplet::new(i, i, w));
            trip.push(Triplet::new(j, j, w));
        }
    }
    build(v.len(), v.len(), &trip)
}

/// Barycentric lumped mass matrix diagonal: `M_ii = sum_{f ∋ i} A_f / 3`.
/// `sum_i M_ii` equals the total surface area.
pub fn mass_matrix(v: &[DVec3], f: &[[u32; 3]]) -> Vec<f64> {
    let mut m = vec![0.0; v.len()];
    for (t, a) in f.iter().zip(face_areas(v, f)) {
        for &i in t {
            m[i as usize] += a / 3.0;
        }
    }
    m
}

/// Per-face gradient operator `G` (3m x n), NJF layout: rows `3i, 3i+1, 3i+2` hold the
/// x, y, z components of the gradient on face `i` of the hat functions,
/// `∇φ_j = (n x e_j) / (2A)` with `n` the unit face normal, `A` the face area and `e_j` the
/// ccw edge opposite corner `j` (`e_0 = v2 - v1`, `e_1 = v0 - v2`, `e_2 = v1 - v0`).
///
/// For a vertex function `u`, `(G u)[3i..3i+3]` is `∇u` on face `i`; applied to the
/// position columns it gives the rows of the 3x3 per-face Jacobian. With
/// `M = diag(face_mass_diag)`, `G^T M G` equals [`cotan_laplacian`].
/// Degenerate faces get empty rows.
pub fn grad_operator(v: &[DVec3], f: &[[u32; 3]]) -> SparseMatrix {
    let mut trip = Vec::with_capacity(f.len() * 9);
    for (fi, t) in f.iter().enumerate() {
        let (g, area) = hat_gradients(corners(v, t));
        if area == 0.0 {
            continue;
        }
        for k in 0..3 {
            let col = t[k] as usize;
            for (d, gd) in g[k].to_array().into_iter().enumerate() {
                trip.push(Triplet::new(3 * fi + d, col, gd));
            }
        }
    }
    build(3 * f.len(), v.len(), &trip)
}

/// Hat-function gradients of the corners of the triangle `p` and its area (the kernel of
/// [`grad_operator`] and of the NJF Poisson system):
/// `∇φ_i = n^ x (p_{i+2} - p_{i+1}) / (2 |t|)` (the edge opposite corner `i`, turned a
/// quarter in the face plane, so it points towards corner `i` with length `1/h_i`).
/// A degenerate or non-finite triangle gives zero gradients and area 0.
pub fn hat_gradients(p: [DVec3; 3]) -> ([DVec3; 3], f64) {
    let n = (p[1] - p[0]).cross(p[2] - p[0]);
    let twice_area = n.length();
    if twice_area == 0.0 || !twice_area.is_finite() {
        return ([DVec3::ZERO; 3], 0.0);
    }
    let nh = n / twice_area;
    let g = |a: DVec3, b: DVec3| nh.cross(b - a) / twice_area;
    (
        [g(p[1], p[2]), g(p[2], p[0]), g(p[0], p[1])],
        0.5 * twice_area,
    )
}

/// Diagonal of the per-face mass matrix matching [`grad_operator`]'s rows: length `3m`,
/// entry `3i + d` equals the area of face `i`.
pub fn face_mass_diag(v: &[DVec3], f: &[[u32; 3]]) -> Vec<f64> {
    face_areas(v, f)
        .into_iter()
        .flat_map(|a| [a, a, a])
        .collect()
}

/// Per-face orthonormal tangent frame `[b1, b2]`: `b1 = normalize(v1 - v0)`,
/// `b2 = n x b1` with `n` the unit face normal, so `(b1, b2, n)` is right-handed.
/// Degenerate faces get `[0, 0]`.
pub fn local_basis(v: &[DVec3], f: &[[u32; 3]]) -> Vec<[DVec3; 2]> {
    f.iter()
        .map(|t| {
            let [a, b, c] = corners(v, t);
            let n = (b - a).cross(c - a).normalize_or_zero();
            if n == DVec3::ZERO {
                return [DVec3::ZERO; 2];
            }
            let b1 = (b - a).normalize();
            [b1, n.cross(b1)]
        })
        .collect()
}

/// Unique undirected edges `[a, b]` with `a < b`, sorted lexicographically.
pub fn edges(f: &[[u32; 3]]) -> Vec<[u32; 2]> {
    let mut e: Vec<[u32; 2]> = f
        .iter()
        .flat_map(|t| {
            (0..3).map(move |k| {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                [a.min(b), a.max(b)]
            })
        })
        .filter(|[a, b]| a != b)
        .collect();
    e.sort_unstable();
    e.dedup();
    e
}

/// Vertex adjacency lists for `n` vertices: `adj[i]` holds the distinct neighbours of
/// `i` along face edges, sorted ascending.
pub fn vertex_adjacency(n: usize, f: &[[u32; 3]]) -> Vec<Vec<u32>> {
    let mut adj = vec![Vec::new(); n];
    for [a, b] in edges(f) {
        adj[a as usize].push(b);
        adj[b as usize].push(a);
    }
    for l in &mut adj {
        l.sort_unstable();
    }
    adj
}

/// Signed mean curvature per vertex, `H_i = (L V)_i · n_i / (2 M_ii)` with `L` the
/// [`cotan_laplacian`] (positive convention: `L V = -Δ V = 2 H n M`), `M` the
/// [`mass_matrix`] and `n` unit normals given by the caller: positive where the surface
/// bends away from `n` (a sphere of radius `r` with outward normals: `1/r`). Zero at
/// vertices of no area.
pub fn mean_curvature(v: &[DVec3], f: &[[u32; 3]], n: &[DVec3]) -> Vec<f64> {
    let l = cotan_laplacian(v, f);
    let m = mass_matrix(v, f);
    let lv: Vec<Vec<f64>> = (0..3)
        .map(|c| spmv(&l, &v.iter().map(|p| p[c]).collect::<Vec<_>>()))
        .collect();
    (0..v.len())
        .map(|i| {
            if m[i] <= 0.0 {
                return 0.0;
            }
            DVec3::new(lv[0][i], lv[1][i], lv[2][i]).dot(n[i]) / (2.0 * m[i])
        })
        .collect()
}

/// `iterations` rounds of one-ring averaging, `u_i <- (u_i + sum_{j ~ i} u_j) / (1 + deg i)`
/// (`adj` from [`vertex_adjacency`]): a diffusion whose spread grows as the square root
/// of the rounds, about `sqrt(iterations)` edge lengths.
pub fn ring_average(values: &[f64], adj: &[Vec<u32>], iterations: usize) -> Vec<f64> {
    let mut u = values.to_vec();
    for _ in 0..iterations {
        u = (0..u.len())
            .map(|i| {
                let s: f64 = adj[i].iter().map(|&j| u[j as usize]).sum();
                (u[i] + s) / (1 + adj[i].len()) as f64
            })
            .collect();
    }
    u
}

/// Sparse matrix-vector product `y = A x` for the crate's sparse type.
pub fn spmv(a: &SparseMatrix, x: &[f64]) -> Vec<f64> {
    assert_eq!(a.ncols(), x.len(), "spmv: dimension mismatch");
    let mut y = vec![0.0; a.nrows()];
    let sym = a.symbolic();
    let (cp, ri, val) = (sym.col_ptr(), sym.row_idx(), a.val());
    for (j, &xj) in x.iter().enumerate() {
        for p in cp[j]..cp[j + 1] {
            y[ri[p]] += val[p] * xj;
        }
    }
    y
}

fn build(nrows: usize, ncols: usize, trip: &[Triplet<usize, usize, f64>]) -> SparseMatrix {
    // Indices come from faces whose corners were already dereferenced in `v`, so they
    // are in range; failure here means allocation failure.
    SparseColMat::try_new_from_triplets(nrows, ncols, trip)
        .expect("sparse assembly: indices are in range by construction")
}

/// Simple meshes for tests, benchmarks and templates.
pub mod primitives {
    use super::*;

    /// Unit icosphere: the icosahedron subdivided `subdiv` times (midpoint split, new
    /// points projected to the sphere). `10 * 4^s + 2` vertices, `20 * 4^s` faces,
    /// counter-clockwise seen from outside.
    pub fn icosphere(subdiv: u32) -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let t = (1.0 + 5f64.sqrt()) / 2.0;
        let mut v: Vec<DVec3> = [
            [-1.0, t, 0.0],
            [1.0, t, 0.0],
            [-1.0, -t, 0.0],
            [1.0, -t, 0.0],
            [0.0, -1.0, t],
            [0.0, 1.0, t],
            [0.0, -1.0, -t],
            [0.0, 1.0, -t],
            [t, 0.0, -1.0],
            [t, 0.0, 1.0],
            [-t, 0.0, -1.0],
            [-t, 0.0, 1.0],
        ]
        .iter()
        .map(|p| DVec3::from_array(*p).normalize())
        .collect();
        let mut f: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..subdiv {
            let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
            let mut midpoint = |a: u32, b: u32, v: &mut Vec<DVec3>| -> u32 {
                let key = (a.min(b), a.max(b));
                *mid.entry(key).or_insert_with(|| {
                    v.push(((v[a as usize] + v[b as usize]) * 0.5).normalize());
                    (v.len() - 1) as u32
                })
            };
            let mut nf = Vec::with_capacity(f.len() * 4);
            for &[a, b, c] in &f {
                let ab = midpoint(a, b, &mut v);
                let bc = midpoint(b, c, &mut v);
                let ca = midpoint(c, a, &mut v);
                nf.push([a, ab, ca]);
                nf.push([b, bc, ab]);
                nf.push([c, ca, bc]);
                nf.push([ab, bc, ca]);
            }
            f = nf;
        }
        (v, f)
    }

    /// Flat grid in the z = 0 plane with `nx x ny` vertices (`nx, ny >= 2`, smaller
    /// values are raised to 2) at `(i dx, j dy, 0)`, vertex index `j * nx + i`. Each cell
    /// is split along its `(i, j)-(i+1, j+1)` diagonal into two right triangles,
    /// counter-clockwise seen from +z.
    pub fn grid(nx: usize, ny: usize, dx: f64, dy: f64) -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let (nx, ny) = (nx.max(2), ny.max(2));
        let v = (0..ny)
            .flat_map(|j| (0..nx).map(move |i| DVec3::new(i as f64 * dx, j as f64 * dy, 0.0)))
            .collect();
        let mut f = Vec::with_capacity(2 * (nx - 1) * (ny - 1));
        let id = |i: usize, j: usize| (j * nx + i) as u32;
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                f.push([a, b, c]);
                f.push([a, c, d]);
            }
        }
        (v, f)
    }

    /// Cylinder of the given `radius` around the z axis from `z = 0` to `z = height`,
    /// `segments` (>= 3) vertices around and `rings` (>= 1) quad rows up, outward
    /// counter-clockwise. Ring `r`, segment `s` is vertex `r * segments + s` at angle
    /// `2π s / segments`. With `capped`, two centre vertices (bottom, then top) close the
    /// ends with triangle fans.
    pub fn cylinder(
        radius: f64,
        height: f64,
        segments: usize,
        rings: usize,
        capped: bool,
    ) -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let (segments, rings) = (segments.max(3), rings.max(1));
        let mut v = Vec::with_capacity((rings + 1) * segments + 2);
        for r in 0..=rings {
            let z = height * r as f64 / rings as f64;
            for s in 0..segments {
                let th = std::f64::consts::TAU * s as f64 / segments as f64;
                v.push(DVec3::new(radius * th.cos(), radius * th.sin(), z));
            }
        }
        let id = |r: usize, s: usize| (r * segments + s % segments) as u32;
        let mut f = Vec::new();
        for r in 0..rings {
            for s in 0..segments {
                let (a, b, c, d) = (id(r, s), id(r, s + 1), id(r + 1, s + 1), id(r + 1, s));
                f.push([a, b, c]);
                f.push([a, c, d]);
            }
        }
        if capped {
            let bottom = v.len() as u32;
            v.push(DVec3::ZERO);
            let top = v.len() as u32;
            v.push(DVec3::new(0.0, 0.0, height));
            for s in 0..segments {
                f.push([bottom, id(0, s + 1), id(0, s)]);
                f.push([top, id(rings, s), id(rings, s + 1)]);
            }
        }
        (v, f)
    }
}
