//! The frame and orientation stages: the up axis and the orientation search's turn are
//! applied once to the inputs, and the results come back in the input target's frame.

use burn::prelude::Device;
use glam::{DMat3, DVec3};
use stablescore_data_gen::{Pose, ShapeParams, TemplateModel};
use stablescore_infer::model::load_default_model;
use stablescore_mesh::Mesh;
use stablescore_pipeline::orientation::angle_deg;
use stablescore_pipeline::{
    FrameConfig, Guidance, OrientationSearch, Plan, RunContext, Stage, StageKind, UpAxis, UpChoice,
    run_pipeline,
};
use stablescore_register::RegisterConfig;
use stablescore_register::frame::Similarity;

fn unit(m: &Mesh) -> Mesh {
    let s = Similarity::unit_frame(&m.v, &m.f);
    Mesh::new(m.v.iter().map(|p| s.to_unit(*p)).collect(), m.f.clone())
}

/// A geometry-only plan that barely moves the source (one tiny step), with these stages.
fn still(stages: Vec<Stage>) -> Plan {
    let base = Plan::shipped();
    Plan {
        guidance: Guidance::None,
        register: RegisterConfig {
            iterations: 1,
            learning_rate: 1e-9,
            lambda_normal: 0.0,
            ..RegisterConfig::default()
        },
        stages: stages
            .into_iter()
            .chain(base.stages.into_iter().filter(|s| {
                !matches!(
                    s.kind(),
                    StageKind::Frame | StageKind::Orient | StageKind::PatchFit
                )
            }))
            .collect(),
        ..base
    }
}

/// The plan run on the pair with the plain flex device (and its autodiff).
fn run(
    source: &Mesh,
    target: &Mesh,
    model: Option<&stablescore_infer::model::LoadedModel>,
    plan: &Plan,
) -> stablescore_pipeline::PipelineOutput {
    let device = Device::flex();
    run_pipeline(
        source,
        target,
        model,
        plan,
        &RunContext::default(),
        device.clone().autodiff(),
        &device,
    )
    .unwrap()
}

fn worst_offset(a: &[DVec3], b: &[DVec3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(a, b)| (*a - *b).length())
        .fold(0.0f64, f64::max)
}

#[test]
fn the_target_is_turned_once_and_the_vertices_come_back_in_its_frame() {
    // Target = the source itself turned by 270 degrees about +Y and moved: after the full
    // search and one (geometry-only) iteration, every source vertex sits on its own turned
    // copy.
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let source = model.mesh(&ShapeParams::default(), &Pose::rest());
    let r = DMat3::from_rotation_y(270f64.to_radians());
    let shift = DVec3::new(3.0, -1.0, 0.5);
    let target = Mesh::new(
        source.v.iter().map(|p| r * *p + shift).collect(),
        source.f.clone(),
    );
    let device = Device::flex();
    let net = load_default_model(&device).unwrap();
    let plan = still(vec![Stage::Orient(OrientationSearch::default())]);
    let out = run(&source, &target, Some(&net), &plan);
    let choice = out.orientation.as_ref().expect("searched");
    let err = angle_deg(choice.matrix().transpose() * r);
    assert!(err < 1.0, "kept a turn {err:.1} deg from the truth");
    let worst = worst_offset(&out.result.vertices, &target.v);
    assert!(worst < 1e-3, "largest vertex offset {worst}");
    let names: Vec<&str> = out.stages.iter().map(|s| s.stage.as_str()).collect();
    assert_eq!(
        names,
        ["orient", "register_proxy", "retry", "register_fine"]
    );
}

#[test]
fn a_source_lying_along_z_is_stood_up_once_and_its_results_turned_back() {
    // The template body laid along +Z (a Z-up tool's file), registered onto a moved copy of
    // itself: `auto` detects +Z, and the vertices come back in the Z-up frame.
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let upright = model.mesh(&ShapeParams::default(), &Pose::rest());
    let lay = UpAxis::PosZ.to_y_up().transpose();
    let source = Mesh::new(
        upright.v.iter().map(|p| lay * *p).collect(),
        upright.f.clone(),
    );
    let target = Mesh::new(
        source
            .v
            .iter()
            .map(|p| *p + DVec3::new(0.2, 0.0, 1.0))
            .collect(),
        source.f.clone(),
    );
    let plan = still(vec![Stage::Frame(FrameConfig::default())]);
    let out = run(&source, &target, None, &plan);
    assert_eq!((out.frame.up.as_str(), out.frame.detected), ("+z", true));
    let worst = worst_offset(&out.result.vertices, &target.v);
    assert!(worst < 1e-3, "largest vertex offset {worst}");
}

