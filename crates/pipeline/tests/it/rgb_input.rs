//! A model trained on colour renders gets colour renders: the pipeline shades the meshes'
//! vertex colours (or textures) instead of normal maps, and refuses meshes without any.

use burn::prelude::Device;
use glam::{DVec3, Vec3};
use stablescore_infer::ImageKind;
use stablescore_infer::model::{LoadedModel, ModelConfig};
use stablescore_mesh::Mesh;
use stablescore_mesh::ops::primitives::icosphere;
use stablescore_pipeline::{Guidance, Plan, RunContext, StageKind, run_pipeline};
use stablescore_register::RegisterConfig;

fn rgb_model(device: &Device) -> LoadedModel {
    let config = ModelConfig::new().with_image_kind(ImageKind::Rgb);
    let model = config.init(device).unwrap();
    LoadedModel::new(config, model)
}

fn red_sphere(scale: DVec3) -> Mesh {
    let (v, f) = icosphere(2);
    let mut m = Mesh::new(v.iter().map(|p| *p * scale).collect(), f);
    m.color = Some(vec![Vec3::new(1.0, 0.0, 0.0); m.v.len()]);
    m
}

fn cfg() -> Plan {
    Plan {
        register: RegisterConfig {
            iterations: 3,
            lambda_normal: 0.0,
            ..RegisterConfig::default()
        },
        guidance: Guidance::Flow,
        views: vec![(0.0, 0.0), (90.0, 0.0)],
        render_size: 64,
        ..Plan::shipped().without(StageKind::Orient)
    }
}

/// The pipeline of [`cfg`] from `src` to `tgt` with an (untrained) RGB model on the CPU.
fn run_rgb(src: &Mesh, tgt: &Mesh) -> anyhow::Result<stablescore_pipeline::PipelineOutput> {
    let device = Device::flex();
    let model = rgb_model(&device);
    run_pipeline(
        src,
        tgt,
        Some(&model),
        &cfg(),
        &RunContext::default(),
        device.clone().autodiff(),
        &device,
    )
}

#[test]
fn rgb_model_sees_shaded_colours_not_normals() {
    let out = run_rgb(
        &red_sphere(DVec3::ONE),
        &red_sphere(DVec3::new(1.2, 0.9, 1.0)),
    )
    .unwrap();
    assert_eq!(out.flows.len(), 2);
    for view in out.source_views.iter().chain(&out.target_views) {
        let fg: Vec<&[f32; 3]> = view
            .pixels
            .iter()
            .zip(&view.mask)
            .filter_map(|(p, &m)| m.then_some(p))
            .collect();
        assert!(fg.len() > 100);
        // Lambert-shaded pure red: albedo (1,0,0) * (0.35 + 0.65 max(0, n.l)) in
        // [0.35, 1] on red, exactly 0 on green and blue. A normal map would not be.
        for p in fg {
            assert!(p[0] >= 0.349 && p[0] <= 1.0, "{p:?}");
            assert_eq!((p[1], p[2]), (0.0, 0.0), "{p:?}");
        }
    }
}

#[test]
fn rgb_model_refuses_a_mesh_without_appearance() {
    let mut tgt = red_sphere(DVec3::ONE);
    tgt.color = None;
    let err = run_rgb(&red_sphere(DVec3::ONE), &tgt)
        .err()
        .expect("target without colours must be refused");
    let msg = err.to_string();
    assert!(msg.contains("target mesh has neither"), "{msg}");
}
