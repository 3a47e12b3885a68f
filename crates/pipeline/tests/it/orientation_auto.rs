//! The default orientation handling ([`OrientationSearch::auto`]): an aligned pair stays
//! unturned through the cheap aligned check, and a target from a Z-up tool (turned by 90
//! degrees about X) is turned back by the search about the long axis.

use burn::prelude::Device;
use glam::{DMat3, DVec3};
use stablescore_data_gen::Pose;

use crate::common::template_pair;
use stablescore_infer::model::load_default_model;
use stablescore_mesh::Mesh;
use stablescore_pipeline::orientation::angle_deg;
use stablescore_pipeline::{OrientationChoice, OrientationSearch, Plan, search_orientation};
use stablescore_register::frame::Similarity;

fn unit(m: &Mesh) -> Mesh {
    let s = Similarity::unit_frame(&m.v, &m.f);
    Mesh::new(m.v.iter().map(|p| s.to_unit(*p)).collect(), m.f.clone())
}

/// A rest-pose template pair in unit frames, the shipped model and plan.
struct Setup {
    source: Mesh,
    target: Mesh,
    device: Device,
    net: stablescore_infer::model::LoadedModel,
    cfg: Plan,
}

fn setup() -> Setup {
    let (_, source, target) = template_pair(&Pose::rest(), &Pose::rest(), |s| {
        s.muscle = 0.8;
        s.height = 0.3;
    });
    let device = Device::flex();
    let net = load_default_model(&device).unwrap();
    Setup {
        source: unit(&source),
        target: unit(&target),
        device,
        net,
        cfg: Plan::shipped(),
    }
}

impl Setup {
    /// The orientation search of `target` against the source.
    fn search(&self, target: &Mesh, search: &OrientationSearch) -> OrientationChoice {
        search_orientation(
            &self.source,
            target,
            &self.net,
            &self.cfg,
            search,
            &self.device,
        )
        .unwrap()
    }
}

/// `mesh` turned by `r` about the origin.
fn turned(mesh: &Mesh, r: DMat3) -> Mesh {
    Mesh::new(mesh.v.iter().map(|p| r * *p).collect(), mesh.f.clone())
}

#[test]
fn auto_orientation_keeps_an_aligned_pair_and_finds_a_z_up_turn() {
    let s = setup();
    let auto = OrientationSearch::auto();

    let aligned = s.search(&s.target, &auto);
    assert_eq!(aligned.path, "aligned", "{aligned:?}");
    assert_eq!(aligned.angle_deg, 0.0, "{aligned:?}");
    assert!(aligned.margin >= auto.quick_margin, "{aligned:?}");
    // The fast path scores only the identity and its 5 rivals.
    assert_eq!(aligned.candidates.len(), 6);

    // +Y up -> +Z up (what a Z-up tool writes): the source must be turned the same way.
    let turn = DMat3::from_rotation_x(std::f64::consts::FRAC_PI_2);
    assert!((turn * DVec3::Y - DVec3::Z).length() < 1e-12);
    let zup = turned(&s.target, turn);
    let choice = s.search(&zup, &auto);
    assert_ne!(choice.path, "aligned", "{choice:?}");
    let err = angle_deg(choice.matrix().transpose() * turn);
    assert!(
        err < 25.0,
        "kept a turn {err:.1} deg from the truth ({} {:.1} deg, margin {:.3})",
        choice.kind,
        choice.angle_deg,
        choice.margin
    );
    assert!(choice.margin > 0.0, "{:.3}", choice.margin);
}

#[test]
fn a_target_facing_the_other_way_is_turned_by_the_half_turn_check_without_the_search() {
    let s = setup();
    let auto = OrientationSearch::auto();
    // The target turned 175 degrees about the vertical (a body facing the other way, a few
    // degrees off): the half turn. (At 160 degrees the eighth yaw at 135 comes within
    // `quick_margin` on the coarse rig, and the long-axis search decides.)
    let turn = DMat3::from_rotation_y(175f64.to_radians());
    let back = turned(&s.target, turn);
    let choice = s.search(&back, &auto);
    assert_eq!(choice.path, "aligned, half turn", "{choice:?}");
    let err = angle_deg(choice.matrix().transpose() * turn);
    assert!(err < 15.0, "{err:.1} deg from the truth: {choice:?}");
    assert!(choice.margin >= auto.turn_prior, "{:.3}", choice.margin);
    // The identity, its 5 rivals, the 4 eighth yaws and at most 4 refinements: no
    // long-axis search.
    assert!(choice.candidates.len() <= 14, "{}", choice.candidates.len());

    // Without the check the same turn comes from the long-axis search.
    let search = OrientationSearch {
        quick_half_turn: false,
        ..auto
    };
    let searched = s.search(&back, &search);
    assert_eq!(searched.path, "up-axis search", "{searched:?}");
    assert!(searched.candidates.len() > 14);
    let err = angle_deg(searched.matrix().transpose() * turn);
    assert!(err < 25.0, "{err:.1} deg: {searched:?}");
}

#[test]
fn long_axes_a_few_degrees_off_their_snap_are_searched_only_snapped() {
    let s = setup();
    let auto = OrientationSearch::auto();
    assert_eq!(auto.raw_axis_min_deg, 10.0);
    // A Z-up target tilted 7 degrees more: its long axis is 7 degrees off +Z.
    let turn = DMat3::from_rotation_x(97f64.to_radians());
    let tilted = turned(&s.target, turn);
    // Up-axis candidates that do not take +Y onto +-Z exactly (the unsnapped long axes).
    let unsnapped = |c: &OrientationChoice| {
        c.candidates
            .iter()
            .filter(|k| k.kind == "up-axis")
            .filter(|k| {
                let r = DMat3::from_cols_array_2d(&k.rotation).transpose();
                (r * DVec3::Y).z.abs() < 1.0 - 1e-9
            })
            .count()
    };
    let snapped = s.search(&tilted, &auto);
    assert_eq!(snapped.path, "up-axis search", "{snapped:?}");
    assert_eq!(unsnapped(&snapped), 0);
    let both = OrientationSearch {
        raw_axis_min_deg: 0.0,
        ..auto
    };
    let raw = s.search(&tilted, &both);
    assert!(unsnapped(&raw) >= 8, "{}", unsnapped(&raw));
    assert!(snapped.candidates.len() + 8 <= raw.candidates.len());
    for c in [&snapped, &raw] {
        let err = angle_deg(c.matrix().transpose() * turn);
        assert!(
            err < 25.0,
            "{err:.1} deg from the truth: {} {:.1}",
            c.kind,
            c.angle_deg
        );
    }
}
