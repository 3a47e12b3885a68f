//! Closed-form tests of the differential operators in `ops`.
#![allow(clippy::needless_range_loop)] // matrix-index loops read like the formulas

use glam::DVec3;

use crate::common::lcg;
use stablescore_mesh::ops::{self, primitives};

/// Icosphere with vertices moved randomly by up to `amp` in each axis (irregular mesh).
fn jittered_icosphere(subdiv: u32, amp: f64, seed: u64) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    let (mut v, f) = primitives::icosphere(subdiv);
    let mut r = lcg(seed);
    for p in &mut v {
        *p += DVec3::new(r(), r(), r()) * amp;
    }
    (v, f)
}

fn signed_volume(v: &[DVec3], f: &[[u32; 3]]) -> f64 {
    f.iter()
        .map(|t| {
            let [a, b, c] = [v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]];
            a.dot(b.cross(c)) / 6.0
        })
        .sum()
}

fn dense(m: &ops::SparseMatrix) -> Vec<Vec<f64>> {
    let mut d = vec![vec![0.0; m.ncols()]; m.nrows()];
    let sym = m.symbolic();
    let (cp, ri, val) = (sym.col_ptr(), sym.row_idx(), m.val());
    for j in 0..m.ncols() {
        for p in cp[j]..cp[j + 1] {
            d[ri[p]][j] += val[p];
        }
    }
    d
}

#[test]
fn icosphere_counts_orientation_and_radius() {
    for s in 0..4 {
        let (v, f) = primitives::icosphere(s);
        let p4 = 4usize.pow(s);
        assert_eq!(v.len(), 10 * p4 + 2);
        assert_eq!(f.len(), 20 * p4);
        assert_eq!(ops::edges(&f).len(), 30 * p4);
        assert!(v.iter().all(|p| (p.length() - 1.0).abs() < 1e-12));
        // Outward ccw: every face normal points away from the centre.
        let n = ops::face_normals(&v, &f);
        for (t, ni) in f.iter().zip(&n) {
            let c = (v[t[0] as usize] + v[t[1] as usize] + v[t[2] as usize]) / 3.0;
            assert!(ni.dot(c) > 0.0);
        }
        let vol = signed_volume(&v, &f);
        assert!(vol > 0.0 && vol < 4.0 / 3.0 * std::f64::consts::PI);
    }
    // Area converges to 4π from below.
    let (v, f) = primitives::icosphere(4);
    let a: f64 = ops::face_areas(&v, &f).iter().sum();
    let four_pi = 4.0 * std::f64::consts::PI;
    assert!(a < four_pi && (four_pi - a) / four_pi < 0.005, "area {a}");
}

#[test]
fn grid_areas_normals_mass_and_edges() {
    let (nx, ny, dx, dy) = (6, 4, 0.5, 0.3);
    let (v, f) = primitives::grid(nx, ny, dx, dy);
    assert_eq!(v.len(), nx * ny);
    assert_eq!(f.len(), 2 * (nx - 1) * (ny - 1));
    assert!(
        ops::face_areas(&v, &f)
            .iter()
            .all(|a| (a - dx * dy / 2.0).abs() < 1e-15)
    );
    assert!(
        ops::face_normals(&v, &f)
            .iter()
            .all(|n| (*n - DVec3::Z).length() < 1e-15)
    );
    assert!(
        ops::vertex_normals(&v, &f)
            .iter()
            .all(|n| (*n - DVec3::Z).length() < 1e-15)
    );
    assert_eq!(
        ops::edges(&f).len(),
        (nx - 1) * ny + nx * (ny - 1) + (nx - 1) * (ny - 1)
    );
    let m = ops::mass_matrix(&v, &f);
    let total = (nx - 1) as f64 * dx * (ny - 1) as f64 * dy;
    assert!((m.iter().sum::<f64>() - total).abs() < 1e-12);
    // Interior vertex: 6 incident faces of area dx dy / 2, a third each.
    assert!((m[nx + 1] - dx * dy).abs() < 1e-15);
    // Corner (0,0) has 2 incident faces, corner (nx-1, 0) has 1.
    assert!((m[0] - dx * dy / 3.0).abs() < 1e-15);
    assert!((m[nx - 1] - dx * dy / 6.0).abs() < 1e-15);
}

