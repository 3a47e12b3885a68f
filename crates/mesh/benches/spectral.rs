//! Laplace-Beltrami spectrum benchmark: `k = 120` smallest eigenpairs at ~13k and ~50k
//! vertices. Run with `cargo bench -p stablescore-mesh --bench spectral`; prints a
//! markdown table (one run per row, seconds). Threads: rayon's default pool (set
//! RAYON_NUM_THREADS to pin it).

use std::time::Instant;

use glam::DVec3;
use stablescore_mesh::ops::primitives;
use stablescore_mesh::spectral::{LbOptions, lb_eigen};

type Tri = (Vec<DVec3>, Vec<[u32; 3]>);

/// An icosphere stretched to an ellipsoid with bumps: no exact symmetry, like a scan.
fn bumpy_ellipsoid(subdiv: u32) -> Tri {
    let (v, f) = primitives::icosphere(subdiv);
    let v = v
        .into_iter()
        .map(|p| {
            let r = 1.0 + 0.08 * (5.0 * p.x).sin() * (4.0 * p.y).cos() * (3.0 * p.z + 1.0).sin();
            DVec3::new(0.6 * p.x, 1.7 * p.y, 0.4 * p.z) * r
        })
        .collect();
    (v, f)
}

/// Optional overrides: SPECTRAL_BENCH_K, SPECTRAL_BENCH_BLOCK, SPECTRAL_BENCH_BASIS.
fn env_usize(name: &str) -> Option<usize> {
    std::env::var(name).ok().and_then(|s| s.parse().ok())
}

fn main() {
    let k = env_usize("SPECTRAL_BENCH_K").unwrap_or(120);
    let threads = rayon::current_num_threads();
    let cases: Vec<(&str, Tri)> = vec![
        (
            "capped cylinder 130x100",
            primitives::cylinder(1.0, 2.0, 130, 100, true),
        ),
        ("bumpy ellipsoid (icosphere 5)", bumpy_ellipsoid(5)),
        (
            "capped cylinder 250x200",
            primitives::cylinder(1.0, 2.0, 250, 200, true),
        ),
        ("bumpy ellipsoid (icosphere 6)", bumpy_ellipsoid(6)),
    ];
    println!("| mesh | vertices | k | seconds | restarts | max residual |");
    println!("|---|---|---|---|---|---|");
    for (name, (v, f)) in cases {
        let t = Instant::now();
        let opts = LbOptions {
            block_size: env_usize("SPECTRAL_BENCH_BLOCK"),
            basis_size: env_usize("SPECTRAL_BENCH_BASIS"),
            ..Default::default()
        };
        let sp = lb_eigen(&v, &f, k, &opts).expect("lb_eigen");
        let secs = t.elapsed().as_secs_f64();
        println!(
            "| {name} | {} | {k} | {secs:.2} | {} | {:.1e} |",
            v.len(),
            sp.restarts,
            sp.max_residual
        );
    }
    println!("\n(rayon threads: {threads})");
}
