//! ZoomOut: a noisy map on a near-isometric pair (a bent trapezoid with shuffled
//! vertices) gets much better in both directions; the identity stays the identity; bad
//! input is an error.

use faer::Mat;
use glam::DVec3;
use stablescore_mesh::MeshErrorKind;
use stablescore_mesh::ops::primitives;
use stablescore_mesh::sample::{self, SplitMix64};
use stablescore_mesh::spectral::{LbOptions, LbSpectrum, lb_eigen};
use stablescore_mesh::zoomout::{
    ZoomOutOptions, fast_samples, functional_map, nearest_rows, pointwise_map, surface_points,
    zoomout, zoomout_forward, zoomout_forward_with_samples,
};

type Tri = (Vec<DVec3>, Vec<[u32; 3]>);

/// A flat trapezoid (no reflection symmetry): the 1.7 x 1 grid with heights growing
/// from 0.7 to 1.2 along x.
fn trapezoid(nx: usize, ny: usize) -> Tri {
    let (v, f) = primitives::grid(nx, ny, 1.7 / (nx - 1) as f64, 1.0 / (ny - 1) as f64);
    let v = v
        .into_iter()
        .map(|p| DVec3::new(p.x, p.y * (0.7 + 0.5 * p.x / 1.7), 0.0))
        .collect();
    (v, f)
}

/// Bends the plane z = 0 around a cylinder of radius `r` (an isometry of the plane).
fn bend(v: &[DVec3], r: f64) -> Vec<DVec3> {
    v.iter()
        .map(|p| DVec3::new(r * (p.x / r).sin(), p.y, r * (1.0 - (p.x / r).cos())))
        .collect()
}

/// Fisher-Yates: `perm[i]` is the new index of vertex `i`.
fn shuffle(n: usize, seed: u64) -> Vec<u32> {
    let mut perm: Vec<u32> = (0..n as u32).collect();
    let mut rng = SplitMix64::new(seed);
    for i in (1..n).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        perm.swap(i, j);
    }
    perm
}

/// `(source, target)`, target = source bent and with vertices shuffled; ground truth
/// `perm` (source vertex i is target vertex perm[i]).
fn pair() -> (Tri, Tri, Vec<u32>) {
    let (vs, fs) = trapezoid(50, 30);
    let perm = shuffle(vs.len(), 7);
    let bent = bend(&vs, 0.8);
    let mut vt = vec![DVec3::ZERO; vs.len()];
    for (i, p) in bent.into_iter().enumerate() {
        vt[perm[i] as usize] = p;
    }
    let ft = fs
        .iter()
        .map(|t| {
            [
                perm[t[0] as usize],
                perm[t[1] as usize],
                perm[t[2] as usize],
            ]
        })
        .collect();
    ((vs, fs), (vt, ft), perm)
}

/// `truth` with a fraction of the entries replaced by a random vertex of `v` within
/// `radius` of the true image.
fn noisy(truth: &[u32], v: &[DVec3], frac: f64, radius: f64, seed: u64) -> Vec<u32> {
    let mut rng = SplitMix64::new(seed);
    truth
        .iter()
        .map(|&j| {
            if rng.next_f64() >= frac {
                return j;
            }
            let c = v[j as usize];
            let near: Vec<u32> = (0..v.len() as u32)
                .filter(|&k| k != j && v[k as usize].distance(c) <= radius)
                .collect();
            near[(rng.next_u64() % near.len() as u64) as usize]
        })
        .collect()
}

/// Mean Euclidean distance on the codomain between mapped and true vertices.
fn mean_error(map: &[u32], truth: &[u32], v: &[DVec3]) -> f64 {
    map.iter()
        .zip(truth)
        .map(|(&a, &b)| v[a as usize].distance(v[b as usize]))
        .sum::<f64>()
        / map.len() as f64
}

fn spectrum(t: &Tri, k: usize) -> LbSpectrum {
    lb_eigen(&t.0, &t.1, k, &LbOptions::default()).unwrap()
}

fn opts() -> ZoomOutOptions {
    ZoomOutOptions {
        k0: 15,
        k_max: 50,
        step: 5,
        adjoint: false,
        n_samples: None,
    }
}

