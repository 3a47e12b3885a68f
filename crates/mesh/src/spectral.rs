//! Laplace-Beltrami spectrum: the `k` smallest eigenpairs of the generalised problem
//!
//! ```text
//! L x = λ M x,     X^T M X = I,
//! ```
//!
//! with `L` the cotangent Laplacian ([`ops::cotan_laplacian`], positive semi-definite
//! convention) and `M` the barycentric lumped mass ([`ops::mass_matrix`]).
//!
//! # Method
//!
//! Shift-invert thick-restart block Lanczos in the `M` inner product:
//!
//! 1. The null space of `L` is known in closed form: one indicator function per
//!    connected component, `u_c = 1_c / sqrt(area_c)` (components are those of the graph
//!    of the non-zero off-diagonal entries of `L`, i.e. of the non-degenerate faces).
//!    These eigenpairs (`λ = 0`) are returned exactly and deflated: every Krylov vector
//!    is kept `M`-orthogonal to them.
//! 2. `L - σ M` with a small negative shift `σ = -shift / area` is SPD; it is factorised
//!    once by faer's sparse Cholesky (AMD ordering, supernodal).
//! 3. The operator `A = (L - σM)^{-1} M` is self-adjoint in the `M` inner product with
//!    eigenvalues `θ = 1 / (λ - σ)`, so the smallest `λ` are the largest `θ`. A block
//!    Krylov basis `V` (`V^T M V = I`, full re-orthogonalisation, two passes) and
//!    `Z = A V` are built block by block; the Rayleigh-Ritz matrix `H = V^T M Z` is
//!    diagonalised by faer's dense self-adjoint eigensolver; Ritz vectors `x = V s`.
//! 4. Convergence is checked on the true residuals
//!    `ρ_i = ||L x_i - λ_i M x_i||_{M^{-1}} / (|λ_i| + |σ|)` with the Rayleigh quotient
//!    `λ_i = x_i^T L x_i`. Until all `k` are below `tol`, the basis is restarted from the
//!    best Ritz vectors (thick restart) plus the next Krylov block.
//!
//! Eigenvectors are returned as a column-major `n x k` [`Mat`], column `i` belonging to
//! `eigenvalues[i]` (ascending), normalised so that `X^T M X = I` and with the sign
//! fixed so that each column's entry of largest magnitude is positive.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::matmul::matmul;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::sparse::linalg::cholesky::{LltRef, SymbolicCholesky, factorize_symbolic_cholesky};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Accum, Conj, Mat, MatMut, MatRef, Par, Side};
use glam::DVec3;
use rayon::prelude::*;

use crate::clean;
use crate::error::{MeshError, MeshErrorKind, Result};
use crate::ops::{self, SparseMatrix};
use crate::sample::SplitMix64;

/// Options for [`lb_eigen`] / [`laplacian_eigen`]. `Default` suits meshes up to ~10^5
/// vertices and `k` up to a few hundred.
#[derive(Clone, Debug)]
pub struct LbOptions {
    /// Convergence threshold on the relative residual `ρ_i` (see the module docs).
    pub tol: f64,
    /// Maximum number of thick restarts before giving up with
    /// [`MeshErrorKind::NotConverged`].
    pub max_restarts: usize,
    /// Lanczos block size; `None` picks `clamp(k / 8, 8, 24)`. It must be at least the
    /// largest eigenvalue multiplicity wanted (exact symmetries, identical components)
    /// for fast convergence.
    pub block_size: Option<usize>,
    /// Krylov basis size (columns of `V`, rounded up to whole blocks); `None` picks
    /// `3 k` (at `k = 120`, 13k-50k vertices: 1-2 restarts; `2 k` needs 4 and is ~1.6x
    /// slower). Memory: two `n x basis` matrices. Clamped to the dimension of the space.
    pub basis_size: Option<usize>,
    /// Shift `σ = -shift / total_area` (eigenvalues scale as `1 / area`; for the unit
    /// sphere `λ_1 = 2 ≈ 25 / area`, so the default puts `σ` ~1e-3 below `λ_1`).
    pub shift: f64,
    /// [`lb_eigen`] only: lumped masses are clamped to at least `mass_floor` times the
    /// mean mass, so vertices touching only degenerate faces (or none) keep `M` positive.
    pub mass_floor: f64,
    /// Seed of the random starting block.
    pub seed: u64,
}

