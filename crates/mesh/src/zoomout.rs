//! ZoomOut (Melzi et al. 2019, "ZoomOut: Spectral Upsampling for Efficient Shape
//! Correspondence"): refine a vertex-to-vertex map between two meshes by alternating
//! between a functional map in growing Laplace-Beltrami eigenbases and a pointwise map
//! recovered by nearest neighbours in the spectral embedding.
//!
//! Notation (pyFM convention): `Φ_s` (n_s x K) and `Φ_t` (n_t x K) are the eigenbases of
//! the source and target ([`LbSpectrum`], `Φ^T M Φ = I`), `T: s -> t` a vertex map and
//! `Π` (n_s x n_t) its pull-back matrix, `Π[i, T(i)] = 1`, so `(Π f_t)[i] = f_t[T(i)]`.
//! With `k` basis functions:
//!
//! ```text
//! functional map    C = Φ_s[:, :k]^T M_s Π Φ_t[:, :k]                        (k x k)
//! pointwise map     T(i) = argmin_j || Φ_t[j, :k] - Φ_s[i, :k] C ||²
//! ```
//!
//! `C` transports target spectral coefficients to source coefficients and is the
//! least-squares solution of `Φ_s C ≈ Π Φ_t` (the `M_s`-orthonormal pseudo-inverse
//! `Φ_s^+ = Φ_s^T M_s`). The pointwise step is the paper's (and pyFM's `FM_to_p2p`)
//! `T(i) = argmin_j || Φ_t[j, :k] C^T - Φ_s[i, :k] ||` ([`ZoomOutOptions::adjoint`], the
//! default); the alternative is the row-wise version of the least-squares fit above,
//! `T(i) = argmin_j || Φ_t[j, :k] - Φ_s[i, :k] C ||`. The two agree when `C` is orthogonal
//! (isometries), but not for the maps a registration hands over: on SCAPE scan pairs the
//! least-squares step takes a pair from 5.1 to 7.1 where the paper's step takes it to 3.0
//! (docs/benchmarks.md).
//!
//! ZoomOut runs `k = k0, k0 + step, ..., k_max`, computing `C` from the current map and
//! the map from `C` at each `k`. Both directions are refined independently (the
//! target -> source map with the roles exchanged); the caller chooses the spectra, so the
//! source's eigenbasis may come from another embedding of its connectivity (e.g. the
//! registered mesh).
//!
//! [`ZoomOutOptions::n_samples`] selects the paper's fast variant: the iterations run on
//! farthest-point samples of the domain and only the last map is computed for all
//! vertices.
//!
//! Nearest neighbours are exact, by blocked brute force: `||q - d||² = |d|² - 2 q·d + |q|²`
//! with the products as matrix multiplications, in parallel over query blocks.

use faer::linalg::matmul::matmul;
use faer::linalg::solvers::Solve;
use faer::{Accum, Mat, MatRef, Par};
use rayon::prelude::*;

use crate::error::{MeshError, MeshErrorKind, Result};
use crate::geodesic::SurfacePoint;
use crate::spectral::LbSpectrum;

/// Options of [`zoomout`].
#[derive(Clone, Debug)]
pub struct ZoomOutOptions {
    /// First spectral size (>= 1).
    pub k0: usize,
    /// Last spectral size (<= the eigenpairs of both spectra).
    pub k_max: usize,
    /// Increment of `k` (>= 1); `k_max` is always the last size.
    pub step: usize,
    /// Pointwise step `argmin_j ||Φ_t[j] C^T - Φ_s[i]||` (the paper's form, default)
    /// instead of the least-squares `argmin_j ||Φ_t[j] - Φ_s[i] C||`.
    pub adjoint: bool,
    /// Fast ZoomOut (the paper's sub-sampled variant): iterate on this many vertices of
    /// the map's domain (farthest-point samples in the spectral embedding of the first
    /// `min(k0, 16)` eigenfunctions, at least `2 k_max`), fitting each `C` by
    /// mass-weighted least squares on them,
    /// `C = (Φ_S^T W Φ_S)^{-1} Φ_S^T W Φ_b[T(S)]`, and compute the full map once, at
    /// `k_max`. `None` (default): all vertices, exact ZoomOut.
    pub n_samples: Option<usize>,
}

