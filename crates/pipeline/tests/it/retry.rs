//! The retry of a broken-looking proxy stage ([`RetryConfig`]): the check records the proxy
//! map's distortion against the filter's reference, a retry runs only above the ratio, and
//! the attempt that distorts less is the one kept.

use burn::prelude::Device;
use stablescore_data_gen::{Pose, ShapeParams, TemplateModel};
use stablescore_infer::model::load_default_model;
use stablescore_pipeline::{
    Plan, RetryConfig, RunContext, Stage, StageKind, registration_distortion, run_pipeline,
};
use stablescore_register::RunControl;

#[test]
fn the_retry_runs_above_its_ratio_and_keeps_the_less_distorted_attempt() {
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let source = model.mesh(&ShapeParams::default(), &Pose::rest());
    let heavy = ShapeParams {
        weight: 0.9,
        muscle: 0.8,
        ..ShapeParams::default()
    };
    let target = model.mesh(&heavy, &Pose::rest());
    // A registration onto its own target is undistorted; the undeformed heavy body is not.
    let same = registration_distortion(&target, &target.v, &target, 16).unwrap();
    assert!(same.abs() < 1e-12, "{same}");
    let device = Device::flex();
    let net = load_default_model(&device).unwrap();
    let run = |ratio: f64| {
        // Orientation is not what is tested here.
        let mut cfg = Plan::shipped()
            .without(StageKind::Orient)
            .with(Stage::Retry(RetryConfig {
                ratio,
                ..RetryConfig::default()
            }));
        cfg.register.multires.fine_iterations = 10;
        let control = RunControl {
            iterations: Some(60),
            ..RunControl::default()
        };
        let out = run_pipeline(
            &source,
            &target,
            Some(&net),
            &cfg,
            &RunContext::new(control),
            device.clone().autodiff(),
            &device,
        )
        .unwrap();
        out.timings
    };
    // Ratio 0: every pair retries.
    let t = run(0.0);
    let (d1, reference) = (t["proxy_check_distortion"], t["proxy_check_reference"]);
    assert!(d1 > 0.0 && d1.is_finite(), "{d1}");
    assert!(reference > 0.0 && reference.is_finite(), "{reference}");
    let d2 = t["proxy_retry_distortion"];
    assert_eq!(t["proxy_retry_kept"], if d2 < d1 { 1.0 } else { 0.0 });
    // The retry filters the proxy stage's flows again instead of running the 2D model.
    assert_eq!(t["proxy_retry_flows_reused"], 1.0);
    // An infinite ratio: checked, never retried.
    let t = run(f64::INFINITY);
    assert!(t.contains_key("proxy_check_distortion"));
    assert!(!t.contains_key("proxy_retry_distortion"));
}