#[test]
fn files_lying_along_another_axis_get_the_intrinsic_proposals() {
    // SCAPE-like files: the body lies along +X, the target (another shape) turned by 150
    // degrees about that axis. The frame stage detects +X, so the orientation stage adds the pose-blind
    // proposals (the files' facing means nothing) and finds the turn; standing files of
    // the same pair do not get them.
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let upright = model.mesh(&ShapeParams::default(), &Pose::rest());
    let lay = UpAxis::PosX.to_y_up().transpose();
    let turn = DMat3::from_rotation_x(150f64.to_radians());
    let source = Mesh::new(
        upright.v.iter().map(|p| lay * *p).collect(),
        upright.f.clone(),
    );
    // Another body shape, so that the geodesics differ a little.
    let heavy = ShapeParams {
        weight: 0.9,
        muscle: 0.8,
        ..ShapeParams::default()
    };
    let other = model.mesh(&heavy, &Pose::rest());
    let shift = DVec3::new(0.5, -0.2, 1.0);
    let target = Mesh::new(
        other.v.iter().map(|p| turn * (lay * *p) + shift).collect(),
        other.f.clone(),
    );
    let net = load_default_model(&Device::flex()).expect("the shipped 2D model");
    let plan = still(vec![
        Stage::Frame(FrameConfig::default()),
        Stage::Orient(OrientationSearch::auto()),
    ]);
    let out = run(&source, &target, Some(&net), &plan);
    assert_eq!((out.frame.up.as_str(), out.frame.detected), ("+x", true));
    let orient = out.stages.iter().find(|s| s.stage == "orient").unwrap();
    assert!(
        orient
            .note
            .as_deref()
            .is_some_and(|n| n.contains("intrinsic proposals on")),
        "{:?}",
        orient.note
    );
    let choice = out.orientation.as_ref().expect("searched");
    // With proposals, only the turns about the long axis near one are tried (of 16).
    let yaws = choice
        .candidates
        .iter()
        .filter(|c| c.kind == "up-axis")
        .count();
    assert!((1..16).contains(&yaws), "{yaws} long-axis turns scored");
    let yaws_near = yaws;
    let best = choice
        .proposals_best_distortion
        .expect("the proposals' distortion");
    assert!(
        best > 0.0 && best < 0.1,
        "two shapes of one template keep their geodesics: {best}"
    );
    // In the working (Y-up) frame the target is the source turned about +Y.
    let u = UpAxis::PosX.to_y_up();
    let truth = u * turn * u.transpose();
    let err = angle_deg(choice.matrix().transpose() * truth);
    assert!(err < 15.0, "kept a turn {err:.1} deg from the truth");
    // The turn kept is a proposal's own rigid fit (`turn_from_proposal`), not the
    // best-scored yaw near it: two rest poses give a near-exact fit. Two shapes of one
    // template: the proposals were made and ranked.
    assert_eq!(choice.kind, "intrinsic");
    assert!(choice.proposal_sure.is_some());
    let mut scored = OrientationSearch::auto();
    scored.intrinsic.turn_from_proposal = false;
    let out = run(
        &source,
        &target,
        Some(&net),
        &still(vec![
            Stage::Frame(FrameConfig::default()),
            Stage::Orient(scored),
        ]),
    );
    let by_score = out.orientation.as_ref().expect("searched");
    let err_scored = angle_deg(by_score.matrix().transpose() * truth);
    assert!(
        err <= err_scored + 0.5 && err < 5.0,
        "the proposal's turn {err:.1} deg from the truth, the best-scored turn {err_scored:.1}"
    );

    // Where the 2D scores are trusted (`trust_score` reached), the choice is the search's
    // without curvature; where they never are, a sure proposal's turn holds.
    let with = |edit: &dyn Fn(&mut OrientationSearch)| {
        let mut o = OrientationSearch::auto();
        edit(&mut o);
        let out = run(
            &source,
            &target,
            Some(&net),
            &still(vec![Stage::Frame(FrameConfig::default()), Stage::Orient(o)]),
        );
        out.orientation.expect("searched")
    };
    let plain = with(&|o| o.intrinsic.curvature_radius = 0.0);
    assert_eq!(plain.proposal_sure, Some(false));
    let trusted = with(&|o| o.intrinsic.trust_score = -1.0);
    let apart = angle_deg(trusted.matrix().transpose() * plain.matrix());
    // Two shapes of one template agree in curvature: the best proposal is sure.
    assert_eq!(trusted.proposal_sure, Some(true));
    // The same choice up to the refinement about the up axis (the candidates near the sure
    // proposal join the coarse ranking).
    assert!(
        apart < 2.0,
        "trusted 2D scores: {apart:.3} deg from the search without curvature"
    );
    // Never trusting them keeps the sure proposal's own turn (on these smooth template
    // bodies it is the half turn: the case `trust_score` is for; the shipped choice is
    // right, above).
    let held = with(&|o| o.intrinsic.trust_score = 2.0);
    assert_eq!(
        (held.kind.as_str(), held.proposal_sure),
        ("intrinsic", Some(true))
    );
    // The sure proposal's turn kept: its map at the source's 5 geodesic extremities comes
    // with it (the later stages' proposal landmarks), at distinct vertices of both meshes.
    let ex = &held.proposal_extremities;
    assert_eq!(ex.len(), 5, "{ex:?}");
    let distinct = |k: fn(&(u32, u32)) -> u32| {
        let mut v: Vec<u32> = ex.iter().map(k).collect();
        v.sort_unstable();
        v.dedup();
        v.len()
    };
    assert_eq!((distinct(|p| p.0), distinct(|p| p.1)), (5, 5), "{ex:?}");
    // A turn from the 2D scores far from the sure proposal's brings none.
    if angle_deg(trusted.matrix().transpose() * held.matrix()) > 25.0 {
        assert!(trusted.proposal_extremities.is_empty());
    }

    // Proposals whose maps keep the geodesics worse than `max_distortion` are set aside.
    let mut strict = OrientationSearch::auto();
    strict.intrinsic.max_distortion = best / 2.0;
    let strict_plan = still(vec![
        Stage::Frame(FrameConfig::default()),
        Stage::Orient(strict),
    ]);
    let out = run(&source, &target, Some(&net), &strict_plan);
    let choice = out.orientation.as_ref().expect("searched");
    assert_eq!(choice.proposals_best_distortion, Some(best));
    let yaws = choice
        .candidates
        .iter()
        .filter(|c| c.kind == "up-axis")
        .count();
    // Without proposals the fast path runs again, or the yaws far from them are tried too.
    assert!(
        choice.path.starts_with("aligned") || yaws > yaws_near,
        "{}: {yaws} long-axis turns scored without proposals, {yaws_near} with",
        choice.path
    );

    // The same bodies standing (+Y in the files): no detected axis, no proposals.
    let standing = Mesh::new(
        upright.v.iter().map(|p| *p + shift).collect(),
        upright.f.clone(),
    );
    let out = run(&upright, &standing, Some(&net), &plan);
    assert_eq!((out.frame.up.as_str(), out.frame.detected), ("+y", false));
    let orient = out.stages.iter().find(|s| s.stage == "orient").unwrap();
    assert!(orient.note.is_none(), "{:?}", orient.note);
    let choice = out.orientation.as_ref().expect("searched");
    assert!(choice.candidates.iter().all(|c| c.kind != "intrinsic"));
    assert!(choice.angle_deg < 15.0, "turned {} deg", choice.angle_deg);
}

