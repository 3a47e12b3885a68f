//! Spectral refinement of an existing registration, scored against the ground truth, for
//! comparing refinement settings without registering again:
//! `cargo run --release -p stablescore-pipeline --example spectral_refine -- SOURCE TARGET REG_DIR TRUTH`
//! (REG_DIR a `register` output of that pair, e.g. from `bench-accuracy --out`; TRUTH a
//! gen-pairs `gt.txt`, or `A.vts,B.vts` for the scan sets' sparse ground truth).

use std::path::PathBuf;

use burn::prelude::Device;
use stablescore_pipeline::{SourceBasis, SpectralConfig, refine_spectral};
use stablescore_register::correspond::{project_onto, read_ground_truth, read_vts};
use stablescore_register::eval::{geodesic_errors, summarize};
use stablescore_register::{RegisterConfig, RegistrationResult, RunControl};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        a.len() >= 5,
        "usage: spectral_refine SOURCE TARGET REG_DIR gt.txt|A.vts,B.vts"
    );
    let src = stablescore_mesh::io::load(&PathBuf::from(&a[1]))?;
    let tgt = stablescore_mesh::io::load(&PathBuf::from(&a[2]))?;
    let reg = PathBuf::from(&a[3]);
    // Pairs (source vertex, target vertex) of the ground truth.
    let truth: Vec<(u32, u32)> = match a[4].split_once(',') {
        Some((va, vb)) => read_vts(&PathBuf::from(va), src.v.len())?
            .into_iter()
            .zip(read_vts(&PathBuf::from(vb), tgt.v.len())?)
            .collect(),
        None => read_ground_truth(&PathBuf::from(&a[4]), tgt.v.len())?
            .into_iter()
            .enumerate()
            .map(|(i, t)| (i as u32, t))
            .collect(),
    };
    let gt: Vec<u32> = truth.iter().map(|p| p.1).collect();
    let on_truth = |m: &[stablescore_mesh::geodesic::SurfacePoint]| -> Vec<_> {
        truth.iter().map(|p| m[p.0 as usize]).collect()
    };
    let registered = stablescore_mesh::io::load(&reg.join("registered.obj"))?;
    let frame = stablescore_register::frame::Similarity::unit_frame(&tgt.v, &tgt.f);
    let result = RegistrationResult {
        vertices: registered.v.clone(),
        iterations_run: 0,
        stopped_early: false,
        converged_at: None,
        final_losses: Default::default(),
        history: Vec::new(),
        timings: Default::default(),
        source_frame: frame,
        target_frame: frame,
        field: None,
        kept_faces: (0..registered.f.len() as u32).collect(),
    };
    let base = project_onto(&tgt.v, &tgt.f, &registered.v, "target")?;
    let e = summarize(&geodesic_errors(&tgt.v, &tgt.f, &on_truth(&base), &gt)?);
    // Metric distortion of a map (surface points -> their heaviest corner), unit frames.
    use stablescore_mesh::geodesic::{EdgeGraph, map_distortion};
    let gs = EdgeGraph::new(&src.v, &src.f)?;
    let gtg = EdgeGraph::new(&tgt.v, &tgt.f)?;
    let area = |m: &stablescore_mesh::Mesh| {
        stablescore_mesh::ops::face_areas(&m.v, &m.f)
            .iter()
            .sum::<f64>()
            .sqrt()
    };
    let (sa, ta) = (area(&src), area(&tgt));
    let samples = gs.farthest_point_sampling(32, 0);
    let distortion = |pts: &[stablescore_mesh::geodesic::SurfacePoint]| {
        let map: Vec<u32> = pts
            .iter()
            .map(|(f, w)| {
                let c = tgt.f[*f as usize];
                let k = (0..3).max_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap_or(0);
                c[k]
            })
            .collect();
        map_distortion(&gs, &gtg, &map, &samples, sa, ta)
    };
    println!(
        "registration: mean {:.3} median {:.3} distortion {:.4}",
        e.mean,
        e.median,
        distortion(&base)
    );
    if a.get(3).is_some_and(|x| x == "--distortion-only") {
        return Ok(());
    }
    for basis in [SourceBasis::Source, SourceBasis::Registered] {
        for k_max in [50, 100, 150] {
            let cfg = SpectralConfig {
                basis,
                k_max,
                final_iterations: 0,
                ..Default::default()
            };
            let t = std::time::Instant::now();
            let r = refine_spectral(
                &src,
                &tgt,
                &result,
                &RegisterConfig::default(),
                &cfg,
                Device::flex().autodiff(),
                &RunControl::default(),
            )?;
            let e = summarize(&geodesic_errors(
                &tgt.v,
                &tgt.f,
                &on_truth(&r.forward),
                &gt,
            )?);
            println!(
                "{basis:?} k_max {k_max}: mean {:.3} median {:.3} distortion {:.4} ({:.1} s)",
                e.mean,
                e.median,
                distortion(&r.forward),
                t.elapsed().as_secs_f64()
            );
        }
    }
    Ok(())
}
