//! Helpers shared by the integration tests of this package.

use stablescore_data_gen::{Pose, ShapeParams, TemplateModel};
use stablescore_mesh::Mesh;

/// The template (its assets fetched by data_gen), the average body in `source_pose` and
/// a heavier one (weight 0.9, then `edit`) in `target_pose`.
pub fn template_pair(
    source_pose: &Pose,
    target_pose: &Pose,
    edit: impl FnOnce(&mut ShapeParams),
) -> (TemplateModel, Mesh, Mesh) {
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let source = model.mesh(&ShapeParams::default(), source_pose);
    let mut heavy = ShapeParams {
        weight: 0.9,
        ..ShapeParams::default()
    };
    edit(&mut heavy);
    let target = model.mesh(&heavy, target_pose);
    (model, source, target)
}

/// [`run_pipeline`](stablescore_pipeline::run_pipeline) from `source` to `target` with
/// `plan` for `iterations` iterations on the CPU; must succeed.
pub fn run_for(
    source: &Mesh,
    target: &Mesh,
    net: Option<&stablescore_infer::model::LoadedModel>,
    plan: &stablescore_pipeline::Plan,
    iterations: usize,
) -> stablescore_pipeline::PipelineOutput {
    let device = burn::prelude::Device::flex();
    let control = stablescore_register::RunControl {
        iterations: Some(iterations),
        ..Default::default()
    };
    stablescore_pipeline::run_pipeline(
        source,
        target,
        net,
        plan,
        &stablescore_pipeline::RunContext::new(control),
        device.clone().autodiff(),
        &device,
    )
    .unwrap()
}