impl Default for LbOptions {
    fn default() -> Self {
        Self {
            tol: 1e-8,
            max_restarts: 60,
            block_size: None,
            basis_size: None,
            shift: 1e-2,
            mass_floor: 1e-8,
            seed: 0x5eed_1b5e,
        }
    }
}

/// The `k` smallest eigenpairs of `L x = λ M x`.
#[derive(Clone, Debug)]
pub struct LbSpectrum {
    /// Ascending eigenvalues (`k` of them; the first `min(k, n_components)` are exactly 0).
    pub eigenvalues: Vec<f64>,
    /// `n x k`, column-major; column `i` is the eigenvector of `eigenvalues[i]`,
    /// `X^T M X = I`.
    pub eigenvectors: Mat<f64>,
    /// The diagonal of `M` that was used (after clamping).
    pub mass: Vec<f64>,
    /// Connected components (the dimension of the null space of `L`).
    pub n_components: usize,
    /// Thick restarts used (0: converged in the first Krylov cycle).
    pub restarts: usize,
    /// Largest relative residual `ρ_i` of the returned pairs.
    pub max_residual: f64,
}

impl LbSpectrum {
    /// Number of vertices `n`.
    pub fn n(&self) -> usize {
        self.eigenvectors.nrows()
    }
    /// Number of eigenpairs `k`.
    pub fn k(&self) -> usize {
        self.eigenvalues.len()
    }
    /// Row `i` of the first `k` eigenvectors (the spectral embedding of vertex `i`).
    pub fn row(&self, i: usize, k: usize) -> Vec<f64> {
        (0..k).map(|j| self.eigenvectors[(i, j)]).collect()
    }
}

/// The `k` smallest eigenpairs of the cotangent Laplace-Beltrami operator of `(V, F)`:
/// `L x = λ M x` with `L` = [`ops::cotan_laplacian`] and `M` = [`ops::mass_matrix`]
/// clamped below by `opts.mass_floor * mean(M)`. Zero-area faces contribute nothing.
///
/// Errors: out-of-range indices, non-finite coordinates, zero total area, `k > n`,
/// failure of the factorisation or of convergence.
pub fn lb_eigen(v: &[DVec3], f: &[[u32; 3]], k: usize, opts: &LbOptions) -> Result<LbSpectrum> {
    ops::check_indices(v.len(), f)?;
    if let Some(i) = v.iter().position(|p| !p.is_finite()) {
        return Err(MeshError::new(MeshErrorKind::NonFinite(i)));
    }
    if f.is_empty() {
        return Err(MeshError::new(MeshErrorKind::NoFaces));
    }
    let mut mass = ops::mass_matrix(v, f);
    let total: f64 = mass.iter().sum();
    if total.is_nan() || total <= 0.0 {
        return Err(MeshError::new(MeshErrorKind::ZeroArea));
    }
    let floor = opts.mass_floor * total / mass.len() as f64;
    for m in &mut mass {
        *m = m.max(floor);
    }
    let l = ops::cotan_laplacian(v, f);
    laplacian_eigen(&l, &mass, k, opts)
}