#[test]
fn mass_matrix_sums_to_area_on_irregular_mesh() {
    let (v, f) = jittered_icosphere(2, 0.05, 3);
    let m = ops::mass_matrix(&v, &f);
    let a: f64 = ops::face_areas(&v, &f).iter().sum();
    assert!((m.iter().sum::<f64>() - a).abs() < 1e-12);
    assert!(m.iter().all(|&x| x > 0.0));
}

#[test]
fn vertex_normals_of_sphere_are_radial() {
    let (v, f) = primitives::icosphere(3);
    for (p, n) in v.iter().zip(ops::vertex_normals(&v, &f)) {
        assert!((n.length() - 1.0).abs() < 1e-12);
        assert!(n.dot(*p) > 0.999);
    }
}

#[test]
fn cotangents_closed_form() {
    // Equilateral: cot 60° = 1/√3; 3-4-5 right triangle: cot 90° = 0, cot at the legs.
    let h = 3f64.sqrt() / 2.0;
    let v = vec![
        DVec3::ZERO,
        DVec3::X,
        DVec3::new(0.5, h, 0.0),
        DVec3::new(4.0, 0.0, 0.0),
        DVec3::new(0.0, 3.0, 0.0),
    ];
    let c = ops::cotangents(&v, &[[0, 1, 2], [0, 3, 4]]);
    for x in c[0] {
        assert!((x - 1.0 / 3f64.sqrt()).abs() < 1e-14);
    }
    assert!(c[1][0].abs() < 1e-15);
    assert!((c[1][1] - 4.0 / 3.0).abs() < 1e-14); // angle at (4,0): adjacent 4, opposite 3
    assert!((c[1][2] - 3.0 / 4.0).abs() < 1e-14);
    // Degenerate face: zero cotangents.
    assert_eq!(
        ops::cotangents(&[DVec3::ZERO, DVec3::X, DVec3::X * 2.0], &[[0, 1, 2]])[0],
        [0.0; 3]
    );
}

#[test]
fn cotan_laplacian_on_grid_is_five_point_stencil() {
    let (nx, ny, dx, dy) = (7, 6, 0.5, 0.3);
    let (v, f) = primitives::grid(nx, ny, dx, dy);
    let l = dense(&ops::cotan_laplacian(&v, &f));
    let n = v.len();
    // Symmetric, rows sum to zero.
    for i in 0..n {
        for j in 0..n {
            assert!((l[i][j] - l[j][i]).abs() < 1e-14);
        }
        assert!(l[i].iter().sum::<f64>().abs() < 1e-12);
    }
    // Interior rows: 2 (dy/dx + dx/dy) on the diagonal, -dy/dx for x neighbours,
    // -dx/dy for y neighbours, zero elsewhere (the diagonals face right angles).
    let (wx, wy) = (dy / dx, dx / dy);
    for j in 1..ny - 1 {
        for i in 1..nx - 1 {
            let r = j * nx + i;
            for c in 0..n {
                let expect = if c == r {
                    2.0 * (wx + wy)
                } else if c == r - 1 || c == r + 1 {
                    -wx
                } else if c == r - nx || c == r + nx {
                    -wy
                } else {
                    0.0
                };
                assert!(
                    (l[r][c] - expect).abs() < 1e-12,
                    "L[{r}][{c}] = {}",
                    l[r][c]
                );
            }
        }
    }
    // Linear functions are harmonic at interior vertices; the Dirichlet energy of
    // u = a·x is |a_xy|^2 * area.
    let lsp = ops::cotan_laplacian(&v, &f);
    let a = DVec3::new(0.7, -1.3, 5.0);
    let u: Vec<f64> = v.iter().map(|p| a.dot(*p) + 2.0).collect();
    let lu = ops::spmv(&lsp, &u);
    for j in 1..ny - 1 {
        for i in 1..nx - 1 {
            assert!(lu[j * nx + i].abs() < 1e-12);
        }
    }
    let energy: f64 = u.iter().zip(&lu).map(|(x, y)| x * y).sum();
    let area = (nx - 1) as f64 * dx * (ny - 1) as f64 * dy;
    assert!((energy - (0.7f64.powi(2) + 1.3f64.powi(2)) * area).abs() < 1e-10);
    let ones = vec![1.0; n];
    assert!(ops::spmv(&lsp, &ones).iter().all(|x| x.abs() < 1e-12));
}