#[test]
fn orientation_search_finds_an_arbitrary_turn_with_a_margin() {
    use stablescore_pipeline::search_orientation;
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
    let cfg = Plan::shipped();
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
    let cfg = still(vec![Stage::Frame(FrameConfig {
        up: UpChoice::Axis(UpAxis::PosZ),
        ..FrameConfig::default()
    })]);
    let out = run(&mesh, &mesh, None, &cfg);
    let worst = out
        .result
        .vertices
        .iter()
        .zip(&zup)
        .map(|(a, b)| (*a - *b).length())
        .fold(0.0f64, f64::max);
    assert!(worst < 1e-4, "{worst}");
}

#[test]
fn a_source_without_a_long_axis_takes_the_target_s() {
    // A ball (no clear long axis) onto a body-like ellipsoid lying along X: `auto` takes +X
    // from the target, and the results still come back in the target's frame.
    let (v, f) = stablescore_mesh::ops::primitives::icosphere(2);
    let ball = Mesh::new(v.clone(), f.clone());
    let lying = Mesh::new(
        v.iter()
            .map(|p| *p * DVec3::new(2.5, 0.8, 0.6) + DVec3::new(4.0, 1.0, 0.0))
            .collect(),
        f,
    );
    let plan = still(vec![Stage::Frame(FrameConfig::default())]);
    let out = run(&ball, &lying, None, &plan);
    assert_eq!((out.frame.up.as_str(), out.frame.detected), ("+x", true));
    let centre = |p: &[DVec3]| p.iter().copied().sum::<DVec3>() / p.len() as f64;
    let off = (centre(&out.result.vertices) - centre(&lying.v)).length();
    assert!(off < 0.05, "registered centre {off} from the target's");
    // A source standing along Y keeps +Y whatever the target does.
    let tall = Mesh::new(
        v.iter().map(|p| *p * DVec3::new(0.6, 2.5, 0.8)).collect(),
        lying.f.clone(),
    );
    let out = run(&tall, &lying, None, &plan);
    assert_eq!((out.frame.up.as_str(), out.frame.detected), ("+y", false));
}