/// [`lb_eigen`] for a given Laplacian: the `k` smallest eigenpairs of `L x = λ M x` with
/// `M = diag(mass)`. `L` must be a symmetric positive semi-definite Laplacian (both
/// triangles stored, `L 1 = 0`): its null space is taken to be the component
/// indicators. `mass` must be positive and finite.
pub fn laplacian_eigen(
    l: &SparseMatrix,
    mass: &[f64],
    k: usize,
    opts: &LbOptions,
) -> Result<LbSpectrum> {
    let n = mass.len();
    let invalid = |s: String| Err(MeshError::new(MeshErrorKind::Invalid(s)));
    if l.nrows() != n || l.ncols() != n {
        return invalid(format!(
            "laplacian is {}x{} but there are {n} masses",
            l.nrows(),
            l.ncols()
        ));
    }
    if k > n {
        return invalid(format!("asked for {k} eigenpairs of a {n}-vertex mesh"));
    }
    if let Some(i) = mass.iter().position(|m| !(m.is_finite() && *m > 0.0)) {
        return invalid(format!("mass of vertex {i} is {} (must be > 0)", mass[i]));
    }
    if !(opts.tol > 0.0 && opts.shift > 0.0) {
        return invalid("LbOptions: tol and shift must be > 0".into());
    }
    check_laplacian(l)?;
    let defl = Deflation::new(l, mass);
    let total_area: f64 = mass.iter().sum();
    let sigma = -opts.shift / total_area;

    // Null space: component indicators, sorted by their first vertex.
    let n_null = defl.n_comp.min(k);
    let kw = k - n_null;
    let mut values = vec![0.0; n_null];
    let mut vectors: Vec<Vec<f64>> = (0..n_null)
        .map(|c| {
            let s = 1.0 / defl.area[c].sqrt();
            defl.comp
                .iter()
                .map(|&ci| if ci as usize == c { s } else { 0.0 })
                .collect()
        })
        .collect();
    let mut restarts = 0;
    let mut max_residual = 0.0f64;
    if kw > 0 {
        let op = ShiftInvert::new(l, mass, sigma)?;
        let out = block_lanczos(l, mass, &defl, &op, kw, sigma, opts)?;
        restarts = out.restarts;
        max_residual = out.max_residual;
        values.extend(out.values);
        vectors.extend(out.vectors);
    }
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut eigenvectors = Mat::<f64>::zeros(n, k);
    let mut eigenvalues = Vec::with_capacity(k);
    for (j, &o) in order.iter().enumerate() {
        eigenvalues.push(values[o]);
        let x = &mut vectors[o];
        let big = x
            .iter()
            .copied()
            .fold(0.0f64, |a, b| if b.abs() > a.abs() { b } else { a });
        let sign = if big < 0.0 { -1.0 } else { 1.0 };
        for (dst, &src) in eigenvectors.col_as_slice_mut(j).iter_mut().zip(x.iter()) {
            *dst = sign * src;
        }
    }
    Ok(LbSpectrum {
        eigenvalues,
        eigenvectors,
        mass: mass.to_vec(),
        n_components: defl.n_comp,
        restarts,
        max_residual,
    })
}

/// `L 1 = 0` row by row, relative to the diagonal.
fn check_laplacian(l: &SparseMatrix) -> Result<()> {
    let sym = l.symbolic();
    let (cp, ri, val) = (sym.col_ptr(), sym.row_idx(), l.val());
    for j in 0..l.ncols() {
        let (mut sum, mut scale) = (0.0f64, 0.0f64);
        for p in cp[j]..cp[j + 1] {
            if !val[p].is_finite() {
                return Err(MeshError::new(MeshErrorKind::Invalid(format!(
                    "laplacian entry ({}, {j}) is not finite",
                    ri[p]
                ))));
            }
            sum += val[p];
            scale += val[p].abs();
        }
        if sum.abs() > 1e-9 * scale {
            return Err(MeshError::new(MeshErrorKind::Invalid(format!(
                "not a Laplacian: column {j} sums to {sum:e}"
            ))));
        }
    }
    Ok(())
}

