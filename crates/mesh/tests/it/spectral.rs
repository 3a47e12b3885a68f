//! Laplace-Beltrami spectrum: dense reference, closed forms, M-orthonormality, residuals,
//! several components, degenerate faces, bad input.

use faer::{Mat, Side};
use glam::DVec3;
use stablescore_mesh::MeshErrorKind;
use stablescore_mesh::ops::{self, primitives};
use stablescore_mesh::spectral::{LbOptions, LbSpectrum, lb_eigen};

/// Dense generalised eigenvalues of `L x = λ M x` via `M^{-1/2} L M^{-1/2}`.
fn dense_eigenvalues(v: &[DVec3], f: &[[u32; 3]]) -> Vec<f64> {
    let l = ops::cotan_laplacian(v, f).to_dense();
    let m = ops::mass_matrix(v, f);
    let n = m.len();
    let s: Vec<f64> = m.iter().map(|x| 1.0 / x.sqrt()).collect();
    let a = Mat::<f64>::from_fn(n, n, |i, j| s[i] * l[(i, j)] * s[j]);
    a.self_adjoint_eigenvalues(Side::Lower).unwrap()
}

/// `max |X^T M X - I|`.
fn m_orthonormality_error(sp: &LbSpectrum) -> f64 {
    let x = &sp.eigenvectors;
    let mut worst = 0.0f64;
    for a in 0..sp.k() {
        for b in 0..=a {
            let d: f64 = (0..sp.n())
                .map(|i| x[(i, a)] * sp.mass[i] * x[(i, b)])
                .sum();
            let target = if a == b { 1.0 } else { 0.0 };
            worst = worst.max((d - target).abs());
        }
    }
    worst
}

/// `max_i ||L x_i - λ_i M x_i||_{M^-1} / (λ_i + 1)`, recomputed here independently.
fn residual(v: &[DVec3], f: &[[u32; 3]], sp: &LbSpectrum) -> f64 {
    let l = ops::cotan_laplacian(v, f);
    let mut worst = 0.0f64;
    for j in 0..sp.k() {
        let x: Vec<f64> = (0..sp.n()).map(|i| sp.eigenvectors[(i, j)]).collect();
        let lx = ops::spmv(&l, &x);
        let r2: f64 = (0..sp.n())
            .map(|i| {
                let r = lx[i] - sp.eigenvalues[j] * sp.mass[i] * x[i];
                r * r / sp.mass[i]
            })
            .sum();
        worst = worst.max(r2.sqrt() / (sp.eigenvalues[j].abs() + 1.0));
    }
    worst
}

fn check_against_dense(v: &[DVec3], f: &[[u32; 3]], k: usize) {
    let sp = lb_eigen(v, f, k, &LbOptions::default()).unwrap();
    let dense = dense_eigenvalues(v, f);
    assert_eq!(sp.k(), k);
    for (i, (a, b)) in sp.eigenvalues.iter().zip(&dense).enumerate() {
        assert!(
            (a - b).abs() <= 1e-8 * (1.0 + b.abs()),
            "eigenvalue {i}: lanczos {a} vs dense {b}"
        );
    }
    let orth = m_orthonormality_error(&sp);
    assert!(orth < 1e-8, "X^T M X - I = {orth:e}");
    let res = residual(v, f, &sp);
    assert!(res < 1e-6, "residual {res:e}");
}

#[test]
fn matches_dense_on_small_grid_and_sphere() {
    // Irregular-ish grid (non-uniform spacing in y) with 18 x 17 = 306 vertices.
    let (mut v, f) = primitives::grid(18, 17, 0.1, 0.07);
    for p in &mut v {
        p.z = 0.05 * (3.0 * p.x).sin() * (2.0 * p.y).cos();
    }
    check_against_dense(&v, &f, 40);
    // Icosphere, 642 vertices: exact multiplicities (icosahedral symmetry).
    let (v, f) = primitives::icosphere(3);
    check_against_dense(&v, &f, 60);
}

#[test]
fn unit_sphere_eigenvalues_are_l_l_plus_one() {
    let (v, f) = primitives::icosphere(4); // 2562 vertices
    let sp = lb_eigen(&v, &f, 16, &LbOptions::default()).unwrap();
    let mut i = 0;
    for l in 0..=3usize {
        let exact = (l * (l + 1)) as f64;
        for _ in 0..2 * l + 1 {
            let lam = sp.eigenvalues[i];
            assert!(
                (lam - exact).abs() <= 0.01 * exact + 1e-9,
                "eigenvalue {i}: {lam} vs l(l+1) = {exact}"
            );
            i += 1;
        }
    }
    assert_eq!(sp.n_components, 1);
    assert_eq!(sp.eigenvalues[0], 0.0);
    // The constant eigenvector is 1 / sqrt(area).
    let area: f64 = sp.mass.iter().sum();
    assert!((sp.eigenvectors[(7, 0)] - 1.0 / area.sqrt()).abs() < 1e-12);
    assert!(m_orthonormality_error(&sp) < 1e-8);
    assert!(residual(&v, &f, &sp) < 1e-6);
}

