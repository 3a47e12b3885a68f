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
use stablescore_pipeline::{OrientationSearch, Plan, search_orientation};
use stablescore_register::frame::Similarity;

fn unit(m: &Mesh) -> Mesh {
    let s = Similarity::unit_frame(&m.v, &m.f);
    Mesh::new(m.v.iter().map(|p| s.to_unit(*p)).collect(), m.f.clone())
}

#[test]
fn auto_orientation_keeps_an_aligned_pair_and_finds_a_z_up_turn() {
    let (_, source, target) = template_pair(&Pose::rest(), &Pose::rest(), |s| {
        s.muscle = 0.8;
        s.height = 0.3;
    });
    let (source, target) = (unit(&source), unit(&target));
    let device = Device::flex();
    let net = load_default_model(&device).unwrap();
    let cfg = Plan::shipped();
    let auto = OrientationSearch::auto();

    let aligned = search_orientation(&source, &target, &net, &cfg, &auto, &device).unwrap();
    assert_eq!(aligned.path, "aligned", "{aligned:?}");
    assert_eq!(aligned.angle_deg, 0.0, "{aligned:?}");
    assert!(aligned.margin >= auto.quick_margin, "{aligned:?}");
    // The fast path scores only the identity and its 5 rivals.
    assert_eq!(aligned.candidates.len(), 6);

    // +Y up -> +Z up (what a Z-up tool writes): the source must be turned the same way.
    let turn = DMat3::from_rotation_x(std::f64::consts::FRAC_PI_2);
    assert!((turn * DVec3::Y - DVec3::Z).length() < 1e-12);
    let zup = Mesh::new(
        target.v.iter().map(|p| turn * *p).collect(),
        target.f.clone(),
    );
    let choice = search_orientation(&source, &zup, &net, &cfg, &auto, &device).unwrap();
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