/// Connected components of the graph of the non-zero off-diagonal entries of `L`
/// (numbered by their lowest vertex), and `M`-orthogonal projection onto the complement
/// of their indicators. `L` is assumed structurally symmetric (the lower triangle is read).
struct Deflation {
    comp: Vec<u32>,
    area: Vec<f64>,
    n_comp: usize,
}

impl Deflation {
    fn new(l: &SparseMatrix, mass: &[f64]) -> Self {
        let n = mass.len();
        // Each non-zero off-diagonal entry (i, j) as a degenerate triangle [i, j, j], so
        // the crate's union-find (`clean::connected_components`) joins i and j.
        let sym = l.symbolic();
        let (cp, ri, val) = (sym.col_ptr(), sym.row_idx(), l.val());
        let links: Vec<[u32; 3]> = (0..n)
            .flat_map(|j| {
                (cp[j]..cp[j + 1])
                    .filter(move |&p| ri[p] > j && val[p] != 0.0)
                    .map(move |p| [ri[p] as u32, j as u32, j as u32])
            })
            .collect();
        let (n_comp, comp) = clean::connected_components(n, &links);
        let mut area = vec![0.0; n_comp];
        for (&c, &m) in comp.iter().zip(mass) {
            area[c as usize] += m;
        }
        Self { comp, area, n_comp }
    }

    /// `w <- w - sum_c u_c (u_c^T M w)` for one column.
    fn project(&self, w: &mut [f64], mass: &[f64]) {
        if self.n_comp == 1 {
            let s: f64 = w.iter().zip(mass).map(|(a, b)| a * b).sum::<f64>() / self.area[0];
            w.iter_mut().for_each(|x| *x -= s);
            return;
        }
        let mut s = vec![0.0; self.n_comp];
        for ((x, m), &c) in w.iter().zip(mass).zip(&self.comp) {
            s[c as usize] += x * m;
        }
        for (c, a) in s.iter_mut().zip(&self.area) {
            *c /= a;
        }
        for (x, &c) in w.iter_mut().zip(&self.comp) {
            *x -= s[c as usize];
        }
    }

    fn project_cols(&self, mut w: MatMut<'_, f64>, mass: &[f64]) {
        w.rb_mut().par_col_chunks_mut(1).for_each(|mut c| {
            let col = c
                .rb_mut()
                .col_mut(0)
                .try_as_col_major_mut()
                .expect("column-major");
            self.project(col.as_slice_mut(), mass);
        });
    }
}

/// `x -> (L - σM)^{-1} M x` through one sparse Cholesky factorisation.
struct ShiftInvert<'a> {
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
    mass: &'a [f64],
}

