//! Throughput of the template and the 2D training sampler; prints a markdown table.
//! `cargo bench -p stablescore-data-gen --bench sampler` (needs the assets).
use std::time::Instant;

use rand::SeedableRng;
use rand::rngs::StdRng;
use stablescore_data_gen::pairs::{PairConfig, PairTier, generate_pair};
use stablescore_data_gen::sampler2d::{SamplerConfig, TrainingSampler};
use stablescore_data_gen::shape::{ShapeParams, ShapeTier};
use stablescore_data_gen::{Pose, PoseLimits, TemplateModel};

fn time<F: FnMut()>(reps: usize, mut f: F) -> f64 {
    f();
    let t = Instant::now();
    for _ in 0..reps {
        f();
    }
    t.elapsed().as_secs_f64() / reps as f64
}

fn main() -> anyhow::Result<()> {
    let t = Instant::now();
    let m = TemplateModel::load()?;
    let load = t.elapsed().as_secs_f64();
    let threads = rayon::current_num_threads();
    println!("| operation | time | throughput |");
    println!("|---|---|---|");
    println!("| load template (targets, rigs) | {:.2} s | |", load);
    let mut rng = StdRng::seed_from_u64(0);
    let shapes: Vec<ShapeParams> = (0..32)
        .map(|_| ShapeParams::sample(&mut rng, ShapeTier::Varied))
        .collect();
    let poses: Vec<Pose> = (0..32)
        .map(|_| Pose::sample(&mut rng, &PoseLimits::default()))
        .collect();
    let mut k = 0;
    let dt = time(64, || {
        let _ = m.instance(&shapes[k % 32], &poses[k % 32]);
        k += 1;
    });
    println!(
        "| shape + pose one instance (13380 vertices) | {:.2} ms | {:.0} /s |",
        dt * 1e3,
        1.0 / dt
    );
    let cfg = PairConfig {
        tier: PairTier::Noniso,
        remesh: true,
        ..Default::default()
    };
    let mut i = 0;
    let dt = time(8, || {
        let _ = generate_pair(&m, &cfg, i);
        i += 1;
    });
    println!(
        "| gen-pairs pair (noniso, remeshed, in memory) | {:.1} ms | {:.1} /s |",
        dt * 1e3,
        1.0 / dt
    );
    for size in [256u32, 512] {
        let s = TrainingSampler::new(
            &m,
            SamplerConfig {
                size,
                ..Default::default()
            },
        );
        let dt1 = time(8, || {
            let _ = s.sample(1);
        });
        let batch: Vec<u64> = (0..32).collect();
        let t = Instant::now();
        let out = s.batch(&batch);
        let dtb = t.elapsed().as_secs_f64();
        let mean_matches =
            out.iter().map(|x| x.matches.len()).sum::<usize>() as f64 / out.len() as f64;
        println!(
            "| 2D sample {size}x{size} (normals+RGB, {:.0} matches avg), single | {:.1} ms | {:.1} pairs/s |",
            mean_matches,
            dt1 * 1e3,
            1.0 / dt1
        );
        println!(
            "| 2D sample {size}x{size}, batch of 32 on {threads} threads | {:.2} s | {:.1} pairs/s |",
            dtb,
            32.0 / dtb
        );
    }
    Ok(())
}