impl Default for ZoomOutOptions {
    /// `k = 20, 25, ..., 100`, the paper's pointwise step.
    fn default() -> Self {
        Self {
            k0: 20,
            k_max: 100,
            step: 5,
            adjoint: true,
            n_samples: None,
        }
    }
}

/// Refined maps in both directions.
#[derive(Clone, Debug)]
pub struct ZoomOutResult {
    /// For each source vertex, a target vertex.
    pub source_to_target: Vec<u32>,
    /// For each target vertex, a source vertex.
    pub target_to_source: Vec<u32>,
    /// The functional map (`k_max x k_max`) `source_to_target` was computed from:
    /// `C = Φ_s^T M_s Π Φ_t` of the previous map (target -> source coefficients).
    pub fmap_s2t: Mat<f64>,
    /// Likewise for `target_to_source`: `Φ_t^T M_t Π' Φ_s`.
    pub fmap_t2s: Mat<f64>,
}

fn invalid<T>(msg: String) -> Result<T> {
    Err(MeshError::new(MeshErrorKind::Invalid(msg)))
}

/// Checks that `map` has one entry per vertex of `from` and every entry is a vertex of
/// `to`.
fn check_map(map: &[u32], n_from: usize, n_to: usize, what: &str) -> Result<()> {
    if map.len() != n_from {
        return invalid(format!(
            "{what}: {} entries for {n_from} vertices",
            map.len()
        ));
    }
    if let Some((i, &j)) = map.iter().enumerate().find(|(_, j)| **j as usize >= n_to) {
        return invalid(format!(
            "{what}: vertex {i} maps to {j}, but there are only {n_to} vertices"
        ));
    }
    Ok(())
}

/// Checks that the functional map `c` is square and its size a valid spectral size
/// of `a` and `b` ([`check_k`]).
fn check_functional_map(c: MatRef<'_, f64>, a: &LbSpectrum, b: &LbSpectrum) -> Result<()> {
    if c.nrows() != c.ncols() {
        return invalid(format!(
            "functional map is {}x{}, expected square",
            c.nrows(),
            c.ncols()
        ));
    }
    check_k(c.nrows(), a, b)
}

fn check_k(k: usize, a: &LbSpectrum, b: &LbSpectrum) -> Result<()> {
    if k == 0 || k > a.k() || k > b.k() {
        return invalid(format!(
            "spectral size {k} must be in 1..={} (eigenpairs: {} and {})",
            a.k().min(b.k()),
            a.k(),
            b.k()
        ));
    }
    Ok(())
}

/// Functional map of the vertex map `map: a -> b` in the first `k` eigenfunctions:
/// `C = Φ_a[:, :k]^T M_a Π Φ_b[:, :k]` (k x k), i.e.
/// `C[p, q] = Σ_i m_i Φ_a[i, p] Φ_b[map[i], q]`.
pub fn functional_map(a: &LbSpectrum, b: &LbSpectrum, map: &[u32], k: usize) -> Result<Mat<f64>> {
    check_k(k, a, b)?;
    check_map(map, a.n(), b.n(), "functional_map")?;
    Ok(functional_map_unchecked(a, b, map, k))
}

fn functional_map_unchecked(a: &LbSpectrum, b: &LbSpectrum, map: &[u32], k: usize) -> Mat<f64> {
    let (phi_a, phi_b) = (&a.eigenvectors, &b.eigenvectors);
    let ma = Mat::<f64>::from_fn(a.n(), k, |i, p| a.mass[i] * phi_a[(i, p)]);
    let pb = Mat::<f64>::from_fn(a.n(), k, |i, q| phi_b[(map[i] as usize, q)]);
    let mut c = Mat::<f64>::zeros(k, k);
    matmul(
        c.as_mut(),
        Accum::Replace,
        ma.transpose(),
        pb.as_ref(),
        1.0,
        Par::rayon(0),
    );
    c
}

