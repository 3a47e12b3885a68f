//! The coarse-to-fine schedule on a source above `fine_max_faces`: the fine stage runs on a
//! decimation and the full source follows by one Poisson solve; the result is in the full
//! source's topology and as close to the target as the stage it came from.

use burn::prelude::Device;
use stablescore_data_gen::Pose;

use crate::common::template_pair;
use stablescore_mesh::Mesh;
use stablescore_pipeline::{Guidance, Plan, RunContext, run_pipeline};
use stablescore_register::config::MultiresConfig;
use stablescore_register::{RegisterConfig, RunControl};

/// Mean distance between registered vertex i and target vertex i (the pair shares its
/// topology, so vertex i is the ground truth), in units of the target's sqrt(area).
fn mean_error(registered: &[glam::DVec3], target: &Mesh) -> f64 {
    let s = stablescore_register::frame::Similarity::unit_frame(&target.v, &target.f).scale;
    registered
        .iter()
        .zip(&target.v)
        .map(|(a, b)| a.distance(*b))
        .sum::<f64>()
        / registered.len() as f64
        / s
}

/// Geometry-only pipeline run of `source` onto `target` with these multires settings.
fn register(
    source: &Mesh,
    target: &Mesh,
    multires: MultiresConfig,
    iterations: usize,
    prepared: Option<std::sync::Arc<stablescore_pipeline::SourcePreparation>>,
) -> stablescore_pipeline::PipelineOutput {
    let cfg = Plan {
        guidance: Guidance::None,
        register: RegisterConfig {
            iterations,
            multires,
            ..RegisterConfig::default()
        },
        ..Plan::shipped()
    };
    let control = RunControl {
        stop: None,
        progress: false,
        iterations: None,
    };
    let device = Device::flex();
    run_pipeline(
        source,
        target,
        None,
        &cfg,
        &RunContext {
            control,
            prepared,
            ..RunContext::default()
        },
        device.clone().autodiff(),
        &device,
    )
    .expect("registration")
}

#[test]
fn large_source_fine_stage_on_a_decimation_then_one_solve() {
    let (_, source, target) = template_pair(&Pose::rest(), &Pose::rest(), |s| {
        s.muscle = 0.8;
        s.height = 0.3;
    });
    let run = |multires: MultiresConfig, iterations: usize| {
        register(&source, &target, multires, iterations, None)
    };
    let mr = MultiresConfig {
        proxy_faces: 2000,
        fine_iterations: 60,
        fine_max_faces: 8000,
        ..MultiresConfig::default()
    };
    let large = run(mr.clone(), 200);
    assert_eq!(large.result.vertices.len(), source.v.len());
    assert!(large.result.vertices.iter().all(|p| p.is_finite()));
    let fine_faces = large.timings.get("fine_faces").copied().unwrap_or(0.0);
    assert!(
        (7000.0..=8500.0).contains(&fine_faces),
        "fine stage on {fine_faces} faces"
    );
    assert!(large.timings.contains_key("full_s"), "{:?}", large.timings);
    assert_eq!(large.result.iterations_run, 200);

    // The same schedule with the fine stage at full resolution: the carried result is as
    // good, and both beat the rough alignment (no iterations).
    let full = run(
        MultiresConfig {
            fine_max_faces: 0,
            ..mr
        },
        200,
    );
    assert!(!full.timings.contains_key("full_s"));
    let none = run(MultiresConfig::default(), 0);
    let (e_large, e_full, e_none) = (
        mean_error(&large.result.vertices, &target),
        mean_error(&full.result.vertices, &target),
        mean_error(&none.result.vertices, &target),
    );
    eprintln!("mean error / sqrt(area): large {e_large:.4}, full {e_full:.4}, none {e_none:.4}");
    assert!(e_large < 0.8 * e_none, "{e_large} vs rough {e_none}");
    assert!(
        e_large < e_full * 1.15 + 1e-3,
        "{e_large} vs full-resolution fine stage {e_full}"
    );
}

/// A preparation made beforehand gives the same registration as one made in the run, and
/// one made for another mesh or other settings is not used.
#[test]
fn prepared_source_is_reused_only_for_its_own_mesh() {
    use stablescore_pipeline::SourcePreparation;
    use std::sync::Arc;
    let (_, source, target) = template_pair(&Pose::rest(), &Pose::rest(), |_| {});
    let mr = MultiresConfig {
        proxy_faces: 2000,
        fine_iterations: 20,
        ..MultiresConfig::default()
    };
    let prep = Arc::new(SourcePreparation::new(&source, &mr).expect("prepare"));
    assert!(prep.fits(&source, &mr));
    assert!(!prep.fits(&target, &mr), "another mesh");
    let other = MultiresConfig {
        proxy_faces: 3000,
        ..mr.clone()
    };
    assert!(!prep.fits(&source, &other), "other settings");

    let run = |prepared: Option<Arc<SourcePreparation>>| {
        register(&source, &target, mr.clone(), 60, prepared)
    };
    let fresh = run(None);
    let reused = run(Some(prep));
    assert_eq!(fresh.result.vertices, reused.result.vertices);
    assert!(fresh.timings["decimate_s"] > 0.0);
    assert_eq!(
        reused.timings["decimate_s"], 0.0,
        "made beforehand, not again"
    );
}