#[test]
fn the_forward_form_gives_zoomout_s_map_at_the_rows_asked_for() {
    // One direction at a subset of the vertices: the same targets as the two-way
    // ZoomOut's forward map there, exact and sub-sampled; a row out of range is an error.
    let (src, tgt, perm) = pair();
    let (ss, st) = (spectrum(&src, 50), spectrum(&tgt, 50));
    let init = noisy(&perm, &tgt.0, 0.3, 0.12, 11);
    let rows: Vec<u32> = (0..perm.len() as u32).step_by(7).rev().collect();
    for (adjoint, n_samples) in [(false, None), (true, None), (true, Some(300))] {
        let o = ZoomOutOptions {
            adjoint,
            n_samples,
            ..opts()
        };
        let both = zoomout(&ss, &st, &init, None, &o).unwrap();
        let at = zoomout_forward(&ss, &st, &init, Some(&rows), &o).unwrap();
        let want: Vec<u32> = rows
            .iter()
            .map(|&i| both.source_to_target[i as usize])
            .collect();
        assert_eq!(at, want, "adjoint {adjoint}, samples {n_samples:?}");
        let all = zoomout_forward(&ss, &st, &init, None, &o).unwrap();
        assert_eq!(all, both.source_to_target);
    }
    let bad = [0u32, perm.len() as u32];
    let err = zoomout_forward(&ss, &st, &init, Some(&bad), &opts()).unwrap_err();
    assert!(err.to_string().contains("rows: entry 1"), "{err}");
}

#[test]
fn samples_computed_once_give_the_same_maps() {
    // The proposals compute the fast samples once per spectrum and start: the maps from
    // them are zoomout_forward's; no samples is exact ZoomOut; bad samples are errors.
    let (src, tgt, perm) = pair();
    let (ss, st) = (spectrum(&src, 50), spectrum(&tgt, 50));
    let rows: Vec<u32> = (0..perm.len() as u32).step_by(5).collect();
    let o = ZoomOutOptions {
        adjoint: true,
        n_samples: Some(300),
        ..opts()
    };
    let samples = fast_samples(&ss, &o).expect("300 samples of a larger mesh");
    assert_eq!(samples.len(), 300);
    assert!(
        fast_samples(&ss, &opts()).is_none(),
        "exact ZoomOut has no samples"
    );
    for seed in [11, 12] {
        let init = noisy(&perm, &tgt.0, 0.3, 0.12, seed);
        let want = zoomout_forward(&ss, &st, &init, Some(&rows), &o).unwrap();
        let got =
            zoomout_forward_with_samples(&ss, &st, &init, Some(&rows), &o, Some(&samples)).unwrap();
        assert_eq!(got, want, "seed {seed}");
        let exact = zoomout_forward(&ss, &st, &init, Some(&rows), &opts()).unwrap();
        let none = zoomout_forward_with_samples(&ss, &st, &init, Some(&rows), &opts(), None);
        assert_eq!(none.unwrap(), exact, "seed {seed}");
    }
    let init = noisy(&perm, &tgt.0, 0.3, 0.12, 11);
    let out_of_range = [0u32, perm.len() as u32];
    let err = zoomout_forward_with_samples(&ss, &st, &init, None, &o, Some(&out_of_range));
    assert!(err.unwrap_err().to_string().contains("samples: entry 1"));
    let too_few: Vec<u32> = (0..10).collect();
    let err = zoomout_forward_with_samples(&ss, &st, &init, None, &o, Some(&too_few));
    assert!(err.unwrap_err().to_string().contains("10 rows"));
}

