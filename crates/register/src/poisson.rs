//! The NJF Poisson solve (paper Eq. 4): vertex positions from per-face Jacobians.
//!
//! For a source mesh with vertices `V` (n x 3) and faces `F`, let `G` be the 3F x n gradient
//! operator of the piecewise-linear hat functions (rows `3f..3f+3` are the x, y, z components
//! of the gradient on face `f`) and `M` the 3F x 3F diagonal face-area matrix. Given one 3x3
//! matrix `J_f` per face, the deformed positions are
//!
//! ```text
//! Phi* = argmin_Phi sum_f |t_f| || Phi^T G_f^T - J_f ||_F^2  =  L^-1 G^T M vec(J),   L = G^T M G
//! ```
//!
//! where `vec(J)` stacks `J_f^T` (so column `c` of the 3F x 3 right-hand side holds row `c`
//! of every `J_f`), and `L` is the cotangent Laplacian.
//!
//! **Tangent restriction.** The paper restricts `J~_f` to the face's tangent space,
//! `J_f = J~_f B_f B_f^T`. The rows of `G_f` (the hat gradients) lie in that tangent plane,
//! so `J~_f g = J~_f B_f B_f^T g` for every hat gradient `g`: the restriction leaves the
//! right-hand side `G^T M vec(J)` unchanged and is therefore implicit here. The normal
//! column `J~_f n_f` never reaches the solve; only the regularizers see it.
//!
//! **Translation.** `L` annihilates constants on every connected component, so the
//! translation of each component is free. We pin the first vertex of each component (drop
//! its row and column, making the reduced system SPD), solve, and then re-centre every
//! component so its mean equals the mean of the same component in the *source* mesh.
//! Identity Jacobians therefore reproduce the source exactly. A vertex that no face uses
//! is its own component and stays at its source position.
//!
//! **Accepted meshes.** Faces must have non-zero area and valid indices, and positions must
//! be finite; otherwise [`PoissonSolver::new`] returns an error naming the first bad face.
//! Non-manifold edges are accepted (the least-squares problem is still well posed).
//! Duplicate (unwelded) vertices split the surface into separate components; weld first
//! (the registration driver runs `stablescore_mesh::clean` before building the solver).

use std::sync::Arc;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{LltRef, SymbolicCholesky, factorize_symbolic_cholesky};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, Mat, Par, Side};
use glam::DVec3;

use crate::error::{RegisterError, Result};

const PINNED: u32 = u32::MAX;

/// A factored NJF Poisson system for one source mesh; cheap to share behind an `Arc`.
pub struct PoissonSolver {
    n_vertices: usize,
    faces: Vec<[u32; 3]>,
    /// `|t_f|`, the area of each face.
    areas: Vec<f64>,
    /// Hat-function gradient of each corner on each face (lies in the face plane).
    grads: Vec<[DVec3; 3]>,
    /// Connected component of each vertex (faces sharing a vertex are connected).
    component: Vec<u32>,
    /// Number of vertices in each component.
    component_size: Vec<usize>,
    /// Mean source position of each component (the re-centring target).
    component_mean: Vec<DVec3>,
    /// Row of each vertex in the reduced (pinned) system, or `PINNED`.
    reduced_index: Vec<u32>,
    n_reduced: usize,
    /// Sparse Cholesky factor `L_red = P^T L L^T P` (AMD ordering): symbolic part and values.
    factor: Option<(SymbolicCholesky<usize>, Vec<f64>)>,
}

impl std::fmt::Debug for PoissonSolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PoissonSolver")
            .field("n_vertices", &self.n_vertices)
            .field("n_faces", &self.faces.len())
            .field("n_components", &self.component_size.len())
            .finish()
    }
}

pub use stablescore_mesh::ops::hat_gradients;

/// Connected components of the vertices (two vertices are connected when a face uses both),
/// numbered in order of their lowest vertex ([`stablescore_mesh::clean::connected_components`]).
pub fn vertex_components(n: usize, faces: &[[u32; 3]]) -> Vec<u32> {
    stablescore_mesh::clean::connected_components(n, faces).1
}