impl<'a> ShiftInvert<'a> {
    fn new(l: &SparseMatrix, mass: &'a [f64], sigma: f64) -> Result<Self> {
        let n = mass.len();
        let fail = |what: &str, e: String| {
            MeshError::new(MeshErrorKind::Invalid(format!(
                "sparse Cholesky of L - σM ({what}): {e}"
            )))
        };
        let sym = l.symbolic();
        let (cp, ri, val) = (sym.col_ptr(), sym.row_idx(), l.val());
        let mut trip = Vec::with_capacity(val.len() + n);
        for j in 0..n {
            for p in cp[j]..cp[j + 1] {
                trip.push(Triplet::new(ri[p], j, val[p]));
            }
            trip.push(Triplet::new(j, j, -sigma * mass[j]));
        }
        let a = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trip)
            .map_err(|e| fail("assembly", format!("{e:?}")))?;
        let symbolic = factorize_symbolic_cholesky(
            a.symbolic(),
            Side::Lower,
            Default::default(),
            Default::default(),
        )
        .map_err(|e| fail("symbolic", format!("{e:?}")))?;
        let mut values = vec![0.0f64; symbolic.len_val()];
        let par = Par::rayon(0);
        let mut mem = MemBuffer::try_new(
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
        )
        .map_err(|e| fail("scratch", format!("{e:?}")))?;
        symbolic
            .factorize_numeric_llt::<f64>(
                &mut values,
                a.as_ref(),
                Side::Lower,
                Default::default(),
                par,
                MemStack::new(&mut mem),
                Default::default(),
            )
            .map_err(|e| {
                fail(
                    "numeric",
                    format!("{e:?} (L is not positive semi-definite? degenerate mesh?)"),
                )
            })?;
        Ok(Self {
            symbolic,
            values,
            mass,
        })
    }

    /// `(L - σM)^{-1} M x` for the columns of `x`. Chunks of columns are solved in
    /// parallel, each sequentially (faer's parallel solve is slower for few columns).
    fn apply(&self, x: MatRef<'_, f64>) -> Mat<f64> {
        let n = x.nrows();
        let mut y = Mat::<f64>::from_fn(n, x.ncols(), |i, j| self.mass[i] * x[(i, j)]);
        let threads = rayon::current_num_threads().max(1);
        let chunk = x.ncols().div_ceil(threads).max(1);
        let llt = LltRef::new(&self.symbolic, &self.values);
        y.as_mut().par_col_chunks_mut(chunk).for_each(|c| {
            let mut mem = MemBuffer::new(
                self.symbolic
                    .solve_in_place_scratch::<f64>(c.ncols(), Par::Seq),
            );
            llt.solve_in_place_with_conj(Conj::No, c, Par::Seq, MemStack::new(&mut mem));
        });
        y
    }
}

struct LanczosOut {
    values: Vec<f64>,
    vectors: Vec<Vec<f64>>,
    restarts: usize,
    max_residual: f64,
}

fn random_block(n: usize, b: usize, rng: &mut SplitMix64) -> Mat<f64> {
    let mut m = Mat::<f64>::zeros(n, b);
    for j in 0..b {
        for x in m.col_as_slice_mut(j) {
            *x = 2.0 * rng.next_f64() - 1.0;
        }
    }
    m
}

fn col_m_norms(w: MatRef<'_, f64>, mass: &[f64]) -> Vec<f64> {
    (0..w.ncols())
        .map(|j| {
            let c = w.col(j);
            (0..w.nrows())
                .map(|i| c[i] * c[i] * mass[i])
                .sum::<f64>()
                .sqrt()
        })
        .collect()
}

fn m_dot(a: &[f64], b: &[f64], mass: &[f64]) -> f64 {
    a.iter().zip(b).zip(mass).map(|((x, y), m)| x * y * m).sum()
}

/// Row chunks for the tall-skinny products below (a few per thread).
fn row_chunks(n: usize) -> Vec<(usize, usize)> {
    let parts = (4 * rayon::current_num_threads()).clamp(1, n.div_ceil(256).max(1));
    let len = n.div_ceil(parts);
    (0..n)
        .step_by(len.max(1))
        .map(|r| (r, len.min(n - r)))
        .collect()
}

/// `V^T M W` (s x b) for tall `V` (n x s) and `W` (n x b), reduced over row chunks in
/// parallel (faer's parallel matmul does not split the long inner dimension).
fn vt_m_w(v: MatRef<'_, f64>, w: MatRef<'_, f64>, mass: &[f64]) -> Mat<f64> {
    let (s, b) = (v.ncols(), w.ncols());
    row_chunks(v.nrows())
        .into_par_iter()
        .map(|(r0, len)| {
            let mw = Mat::<f64>::from_fn(len, b, |i, j| mass[r0 + i] * w[(r0 + i, j)]);
            let mut c = Mat::<f64>::zeros(s, b);
            matmul(
                c.as_mut(),
                Accum::Replace,
                v.subrows(r0, len).transpose(),
                mw.as_ref(),
                1.0,
                Par::Seq,
            );
            c
        })
        .reduce(|| Mat::<f64>::zeros(s, b), |a, b| a + b)
}