#[test]
fn refines_a_noisy_map_on_a_near_isometric_pair_both_ways() {
    let (src, tgt, perm) = pair();
    let (ss, st) = (spectrum(&src, 50), spectrum(&tgt, 50));
    let mut back = vec![0u32; perm.len()];
    for (i, &j) in perm.iter().enumerate() {
        back[j as usize] = i as u32;
    }
    let init = noisy(&perm, &tgt.0, 0.3, 0.12, 11);
    let e0 = mean_error(&init, &perm, &tgt.0);
    assert!(e0 > 0.01, "the initial map should be noisy: {e0}");
    // Exact ZoomOut, its adjoint form, and the sub-sampled variant (300 of 1500).
    for (adjoint, n_samples) in [(false, None), (true, None), (false, Some(300))] {
        let o = ZoomOutOptions {
            adjoint,
            n_samples,
            ..opts()
        };
        let r = zoomout(&ss, &st, &init, None, &o).unwrap();
        let e_fwd = mean_error(&r.source_to_target, &perm, &tgt.0);
        let e_back = mean_error(&r.target_to_source, &back, &src.0);
        assert!(
            e_fwd < e0 / 10.0,
            "adjoint {adjoint}, samples {n_samples:?}: forward error {e_fwd} vs initial {e0}"
        );
        assert!(
            e_back < e0 / 10.0,
            "adjoint {adjoint}, samples {n_samples:?}: back error {e_back} vs initial {e0}"
        );
        assert_eq!(r.fmap_s2t.nrows(), 50);
        // Surface points: valid barycentrics on faces, close to the true images.
        let sp = surface_points(
            &ss,
            &st,
            &tgt.1,
            r.fmap_s2t.as_ref(),
            &r.source_to_target,
            adjoint,
        )
        .unwrap();
        for (fi, b) in &sp {
            assert!((*fi as usize) < tgt.1.len());
            assert!(
                b.iter().all(|&x| (-1e-12..=1.0 + 1e-12).contains(&x)),
                "{b:?}"
            );
            assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        }
        let pts = sample::eval_points(&tgt.0, &tgt.1, &sp);
        let e_pts = pts
            .iter()
            .zip(&perm)
            .map(|(p, &j)| p.distance(tgt.0[j as usize]))
            .sum::<f64>()
            / pts.len() as f64;
        assert!(
            e_pts < e0 / 10.0,
            "adjoint {adjoint}, samples {n_samples:?}: surface points error {e_pts}"
        );
    }
    // A given back map is used (here: the noisy truth), and refined as well.
    let init_back = noisy(&back, &src.0, 0.3, 0.12, 12);
    let eb0 = mean_error(&init_back, &back, &src.0);
    let r = zoomout(&ss, &st, &init, Some(&init_back), &opts()).unwrap();
    assert!(mean_error(&r.target_to_source, &back, &src.0) < eb0 / 10.0);
}

#[test]
fn identity_map_stays_identity() {
    let (src, _, _) = pair();
    let sp = spectrum(&src, 40);
    let id: Vec<u32> = (0..sp.n() as u32).collect();
    for adjoint in [false, true] {
        let o = ZoomOutOptions {
            k0: 10,
            k_max: 40,
            step: 10,
            adjoint,
            n_samples: None,
        };
        let r = zoomout(&sp, &sp, &id, None, &o).unwrap();
        assert_eq!(r.source_to_target, id);
        assert_eq!(r.target_to_source, id);
        // C = Φ^T M Φ = I.
        let c = &r.fmap_s2t;
        let dev = (0..40)
            .flat_map(|p| (0..40).map(move |q| (p, q)))
            .map(|(p, q)| (c[(p, q)] - if p == q { 1.0 } else { 0.0 }).abs())
            .fold(0.0f64, f64::max);
        assert!(dev < 1e-8, "C - I = {dev:e}");
        let pts = surface_points(&sp, &sp, &src.1, c.as_ref(), &id, adjoint).unwrap();
        let pos = sample::eval_points(&src.0, &src.1, &pts);
        for (p, q) in pos.iter().zip(&src.0) {
            assert!(p.distance(*q) < 1e-6, "{p} vs {q}");
        }
    }
}

#[test]
fn nearest_rows_matches_a_naive_search() {
    let mut rng = SplitMix64::new(3);
    let db = Mat::<f64>::from_fn(3000, 17, |_, _| rng.next_f64());
    let q = Mat::<f64>::from_fn(500, 17, |_, _| rng.next_f64());
    let nn = nearest_rows(db.as_ref(), q.as_ref()).unwrap();
    for (i, &j) in nn.iter().enumerate() {
        let d = |k: usize| {
            (0..17)
                .map(|c| (db[(k, c)] - q[(i, c)]).powi(2))
                .sum::<f64>()
        };
        let best = (0..3000).min_by(|&a, &b| d(a).total_cmp(&d(b))).unwrap();
        assert!(d(j as usize) <= d(best) + 1e-12, "query {i}: {j} vs {best}");
    }
}