#[test]
fn gradient_of_linear_function_is_its_tangential_part() {
    let a = DVec3::new(0.3, -2.0, 1.5);
    // Flat grid: gradient is (ax, ay, 0) on every face.
    let (v, f) = primitives::grid(5, 4, 0.7, 0.4);
    let g = ops::grad_operator(&v, &f);
    assert_eq!((g.nrows(), g.ncols()), (3 * f.len(), v.len()));
    let u: Vec<f64> = v.iter().map(|p| a.dot(*p) - 4.0).collect();
    let gu = ops::spmv(&g, &u);
    for i in 0..f.len() {
        assert!(
            (DVec3::from_slice(&gu[3 * i..3 * i + 3]) - DVec3::new(a.x, a.y, 0.0)).length() < 1e-12
        );
    }
    // Curved irregular mesh: gradient is a - (a·n) n per face; constants map to zero.
    let (v, f) = jittered_icosphere(2, 0.05, 11);
    let g = ops::grad_operator(&v, &f);
    let n = ops::face_normals(&v, &f);
    let u: Vec<f64> = v.iter().map(|p| a.dot(*p) + 1.0).collect();
    let gu = ops::spmv(&g, &u);
    let g1 = ops::spmv(&g, &vec![1.0; v.len()]);
    for i in 0..f.len() {
        let expect = a - n[i] * a.dot(n[i]);
        assert!((DVec3::from_slice(&gu[3 * i..3 * i + 3]) - expect).length() < 1e-11);
        assert!(DVec3::from_slice(&g1[3 * i..3 * i + 3]).length() < 1e-11);
    }
    // G applied to the coordinate columns gives the tangent projector I - n n^T.
    let cols: Vec<Vec<f64>> = (0..3)
        .map(|d| ops::spmv(&g, &v.iter().map(|p| p[d]).collect::<Vec<_>>()))
        .collect();
    for i in 0..f.len() {
        for r in 0..3 {
            for (c, col) in cols.iter().enumerate() {
                // (G x_c)[3i + r] = ∂x_c/∂r = (I - n n^T)[r][c].
                let expect = if r == c { 1.0 } else { 0.0 } - n[i][r] * n[i][c];
                assert!((col[3 * i + r] - expect).abs() < 1e-11);
            }
        }
    }
}

