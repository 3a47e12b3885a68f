//! Spatial-query benchmark: BVH closest point, kd-tree nearest neighbours, geodesics.
//! Run with `cargo bench -p stablescore-mesh --bench spatial`; prints a markdown table.
//! Threads: rayon's default pool (set RAYON_NUM_THREADS to pin it).

use std::hint::black_box;
use std::time::Instant;

use glam::DVec3;
use stablescore_mesh::bvh::Bvh;
use stablescore_mesh::geodesic::EdgeGraph;
use stablescore_mesh::knn::PointKnn;
use stablescore_mesh::ops::primitives;
use stablescore_mesh::sample;

fn uniform_points(n: usize, lo: DVec3, hi: DVec3, seed: u64) -> Vec<DVec3> {
    let mut rng = sample::SplitMix64::new(seed);
    (0..n)
        .map(|_| {
            let t = DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
            lo + (hi - lo) * t
        })
        .collect()
}

/// Best of `reps` runs, in milliseconds.
fn time_ms<T>(reps: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        black_box(f());
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
    }
    best
}

fn main() {
    let threads = rayon::current_num_threads();
    let mut rows: Vec<(String, usize, usize, f64)> = Vec::new();
    // A ~50k-face closed mesh: capped cylinder, 250 segments x 100 rings (+ caps).
    let (v, f) = primitives::cylinder(1.0, 2.0, 250, 100, true);
    let nf = f.len();
    let bvh_build = time_ms(3, || Bvh::new(&v, &f).expect("bvh"));
    rows.push(("BVH build (cylinder)".into(), 0, nf, bvh_build));
    let bvh = Bvh::new(&v, &f).expect("bvh");
    let (lo, hi) = bvh.bounds();
    let pad = (hi - lo) * 0.2;
    let nq = 100_000;
    let box_q = uniform_points(nq, lo - pad, hi + pad, 1);
    rows.push((
        "BVH closest_points, uniform in padded bbox".into(),
        nq,
        nf,
        time_ms(3, || bvh.closest_points(&box_q)),
    ));
    let samples = sample::sample_surface(&v, &f, nq, 2);
    let mut rng = sample::SplitMix64::new(3);
    let near_q: Vec<DVec3> = sample::eval_points(&v, &f, &samples)
        .into_iter()
        .map(|p| p + DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64()) * 0.02 - 0.01)
        .collect();
    rows.push((
        "BVH closest_points, near surface (±0.01)".into(),
        nq,
        nf,
        time_ms(3, || bvh.closest_points(&near_q)),
    ));
    rows.push((
        "BVH closest_point, serial loop, near surface".into(),
        nq,
        nf,
        time_ms(1, || {
            near_q
                .iter()
                .map(|&p| bvh.closest_point(p).distance)
                .sum::<f64>()
        }),
    ));
    // Larger mesh: icosphere(6), 81920 faces.
    let (sv, sf) = primitives::icosphere(6);
    let sbvh = Bvh::new(&sv, &sf).expect("bvh");
    let sq = uniform_points(nq, DVec3::splat(-1.2), DVec3::splat(1.2), 4);
    rows.push((
        "BVH closest_points, icosphere(6), uniform".into(),
        nq,
        sf.len(),
        time_ms(3, || sbvh.closest_points(&sq)),
    ));
    let dirs: Vec<DVec3> = uniform_points(nq, DVec3::splat(-1.0), DVec3::splat(1.0), 5);
    rows.push((
        "BVH ray_intersect from centre, icosphere(6)".into(),
        nq,
        sf.len(),
        time_ms(3, || {
            use rayon::prelude::*;
            dirs.par_iter()
                .filter_map(|&d| sbvh.ray_intersect(DVec3::ZERO, d))
                .count()
        }),
    ));
    // kd-tree: 50k surface points, 100k queries.
    let pts = sample::eval_points(&v, &f, &sample::sample_surface(&v, &f, 50_000, 6));
    rows.push((
        "kd-tree build (50k points)".into(),
        0,
        pts.len(),
        time_ms(3, || PointKnn::new(&pts).expect("knn")),
    ));
    let knn = PointKnn::new(&pts).expect("knn");
    rows.push((
        "kd-tree nearest_many, uniform in padded bbox".into(),
        nq,
        pts.len(),
        time_ms(3, || knn.nearest_many(&box_q)),
    ));
    rows.push((
        "kd-tree nearest_many, near surface".into(),
        nq,
        pts.len(),
        time_ms(3, || knn.nearest_many(&near_q)),
    ));
    rows.push((
        "kd-tree knn_many k=8, near surface".into(),
        nq,
        pts.len(),
        time_ms(3, || knn.knn_many(&near_q, 8)),
    ));
    // Geodesics on the cylinder graph.
    let g = EdgeGraph::new(&v, &f).expect("graph");
    rows.push((
        "Dijkstra, one source (vertices)".into(),
        1,
        v.len(),
        time_ms(3, || g.dijkstra(0)),
    ));
    rows.push((
        "geodesic FPS k=200 (vertices)".into(),
        200,
        v.len(),
        time_ms(1, || g.farthest_point_sampling(200, 0)),
    ));
    let fps = g.farthest_point_sampling(200, 0);
    rows.push((
        "distance_matrix 200x200 (vertices)".into(),
        200,
        v.len(),
        time_ms(1, || g.distance_matrix(&fps)),
    ));

    println!("\nspatial benchmark, {threads} rayon threads, release build\n");
    println!("| operation | queries | faces / points | ms |");
    println!("|---|---:|---:|---:|");
    for (name, q, n, ms) in rows {
        println!("| {name} | {q} | {n} | {ms:.1} |");
    }
}
