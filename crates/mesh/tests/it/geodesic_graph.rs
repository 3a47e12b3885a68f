//! Edge-graph geodesics: closed-form grid paths, multi-source consistency, matrices, FPS.

use glam::DVec3;
use stablescore_mesh::geodesic::EdgeGraph;
use stablescore_mesh::ops::primitives;

#[test]
fn grid_paths_have_closed_form_lengths() {
    // Unit grid: diagonals join (i,j)-(i+1,j+1) only. From the origin the shortest path
    // uses min(i,j) diagonals, so d = min(i,j) √2 + |i - j|. From the corner (nx-1, 0)
    // no diagonal helps, so d is the Manhattan distance.
    let (nx, ny) = (9, 6);
    let (v, f) = primitives::grid(nx, ny, 1.0, 1.0);
    let g = EdgeGraph::new(&v, &f).unwrap();
    assert_eq!(g.n_vertices(), nx * ny);
    let d0 = g.dijkstra(0);
    let d1 = g.dijkstra(nx - 1);
    for j in 0..ny {
        for i in 0..nx {
            let m = i.min(j) as f64;
            let e0 = m * 2f64.sqrt() + (i as f64 - j as f64).abs();
            assert!(
                (d0[j * nx + i] - e0).abs() < 1e-12,
                "({i},{j}): {}",
                d0[j * nx + i]
            );
            let e1 = (nx - 1 - i) as f64 + j as f64;
            assert!((d1[j * nx + i] - e1).abs() < 1e-12);
        }
    }
    // Anisotropic spacing dx = 2, dy = 1: the diagonal (√5) beats dx + dy = 3.
    let (v, f) = primitives::grid(nx, ny, 2.0, 1.0);
    let d = EdgeGraph::new(&v, &f).unwrap().dijkstra(0);
    for j in 0..ny {
        for i in 0..nx {
            let m = i.min(j);
            let e = m as f64 * 5f64.sqrt() + 2.0 * (i - m) as f64 + (j - m) as f64;
            assert!((d[j * nx + i] - e).abs() < 1e-12);
        }
    }
}

#[test]
fn multi_source_is_min_of_single_sources() {
    let (v, f) = primitives::icosphere(3);
    let g = EdgeGraph::new(&v, &f).unwrap();
    let sources = [5usize, 77, 300, 611];
    let (dist, slot) = g.dijkstra_multi(&sources);
    let singles: Vec<Vec<f64>> = sources.iter().map(|&s| g.dijkstra(s)).collect();
    for i in 0..v.len() {
        let m = singles.iter().map(|d| d[i]).fold(f64::INFINITY, f64::min);
        assert!((dist[i] - m).abs() < 1e-12);
        assert!((singles[slot[i] as usize][i] - m).abs() < 1e-12);
    }
    for (k, &s) in sources.iter().enumerate() {
        assert_eq!((dist[s], slot[s]), (0.0, k as u32));
    }
    // Seeded run with offsets: d(i) = min_s (o_s + d(s, i)).
    let seeded = g.dijkstra_seeded(&[(5, 0.25), (300, 0.5)]);
    for i in 0..v.len() {
        let e = (0.25 + singles[0][i]).min(0.5 + singles[2][i]);
        assert!((seeded[i] - e).abs() < 1e-12);
    }
    // Edge paths are never shorter than the straight segment.
    for (i, p) in v.iter().enumerate() {
        assert!(singles[0][i] >= (*p - v[5]).length() - 1e-12);
    }
}

#[test]
fn distance_matrix_is_symmetric_and_matches_single_source() {
    let (v, f) = primitives::icosphere(3);
    let g = EdgeGraph::new(&v, &f).unwrap();
    let subset = [0usize, 13, 200, 201, 450, 641];
    let k = subset.len();
    let dm = g.distance_matrix(&subset);
    assert_eq!(dm.len(), k * k);
    for a in 0..k {
        let da = g.dijkstra(subset[a]);
        assert_eq!(dm[a * k + a], 0.0);
        for b in 0..k {
            assert_eq!(dm[a * k + b], dm[b * k + a]);
            assert!((dm[a * k + b] as f64 - da[subset[b]]).abs() < 1e-6);
        }
    }
    assert_eq!(
        g.distances_to(13, &[200, 0]),
        vec![g.dijkstra(13)[200], g.dijkstra(13)[0]]
    );
}