/// Query and database embeddings of the pointwise step for `C` (k x k) and `a -> b`:
/// `(Φ_a C, Φ_b)` or, adjoint, `(Φ_a, Φ_b C^T)`; queries only for `rows` if given.
fn embeddings(
    a: &LbSpectrum,
    b: &LbSpectrum,
    c: MatRef<'_, f64>,
    adjoint: bool,
    rows: Option<&[u32]>,
) -> (Mat<f64>, Mat<f64>) {
    let k = c.nrows();
    let phi_a = match rows {
        None => a.eigenvectors.subcols(0, k).to_owned(),
        Some(r) => Mat::<f64>::from_fn(r.len(), k, |i, p| a.eigenvectors[(r[i] as usize, p)]),
    };
    let phi_b = b.eigenvectors.subcols(0, k);
    if adjoint {
        let mut db = Mat::<f64>::zeros(b.n(), k);
        matmul(
            db.as_mut(),
            Accum::Replace,
            phi_b,
            c.transpose(),
            1.0,
            Par::rayon(0),
        );
        (phi_a, db)
    } else {
        let mut q = Mat::<f64>::zeros(phi_a.nrows(), k);
        matmul(
            q.as_mut(),
            Accum::Replace,
            phi_a.as_ref(),
            c,
            1.0,
            Par::rayon(0),
        );
        (q, phi_b.to_owned())
    }
}

/// Mass-weighted least-squares functional map on the sampled rows `s` of `a` with images
/// `map_s`: `C = (Φ_S^T W Φ_S)^{-1} Φ_S^T W Φ_b[map_s]` (k x k).
fn fit_subsampled(
    a: &LbSpectrum,
    b: &LbSpectrum,
    s: &[u32],
    map_s: &[u32],
    k: usize,
) -> Result<Mat<f64>> {
    let phi = Mat::<f64>::from_fn(s.len(), k, |i, p| a.eigenvectors[(s[i] as usize, p)]);
    let wphi = Mat::<f64>::from_fn(s.len(), k, |i, p| a.mass[s[i] as usize] * phi[(i, p)]);
    let img = Mat::<f64>::from_fn(s.len(), k, |i, q| b.eigenvectors[(map_s[i] as usize, q)]);
    let mut gram = Mat::<f64>::zeros(k, k);
    let mut rhs = Mat::<f64>::zeros(k, k);
    matmul(
        gram.as_mut(),
        Accum::Replace,
        wphi.transpose(),
        phi.as_ref(),
        1.0,
        Par::Seq,
    );
    matmul(
        rhs.as_mut(),
        Accum::Replace,
        wphi.transpose(),
        img.as_ref(),
        1.0,
        Par::Seq,
    );
    let llt = gram.llt(faer::Side::Lower).map_err(|e| {
        MeshError::new(MeshErrorKind::Invalid(format!(
            "ZoomOut: the {} samples do not determine a {k}x{k} functional map ({e:?}); use more",
            s.len()
        )))
    })?;
    Ok(llt.solve(rhs))
}

