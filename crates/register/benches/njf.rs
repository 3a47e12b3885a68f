//! NJF registration speed: per-iteration time (and where it goes) and the whole
//! registration, for ~5k, 10k and 40k-face pairs (a closed cylinder onto a bent, stretched
//! copy of itself) on the Flex backend. Prints a markdown table.
//!
//! `cargo bench -p stablescore-register --bench njf` measures `NJF_BENCH_ITERS` iterations
//! (default 200) per size and extrapolates to the configured 5000; `NJF_BENCH_FULL=1`
//! runs the full 5000 instead; `NJF_BENCH_SIZES=10k` (comma list of 5k, 10k, 40k) picks
//! the sizes.

use std::time::Instant;

use burn::tensor::Device;
use glam::DVec3;
use stablescore_mesh::Mesh;
use stablescore_register::shapes::{bend_stretch, closed_cylinder};
use stablescore_register::{RegisterConfig, Registrar, RunControl};

fn main() {
    let full = std::env::var("NJF_BENCH_FULL").is_ok_and(|v| v == "1");
    let iters: usize = std::env::var("NJF_BENCH_ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let cfg = RegisterConfig::default();
    let wanted = std::env::var("NJF_BENCH_SIZES").unwrap_or_else(|_| "5k,10k,40k".into());
    let sizes: Vec<(usize, usize)> = [
        ("5k", (64usize, 40usize)),
        ("10k", (90, 56)),
        ("40k", (180, 112)),
    ]
    .into_iter()
    .filter(|(name, _)| wanted.split(',').any(|w| w.trim() == *name))
    .map(|(_, s)| s)
    .collect();
    println!(
        "| faces | verts | iters | ms/iter | solve | chamfer | normal | regularizers | backward (incl. adjoint solve) | Adam | other | 5000 iters (s) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (seg, rings) in sizes {
        let (v, f) = closed_cylinder(seg, rings, 4.0);
        let tv: Vec<DVec3> = v.iter().map(|p| bend_stretch(*p, 1.2, 0.2)).collect();
        let source = Mesh::new(v.clone(), f.clone());
        let target = Mesh::new(tv, f.clone());
        let n = if full { cfg.iterations } else { iters };
        let t0 = Instant::now();
        let reg = Registrar::new(
            &source,
            &target,
            cfg.clone(),
            Device::flex().autodiff(),
            ("source", "target"),
        )
        .expect("setup");
        let res = reg
            .run(&RunControl {
                iterations: Some(n),
                ..Default::default()
            })
            .expect("registration");
        let wall = t0.elapsed().as_secs_f64();
        let t = &res.timings;
        let chamfer = t.losses_ms.get("chamfer").copied().unwrap_or(0.0);
        let normal = t.losses_ms.get("normal").copied().unwrap_or(0.0);
        let other = t.iteration_ms
            - t.solve_ms
            - chamfer
            - normal
            - t.regularizers_ms
            - t.backward_ms
            - t.optimizer_ms;
        let whole = if full {
            wall
        } else {
            t.setup_s + t.iteration_ms * cfg.iterations as f64 / 1e3
        };
        println!(
            "| {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1}{} |",
            f.len(),
            v.len(),
            res.iterations_run,
            t.iteration_ms,
            t.solve_ms,
            chamfer,
            normal,
            t.regularizers_ms,
            t.backward_ms,
            t.optimizer_ms,
            other,
            whole,
            if full { "" } else { " (extrapolated)" }
        );
    }
}