#[test]
fn gt_m_g_equals_cotan_laplacian_on_irregular_mesh() {
    let (v, f) = jittered_icosphere(2, 0.08, 5);
    let g = dense(&ops::grad_operator(&v, &f));
    let m = ops::face_mass_diag(&v, &f);
    assert_eq!(m.len(), 3 * f.len());
    let areas = ops::face_areas(&v, &f);
    for i in 0..f.len() {
        assert!(m[3 * i..3 * i + 3].iter().all(|&x| x == areas[i]));
    }
    let l = dense(&ops::cotan_laplacian(&v, &f));
    let n = v.len();
    let mut k = vec![vec![0.0; n]; n];
    for (r, row) in g.iter().enumerate() {
        let nz: Vec<(usize, f64)> = row
            .iter()
            .copied()
            .enumerate()
            .filter(|x| x.1 != 0.0)
            .collect();
        for &(i, gi) in &nz {
            for &(j, gj) in &nz {
                k[i][j] += m[r] * gi * gj;
            }
        }
    }
    let mut max_err: f64 = 0.0;
    for i in 0..n {
        for j in 0..n {
            max_err = max_err.max((k[i][j] - l[i][j]).abs());
        }
    }
    assert!(max_err < 1e-10, "max |G^T M G - L| = {max_err}");
    // L is positive semi-definite: u^T L u = |G u|_M^2 >= 0 for a random u.
    let mut r = lcg(9);
    let u: Vec<f64> = (0..n).map(|_| r()).collect();
    let lu: Vec<f64> = l
        .iter()
        .map(|row| row.iter().zip(&u).map(|(a, b)| a * b).sum())
        .collect();
    assert!(u.iter().zip(&lu).map(|(a, b)| a * b).sum::<f64>() > 0.0);
}

#[test]
fn degenerate_faces_contribute_nothing() {
    let v = vec![DVec3::ZERO, DVec3::X, DVec3::X * 2.0];
    let f = vec![[0, 1, 2]];
    assert_eq!(ops::face_areas(&v, &f), vec![0.0]);
    assert_eq!(ops::face_normals(&v, &f), vec![DVec3::ZERO]);
    assert_eq!(ops::local_basis(&v, &f), vec![[DVec3::ZERO; 2]]);
    let g = ops::grad_operator(&v, &f);
    assert!(ops::spmv(&g, &[1.0, 2.0, 3.0]).iter().all(|&x| x == 0.0));
    let l = ops::cotan_laplacian(&v, &f);
    assert!(ops::spmv(&l, &[1.0, 2.0, 3.0]).iter().all(|&x| x == 0.0));
}

#[test]
fn local_basis_is_orthonormal_and_tangent() {
    let (v, f) = jittered_icosphere(2, 0.05, 21);
    let n = ops::face_normals(&v, &f);
    for ((t, [b1, b2]), ni) in f.iter().zip(ops::local_basis(&v, &f)).zip(&n) {
        assert!((b1.length() - 1.0).abs() < 1e-12 && (b2.length() - 1.0).abs() < 1e-12);
        assert!(b1.dot(b2).abs() < 1e-12);
        assert!(b1.dot(*ni).abs() < 1e-12 && b2.dot(*ni).abs() < 1e-12);
        assert!((b1.cross(b2) - *ni).length() < 1e-12);
        let e = (v[t[1] as usize] - v[t[0] as usize]).normalize();
        assert!((b1 - e).length() < 1e-12);
    }
}