/// `count` farthest-point samples (starting at vertex 0) in the embedding `x` (n x d).
/// Each round adds the sample's squared distances column by column (the loop over the
/// points vectorises; the sum runs over the columns in order, as a row's would), keeping
/// each point's least distance; the next sample is the first point farthest from them.
fn farthest_point_samples(x: MatRef<'_, f64>, count: usize) -> Vec<u32> {
    const CHUNK: usize = 4096;
    let (n, d) = (x.nrows(), x.ncols());
    let cols: Vec<Vec<f64>> = (0..d)
        .map(|c| (0..n).map(|i| x[(i, c)]).collect())
        .collect();
    let mut dist = vec![f64::INFINITY; n];
    let mut out = Vec::with_capacity(count.min(n));
    let mut cur = 0usize;
    while out.len() < count.min(n) {
        out.push(cur as u32);
        let p: Vec<f64> = cols.iter().map(|col| col[cur]).collect();
        let (far, _) = dist
            .par_chunks_mut(CHUNK)
            .enumerate()
            .map(|(ci, ch)| {
                let i0 = ci * CHUNK;
                let mut e = vec![0.0f64; ch.len()];
                for (col, &pc) in cols.iter().zip(&p) {
                    for (ei, &xi) in e.iter_mut().zip(&col[i0..i0 + ch.len()]) {
                        *ei += (xi - pc) * (xi - pc);
                    }
                }
                let mut best = (0usize, -1.0f64);
                for (o, (di, &ei)) in ch.iter_mut().zip(&e).enumerate() {
                    if ei < *di {
                        *di = ei;
                    }
                    if *di > best.1 {
                        best = (i0 + o, *di);
                    }
                }
                best
            })
            .reduce(|| (0, -1.0), |u, v| if v.1 > u.1 { v } else { u });
        cur = far;
    }
    out
}

/// Vertex map `a -> b` from a functional map `C` (k x k, `b` coefficients to `a`
/// coefficients): `T(i) = argmin_j ||Φ_b[j, :k] - Φ_a[i, :k] C||` (or the adjoint form).
pub fn pointwise_map(
    a: &LbSpectrum,
    b: &LbSpectrum,
    c: MatRef<'_, f64>,
    adjoint: bool,
) -> Result<Vec<u32>> {
    check_functional_map(c, a, b)?;
    let (q, d) = embeddings(a, b, c, adjoint, None);
    Ok(nearest_rows_unchecked(d.as_ref(), q.as_ref()))
}

/// For each row of `queries` (n_q x k), the index of the nearest row of `database`
/// (n_d x k, n_d >= 1) in Euclidean distance; ties go to the lowest index. Exact blocked
/// brute force: `argmin_j |d_j|² - 2 q·d_j`, the products by matrix multiplication,
/// query blocks in parallel.
///
/// Errors when the dimensions differ or the database is empty (and there are queries).
pub fn nearest_rows(database: MatRef<'_, f64>, queries: MatRef<'_, f64>) -> Result<Vec<u32>> {
    if database.ncols() != queries.ncols() {
        return invalid(format!(
            "nearest_rows: database has {} columns, queries {}",
            database.ncols(),
            queries.ncols()
        ));
    }
    if database.nrows() == 0 && queries.nrows() > 0 {
        return invalid("nearest_rows: empty database".into());
    }
    Ok(nearest_rows_unchecked(database, queries))
}

fn nearest_rows_unchecked(database: MatRef<'_, f64>, queries: MatRef<'_, f64>) -> Vec<u32> {
    const QB: usize = 64;
    const DB: usize = 2048;
    let (nd, nq) = (database.nrows(), queries.nrows());
    let dn: Vec<f64> = (0..nd)
        .map(|j| {
            (0..database.ncols())
                .map(|c| database[(j, c)].powi(2))
                .sum()
        })
        .collect();
    let mut out = vec![0u32; nq];
    out.par_chunks_mut(QB).enumerate().for_each(|(blk, out)| {
        let q0 = blk * QB;
        let qb = queries.subrows(q0, out.len());
        let mut best = vec![f64::INFINITY; out.len()];
        let mut g = Mat::<f64>::zeros(DB.min(nd), out.len());
        for d0 in (0..nd).step_by(DB) {
            let len = DB.min(nd - d0);
            let mut gv = g.as_mut().subrows_mut(0, len);
            matmul(
                gv.as_mut(),
                Accum::Replace,
                database.subrows(d0, len),
                qb.transpose(),
                1.0,
                Par::Seq,
            );
            for (c, (o, bst)) in out.iter_mut().zip(best.iter_mut()).enumerate() {
                let col = &g.col_as_slice(c)[..len];
                if let Some((v, j)) = argmin_shifted(&dn[d0..d0 + len], col)
                    && v < *bst
                {
                    *bst = v;
                    *o = (d0 + j) as u32;
                }
            }
        }
    });
    out
}

