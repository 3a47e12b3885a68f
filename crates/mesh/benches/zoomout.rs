//! ZoomOut benchmark: two ~13k-vertex meshes (a bent trapezoid and the same surface bent
//! further, vertices shuffled), k = 20..100 by 5, both directions, from a map with 30%
//! of the vertices sent to a random vertex nearby. Run with
//! `cargo bench -p stablescore-mesh --bench zoomout`; prints seconds and the mean error,
//! for exact ZoomOut and the sub-sampled variant (2000 samples).
//! Threads: rayon's default pool (set RAYON_NUM_THREADS to pin it).

use std::time::Instant;

use faer::Mat;
use glam::DVec3;
use stablescore_mesh::ops::primitives;
use stablescore_mesh::sample::SplitMix64;
use stablescore_mesh::spectral::{LbOptions, lb_eigen};
use stablescore_mesh::zoomout::{ZoomOutOptions, nearest_rows, zoomout};

/// The trapezoid `nx x ny` grid bent around a cylinder of radius `r`.
fn bent_trapezoid(nx: usize, ny: usize, r: f64) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    let (v, f) = primitives::grid(nx, ny, 1.7 / (nx - 1) as f64, 1.0 / (ny - 1) as f64);
    let v = v
        .into_iter()
        .map(|p| {
            let (x, y) = (p.x, p.y * (0.7 + 0.5 * p.x / 1.7));
            DVec3::new(r * (x / r).sin(), y, r * (1.0 - (x / r).cos()))
        })
        .collect();
    (v, f)
}

fn main() {
    let threads = rayon::current_num_threads();
    let (vs, fs) = bent_trapezoid(160, 82, 2.0);
    let (v0, f0) = bent_trapezoid(160, 82, 0.8);
    let n = vs.len();
    // Shuffle the target: source vertex i is target vertex perm[i].
    let mut rng = SplitMix64::new(5);
    let mut perm: Vec<u32> = (0..n as u32).collect();
    for i in (1..n).rev() {
        perm.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
    }
    let mut vt = vec![DVec3::ZERO; n];
    for (i, p) in v0.iter().enumerate() {
        vt[perm[i] as usize] = *p;
    }
    let ft: Vec<[u32; 3]> = f0.iter().map(|t| t.map(|i| perm[i as usize])).collect();
    // 30% of the source vertices sent to a random grid neighbour up to 3 cells away.
    let init: Vec<u32> = (0..n)
        .map(|i| {
            if rng.next_f64() >= 0.3 {
                return perm[i];
            }
            let (x, y) = ((i % 160) as i64, (i / 160) as i64);
            let dx = (rng.next_u64() % 7) as i64 - 3;
            let dy = (rng.next_u64() % 7) as i64 - 3;
            let (x, y) = ((x + dx).clamp(0, 159), (y + dy).clamp(0, 81));
            perm[(y * 160 + x) as usize]
        })
        .collect();
    let err = |map: &[u32]| -> f64 {
        map.iter()
            .zip(&perm)
            .map(|(&a, &b)| vt[a as usize].distance(vt[b as usize]))
            .sum::<f64>()
            / n as f64
    };
    let t = Instant::now();
    let ss = lb_eigen(&vs, &fs, 100, &LbOptions::default()).expect("source spectrum");
    let st = lb_eigen(&vt, &ft, 100, &LbOptions::default()).expect("target spectrum");
    let t_spec = t.elapsed().as_secs_f64();
    let q = Mat::<f64>::from_fn(n, 100, |i, j| ss.eigenvectors[(i, j)]);
    let t = Instant::now();
    let nn = nearest_rows(st.eigenvectors.as_ref(), q.as_ref()).expect("nearest_rows");
    let t_nn = t.elapsed().as_secs_f64();
    std::hint::black_box(nn);
    let t = Instant::now();
    let r = zoomout(&ss, &st, &init, None, &ZoomOutOptions::default()).expect("zoomout");
    let t_zo = t.elapsed().as_secs_f64();
    let fast = ZoomOutOptions {
        n_samples: Some(2000),
        ..Default::default()
    };
    let t = Instant::now();
    let rf = zoomout(&ss, &st, &init, None, &fast).expect("zoomout, sub-sampled");
    let t_fast = t.elapsed().as_secs_f64();
    println!("| step | vertices | seconds |");
    println!("|---|---|---|");
    println!("| 2 spectra, k = 100 | {n} + {n} | {t_spec:.2} |");
    println!("| one nearest_rows, k = 100 | {n} x {n} | {t_nn:.2} |");
    println!("| ZoomOut k = 20..100 by 5, both directions | {n} + {n} | {t_zo:.2} |");
    println!("| same, 2000 samples (fast variant) | {n} + {n} | {t_fast:.2} |");
    println!(
        "\nmean error (target units, surface 1.7 x ~0.95): initial {:.4}, refined {:.4}, \
         refined with 2000 samples {:.4}",
        err(&init),
        err(&r.source_to_target),
        err(&rf.source_to_target)
    );
    println!("(rayon threads: {threads})");
}