#[test]
fn adjacency_is_symmetric_with_icosphere_valences() {
    let (v, f) = primitives::icosphere(2);
    let adj = ops::vertex_adjacency(v.len(), &f);
    for (i, nb) in adj.iter().enumerate() {
        // The 12 original icosahedron vertices have valence 5, all others 6.
        assert_eq!(nb.len(), if i < 12 { 5 } else { 6 });
        assert!(nb.windows(2).all(|w| w[0] < w[1]));
        for &j in nb {
            assert!(adj[j as usize].contains(&(i as u32)));
        }
    }
    let e = ops::edges(&[[0, 1, 2], [2, 1, 3]]);
    assert_eq!(e, vec![[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]);
}

#[test]
fn cylinder_volume_and_lateral_area_closed_form() {
    let (r, h, seg, rings) = (0.8, 2.5, 24, 5);
    let (v, f) = primitives::cylinder(r, h, seg, rings, true);
    assert_eq!(v.len(), (rings + 1) * seg + 2);
    assert_eq!(f.len(), 2 * seg * rings + 2 * seg);
    // Closed prism over a regular n-gon: V = (n/2) r^2 sin(2π/n) h.
    let n = seg as f64;
    let expect = 0.5 * n * r * r * (std::f64::consts::TAU / n).sin() * h;
    assert!((signed_volume(&v, &f) - expect).abs() < 1e-12);
    let (v, f) = primitives::cylinder(r, h, seg, rings, false);
    assert_eq!(f.len(), 2 * seg * rings);
    let side = n * 2.0 * r * (std::f64::consts::PI / n).sin() * h;
    assert!((ops::face_areas(&v, &f).iter().sum::<f64>() - side).abs() < 1e-12);
}

#[test]
fn check_indices_names_the_bad_face() {
    assert!(ops::check_indices(3, &[[0, 1, 2]]).is_ok());
    let e = ops::check_indices(3, &[[0, 1, 2], [0, 3, 1]]).unwrap_err();
    assert_eq!(
        e.kind,
        stablescore_mesh::MeshErrorKind::IndexOutOfRange {
            face: 1,
            index: 3,
            n: 3
        }
    );
}

#[test]
fn mean_curvature_of_a_sphere_is_one_over_its_radius() {
    // On the sphere's own vertices (jitter would add bumps: curvature is a second
    // derivative).
    let (v, f) = primitives::icosphere(4);
    let r = 2.5;
    let v: Vec<DVec3> = v.into_iter().map(|p| p * r).collect();
    let out: Vec<DVec3> = v.iter().map(|p| p.normalize()).collect();
    let h = ops::mean_curvature(&v, &f, &out);
    let mean = h.iter().sum::<f64>() / h.len() as f64;
    assert!((mean - 1.0 / r).abs() < 0.01 / r, "mean {mean}");
    let worst = h.iter().map(|&x| (x * r - 1.0).abs()).fold(0.0, f64::max);
    // Pointwise, the barycentric mass is not the vertex's Voronoi area where triangles
    // differ in shape (the icosphere's are irregular near its twelve valence-5 vertices).
    assert!(worst < 0.2, "a vertex is {worst} of 1/r off");
    // Inward normals flip the sign.
    let inward: Vec<DVec3> = out.iter().map(|n| -*n).collect();
    let hi = ops::mean_curvature(&v, &f, &inward);
    assert!(h.iter().zip(&hi).all(|(a, b)| (a + b).abs() < 1e-12));
    // A flat grid bends nowhere.
    let (gv, gf) = primitives::grid(6, 5, 0.3, 0.2);
    let up = vec![DVec3::Z; gv.len()];
    assert!(
        ops::mean_curvature(&gv, &gf, &up)
            .iter()
            .all(|x| x.abs() < 1e-12)
    );
}

#[test]
fn ring_average_keeps_constants_and_spreads_a_spike() {
    let (v, f) = primitives::icosphere(2);
    let adj = ops::vertex_adjacency(v.len(), &f);
    let c = ops::ring_average(&vec![3.0; v.len()], &adj, 5);
    assert!(c.iter().all(|x| (x - 3.0).abs() < 1e-12));
    let mut spike = vec![0.0; v.len()];
    spike[0] = 1.0;
    let one = ops::ring_average(&spike, &adj, 1);
    // One round: the vertex keeps 1/(1+deg), each neighbour gets 1/(1+its deg).
    assert!((one[0] - 1.0 / (1 + adj[0].len()) as f64).abs() < 1e-12);
    for &j in &adj[0] {
        let j = j as usize;
        assert!((one[j] - 1.0 / (1 + adj[j].len()) as f64).abs() < 1e-12);
    }
    let far = (0..v.len())
        .find(|&i| i != 0 && !adj[0].contains(&(i as u32)))
        .unwrap();
    assert_eq!(one[far], 0.0);
    // More rounds flatten it.
    let many = ops::ring_average(&spike, &adj, 50);
    let max = many.iter().cloned().fold(0.0, f64::max);
    assert!(max < 0.1 * one[0], "{max}");
}