/// `min_j d[j] - 2 g[j]` and its lowest index `j` (`None` when empty). Eight lanes keep
/// their own minimum and index (a loop the compiler vectorises, where the one-lane scan
/// branches on every element); the lanes are merged by value, then index, so the result
/// is the sequential scan's, ties included.
fn argmin_shifted(d: &[f64], g: &[f64]) -> Option<(f64, usize)> {
    const L: usize = 8;
    let n = d.len().min(g.len());
    let mut val = [f64::INFINITY; L];
    let mut idx = [usize::MAX; L];
    let full = n / L * L;
    for (b, (dc, gc)) in d[..full]
        .chunks_exact(L)
        .zip(g[..full].chunks_exact(L))
        .enumerate()
    {
        for l in 0..L {
            let v = dc[l] - 2.0 * gc[l];
            let better = v < val[l];
            val[l] = if better { v } else { val[l] };
            idx[l] = if better { b * L + l } else { idx[l] };
        }
    }
    let mut best: Option<(f64, usize)> = None;
    let mut take = |v: f64, j: usize| {
        if best.is_none_or(|(bv, bj)| v < bv || (v == bv && j < bj)) {
            best = Some((v, j));
        }
    };
    for l in 0..L {
        if idx[l] != usize::MAX {
            take(val[l], idx[l]);
        }
    }
    for j in full..n {
        let v = d[j] - 2.0 * g[j];
        // Strictly smaller only: an equal value at a higher index loses.
        if best.is_none_or(|(bv, _)| v < bv) {
            best = Some((v, j));
        }
    }
    best
}

/// The checks every ZoomOut entry point makes: a valid schedule, `k_max` eigenpairs on both
/// sides, and a source-to-target map of the right length and range.
fn check_inputs(
    source: &LbSpectrum,
    target: &LbSpectrum,
    source_to_target: &[u32],
    opts: &ZoomOutOptions,
) -> Result<()> {
    if opts.k0 == 0 || opts.step == 0 || opts.k0 > opts.k_max {
        return invalid(format!(
            "ZoomOut schedule k0 = {}, step = {}, k_max = {}: need 1 <= k0 <= k_max, step >= 1",
            opts.k0, opts.step, opts.k_max
        ));
    }
    check_k(opts.k_max, source, target)?;
    check_map(source_to_target, source.n(), target.n(), "source_to_target")
}

/// The sizes `k0, k0 + step, ..., k_max` (always ending at `k_max`).
fn schedule(opts: &ZoomOutOptions) -> Vec<usize> {
    let mut ks: Vec<usize> = (opts.k0..opts.k_max).step_by(opts.step).collect();
    ks.push(opts.k_max);
    ks
}

/// One direction of ZoomOut on `a -> b`; returns the map (of the vertices `rows` of `a`
/// when given, in their order; the iterations still use every vertex or sample) and the
/// `C` it came from.
fn refine(
    a: &LbSpectrum,
    b: &LbSpectrum,
    map: Vec<u32>,
    rows: Option<&[u32]>,
    opts: &ZoomOutOptions,
) -> Result<(Vec<u32>, Mat<f64>)> {
    let samples = fast_samples(a, opts);
    refine_with(a, b, map, rows, opts, samples.as_deref())
}

