//! The retry of a broken-looking proxy stage ([`RetryConfig`]): the check records the proxy
//! map's distortion against the filter's reference, a retry runs only above the ratio, and
//! the attempt that distorts less is the one kept, a registration from another turn of the
//! orientation search included.

use burn::prelude::Device;
use glam::DMat3;
use stablescore_data_gen::Pose;

use crate::common::{run_for, template_pair};
use stablescore_infer::model::load_default_model;
use stablescore_mesh::Mesh;
use stablescore_pipeline::{
    OrientationSearch, Plan, RetryConfig, Stage, StageKind, registration_distortion,
    registration_distortions, registration_turn,
};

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

/// A source without one of the target's hands, registered onto the target as it stands:
/// every source vertex lands on its own image, so the map source -> target keeps the
/// geodesic distances, while the target's hand can only take its images from the wrist
/// (one source part covering two target parts): the backward distortion sees it.
#[test]
fn a_part_registered_onto_nothing_is_seen_by_the_backward_distortion() {
    let (_, _, target) = template_pair(&Pose::rest(), &Pose::rest(), |_| {});
    let reach = target.v.iter().map(|p| p.x).fold(f64::MIN, f64::max);
    let kept: Vec<bool> = target.v.iter().map(|p| p.x < 0.75 * reach).collect();
    let mut index = vec![u32::MAX; target.v.len()];
    let mut v = Vec::new();
    for (i, p) in target.v.iter().enumerate() {
        if kept[i] {
            index[i] = v.len() as u32;
            v.push(*p);
        }
    }
    let f: Vec<[u32; 3]> = target
        .f
        .iter()
        .filter(|t| t.iter().all(|&i| kept[i as usize]))
        .map(|t| t.map(|i| index[i as usize]))
        .collect();
    let removed = target.v.len() - v.len();
    assert!(
        removed * 50 > target.v.len() && removed * 5 < target.v.len(),
        "{removed} of {} vertices cut",
        target.v.len()
    );
    let source = Mesh::new(v, f);
    let (forward, backward) = registration_distortions(&source, &source.v, &target, 32).unwrap();
    let alone = registration_distortion(&source, &source.v, &target, 32).unwrap();
    assert_eq!(forward, alone);
    // The cut changes the source's area, hence its unit frame's scale (about 0.013 here),
    // and nothing else.
    assert!(forward < 0.02, "{forward}");
    assert!(backward > 2.0 * forward, "{backward} against {forward}");
    // The full source registered onto itself: both ways undistorted.
    let (f2, b2) = registration_distortions(&target, &target.v, &target, 32).unwrap();
    assert!(f2.abs() < 1e-12 && b2.abs() < 1e-12, "{f2} {b2}");
}

/// A target facing away, and an orientation stage whose identity prior is too strong to
/// turn it: the chosen identity's map fails the check, the half turn the search scored is
/// tried, distorts less, and is kept with its turn, which the outputs undo.
#[test]
fn a_wrong_turn_is_replaced_by_the_searchs_other_turn_when_its_map_distorts_less() {
    let (_, source, mut target) = template_pair(&Pose::rest(), &Pose::rest(), |s| s.muscle = 0.8);
    let half = DMat3::from_rotation_y(std::f64::consts::PI);
    for p in &mut target.v {
        *p = half * *p;
    }
    let net = load_default_model(&Device::flex()).unwrap();
    let run = |other_turns: usize| {
        let mut cfg = Plan::shipped()
            .with(Stage::Orient(OrientationSearch {
                turn_prior: 10.0,
                ..OrientationSearch::auto()
            }))
            .with(Stage::Retry(RetryConfig {
                ratio: 0.0,
                other_turns,
                ..RetryConfig::default()
            }));
        cfg.register.multires.fine_iterations = 10;
        run_for(&source, &target, Some(&net), &cfg, 80)
    };
    // The mean distance of the registered source to the true images (same template).
    let error = |out: &stablescore_pipeline::PipelineOutput| {
        let n = target.v.len() as f64;
        let sum: f64 = out
            .result
            .vertices
            .iter()
            .zip(&target.v)
            .map(|(a, b)| (*a - *b).length())
            .sum();
        sum / n
    };
    let stuck = run(0);
    let o = stuck.orientation.as_ref().unwrap();
    assert!(
        o.angle_deg < 1.0,
        "the prior keeps the identity: {}",
        o.angle_deg
    );
    assert!(!stuck.timings.contains_key("proxy_turn_retry_0_distortion"));

    let out = run(2);
    let t = &out.timings;
    let (d1, d) = (
        t["proxy_check_distortion"],
        t["proxy_turn_retry_0_distortion"],
    );
    assert!(
        t["proxy_turn_retry_0_deg"] > 150.0,
        "{}",
        t["proxy_turn_retry_0_deg"]
    );
    assert_eq!(t["proxy_turn_retry_0_kept"], 1.0, "{d} against {d1}");
    assert!(d < d1, "{d} against {d1}");
    let o = out.orientation.as_ref().unwrap();
    assert!(o.angle_deg > 150.0, "{}", o.angle_deg);
    assert!(o.path.ends_with("turned again by the retry"), "{}", o.path);
    let (e0, e1) = (error(&stuck), error(&out));
    assert!(
        e1 < 0.5 * e0,
        "registered {e1} from the other turn against {e0}"
    );
}

/// The registration's own turn is the rigid fit of the source onto its registered
/// positions: a body turned and moved as a whole gives that turn, the body in place none.
#[test]
fn a_registrations_own_turn_is_the_rigid_fit_of_its_map() {
    let (_, source, _) = template_pair(&Pose::rest(), &Pose::rest(), |_| {});
    let axis = glam::DVec3::new(1.0, 2.0, 3.0).normalize();
    let r = DMat3::from_axis_angle(axis, 30f64.to_radians());
    let moved: Vec<glam::DVec3> = source
        .v
        .iter()
        .map(|p| r * *p + glam::DVec3::new(0.3, -0.2, 0.1))
        .collect();
    let (fit, deg) = registration_turn(&source, &moved);
    assert!((deg - 30.0).abs() < 1e-6, "{deg}");
    let diff = (fit - r).to_cols_array();
    assert!(diff.iter().all(|x| x.abs() < 1e-9), "{fit:?} against {r:?}");
    let (_, none) = registration_turn(&source, &source.v);
    assert!(none.abs() < 1e-6, "{none}");
}
