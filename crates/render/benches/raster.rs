//! Rasterizer throughput: 8 views of a ~40k-face bumpy sphere at 512x512.
//!
//! Run: `CARGO_TARGET_DIR=/work/target-geo cargo bench -p stablescore-render --bench raster`

use std::time::Instant;

use glam::DVec3;
use stablescore_render::{RigConfig, ViewRig, default_views, normal_map, rasterize_views};

#[path = "../tests/it/common/mod.rs"]
mod common;

/// UV sphere with bumps `r = 1 + 0.08 sin(7 theta) sin(5 phi)`.
fn bumpy_sphere(n_lon: usize, n_lat: usize) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    let (mut v, f) = common::uv_sphere(DVec3::ZERO, 1.0, n_lon, n_lat);
    for i in 1..n_lat {
        let theta = std::f64::consts::PI * i as f64 / n_lat as f64;
        for j in 0..n_lon {
            let phi = 2.0 * std::f64::consts::PI * j as f64 / n_lon as f64;
            v[1 + (i - 1) * n_lon + j] *= 1.0 + 0.08 * (7.0 * theta).sin() * (5.0 * phi).sin();
        }
    }
    (v, f)
}

fn median_ms(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(|a, b| a.total_cmp(b));
    samples[samples.len() / 2]
}

fn main() {
    let (v, f) = bumpy_sphere(200, 101);
    let size = 512;
    let views = default_views();
    let rig = ViewRig::orbit(
        &views,
        DVec3::ZERO,
        1.1,
        &RigConfig {
            width: size,
            height: size,
            ..Default::default()
        },
    )
    .expect("valid rig");
    let reps = 7;

    // Warm-up (thread pool start, page faults).
    let warm = rasterize_views(&v, &f, &rig.cameras);
    let covered: usize = warm.iter().map(|r| r.n_covered()).sum();

    let raster_ms = median_ms(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(rasterize_views(&v, &f, &rig.cameras));
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    );
    let with_normals = median_ms(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                for (r, cam) in warm.iter().zip(&rig.cameras) {
                    std::hint::black_box(normal_map(r, &v, &f, cam, true));
                }
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    );

    let n_views = rig.cameras.len();
    println!(
        "threads: {}, covered pixels per view: {}\n",
        rayon::current_num_threads(),
        covered / n_views
    );
    println!("| operation | faces | views | size | total ms | ms/view |");
    println!("|---|---|---|---|---|---|");
    for (name, ms) in [
        ("rasterize_views", raster_ms),
        ("normal_map smooth (from rasters)", with_normals),
    ] {
        println!(
            "| {name} | {} | {n_views} | {size}x{size} | {ms:.1} | {:.2} |",
            f.len(),
            ms / n_views as f64
        );
    }
}