/// The rows of `a` fast ZoomOut ([`ZoomOutOptions::n_samples`]) iterates on:
/// farthest-point samples in the spectral embedding of the first `min(k0, 16)`
/// eigenfunctions, at least `2 k_max` of them; `None` for exact ZoomOut (no `n_samples`,
/// or not fewer than the vertices). They depend on `a`, `k0`, `k_max` and `n_samples`
/// alone: a caller refining many maps on one spectrum computes them once
/// ([`zoomout_forward_with_samples`]).
pub fn fast_samples(a: &LbSpectrum, opts: &ZoomOutOptions) -> Option<Vec<u32>> {
    let ns = opts.n_samples?.max(2 * opts.k_max);
    (ns < a.n()).then(|| {
        let emb = a.eigenvectors.subcols(0, opts.k0.clamp(1, 16).min(a.k()));
        farthest_point_samples(emb, ns)
    })
}

/// [`refine`] with the samples given (`None`: every vertex, exact ZoomOut).
fn refine_with(
    a: &LbSpectrum,
    b: &LbSpectrum,
    mut map: Vec<u32>,
    rows: Option<&[u32]>,
    opts: &ZoomOutOptions,
    samples: Option<&[u32]>,
) -> Result<(Vec<u32>, Mat<f64>)> {
    let mut c = Mat::<f64>::zeros(0, 0);
    match samples {
        Some(s) => {
            let mut map_s: Vec<u32> = s.iter().map(|&i| map[i as usize]).collect();
            for k in schedule(opts) {
                c = fit_subsampled(a, b, s, &map_s, k)?;
                let (q, d) = embeddings(a, b, c.as_ref(), opts.adjoint, Some(s));
                map_s = nearest_rows_unchecked(d.as_ref(), q.as_ref());
            }
            // The full map once, at `k_max`: only where it is asked for.
            let (q, d) = embeddings(a, b, c.as_ref(), opts.adjoint, rows);
            return Ok((nearest_rows_unchecked(d.as_ref(), q.as_ref()), c));
        }
        None => {
            for k in schedule(opts) {
                c = functional_map_unchecked(a, b, &map, k);
                let (q, d) = embeddings(a, b, c.as_ref(), opts.adjoint, None);
                map = nearest_rows_unchecked(d.as_ref(), q.as_ref());
            }
        }
    }
    if let Some(r) = rows {
        map = r.iter().map(|&i| map[i as usize]).collect();
    }
    Ok((map, c))
}

/// ZoomOut in both directions from `source_to_target` (one target vertex per source
/// vertex) and optionally `target_to_source`. Without the latter, the initial back map
/// comes from the initial functional map `C` (size `k0`) by
/// `T'(j) = argmin_i ||Φ_s[i, :k0] C - Φ_t[j, :k0]||` (the same least-squares fit read
/// the other way).
///
/// Errors (never panics) on maps of the wrong length or with out-of-range indices, and
/// on `k0 = 0`, `step = 0`, `k0 > k_max` or `k_max` above the eigenpairs available.
pub fn zoomout(
    source: &LbSpectrum,
    target: &LbSpectrum,
    source_to_target: &[u32],
    target_to_source: Option<&[u32]>,
    opts: &ZoomOutOptions,
) -> Result<ZoomOutResult> {
    check_inputs(source, target, source_to_target, opts)?;
    let t2s = match target_to_source {
        Some(m) => {
            check_map(m, target.n(), source.n(), "target_to_source")?;
            m.to_vec()
        }
        None => {
            let c = functional_map_unchecked(source, target, source_to_target, opts.k0);
            let (q, d) = embeddings(source, target, c.as_ref(), false, None);
            // Database: the source rows mapped into target coordinates; queries: target.
            nearest_rows_unchecked(q.as_ref(), d.as_ref())
        }
    };
    let (fwd, back) = rayon::join(
        || refine(source, target, source_to_target.to_vec(), None, opts),
        || refine(target, source, t2s, None, opts),
    );
    let ((s2t, fmap_s2t), (t2s, fmap_t2s)) = (fwd?, back?);
    Ok(ZoomOutResult {
        source_to_target: s2t,
        target_to_source: t2s,
        fmap_s2t,
        fmap_t2s,
    })
}