#[test]
fn farthest_point_sampling_is_greedy_and_distinct() {
    let (v, f) = primitives::icosphere(2);
    let g = EdgeGraph::new(&v, &f).unwrap();
    let k = 20;
    let s = g.farthest_point_sampling(k, 7);
    assert_eq!(s.len(), k);
    assert_eq!(s[0], 7);
    let mut sorted = s.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(sorted.len(), k);
    // Each pick maximizes the distance to the previous picks (brute force check).
    for i in 1..k {
        let (d, _) = g.dijkstra_multi(&s[..i]);
        let max = d.iter().cloned().fold(0.0, f64::max);
        assert!(
            (d[s[i]] - max).abs() < 1e-12,
            "pick {i}: {} vs {max}",
            d[s[i]]
        );
    }
    // The second pick is (nearly) antipodal to the first on a sphere.
    assert!(v[s[1]].dot(v[s[0]]) < -0.95);
    // k larger than n is clamped, still distinct.
    let all = g.farthest_point_sampling(1000, 0);
    assert_eq!(all.len(), v.len());
    let mut u = all.clone();
    u.sort_unstable();
    u.dedup();
    assert_eq!(u.len(), v.len());
    assert!(g.farthest_point_sampling(0, 0).is_empty());
}

#[test]
fn disconnected_components_are_unreachable_and_covered_by_fps() {
    let v = vec![
        DVec3::ZERO,
        DVec3::X,
        DVec3::Y,
        DVec3::new(10.0, 0.0, 0.0),
        DVec3::new(11.0, 0.0, 0.0),
        DVec3::new(10.0, 1.0, 0.0),
    ];
    let f = vec![[0, 1, 2], [3, 4, 5]];
    let g = EdgeGraph::new(&v, &f).unwrap();
    let d = g.dijkstra(0);
    assert_eq!(&d[..3], &[0.0, 1.0, 1.0]);
    assert!(d[3..].iter().all(|x| x.is_infinite()));
    let s = g.farthest_point_sampling(2, 0);
    assert!(s[1] >= 3);
    let dm = g.distance_matrix(&[0, 4]);
    assert!(dm[1].is_infinite() && dm[2].is_infinite());
    let (_, slot) = g.dijkstra_multi(&[4]);
    assert_eq!(slot[0], u32::MAX);
    assert_eq!(slot[3], 0);
}

#[test]
fn surface_point_distance_cases() {
    let (v, f) = primitives::grid(6, 6, 1.0, 1.0);
    let g = EdgeGraph::new(&v, &f).unwrap();
    // Same face: the straight segment.
    let a = (0u32, [0.6, 0.3, 0.1]);
    let b = (0u32, [0.1, 0.1, 0.8]);
    let pa = v[0] * 0.6 + v[1] * 0.3 + v[7] * 0.1;
    let pb = v[0] * 0.1 + v[1] * 0.1 + v[7] * 0.8;
    assert!((g.surface_point_distance(&v, &f, a, b) - (pa - pb).length()).abs() < 1e-12);
    // Points at vertices: the vertex-to-vertex graph distance.
    let fa = f[0]; // corners 0, 1, 7
    let fb = f[f.len() - 1]; // last face of the grid: corners 28, 35, 34
    let at_corner = |face: u32, t: [u32; 3], c: u32| {
        let mut w = [0.0; 3];
        w[t.iter().position(|&x| x == c).unwrap()] = 1.0;
        (face, w)
    };
    let d = g.surface_point_distance(
        &v,
        &f,
        at_corner(0, fa, 0),
        at_corner(f.len() as u32 - 1, fb, 35),
    );
    assert!((d - g.dijkstra(0)[35]).abs() < 1e-12);
    assert!((d - 5.0 * 2f64.sqrt()).abs() < 1e-12);
    // Midpoint (0.5, 0) of edge 0-1 to vertex 35 = (5, 5): the best corner of face 0
    // is vertex 7 = (1, 1): |(0.5,0)-(1,1)| + 4√2, shorter than via 0 or 1.
    let mid = (0u32, [0.5, 0.5, 0.0]);
    let d = g.surface_point_distance(&v, &f, mid, at_corner(f.len() as u32 - 1, fb, 35));
    let via = [(0usize, 0.5), (1, 0.5), (7, 1.25f64.sqrt())].map(|(c, o)| o + g.dijkstra(c)[35]);
    assert!((d - via.iter().cloned().fold(f64::INFINITY, f64::min)).abs() < 1e-12);
    assert!((d - (1.25f64.sqrt() + 4.0 * 2f64.sqrt())).abs() < 1e-12);
}

#[test]
fn bad_indices_are_an_error() {
    let v = vec![DVec3::ZERO, DVec3::X, DVec3::Y];
    assert!(EdgeGraph::new(&v, &[[0, 1, 3]]).is_err());
}

