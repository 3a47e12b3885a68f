//! The retry of a broken-looking proxy stage ([`RetryConfig`]): the check records the proxy
//! map's distortion against the filter's reference, a retry runs only above the ratio, and
//! the attempt that distorts less is the one kept.

use burn::prelude::Device;
use stablescore_data_gen::Pose;

use crate::common::{run_for, template_pair};
use stablescore_infer::model::load_default_model;
use stablescore_pipeline::{Plan, RetryConfig, Stage, StageKind, registration_distortion};

#[test]
fn the_retry_runs_above_its_ratio_and_keeps_the_less_distorted_attempt() {
    let (_, source, target) = template_pair(&Pose::rest(), &Pose::rest(), |s| s.muscle = 0.8);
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
        run_for(&source, &target, Some(&net), &cfg, 60).timings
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