/// ZoomOut in one direction only, from `source_to_target`: the refined target vertex of
/// each source vertex in `rows` (every source vertex when `None`), equal to
/// [`zoomout`]'s `source_to_target` at those vertices. With `n_samples` the iterations run
/// on the samples and the final map is computed for `rows` alone: the cheap form for a
/// caller that needs the map at a subset (the orientation proposals use 1500 of the
/// vertices).
///
/// Errors as [`zoomout`] does, and on a row out of range.
pub fn zoomout_forward(
    source: &LbSpectrum,
    target: &LbSpectrum,
    source_to_target: &[u32],
    rows: Option<&[u32]>,
    opts: &ZoomOutOptions,
) -> Result<Vec<u32>> {
    let samples = fast_samples(source, opts);
    zoomout_forward_with_samples(
        source,
        target,
        source_to_target,
        rows,
        opts,
        samples.as_deref(),
    )
}

/// [`zoomout_forward`] iterating on the given source rows (from [`fast_samples`] with the
/// same options, or any rows: fast ZoomOut on them; `None`: exact ZoomOut, every vertex).
///
/// Errors as [`zoomout_forward`] does, and on a sample out of range or fewer samples
/// than `k_max` (they would not determine the functional map).
pub fn zoomout_forward_with_samples(
    source: &LbSpectrum,
    target: &LbSpectrum,
    source_to_target: &[u32],
    rows: Option<&[u32]>,
    opts: &ZoomOutOptions,
    samples: Option<&[u32]>,
) -> Result<Vec<u32>> {
    check_inputs(source, target, source_to_target, opts)?;
    for (what, list) in [("rows", rows), ("samples", samples)] {
        if let Some((i, &j)) = list
            .unwrap_or(&[])
            .iter()
            .enumerate()
            .find(|(_, j)| **j as usize >= source.n())
        {
            return invalid(format!(
                "{what}: entry {i} is vertex {j}, but the source has only {} vertices",
                source.n()
            ));
        }
    }
    if let Some(s) = samples
        && s.len() < opts.k_max
    {
        return invalid(format!(
            "samples: {} rows cannot determine a {k}x{k} functional map",
            s.len(),
            k = opts.k_max
        ));
    }
    Ok(refine_with(
        source,
        target,
        source_to_target.to_vec(),
        rows,
        opts,
        samples,
    )?
    .0)
}

/// Closest point to `p` on the triangle `(a, b, c)` in `R^k`, as barycentrics, and the
/// squared distance (Ericson, "Real-Time Collision Detection" 5.1.5; only dot products,
/// so any dimension works).
fn closest_on_triangle(p: &[f64], a: &[f64], b: &[f64], c: &[f64]) -> ([f64; 3], f64) {
    let dot = |x: &dyn Fn(usize) -> f64, y: &dyn Fn(usize) -> f64| -> f64 {
        (0..p.len()).map(|i| x(i) * y(i)).sum()
    };
    let ab = |i: usize| b[i] - a[i];
    let ac = |i: usize| c[i] - a[i];
    let ap = |i: usize| p[i] - a[i];
    let bp = |i: usize| p[i] - b[i];
    let cp = |i: usize| p[i] - c[i];
    let (d1, d2) = (dot(&ab, &ap), dot(&ac, &ap));
    let bary = if d1 <= 0.0 && d2 <= 0.0 {
        [1.0, 0.0, 0.0]
    } else {
        let (d3, d4) = (dot(&ab, &bp), dot(&ac, &bp));
        let (d5, d6) = (dot(&ab, &cp), dot(&ac, &cp));
        let vc = d1 * d4 - d3 * d2;
        let vb = d5 * d2 - d1 * d6;
        let va = d3 * d6 - d5 * d4;
        if d3 >= 0.0 && d4 <= d3 {
            [0.0, 1.0, 0.0]
        } else if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            let v = d1 / (d1 - d3);
            [1.0 - v, v, 0.0]
        } else if d6 >= 0.0 && d5 <= d6 {
            [0.0, 0.0, 1.0]
        } else if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            let w = d2 / (d2 - d6);
            [1.0 - w, 0.0, w]
        } else if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
            let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
            [0.0, 1.0 - w, w]
        } else {
            let denom = va + vb + vc;
            if denom.abs() <= f64::MIN_POSITIVE {
                // Degenerate embedded triangle: its nearest corner.
                let (da, db, dc) = (dot(&ap, &ap), dot(&bp, &bp), dot(&cp, &cp));
                if da <= db && da <= dc {
                    [1.0, 0.0, 0.0]
                } else if db <= dc {
                    [0.0, 1.0, 0.0]
                } else {
                    [0.0, 0.0, 1.0]
                }
            } else {
                let (v, w) = (vb / denom, vc / denom);
                [1.0 - v - w, v, w]
            }
        }
    };
    let d2: f64 = (0..p.len())
        .map(|i| {
            let x = bary[0] * a[i] + bary[1] * b[i] + bary[2] * c[i] - p[i];
            x * x
        })
        .sum();
    (bary, d2)
}