#[test]
fn a_level_model_keeps_plus_y_for_bodies_lying_along_x() {
    // A quadruped-like ellipsoid along X: an upright (human) model stands it up along X, a
    // level (quadruped) model keeps the files' +Y.
    let (v, f) = stablescore_mesh::ops::primitives::icosphere(2);
    let body = Mesh::new(
        v.iter().map(|p| *p * DVec3::new(2.5, 0.8, 0.6)).collect(),
        f,
    );
    let plan = still(vec![Stage::Frame(FrameConfig::default())]);
    let mut net = load_default_model(&Device::flex()).expect("the shipped 2D model");
    let out = run(&body, &body, Some(&net), &plan);
    assert_eq!((out.frame.up.as_str(), out.frame.detected), ("+x", true));
    net.config.frame = stablescore_infer::BodyFrame::Level;
    let out = run(&body, &body, Some(&net), &plan);
    assert_eq!((out.frame.up.as_str(), out.frame.detected), ("+y", false));
    assert!(worst_offset(&out.result.vertices, &body.v) < 1e-4);
}

/// Mean distance (target's unit frame) of registered source vertices to their true target
/// vertices (shared template connectivity: the identity map).
fn mean_error(registered: &[DVec3], target: &Mesh) -> f64 {
    let tf = Similarity::unit_frame(&target.v, &target.f);
    registered
        .iter()
        .zip(&target.v)
        .map(|(p, q)| (tf.to_unit(*p) - tf.to_unit(*q)).length())
        .sum::<f64>()
        / target.v.len() as f64
}

#[test]
fn oracle_flows_follow_the_frame_turn() {
    // The same template pair as given (+Y up) and lying along +X: the frame stage stands the
    // second up, and the oracle map must follow that turn, so both runs register alike.
    use stablescore_pipeline::{Diagnostics, OracleMap};
    let template = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let mut pose = Pose::a_pose();
    pose.arm_l.elevation = Some(0.6);
    pose.leg_r.flexion = 0.6;
    let source = template.mesh(&ShapeParams::default(), &Pose::rest());
    let target = template.mesh(&ShapeParams::default(), &pose);
    let net = load_default_model(&Device::flex()).expect("the shipped 2D model");
    let plan = Plan {
        stages: vec![
            Stage::Frame(FrameConfig::default()),
            Stage::Register(stablescore_pipeline::RegisterStage {
                resolution: stablescore_pipeline::Resolution::Full,
            }),
        ],
        register: RegisterConfig {
            iterations: 150,
            ..Plan::shipped().register
        },
        ..Plan::shipped()
    };
    let lying = DMat3::from_rotation_z(-std::f64::consts::FRAC_PI_2); // +Y -> +X
    let turn = |m: &Mesh| Mesh::new(m.v.iter().map(|p| lying * *p).collect(), m.f.clone());
    let errors: Vec<f64> = [
        (source.clone(), target.clone()),
        (turn(&source), turn(&target)),
    ]
    .iter()
    .map(|(s, t)| {
        let gt: Vec<u32> = (0..s.v.len() as u32).collect();
        let oracle = std::sync::Arc::new(OracleMap::from_vertex_map(s, t, &gt).unwrap());
        let run = RunContext {
            diagnostics: Diagnostics {
                oracle: Some(oracle),
                match_truth: None,
            },
            ..RunContext::default()
        };
        let device = Device::flex();
        let out = run_pipeline(
            s,
            t,
            Some(&net),
            &plan,
            &run,
            device.clone().autodiff(),
            &device,
        )
        .unwrap();
        mean_error(&out.result.vertices, t)
    })
    .collect();
    let start = mean_error(&source.v, &target);
    assert!(
        errors[0] < 0.8 * start,
        "as given: {} from {start}",
        errors[0]
    );
    assert!(
        (errors[1] - errors[0]).abs() < 0.15 * errors[0],
        "lying along +X: {} vs {} as given",
        errors[1],
        errors[0]
    );
}