#[test]
fn fast_samples_are_farthest_point_samples_of_the_low_eigenfunctions() {
    // A naive farthest-point sampling (from vertex 0; the next sample is the first point
    // whose least squared distance to the samples is largest) in the first min(k0, 16)
    // eigenfunctions gives the same rows, in the same order.
    let (src, _, _) = pair();
    let ss = spectrum(&src, 50);
    for k0 in [5, 20] {
        let o = ZoomOutOptions {
            k0,
            n_samples: Some(120),
            ..opts()
        };
        let d = k0.min(16);
        let dist = |i: usize, j: usize| -> f64 {
            (0..d)
                .map(|c| (ss.eigenvectors[(i, c)] - ss.eigenvectors[(j, c)]).powi(2))
                .sum()
        };
        // At least 2 k_max samples.
        let want_n = 120usize.max(2 * o.k_max);
        let mut want = vec![0usize];
        let mut least: Vec<f64> = (0..ss.n()).map(|i| dist(i, 0)).collect();
        while want.len() < want_n {
            let mut far = 0;
            for i in 0..ss.n() {
                if least[i] > least[far] {
                    far = i;
                }
            }
            want.push(far);
            for (i, l) in least.iter_mut().enumerate() {
                *l = l.min(dist(i, far));
            }
        }
        let got = fast_samples(&ss, &o).expect("fewer samples than vertices");
        let got: Vec<usize> = got.iter().map(|&i| i as usize).collect();
        assert_eq!(got, want, "k0 {k0}");
    }
}