impl PoissonSolver {
    /// Builds and factors the pinned Poisson system of the mesh `(v, f)`.
    ///
    /// `what` names the mesh in error messages (e.g. its file name).
    pub fn new(v: &[DVec3], f: &[[u32; 3]], what: &str) -> Result<Self> {
        let n = v.len();
        if f.is_empty() {
            return Err(RegisterError::bad_mesh(what, "mesh has no faces"));
        }
        if let Some(i) = v.iter().position(|p| !p.is_finite()) {
            return Err(RegisterError::bad_mesh(
                what,
                format!("vertex {i} has a non-finite coordinate"),
            ));
        }
        let mut grads = Vec::with_capacity(f.len());
        let mut areas = Vec::with_capacity(f.len());
        for (i, tri) in f.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&c| c as usize >= n) {
                return Err(RegisterError::bad_mesh(
                    what,
                    format!("face {i} refers to vertex {bad}, but there are only {n} vertices"),
                ));
            }
            let (g, a) = hat_gradients(tri.map(|c| v[c as usize]));
            grads.push(g);
            areas.push(a);
        }
        let total: f64 = areas.iter().sum();
        if total <= 0.0 || !total.is_finite() {
            return Err(RegisterError::bad_mesh(what, "mesh has zero total area"));
        }
        // A face this small relative to the mean carries no reliable gradient (and makes L
        // indefinite in floating point); clean the mesh first.
        let tiny = 1e-10 * total / f.len() as f64;
        let degenerate: Vec<usize> = (0..f.len()).filter(|&i| areas[i] <= tiny).collect();
        if let Some(&first) = degenerate.first() {
            return Err(RegisterError::bad_mesh(
                what,
                format!(
                    "{} degenerate (zero-area) faces, the first is face {first}; \
                     remove them (stablescore_mesh::clean) before registering",
                    degenerate.len()
                ),
            ));
        }

        let component = vertex_components(n, f);
        let n_comp = component.iter().map(|&c| c as usize + 1).max().unwrap_or(0);
        let mut component_size = vec![0usize; n_comp];
        let mut component_mean = vec![DVec3::ZERO; n_comp];
        let mut reduced_index = vec![0u32; n];
        let mut pinned = vec![false; n_comp];
        let mut n_reduced = 0usize;
        for i in 0..n {
            let c = component[i] as usize;
            component_size[c] += 1;
            component_mean[c] += v[i];
            if !pinned[c] {
                pinned[c] = true;
                reduced_index[i] = PINNED;
            } else {
                reduced_index[i] = n_reduced as u32;
                n_reduced += 1;
            }
        }
        for c in 0..n_comp {
            component_mean[c] /= component_size[c] as f64;
        }

        let factor = if n_reduced == 0 {
            None
        } else {
            let mut trip = Vec::with_capacity(f.len() * 9);
            for (i, tri) in f.iter().enumerate() {
                for a in 0..3 {
                    let ra = reduced_index[tri[a] as usize];
                    if ra == PINNED {
                        continue;
                    }
                    for b in 0..3 {
                        let rb = reduced_index[tri[b] as usize];
                        if rb == PINNED {
                            continue;
                        }
                        let w = areas[i] * grads[i][a].dot(grads[i][b]);
                        trip.push(Triplet::new(ra as usize, rb as usize, w));
                    }
                }
            }
            let l = SparseColMat::<usize, f64>::try_new_from_triplets(n_reduced, n_reduced, &trip)
                .map_err(|e| RegisterError::Factorization {
                    what: what.to_string(),
                    msg: format!("{e:?}"),
                })?;
            let fail = |msg: String| RegisterError::Factorization {
                what: what.to_string(),
                msg,
            };
            let symbolic = factorize_symbolic_cholesky(
                l.symbolic(),
                Side::Lower,
                Default::default(),
                Default::default(),
            )
            .map_err(|e| fail(format!("{e:?}")))?;
            let mut values = vec![0.0f64; symbolic.len_val()];
            let par = Par::Seq;
            let mut mem = MemBuffer::try_new(
                symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
            )
            .map_err(|e| fail(format!("{e:?}")))?;
            symbolic
                .factorize_numeric_llt::<f64>(
                    &mut values,
                    l.as_ref(),
                    Side::Lower,
                    Default::default(),
                    par,
                    MemStack::new(&mut mem),
                    Default::default(),
                )
                .map_err(|e| fail(format!("{e:?} (is the mesh badly shaped?)")))?;
            Some((symbolic, values))
        };

        Ok(Self {
            n_vertices: n,
            faces: f.to_vec(),
            areas,
            grads,
            component,
            component_size,
            component_mean,
            reduced_index,
            n_reduced,
            factor,
        })
    }

    /// Wraps the solver for sharing with the autodiff op.
    pub fn into_shared(self) -> Arc<Self> {
        Arc::new(self)
    }

    pub fn n_vertices(&self) -> usize {
        self.n_vertices
    }

    pub fn n_faces(&self) -> usize {
        self.faces.len()
    }

    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// `|t_f|` per face.
    pub fn face_areas(&self) -> &[f64] {
        &self.areas
    }

    /// Total area of the source mesh.
    pub fn total_area(&self) -> f64 {
        self.areas.iter().sum()
    }

    /// Hat-function gradients of the three corners of each face.
    pub fn face_gradients(&self) -> &[[DVec3; 3]] {
        &self.grads
    }

    /// Connected component of each vertex.
    pub fn components(&self) -> &[u32] {
        &self.component
    }

    pub fn n_components(&self) -> usize {
        self.component_size.len()
    }

    /// Right-hand side `G^T M vec(J)` (n x 3, row-major), `J` given as F x 3 x 3 row-major
    /// (`j[9f + 3c + k]` = d phi_c / d x_k on face `f`).
    pub fn rhs(&self, j: &[f64]) -> Vec<f64> {
        assert_eq!(
            j.len(),
            9 * self.faces.len(),
            "expected F x 3 x 3 Jacobians"
        );
        let mut rhs = vec![0.0; 3 * self.n_vertices];
        for (fi, tri) in self.faces.iter().enumerate() {
            let a = self.areas[fi];
            let jf = &j[9 * fi..9 * fi + 9];
            for (corner, &vi) in tri.iter().enumerate() {
                let g = self.grads[fi][corner];
                let out = &mut rhs[3 * vi as usize..3 * vi as usize + 3];
                for c in 0..3 {
                    out[c] += a * (jf[3 * c] * g.x + jf[3 * c + 1] * g.y + jf[3 * c + 2] * g.z);
                }
            }
        }
        rhs
    }

    /// Solves `L_red x = b_red` for the non-pinned rows of `b` (n x 3, row-major); pinned
    /// rows of the result are zero.
    fn solve_pinned(&self, b: &[f64]) -> Vec<f64> {
        let mut x = vec![0.0; 3 * self.n_vertices];
        let Some((symbolic, values)) = &self.factor else {
            return x;
        };
        let mut m = Mat::<f64>::zeros(self.n_reduced, 3);
        for v in 0..self.n_vertices {
            let r = self.reduced_index[v];
            if r != PINNED {
                for c in 0..3 {
                    m[(r as usize, c)] = b[3 * v + c];
                }
            }
        }
        // faer's parallel supernodal solve is ~10x slower than the sequential one for 3
        // right-hand sides on the 2-core reference machine; instead two sequential solves
        // run side by side, on the first two columns and on the third (each column's
        // arithmetic is the same as in one solve of all three).
        let llt = LltRef::new(symbolic, values);
        let solve = |cols: faer::MatMut<'_, f64>| {
            let mut mem =
                MemBuffer::new(symbolic.solve_in_place_scratch::<f64>(cols.ncols(), Par::Seq));
            llt.solve_in_place_with_conj(Conj::No, cols, Par::Seq, MemStack::new(&mut mem));
        };
        let (first, last) = m.as_mut().split_at_col_mut(2);
        rayon::join(|| solve(first), || solve(last));
        for v in 0..self.n_vertices {
            let r = self.reduced_index[v];
            if r != PINNED {
                for c in 0..3 {
                    x[3 * v + c] = m[(r as usize, c)];
                }
            }
        }
        x
    }

    /// Per-component mean of `x` (n x 3, row-major).
    fn component_means(&self, x: &[f64]) -> Vec<DVec3> {
        let mut mean = vec![DVec3::ZERO; self.component_size.len()];
        for v in 0..self.n_vertices {
            mean[self.component[v] as usize] += DVec3::new(x[3 * v], x[3 * v + 1], x[3 * v + 2]);
        }
        for (m, &s) in mean.iter_mut().zip(&self.component_size) {
            *m /= s as f64;
        }
        mean
    }

    /// Forward map: `Phi = C x + mu_src` with `x = L_red^-1 (G^T M vec(J))_red` and `C`
    /// the per-component centring. Returns n x 3 row-major positions.
    pub fn solve_jacobians(&self, j: &[f64]) -> Vec<f64> {
        let mut x = self.solve_pinned(&self.rhs(j));
        let mean = self.component_means(&x);
        for v in 0..self.n_vertices {
            let c = self.component[v] as usize;
            let shift = self.component_mean[c] - mean[c];
            for k in 0..3 {
                x[3 * v + k] += shift[k];
            }
        }
        x
    }

    /// Adjoint of [`solve_jacobians`](Self::solve_jacobians): given `dE/dPhi` (n x 3,
    /// row-major) returns `dE/dJ = M G L_red^-1 C dE/dPhi` (F x 3 x 3 row-major). `L` and `C`
    /// are symmetric, so the same factor serves the backward solve.
    pub fn jacobians_adjoint(&self, grad_phi: &[f64]) -> Vec<f64> {
        assert_eq!(
            grad_phi.len(),
            3 * self.n_vertices,
            "expected n x 3 gradient"
        );
        let mean = self.component_means(grad_phi);
        let mut centred = grad_phi.to_vec();
        for v in 0..self.n_vertices {
            let m = mean[self.component[v] as usize];
            for k in 0..3 {
                centred[3 * v + k] -= m[k];
            }
        }
        let y = self.solve_pinned(&centred);
        let mut out = vec![0.0; 9 * self.faces.len()];
        for (fi, tri) in self.faces.iter().enumerate() {
            let a = self.areas[fi];
            let o = &mut out[9 * fi..9 * fi + 9];
            for (corner, &vi) in tri.iter().enumerate() {
                let g = self.grads[fi][corner];
                let yv = &y[3 * vi as usize..3 * vi as usize + 3];
                for c in 0..3 {
                    o[3 * c] += a * yv[c] * g.x;
                    o[3 * c + 1] += a * yv[c] * g.y;
                    o[3 * c + 2] += a * yv[c] * g.z;
                }
            }
        }
        out
    }

    /// Per-face deformation gradient of the positions `p` (same topology), i.e. `G p`
    /// reshaped to F x 3 x 3 row-major: `J_f[c][k] = sum_i p_i[c] (grad phi_i)[k]`.
    /// Solving with these Jacobians reproduces `p` up to per-component translation.
    pub fn deformation_gradients(&self, p: &[DVec3]) -> Vec<f64> {
        assert_eq!(p.len(), self.n_vertices, "expected one position per vertex");
        let mut out = vec![0.0; 9 * self.faces.len()];
        for (fi, tri) in self.faces.iter().enumerate() {
            let o = &mut out[9 * fi..9 * fi + 9];
            for (corner, &vi) in tri.iter().enumerate() {
                let g = self.grads[fi][corner];
                let q = p[vi as usize];
                for c in 0..3 {
                    o[3 * c] += q[c] * g.x;
                    o[3 * c + 1] += q[c] * g.y;
                    o[3 * c + 2] += q[c] * g.z;
                }
            }
        }
        out
    }

    /// Identity Jacobians (F x 3 x 3 row-major); they reproduce the source mesh.
    pub fn identity_jacobians(&self) -> Vec<f64> {
        let mut out = vec![0.0; 9 * self.faces.len()];
        for f in 0..self.faces.len() {
            out[9 * f] = 1.0;
            out[9 * f + 4] = 1.0;
            out[9 * f + 8] = 1.0;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::linalg::solvers::Solve;

    use crate::shapes::grid;

    #[test]
    fn sparse_cholesky_solves_grid_laplacian_plus_identity() {
        // 2D 5-point grid Laplacian + I, SPD; compare with a dense solve.
        let (nx, ny) = (7usize, 5usize);
        let n = nx * ny;
        let id = |i: usize, j: usize| j * nx + i;
        let mut trip = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                let a = id(i, j);
                let mut deg = 0.0;
                for (di, dj) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                    let (ii, jj) = (i as i64 + di, j as i64 + dj);
                    if ii >= 0 && jj >= 0 && (ii as usize) < nx && (jj as usize) < ny {
                        trip.push(Triplet::new(a, id(ii as usize, jj as usize), -1.0));
                        deg += 1.0;
                    }
                }
                trip.push(Triplet::new(a, a, deg + 1.0));
            }
        }
        let l = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trip).unwrap();
        let llt = l.sp_cholesky(Side::Lower).unwrap();
        let b = Mat::<f64>::from_fn(n, 2, |i, c| ((i * 7 + c * 3) % 11) as f64 - 5.0);
        let mut x = b.clone();
        llt.solve_in_place(x.as_mut());
        let dense = l.to_dense();
        let r = &dense * &x - &b;
        let err = r.norm_max();
        assert!(err < 1e-10, "residual {err}");
    }

    #[test]
    fn laplacian_assembled_from_gradients_is_cotan() {
        // Right isosceles triangle (0,0), (1,0), (0,1): L_ij = |t| g_i.g_j must equal
        // -cot(angle opposite edge ij) / 2.
        let p = [DVec3::ZERO, DVec3::X, DVec3::Y];
        let (g, a) = hat_gradients(p);
        assert!((a - 0.5).abs() < 1e-15);
        // Gradients sum to zero (partition of unity).
        assert!((g[0] + g[1] + g[2]).length() < 1e-15);
        // grad phi_1 = (1, 0, 0), grad phi_2 = (0, 1, 0), grad phi_0 = (-1, -1, 0).
        assert!((g[1] - DVec3::X).length() < 1e-15);
        assert!((g[2] - DVec3::Y).length() < 1e-15);
        // L_12 = a g1.g2 = 0 (right angle at corner 0 is opposite edge 12: cot 90 = 0).
        assert!((a * g[1].dot(g[2])).abs() < 1e-15);
        // L_01 = a g0.g1 = -1/2 = -(cot at corner 2)/2 with angle 45 deg.
        assert!((a * g[0].dot(g[1]) + 0.5).abs() < 1e-15);
    }

    #[test]
    fn identity_jacobians_reproduce_grid() {
        let (v, f) = grid(6, 4);
        let s = PoissonSolver::new(&v, &f, "grid").unwrap();
        let phi = s.solve_jacobians(&s.identity_jacobians());
        for (i, p) in v.iter().enumerate() {
            for c in 0..3 {
                assert!((phi[3 * i + c] - p[c]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn adjoint_matches_forward_dot_product() {
        // <Phi(J1) - Phi(0), w> == <J1, adjoint(w)> (the map is affine: Phi = K J + c).
        let (v, f) = grid(5, 5);
        let s = PoissonSolver::new(&v, &f, "grid").unwrap();
        let j: Vec<f64> = (0..9 * f.len())
            .map(|i| ((i * 37) % 17) as f64 / 17.0 - 0.5)
            .collect();
        let w: Vec<f64> = (0..3 * v.len())
            .map(|i| ((i * 13) % 7) as f64 / 7.0 - 0.4)
            .collect();
        let phi = s.solve_jacobians(&j);
        let phi0 = s.solve_jacobians(&vec![0.0; j.len()]);
        let lhs: f64 = (0..phi.len()).map(|i| (phi[i] - phi0[i]) * w[i]).sum();
        let adj = s.jacobians_adjoint(&w);
        let rhs: f64 = j.iter().zip(&adj).map(|(a, b)| a * b).sum();
        assert!(
            (lhs - rhs).abs() < 1e-10 * lhs.abs().max(1.0),
            "{lhs} vs {rhs}"
        );
    }

    #[test]
    fn two_components_and_isolated_vertex() {
        let (mut v, mut f) = grid(3, 3);
        let n0 = v.len() as u32;
        let (v2, f2) = grid(2, 2);
        v.extend(v2.iter().map(|p| *p + DVec3::new(5.0, 0.0, 1.0)));
        f.extend(f2.iter().map(|t| t.map(|c| c + n0)));
        v.push(DVec3::new(-3.0, 2.0, 1.0)); // unused vertex
        let s = PoissonSolver::new(&v, &f, "two").unwrap();
        assert_eq!(s.n_components(), 3);
        // Uniform scale 2: each component scales about its own centroid.
        let j: Vec<f64> = s.identity_jacobians().iter().map(|x| 2.0 * x).collect();
        let phi = s.solve_jacobians(&j);
        let comp = s.components();
        for c in 0..3u32 {
            let idx: Vec<usize> = (0..v.len()).filter(|&i| comp[i] == c).collect();
            let mean = idx.iter().map(|&i| v[i]).sum::<DVec3>() / idx.len() as f64;
            for &i in &idx {
                let want = mean + 2.0 * (v[i] - mean);
                let got = DVec3::new(phi[3 * i], phi[3 * i + 1], phi[3 * i + 2]);
                assert!((got - want).length() < 1e-10, "vertex {i}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn rejects_degenerate_and_bad_index() {
        let (v, mut f) = grid(2, 2);
        f.push([0, 1, 2]); // collinear corners on the first row
        let e = PoissonSolver::new(&v, &f, "bad.obj")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.obj") && e.contains("degenerate"), "{e}");
        let (v, mut f) = grid(2, 2);
        f.push([0, 1, 99]);
        let e = PoissonSolver::new(&v, &f, "idx.obj")
            .unwrap_err()
            .to_string();
        assert!(e.contains("vertex 99"), "{e}");
        let e = PoissonSolver::new(&v, &[], "empty")
            .unwrap_err()
            .to_string();
        assert!(e.contains("no faces"), "{e}");
    }
}