/// Surface points on `b` (face + barycentrics, the project's correspondence format) for
/// the vertex map `map: a -> b` and the functional map `C` it was computed from (e.g.
/// [`ZoomOutResult::fmap_s2t`] with `source_to_target`): for each vertex `i` of `a`, the
/// point of the faces around `map[i]` closest to its query `Φ_a[i, :k] C` in the spectral
/// embedding `Φ_b[:, :k]` (each face embeds linearly, as the triangle of its corners'
/// rows), so the result refines the vertex to a point of its one-ring. `adjoint` must
/// match the pointwise step that produced `map`.
///
/// Errors on size mismatches, out-of-range indices, and a `map[i]` that no face of `b`
/// uses.
pub fn surface_points(
    a: &LbSpectrum,
    b: &LbSpectrum,
    b_faces: &[[u32; 3]],
    c: MatRef<'_, f64>,
    map: &[u32],
    adjoint: bool,
) -> Result<Vec<SurfacePoint>> {
    check_functional_map(c, a, b)?;
    check_map(map, a.n(), b.n(), "surface_points map")?;
    crate::ops::check_indices(b.n(), b_faces)?;
    // Vertex -> incident faces (CSR).
    let mut start = vec![0usize; b.n() + 1];
    for t in b_faces {
        for &i in t {
            start[i as usize + 1] += 1;
        }
    }
    for i in 0..b.n() {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut incident = vec![0u32; start[b.n()]];
    for (fi, t) in b_faces.iter().enumerate() {
        for &i in t {
            incident[fill[i as usize]] = fi as u32;
            fill[i as usize] += 1;
        }
    }
    if let Some((i, &j)) = map
        .iter()
        .enumerate()
        .find(|(_, j)| start[**j as usize] == start[**j as usize + 1])
    {
        return invalid(format!(
            "surface_points: vertex {i} maps to vertex {j}, which no face uses"
        ));
    }
    let (q, d) = embeddings(a, b, c, adjoint, None);
    let k = c.nrows();
    let row = |m: &Mat<f64>, i: usize| -> Vec<f64> { (0..k).map(|c| m[(i, c)]).collect() };
    Ok((0..a.n())
        .into_par_iter()
        .map(|i| {
            let p = row(&q, i);
            let j = map[i] as usize;
            let mut best: (f64, SurfacePoint) = (f64::INFINITY, (0, [1.0, 0.0, 0.0]));
            for &fi in &incident[start[j]..start[j + 1]] {
                let t = b_faces[fi as usize];
                let (ra, rb, rc) = (
                    row(&d, t[0] as usize),
                    row(&d, t[1] as usize),
                    row(&d, t[2] as usize),
                );
                let (bary, dist) = closest_on_triangle(&p, &ra, &rb, &rc);
                if dist < best.0 {
                    best = (dist, (fi, bary));
                }
            }
            best.1
        })
        .collect())
}