#[test]
fn map_distortion_is_zero_for_isometries_and_closed_form_for_a_collapse() {
    use stablescore_mesh::geodesic::map_distortion;
    let (nx, ny) = (9, 6);
    let (v, f) = primitives::grid(nx, ny, 1.0, 1.0);
    let g = EdgeGraph::new(&v, &f).unwrap();
    let n = nx * ny;
    let identity: Vec<u32> = (0..n as u32).collect();
    let samples = g.farthest_point_sampling(5, 0);
    assert_eq!(map_distortion(&g, &g, &identity, &samples, 1.0, 1.0), 0.0);
    // A copy twice the size is the same shape once each is divided by its scale.
    let big: Vec<DVec3> = v.iter().map(|p| *p * 2.0).collect();
    let gb = EdgeGraph::new(&big, &f).unwrap();
    let d = map_distortion(&g, &gb, &identity, &samples, 1.0, 2.0);
    assert!(d.abs() < 1e-12, "{d}");
    // Undivided, every distance is off by itself: D = mean d_S.
    let d = map_distortion(&g, &gb, &identity, &[0], 1.0, 1.0);
    // Everything collapsed onto vertex 0, measured from vertex 0: D = mean_i d(0, i), with
    // the grid's closed form d(0, (i, j)) = min(i, j) √2 + |i - j|.
    let closed: f64 = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| (i, j)))
        .map(|(i, j)| i.min(j) as f64 * 2f64.sqrt() + (i as f64 - j as f64).abs())
        .sum::<f64>()
        / n as f64;
    assert!((d - closed).abs() < 1e-12, "{d} vs {closed}");
    let collapse = vec![0u32; n];
    let c = map_distortion(&g, &g, &collapse, &[0], 1.0, 1.0);
    assert!((c - closed).abs() < 1e-12, "{c} vs {closed}");
    // A map that mirrors half of the grid onto the other half distorts.
    let mirror: Vec<u32> = (0..n)
        .map(|k| {
            let (i, j) = (k % nx, k / nx);
            let i = if i > nx / 2 { nx - 1 - i } else { i };
            (j * nx + i) as u32
        })
        .collect();
    assert!(map_distortion(&g, &g, &mirror, &samples, 1.0, 1.0) > 0.1);
}

#[test]
fn ball_is_the_dijkstra_ball() {
    let (v, f) = primitives::grid(12, 9, 1.0, 1.0);
    let g = EdgeGraph::new(&v, &f).unwrap();
    let full = g.dijkstra(40);
    for r in [0.5, 2.5, 4.0, 100.0] {
        let ball = g.ball(40, r);
        let expect: Vec<usize> = (0..v.len()).filter(|&i| full[i] < r).collect();
        let mut got: Vec<usize> = ball.iter().map(|&(i, _)| i).collect();
        got.sort_unstable();
        assert_eq!(got, expect, "radius {r}");
        for &(i, d) in &ball {
            assert!((d - full[i]).abs() < 1e-12);
        }
        // Nearest first.
        assert!(ball.windows(2).all(|w| w[0].1 <= w[1].1));
    }
    assert_eq!(g.ball(40, 0.5), vec![(40, 0.0)]);
}

#[test]
fn farthest_point_cover_covers_every_component_within_its_spacing() {
    // Two grids, the second shifted away and not connected.
    let (mut v, mut f) = primitives::grid(10, 10, 1.0, 1.0);
    let (v2, f2) = primitives::grid(4, 3, 1.0, 1.0);
    let off = v.len() as u32;
    v.extend(v2.iter().map(|p| *p + DVec3::new(50.0, 0.0, 0.0)));
    f.extend(f2.iter().map(|t| t.map(|k| k + off)));
    let g = EdgeGraph::new(&v, &f).unwrap();
    for spacing in [1.5, 3.0, 6.0] {
        let cover = g.farthest_point_cover(0, spacing, 1000);
        assert_eq!(cover[0], 0);
        let (d, _) = g.dijkstra_multi(&cover);
        assert!(
            d.iter().all(|&x| x < spacing),
            "spacing {spacing}: max {}",
            d.iter().cloned().fold(0.0, f64::max)
        );
        // The first component is covered before the second is entered.
        let first = cover.iter().position(|&i| i >= off as usize).unwrap();
        assert!(cover[first..].iter().all(|&i| i >= off as usize));
        // Distinct samples, and fewer for a wider spacing.
        let mut s = cover.clone();
        s.sort_unstable();
        s.dedup();
        assert_eq!(s.len(), cover.len());
    }
    assert!(
        g.farthest_point_cover(0, 1.5, 1000).len() > g.farthest_point_cover(0, 6.0, 1000).len()
    );
    // max_k caps it; the first samples after the start are the farthest points of the start's component.
    let two = g.farthest_point_cover(0, 0.0, 2);
    assert_eq!(two, vec![0, 99]);
}