/// `W <- W - V C`, in parallel over row chunks.
fn sub_v_c(v: MatRef<'_, f64>, mut w: MatMut<'_, f64>, c: MatRef<'_, f64>) {
    let chunks = row_chunks(w.nrows());
    let mut parts = Vec::with_capacity(chunks.len());
    let mut rest = w.rb_mut();
    for &(_, len) in &chunks {
        let (head, tail) = rest.split_at_row_mut(len);
        parts.push(head);
        rest = tail;
    }
    parts
        .into_par_iter()
        .zip(chunks)
        .for_each(|(wp, (r0, len))| {
            matmul(wp, Accum::Add, v.subrows(r0, len), c, -1.0, Par::Seq);
        });
}

/// `V C` for tall `V`, in parallel over row chunks.
fn v_times(v: MatRef<'_, f64>, c: MatRef<'_, f64>) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(v.nrows(), c.ncols());
    sub_v_c(v, out.as_mut(), c);
    -out
}

/// `w <- w - V (V^T M w)`, `passes` times (classical Gram-Schmidt with
/// re-orthogonalisation), and deflation of the null space.
fn orthogonalize_against(
    v: MatRef<'_, f64>,
    mut w: MatMut<'_, f64>,
    mass: &[f64],
    defl: &Deflation,
    passes: usize,
) {
    for _ in 0..passes {
        defl.project_cols(w.rb_mut(), mass);
        if v.ncols() == 0 {
            continue;
        }
        let c = vt_m_w(v, w.rb(), mass);
        sub_v_c(v, w.rb_mut(), c.as_ref());
    }
}

/// Makes the columns of `w` `M`-orthonormal and `M`-orthogonal to `V` and the null space;
/// columns that turn out (numerically) dependent are replaced by random vectors.
fn orthonormalize_block(
    v: MatRef<'_, f64>,
    w: &mut Mat<f64>,
    mass: &[f64],
    defl: &Deflation,
    rng: &mut SplitMix64,
    passes: usize,
    norm0: &[f64],
) -> Result<()> {
    let n = w.nrows();
    orthogonalize_against(v, w.as_mut(), mass, defl, passes);
    for (j, &norm0_j) in norm0.iter().enumerate().take(w.ncols()) {
        let mut reference = norm0_j;
        for attempt in 0..4 {
            for _ in 0..2 {
                for i in 0..j {
                    let (wi, mut wj) = w.as_mut().two_cols_mut(i, j);
                    let wi = wi.try_as_col_major().expect("column-major").as_slice();
                    let wj = wj
                        .rb_mut()
                        .try_as_col_major_mut()
                        .expect("column-major")
                        .as_slice_mut();
                    let d = m_dot(wi, wj, mass);
                    wj.iter_mut().zip(wi).for_each(|(y, x)| *y -= d * x);
                }
            }
            let nrm = m_dot(w.col_as_slice(j), w.col_as_slice(j), mass).sqrt();
            if nrm.is_finite() && nrm > 1e-10 * reference && nrm > 0.0 {
                w.col_as_slice_mut(j).iter_mut().for_each(|x| *x /= nrm);
                break;
            }
            if attempt == 3 {
                return Err(MeshError::new(MeshErrorKind::NotConverged(
                    "Lanczos: could not extend the Krylov basis (space exhausted)".into(),
                )));
            }
            // Dependent column: replace by a random vector orthogonal to everything so far.
            let mut r = random_block(n, 1, rng);
            reference = m_dot(r.col_as_slice(0), r.col_as_slice(0), mass).sqrt();
            orthogonalize_against(v, r.as_mut(), mass, defl, 2);
            w.col_as_slice_mut(j).copy_from_slice(r.col_as_slice(0));
        }
    }
    Ok(())
}

/// Columns `idx` of `a`.
fn select_cols(a: MatRef<'_, f64>, idx: &[usize]) -> Mat<f64> {
    Mat::<f64>::from_fn(a.nrows(), idx.len(), |i, j| a[(i, idx[j])])
}