#[test]
fn nearest_rows_ties_go_to_the_lowest_index() {
    // A database of 5000 rows (two blocks of the search, and a tail past the last full
    // lane group) where each of 7 distinct rows repeats: every query's answer is the
    // first copy of its nearest row, wherever the copies fall.
    let mut rng = SplitMix64::new(5);
    let distinct = Mat::<f64>::from_fn(7, 4, |_, _| rng.next_f64());
    let n = 5003;
    let db = Mat::<f64>::from_fn(n, 4, |j, c| distinct[((j * 3 + j / 7) % 7, c)]);
    let first = |r: usize| (0..n).find(|&j| (j * 3 + j / 7) % 7 == r).unwrap();
    let q = Mat::<f64>::from_fn(40, 4, |i, c| {
        distinct[(i % 7, c)] + 1e-3 * ((i + c) % 3) as f64
    });
    let nn = nearest_rows(db.as_ref(), q.as_ref()).unwrap();
    for (i, &j) in nn.iter().enumerate() {
        let d = |k: usize| {
            (0..4)
                .map(|c| (distinct[(k, c)] - q[(i, c)]).powi(2))
                .sum::<f64>()
        };
        let r = (0..7).min_by(|&a, &b| d(a).total_cmp(&d(b))).unwrap();
        assert_eq!(j as usize, first(r), "query {i}");
    }
    // Only a few rows, fewer than a lane group.
    let small = Mat::<f64>::from_fn(3, 4, |j, c| distinct[(j % 2, c)]);
    let nn = nearest_rows(small.as_ref(), distinct.subrows(0, 2)).unwrap();
    assert_eq!(nn, vec![0, 1]);
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let (src, tgt, perm) = pair();
    let (ss, st) = (spectrum(&src, 30), spectrum(&tgt, 20));
    let is_invalid = |e: stablescore_mesh::MeshError| matches!(e.kind, MeshErrorKind::Invalid(_));
    let o = ZoomOutOptions {
        k0: 10,
        k_max: 20,
        step: 5,
        ..Default::default()
    };
    // Wrong length, index out of range, in either map.
    assert!(is_invalid(
        zoomout(&ss, &st, &perm[1..], None, &o).unwrap_err()
    ));
    let mut bad = perm.clone();
    bad[5] = st.n() as u32;
    assert!(is_invalid(zoomout(&ss, &st, &bad, None, &o).unwrap_err()));
    assert!(is_invalid(
        zoomout(&ss, &st, &perm, Some(&perm[2..]), &o).unwrap_err()
    ));
    assert!(is_invalid(
        zoomout(&ss, &st, &perm, Some(&bad), &o).unwrap_err()
    ));
    // k beyond the eigenpairs of either spectrum; bad schedules.
    for (k0, k_max, step) in [
        (10, 21, 5),
        (10, 31, 5),
        (0, 20, 5),
        (10, 20, 0),
        (21, 20, 5),
    ] {
        let o = ZoomOutOptions {
            k0,
            k_max,
            step,
            ..Default::default()
        };
        assert!(
            is_invalid(zoomout(&ss, &st, &perm, None, &o).unwrap_err()),
            "{k0} {k_max} {step}"
        );
    }
    assert!(is_invalid(functional_map(&ss, &st, &perm, 21).unwrap_err()));
    assert!(is_invalid(functional_map(&ss, &st, &bad, 10).unwrap_err()));
    let (a, b) = (Mat::<f64>::zeros(5, 3), Mat::<f64>::zeros(4, 2));
    assert!(is_invalid(
        nearest_rows(a.as_ref(), b.as_ref()).unwrap_err()
    ));
    let empty = Mat::<f64>::zeros(0, 2);
    assert!(is_invalid(
        nearest_rows(empty.as_ref(), b.as_ref()).unwrap_err()
    ));
    let rect = Mat::<f64>::zeros(10, 12);
    assert!(is_invalid(
        pointwise_map(&ss, &st, rect.as_ref(), false).unwrap_err()
    ));
    let c = functional_map(&ss, &st, &perm, 10).unwrap();
    assert!(is_invalid(
        surface_points(&ss, &st, &tgt.1, c.as_ref(), &bad, false).unwrap_err()
    ));
    let bad_faces = vec![[0, 1, st.n() as u32]];
    let e = surface_points(&ss, &st, &bad_faces, c.as_ref(), &perm, false).unwrap_err();
    assert!(
        matches!(e.kind, MeshErrorKind::IndexOutOfRange { .. }),
        "{e}"
    );
    // A target vertex no face uses.
    let e = surface_points(&ss, &st, &tgt.1[..10], c.as_ref(), &perm, false).unwrap_err();
    assert!(is_invalid(e));
}

/// A registration hands ZoomOut a many-to-one map (several source vertices on one target
/// vertex, whole regions squeezed). The paper's pointwise step recovers from it; the
/// least-squares step `argmin ||Φ_t[j] - Φ_s[i] C||` queries with the low-passed
/// (shrunken) pull-back of the target's embedding and does much worse. This is the
/// difference that made the project's ZoomOut worse than pyFM's on scan pairs.
#[test]
fn the_papers_pointwise_step_recovers_a_many_to_one_map() {
    let (src, tgt, perm) = pair();
    let (ss, st) = (spectrum(&src, 50), spectrum(&tgt, 50));
    // Source grid vertex (x, y) takes the image of (x - x mod 3, y - y mod 3): a ninth of
    // the target is hit, each hit vertex by up to nine source vertices.
    let nx = 50usize;
    let init: Vec<u32> = (0..perm.len())
        .map(|i| {
            let (x, y) = (i % nx, i / nx);
            perm[(y - y % 3) * nx + (x - x % 3)]
        })
        .collect();
    let e0 = mean_error(&init, &perm, &tgt.0);
    let run = |adjoint| {
        let o = ZoomOutOptions { adjoint, ..opts() };
        let r = zoomout(&ss, &st, &init, None, &o).unwrap();
        mean_error(&r.source_to_target, &perm, &tgt.0)
    };
    let (paper, least_squares) = (run(true), run(false));
    assert!(paper < e0 / 3.0, "paper's step: {paper} vs initial {e0}");
    assert!(
        paper < least_squares / 2.0,
        "paper's step {paper} vs least squares {least_squares} (initial {e0})"
    );
    assert!(ZoomOutOptions::default().adjoint);
}