#[test]
fn without_a_model_the_landmarks_turn_a_body_taken_front_to_back() {
    use stablescore_pipeline::landmarks::Landmarks;
    let model = TemplateModel::load().expect("template assets (fetched by data_gen)");
    let source = model.mesh(&ShapeParams::default(), &Pose::rest());
    let r = DMat3::from_rotation_y(180f64.to_radians());
    let target = Mesh::new(
        source
            .v
            .iter()
            .map(|p| r * *p + DVec3::new(0.3, 0.0, -2.0))
            .collect(),
        source.f.clone(),
    );
    let plan = Plan {
        guidance: Guidance::Landmarks,
        ..still(vec![Stage::Orient(OrientationSearch::auto())])
    };
    assert!(!plan.needs_model());
    // No landmarks: refused, naming what is missing.
    let device = Device::flex();
    let Err(e) = run_pipeline(
        &source,
        &target,
        None,
        &plan,
        &RunContext::default(),
        device.clone().autodiff(),
        &device,
    ) else {
        panic!("the landmarks guidance ran without landmarks");
    };
    assert!(e.to_string().contains("needs landmarks"), "{e}");
    // Five vertex pairs spread over the body (the same vertex on both: the truth).
    let graph = stablescore_mesh::geodesic::EdgeGraph::new(&source.v, &source.f).unwrap();
    let text: String = graph
        .farthest_point_sampling(6, 0)
        .iter()
        .skip(1)
        .map(|&i| format!("{i} {i}\n"))
        .collect();
    let l = Landmarks::parse_pairs(&text, "test", false, &source, &target).unwrap();
    let run_ctx = RunContext {
        landmarks: Some(std::sync::Arc::new(l)),
        ..RunContext::default()
    };
    let out = run_pipeline(
        &source,
        &target,
        None,
        &plan,
        &run_ctx,
        device.clone().autodiff(),
        &device,
    )
    .unwrap();
    let choice = out
        .orientation
        .as_ref()
        .expect("oriented from the landmarks");
    assert_eq!(choice.path, "landmarks");
    let err = angle_deg(choice.matrix().transpose() * r);
    assert!(err < 1.0, "kept a turn {err:.1} deg from the truth");
    assert!(choice.score > 0.99, "a rigid copy fits: {}", choice.score);
    let worst = worst_offset(&out.result.vertices, &target.v);
    assert!(worst < 1e-3, "largest vertex offset {worst}");
}

#[test]
fn other_turns_are_the_best_full_scores_far_from_the_choice_and_each_other() {
    use stablescore_pipeline::orientation::{OrientationCandidate, OrientationChoice};
    let yaw = |deg: f64| DMat3::from_rotation_y(deg.to_radians());
    let rows = |m: DMat3| {
        let t = m.transpose();
        [
            t.x_axis.to_array(),
            t.y_axis.to_array(),
            t.z_axis.to_array(),
        ]
    };
    let cand = |deg: f64, full: Option<f64>| OrientationCandidate {
        kind: "axis".to_string(),
        rotation: rows(yaw(deg)),
        angle_deg: deg.abs(),
        coarse_score: Some(0.5),
        full_score: full,
        proposal_distortion: None,
        proposal_orientation: None,
    };
    let choice = OrientationChoice {
        kind: "axis".to_string(),
        rotation: rows(yaw(0.0)),
        angle_deg: 0.0,
        score: 0.9,
        margin: 0.1,
        thin: false,
        path: "up-axis search".to_string(),
        elongation: [2.0, 2.0],
        long_axis_tilt_deg: [0.0, 0.0],
        source_up: "+y".to_string(),
        candidates: vec![
            cand(0.0, Some(0.9)),
            cand(20.0, Some(0.8)),  // too near the choice
            cand(170.0, Some(0.4)), // near the better 180
            cand(180.0, Some(0.5)),
            cand(-90.0, Some(0.3)),
            cand(90.0, None),       // no full score
            cand(100.0, Some(0.2)), // far from all three: a third
        ],
        proposals_best_distortion: None,
        proposal_sure: None,
        proposal_extremities: Vec::new(),
    };
    let others = choice.other_turns(2, 60.0);
    let degs: Vec<f64> = others
        .iter()
        .map(|(r, _)| angle_deg(yaw(0.0).transpose() * *r).round())
        .collect();
    assert_eq!(degs, vec![180.0, 90.0], "{others:?}");
    assert_eq!(others[0].1, 0.5);
    assert_eq!(others[1].1, 0.3);
    assert_eq!(choice.other_turns(8, 60.0).len(), 3);
    assert!(choice.other_turns(0, 60.0).is_empty());
}
