//! The initial-rotation search: on a template pair it keeps "no rotation" when the meshes
//! face the same way, and finds the turn when the target is rotated about the vertical axis.

use burn::prelude::Device;
use glam::DVec3;
use stablescore_data_gen::{Pose, ShapeParams, TemplateModel};
use stablescore_infer::model::load_default_model;
use stablescore_mesh::Mesh;
use stablescore_pipeline::{
    Guidance, PipelineConfig, RotationSearch, candidate_rotation, run_pipeline, search_rotation,
};
use stablescore_register::frame::Similarity;
use stablescore_register::{RegisterConfig, RunControl};

fn unit(m: &Mesh) -> Mesh {
    let s = Similarity::unit_frame(&m.v, &m.f);
    Mesh::new(m.v.iter().map(|p| s.to_unit(*p)).collect(), m.f.clone())
}

#[test]
fn rotation_search_finds_the_turn_and_keeps_aligned_pairs() {
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let source = unit(&model.mesh(&ShapeParams::default(), &Pose::rest()));
    let heavy = ShapeParams {
        weight: 0.9,
        muscle: 0.8,
        height: 0.3,
        ..ShapeParams::default()
    };
    let target = unit(&model.mesh(&heavy, &Pose::rest()));
    let device = Device::flex();
    let net = load_default_model(&device).unwrap();
    let cfg = PipelineConfig::default();
    let search = RotationSearch::default();

    let aligned = search_rotation(&source, &target, &net, &cfg, &search, &device).unwrap();
    assert_eq!(aligned.candidates.len(), 8);
    assert_eq!(
        (aligned.yaw_deg, aligned.flipped),
        (0.0, false),
        "{aligned:?}"
    );

    // Target turned by +90 degrees about +Y: the source must be turned the same way.
    let r = candidate_rotation(90.0, false);
    let turned = Mesh::new(target.v.iter().map(|p| r * *p).collect(), target.f.clone());
    let choice = search_rotation(&source, &turned, &net, &cfg, &search, &device).unwrap();
    assert_eq!(
        (choice.yaw_deg, choice.flipped),
        (90.0, false),
        "{choice:?}"
    );
    let best = choice.score;
    for &(y, f, s) in &choice.candidates {
        if (y, f) != (90.0, false) {
            assert!(s < best, "candidate {y} {f} scores {s} >= {best}");
        }
    }
    // R_y(90) maps +X to -Z.
    let x = choice.matrix() * DVec3::X;
    assert!((x - DVec3::new(0.0, 0.0, -1.0)).length() < 1e-12, "{x}");
}

#[test]
fn pipeline_turns_the_target_back_and_returns_vertices_in_its_frame() {
    // Target = the source itself turned by 270 degrees and moved: after the search and one
    // (geometry-only) iteration, every source vertex sits on its own turned copy.
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let source = model.mesh(&ShapeParams::default(), &Pose::rest());
    let r = candidate_rotation(270.0, false);
    let shift = DVec3::new(3.0, -1.0, 0.5);
    let target = Mesh::new(
        source.v.iter().map(|p| r * *p + shift).collect(),
        source.f.clone(),
    );
    let device = Device::flex();
    let net = load_default_model(&device).unwrap();
    let cfg = PipelineConfig {
        guidance: Guidance::None,
        rotation_search: Some(RotationSearch::default()),
        register: RegisterConfig {
            iterations: 1,
            learning_rate: 1e-9,
            ..RegisterConfig::default()
        },
        ..PipelineConfig::default()
    };
    let out = run_pipeline(
        &source,
        &target,
        Some(&net),
        &cfg,
        device.clone().autodiff(),
        &device,
        &RunControl::default(),
    )
    .unwrap();
    let choice = out.rotation.as_ref().expect("searched");
    assert_eq!(
        (choice.yaw_deg, choice.flipped),
        (270.0, false),
        "{choice:?}"
    );
    let worst = out
        .result
        .vertices
        .iter()
        .zip(&target.v)
        .map(|(a, b)| (*a - *b).length())
        .fold(0.0f64, f64::max);
    assert!(worst < 1e-3, "largest vertex offset {worst}");
}

#[test]
fn orientation_search_finds_an_arbitrary_turn_with_a_margin() {
    use glam::DMat3;
    use stablescore_pipeline::orientation::angle_deg;
    use stablescore_pipeline::{OrientationSearch, search_orientation};
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let source = unit(&model.mesh(&ShapeParams::default(), &Pose::rest()));
    let heavy = ShapeParams {
        weight: 0.9,
        muscle: 0.8,
        height: 0.3,
        ..ShapeParams::default()
    };
    let target = unit(&model.mesh(&heavy, &Pose::rest()));
    // Not a multiple of 90 degrees, and not about the vertical axis.
    let turn = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 2.0);
    let turned = Mesh::new(
        target.v.iter().map(|p| turn * *p).collect(),
        target.f.clone(),
    );
    let device = Device::flex();
    let net = load_default_model(&device).unwrap();
    let cfg = PipelineConfig::default();
    let choice = search_orientation(
        &source,
        &turned,
        &net,
        &cfg,
        &OrientationSearch::default(),
        &device,
    )
    .unwrap();
    let err = angle_deg(choice.matrix().transpose() * turn);
    assert!(
        err < 25.0,
        "kept a turn {err:.1} deg from the truth: {:?}",
        choice.kind
    );
    assert!(
        choice.margin > 0.0 && !choice.thin,
        "margin {}",
        choice.margin
    );
    assert!(choice.candidates.len() >= 24);
}

#[test]
fn up_axis_turns_inputs_to_y_up_and_results_back() {
    use stablescore_pipeline::UpAxis;
    for (s, axis) in [
        ("+x", DVec3::X),
        ("-x", DVec3::NEG_X),
        ("+y", DVec3::Y),
        ("-y", DVec3::NEG_Y),
        ("+z", DVec3::Z),
        ("-z", DVec3::NEG_Z),
    ] {
        let u = UpAxis::parse(s).unwrap();
        assert!((u.to_y_up() * axis - DVec3::Y).length() < 1e-12, "{s}");
        assert!((u.to_y_up().determinant() - 1.0).abs() < 1e-12);
    }
    assert!(UpAxis::parse("up").is_err());
    // A Z-up copy of a mesh registered onto itself (geometry only, one tiny step): the result
    // is in the input (Z-up) frame.
    let (v, f) = stablescore_mesh::ops::primitives::icosphere(2);
    let zup: Vec<DVec3> = v.iter().map(|p| *p * DVec3::new(1.0, 0.5, 2.0)).collect();
    let mesh = Mesh::new(zup.clone(), f);
    let cfg = PipelineConfig {
        guidance: Guidance::None,
        up: UpAxis::PosZ,
        register: RegisterConfig {
            iterations: 1,
            learning_rate: 1e-9,
            lambda_normal: 0.0,
            ..RegisterConfig::default()
        },
        ..PipelineConfig::default()
    };
    let device = Device::flex();
    let out = run_pipeline(
        &mesh,
        &mesh,
        None,
        &cfg,
        device.clone().autodiff(),
        &device,
        &RunControl::default(),
    )
    .unwrap();
    let worst = out
        .result
        .vertices
        .iter()
        .zip(&zup)
        .map(|(a, b)| (*a - *b).length())
        .fold(0.0f64, f64::max);
    assert!(worst < 1e-4, "{worst}");
}