#[test]
fn flat_rectangle_neumann_eigenvalues() {
    let (a, b) = (2.0, 1.0);
    let (nx, ny) = (61, 31);
    let (v, f) = primitives::grid(nx, ny, a / (nx - 1) as f64, b / (ny - 1) as f64);
    let k = 10;
    let sp = lb_eigen(&v, &f, k, &LbOptions::default()).unwrap();
    let pi = std::f64::consts::PI;
    let mut exact: Vec<f64> = (0..8)
        .flat_map(|p| {
            (0..8).map(move |q| (pi * p as f64 / a).powi(2) + (pi * q as f64 / b).powi(2))
        })
        .collect();
    exact.sort_by(f64::total_cmp);
    for (i, (&lam, &ex)) in sp.eigenvalues.iter().zip(&exact).enumerate().skip(1) {
        assert!(
            (lam - ex).abs() <= 0.01 * ex,
            "eigenvalue {i}: {lam} vs {ex}"
        );
    }
    assert!(sp.eigenvalues[0].abs() < 1e-12);
    assert!(m_orthonormality_error(&sp) < 1e-8);
}

#[test]
fn several_components_give_several_zero_eigenvalues() {
    // Three disjoint spheres of radii 1, 1 and 2 (the first two identical: repeated
    // non-zero eigenvalues across components too).
    let (v0, f0) = primitives::icosphere(3);
    let mut v = Vec::new();
    let mut f = Vec::new();
    for (shift, r) in [(0.0, 1.0), (5.0, 1.0), (10.0, 2.0)] {
        let base = v.len() as u32;
        v.extend(v0.iter().map(|p| *p * r + DVec3::new(shift, 0.0, 0.0)));
        f.extend(f0.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }
    let sp = lb_eigen(&v, &f, 12, &LbOptions::default()).unwrap();
    assert_eq!(sp.n_components, 3);
    assert_eq!(&sp.eigenvalues[..3], &[0.0, 0.0, 0.0]);
    // Next: the big sphere's l = 1 triple (2 / 4 = 0.5), then 6 / 4 = 1.5 (x5), then the
    // small spheres' l = 1 (2, x6).
    for i in 3..6 {
        assert!(
            (sp.eigenvalues[i] - 0.5).abs() < 0.01,
            "{:?}",
            sp.eigenvalues
        );
    }
    for i in 6..11 {
        assert!(
            (sp.eigenvalues[i] - 1.5).abs() < 0.03,
            "{:?}",
            sp.eigenvalues
        );
    }
    assert!(
        (sp.eigenvalues[11] - 2.0).abs() < 0.03,
        "{:?}",
        sp.eigenvalues
    );
    assert!(m_orthonormality_error(&sp) < 1e-8);
    assert!(residual(&v, &f, &sp) < 1e-6);
    // Fewer eigenpairs than components: just null vectors.
    let sp2 = lb_eigen(&v, &f, 2, &LbOptions::default()).unwrap();
    assert_eq!(sp2.eigenvalues, vec![0.0, 0.0]);
    assert!(m_orthonormality_error(&sp2) < 1e-12);
}

#[test]
fn degenerate_faces_and_unreferenced_vertices_give_finite_results() {
    let (mut v, mut f) = primitives::icosphere(2);
    let n0 = v.len() as u32;
    // A zero-area face (three collinear new points), a face repeating a vertex, and an
    // unreferenced vertex.
    v.push(DVec3::new(3.0, 0.0, 0.0));
    v.push(DVec3::new(3.5, 0.0, 0.0));
    v.push(DVec3::new(4.0, 0.0, 0.0));
    v.push(DVec3::new(9.0, 9.0, 9.0));
    f.push([n0, n0 + 1, n0 + 2]);
    f.push([0, 0, 1]);
    let sp = lb_eigen(&v, &f, 10, &LbOptions::default()).unwrap();
    assert!(sp.eigenvalues.iter().all(|x| x.is_finite()));
    assert!((0..sp.n()).all(|i| (0..sp.k()).all(|j| sp.eigenvectors[(i, j)].is_finite())));
    // Sphere + 4 isolated vertices (no non-degenerate face): 5 components.
    assert_eq!(sp.n_components, 5);
    assert!(sp.eigenvalues[..5].iter().all(|&x| x == 0.0));
    assert!(
        (sp.eigenvalues[5] - 2.0).abs() < 0.05,
        "{:?}",
        sp.eigenvalues
    );
    assert!(m_orthonormality_error(&sp) < 1e-8);
}

#[test]
fn bad_input_is_an_error() {
    let (v, f) = primitives::icosphere(1);
    let opts = LbOptions::default();
    let e = lb_eigen(&v, &f, v.len() + 1, &opts).unwrap_err();
    assert!(matches!(e.kind, MeshErrorKind::Invalid(_)), "{e}");
    let bad = vec![[0, 1, v.len() as u32]];
    let e = lb_eigen(&v, &bad, 3, &opts).unwrap_err();
    assert!(
        matches!(e.kind, MeshErrorKind::IndexOutOfRange { .. }),
        "{e}"
    );
    let mut vn = v.clone();
    vn[3].y = f64::NAN;
    let e = lb_eigen(&vn, &f, 3, &opts).unwrap_err();
    assert!(matches!(e.kind, MeshErrorKind::NonFinite(3)), "{e}");
    let flat = vec![DVec3::ZERO; 3];
    let e = lb_eigen(&flat, &[[0, 1, 2]], 1, &opts).unwrap_err();
    assert!(matches!(e.kind, MeshErrorKind::ZeroArea), "{e}");
    // A restart budget of zero with an impossible tolerance fails cleanly.
    let (v, f) = primitives::icosphere(3);
    let strict = LbOptions {
        tol: 1e-30,
        max_restarts: 0,
        ..Default::default()
    };
    let e = lb_eigen(&v, &f, 20, &strict).unwrap_err();
    assert!(matches!(e.kind, MeshErrorKind::NotConverged(_)), "{e}");
    // k = 0 is fine and empty.
    let sp = lb_eigen(&v, &f, 0, &opts).unwrap();
    assert_eq!(sp.k(), 0);
}