/// `y = L x` column by column (L symmetric, so its CSC is its CSR).
fn sparse_mul(l: &SparseMatrix, x: MatRef<'_, f64>) -> Mat<f64> {
    let sym = l.symbolic();
    let (cp, ri, val) = (sym.col_ptr(), sym.row_idx(), l.val());
    let mut y = Mat::<f64>::zeros(x.nrows(), x.ncols());
    y.as_mut()
        .par_col_chunks_mut(1)
        .enumerate()
        .for_each(|(c, mut yc)| {
            let out = yc
                .rb_mut()
                .col_mut(0)
                .try_as_col_major_mut()
                .expect("column-major")
                .as_slice_mut();
            let xc = x.col(c);
            for (i, o) in out.iter_mut().enumerate() {
                let mut s = 0.0;
                for p in cp[i]..cp[i + 1] {
                    s += val[p] * xc[ri[p]];
                }
                *o = s;
            }
        });
    y
}

/// Thick-restart block Lanczos for the `kw` largest eigenvalues of `A = (L - σM)^{-1} M`
/// on the `M`-orthogonal complement of the null space.
fn block_lanczos(
    l: &SparseMatrix,
    mass: &[f64],
    defl: &Deflation,
    op: &ShiftInvert<'_>,
    kw: usize,
    sigma: f64,
    opts: &LbOptions,
) -> Result<LanczosOut> {
    let n = mass.len();
    let dim = n - defl.n_comp; // dimension of the space we iterate in (>= kw)
    let b = opts
        .block_size
        .unwrap_or((kw / 8).clamp(8, 24))
        .max(1)
        .min(kw);
    // Whole blocks only (a truncated block would break the thick-restart relation
    // A [Y, Q] ⊂ span[Y, Q, A Q]), unless the basis spans the whole space.
    let want = opts.basis_size.unwrap_or(3 * kw).max(kw + b);
    let m = (want.div_ceil(b) * b).min(dim);
    let full_space = m == dim;
    // Columns kept at a restart: the best Ritz vectors, leaving a multiple of b free.
    let free = if full_space {
        0
    } else {
        (((m - kw) / b) / 2).max(1) * b
    };
    let s_keep = m - free;
    let mut rng = SplitMix64::new(opts.seed);
    let mut v = Mat::<f64>::zeros(n, m);
    let mut z = Mat::<f64>::zeros(n, m);
    let mut h = Mat::<f64>::zeros(m, m);
    let mut s = 0usize;
    // The next block to orthonormalise, how many Gram-Schmidt passes against `V` it
    // still needs, and its column norms before any orthogonalisation (to detect
    // dependence).
    let mut next = random_block(n, b, &mut rng);
    let mut next_passes = 2;
    let mut next_norm0 = col_m_norms(next.as_ref(), mass);
    let mut restarts = 0usize;
    loop {
        // Expand the basis to m columns.
        while s < m {
            let bb = b.min(m - s);
            let mut q = if next.ncols() >= bb {
                next.subcols(0, bb).to_owned()
            } else {
                let mut q = random_block(n, bb, &mut rng);
                q.subcols_mut(0, next.ncols()).copy_from(&next);
                next_passes = 2;
                next_norm0 = col_m_norms(q.as_ref(), mass);
                q
            };
            orthonormalize_block(
                v.subcols(0, s),
                &mut q,
                mass,
                defl,
                &mut rng,
                next_passes,
                &next_norm0[..bb],
            )?;
            let mut zq = op.apply(q.as_ref());
            v.subcols_mut(s, bb).copy_from(&q);
            z.subcols_mut(s, bb).copy_from(&zq);
            // H[:s+bb, s..s+bb] = V^T M Z_new; the same coefficients are the first
            // Gram-Schmidt pass of the next block.
            let vs = v.subcols(0, s + bb);
            let hc = vt_m_w(vs, zq.as_ref(), mass);
            for j in 0..bb {
                for i in 0..s + bb {
                    h[(i, s + j)] = hc[(i, j)];
                }
                for i in 0..s {
                    h[(s + j, i)] = hc[(i, j)];
                }
            }
            for i in 0..bb {
                for j in 0..i {
                    let avg = 0.5 * (h[(s + i, s + j)] + h[(s + j, s + i)]);
                    h[(s + i, s + j)] = avg;
                    h[(s + j, s + i)] = avg;
                }
            }
            next_norm0 = col_m_norms(zq.as_ref(), mass);
            sub_v_c(vs, zq.as_mut(), hc.as_ref());
            next = zq;
            next_passes = 1;
            s += bb;
        }
        // Rayleigh-Ritz.
        let eig = h.self_adjoint_eigen(Side::Lower).map_err(|e| {
            MeshError::new(MeshErrorKind::NotConverged(format!(
                "Rayleigh-Ritz eigensolver: {e:?}"
            )))
        })?;
        let (u, theta) = (eig.U(), eig.S().column_vector());
        // Descending θ = ascending λ.
        let desc: Vec<usize> = (0..m).rev().collect();
        let x = {
            let sw = select_cols(u, &desc[..kw]);
            v_times(v.as_ref(), sw.as_ref())
        };
        let lx = sparse_mul(l, x.as_ref());
        let inv_mass: Vec<f64> = mass.iter().map(|m| 1.0 / m).collect();
        let (lams, res): (Vec<f64>, Vec<f64>) = (0..kw)
            .into_par_iter()
            .map(|j| {
                let (xj, lxj) = (x.col_as_slice(j), lx.col_as_slice(j));
                let nn = m_dot(xj, xj, mass);
                let lam = xj.iter().zip(lxj).map(|(a, b)| a * b).sum::<f64>() / nn;
                let r2: f64 = (0..n)
                    .map(|i| {
                        let r = lxj[i] - lam * mass[i] * xj[i];
                        r * r * inv_mass[i]
                    })
                    .sum();
                (lam, (r2 / nn).sqrt() / (lam.abs() + sigma.abs()))
            })
            .unzip();
        let max_res = res.iter().copied().fold(0.0f64, f64::max);
        if max_res.is_finite() && (max_res < opts.tol || (full_space && max_res < opts.tol.sqrt()))
        {
            let vectors = (0..kw).map(|j| x.col_as_slice(j).to_vec()).collect();
            return Ok(LanczosOut {
                values: lams,
                vectors,
                restarts,
                max_residual: max_res,
            });
        }
        if restarts >= opts.max_restarts || full_space || !max_res.is_finite() {
            return Err(MeshError::new(MeshErrorKind::NotConverged(format!(
                "Laplace-Beltrami eigensolver: largest relative residual {max_res:.3e} > tol \
                 {:.1e} after {restarts} restarts (k = {kw} + null space, n = {n})",
                opts.tol
            ))));
        }
        restarts += 1;
        // Thick restart: keep the best s_keep Ritz vectors, continue from the next
        // Krylov block (A V_last, M-orthogonalised against the whole old basis).
        // `next` had one pass against the whole old basis; finish it here, so that
        // against the kept vectors (a subspace of it) one more pass is plenty.
        orthogonalize_against(v.as_ref(), next.as_mut(), mass, defl, 1);
        next_passes = 1;
        let sk = select_cols(u, &desc[..s_keep]);
        let vy = v_times(v.as_ref(), sk.as_ref());
        let zy = v_times(z.as_ref(), sk.as_ref());
        v.subcols_mut(0, s_keep).copy_from(&vy);
        z.subcols_mut(0, s_keep).copy_from(&zy);
        h.fill(0.0);
        for (i, &d) in desc[..s_keep].iter().enumerate() {
            h[(i, i)] = theta[d];
        }
        s = s_keep;
    }
}
