//! Spectral refinement of an existing registration, scored against the ground truth, for
//! comparing refinement settings without registering again:
//! `diagnose spectral SOURCE TARGET REG_DIR TRUTH [--distortion-only]`
//! (REG_DIR a `register` output of that pair, e.g. from `bench-accuracy --out`; TRUTH a
//! gen-pairs `gt.txt`, or `A.vts,B.vts` for the scan sets' sparse ground truth).

use std::path::Path;

use burn::prelude::Device;
use stablescore_pipeline::{SourceBasis, SpectralConfig, refine_spectral};
use stablescore_register::correspond::project_onto;
use stablescore_register::{RegisterConfig, RegistrationResult, RunControl};

use crate::pair::TruthPair;

pub fn run(a: &[String]) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.len() >= 4,
        "usage: spectral SOURCE TARGET REG_DIR gt.txt|A.vts,B.vts [--distortion-only]"
    );
    let pair = TruthPair::files(Path::new(&a[0]), Path::new(&a[1]), &a[3])?;
    let (src, tgt) = (&pair.source, &pair.target);
    let reg = Path::new(&a[2]);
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
    let e = pair.score_map(&base)?;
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
    let (sa, ta) = (area(src), area(tgt));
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
    let snapped: Vec<stablescore_mesh::geodesic::SurfacePoint> = base
        .iter()
        .map(|(f, w)| {
            let k = (0..3).max_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap_or(0);
            let mut b = [0.0; 3];
            b[k] = 1.0;
            (*f, b)
        })
        .collect();
    let es = pair.score_map(&snapped)?;
    println!(
        "registration snapped to vertices: mean {:.3} median {:.3}",
        es.mean, es.median
    );
    if a.get(4).is_some_and(|x| x == "--distortion-only") {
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
                src,
                tgt,
                &result,
                &RegisterConfig::default(),
                &cfg,
                Device::flex().autodiff(),
                &RunControl::default(),
            )?;
            let e = pair.score_map(&r.forward)?;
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
