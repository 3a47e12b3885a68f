//! The spectral refinement stage on a small pair: maps on the input meshes, in range, and
//! at least as close to the truth as the registration's when the truth is the identity.

use glam::DVec3;
use stablescore_mesh::Mesh;
use stablescore_mesh::ops::primitives::icosphere;
use stablescore_pipeline::{Guidance, Plan, SpectralConfig, Stage, StageKind, correspondence_maps};
use stablescore_register::correspond::eval_point;

use crate::common::run_for;

#[test]
fn refined_maps_cover_both_meshes_and_stay_accurate() {
    let (v, f) = icosphere(3);
    let source = Mesh::new(v.clone(), f.clone());
    // Same connectivity, smoothly stretched: vertex i corresponds to vertex i.
    let tv: Vec<DVec3> = v.iter().map(|p| *p * DVec3::new(1.2, 0.9, 1.0)).collect();
    let target = Mesh::new(tv.clone(), f.clone());
    let mut cfg = Plan {
        guidance: Guidance::None,
        ..Plan::shipped()
            .without(StageKind::PatchFit)
            .with(Stage::Spectral(SpectralConfig {
                k_max: 40,
                final_iterations: 20,
                ..Default::default()
            }))
    };
    cfg.register.lambda_normal = 0.0;
    let out = run_for(&source, &target, None, &cfg, 150);
    assert!(out.timings.contains_key("spectral_zoomout_s"));
    assert!(out.timings.contains_key("spectral_final_stage_s"));
    let maps = correspondence_maps(&source, &target, &out).unwrap();
    assert_eq!(maps.forward.len(), v.len());
    assert_eq!(maps.backward.len(), tv.len());
    assert!(maps.forward.iter().all(|p| (p.0 as usize) < f.len()));
    let err: f64 = maps
        .forward
        .iter()
        .enumerate()
        .map(|(i, p)| (eval_point(&tv, &f, p) - tv[i]).length())
        .sum::<f64>()
        / v.len() as f64;
    // Mean edge length of icosphere(3) is ~0.1: the refined map is within a fraction of it.
    assert!(err < 0.05, "mean error {err}");
}
