//! The layout prior on the template: a body in its rest pose placed on another body in the
//! T pose by geodesic trilateration from anchors mapped by the ground truth, with a group of
//! anchors that sends the left hand to the thigh it hangs beside (the 2D model's failure
//! the prior is for). The anchor check removes that group, and the cleaned anchors place the
//! hand on the target's hand.

use stablescore_data_gen::Pose;
use stablescore_data_gen::rig::BodyPart;

use crate::common::template_pair;
use stablescore_mesh::geodesic::EdgeGraph;
use stablescore_pipeline::GeodesicFilterConfig;
use stablescore_pipeline::geodesic_filter::AnchorDistances;
use stablescore_pipeline::layout_prior::{
    consistent_anchors, prior_matches, select_anchors, trilaterate,
};
use stablescore_register::frame::Similarity;

#[test]
fn wrong_hand_anchors_are_removed_and_the_hand_is_placed_right() {
    let (model, src, tgt) = template_pair(&Pose::rest(), &Pose::t_pose(), |s| s.height = 0.3);
    let (src, tgt) = (
        Similarity::unit_frame(&src.v, &src.f).map_mesh(&src),
        Similarity::unit_frame(&tgt.v, &tgt.f).map_mesh(&tgt),
    );
    let parts = model.body_parts();
    let (gs, gt) = (
        EdgeGraph::new(&src.v, &src.f).expect("source graph"),
        EdgeGraph::new(&tgt.v, &tgt.f).expect("target graph"),
    );
    // Right anchors: farthest-point samples off the left hand, mapped by the ground truth
    // (the same vertex: one connectivity).
    let mut pairs: Vec<(u32, u32)> = gs
        .farthest_point_sampling(110, 0)
        .into_iter()
        .filter(|&a| parts[a] != BodyPart::LeftHand)
        .map(|a| (a as u32, a as u32))
        .collect();
    let good = pairs.len();
    // Wrong anchors: six points of the left hand, each sent to the leg or torso vertex
    // nearest to it in the source's rest pose (where the hand hangs).
    let hand: Vec<usize> = (0..src.v.len())
        .filter(|&i| parts[i] == BodyPart::LeftHand)
        .collect();
    let step = hand.len() / 6;
    for k in 0..6 {
        let s = hand[k * step];
        let near = (0..src.v.len())
            .filter(|&i| matches!(parts[i], BodyPart::Torso | BodyPart::LeftLeg))
            .min_by(|&i, &j| {
                src.v[i]
                    .distance(src.v[s])
                    .total_cmp(&src.v[j].distance(src.v[s]))
            })
            .expect("a torso vertex");
        assert!(
            tgt.v[near].distance(tgt.v[s]) > 0.15,
            "the wrong target is not wrong"
        );
        pairs.push((s as u32, near as u32));
    }
    let anchors = AnchorDistances {
        ds: pairs.iter().map(|p| gs.dijkstra(p.0 as usize)).collect(),
        dt: pairs.iter().map(|p| gt.dijkstra(p.1 as usize)).collect(),
        pairs: pairs.clone(),
    };
    let filter = GeodesicFilterConfig::default();
    let kept = consistent_anchors(&anchors, &filter, 8, 0.75);
    let wrong_kept = kept.iter().filter(|&&i| i >= good).count();
    let good_kept = kept.iter().filter(|&&i| i < good).count();
    assert!(wrong_kept <= 1, "{wrong_kept} of the 6 wrong anchors kept");
    assert!(
        good_kept as f64 >= 0.9 * good as f64,
        "{good_kept} of {good} right anchors kept"
    );
    // Placement error (unit frame of the target) over the left hand and over the body.
    let errors = |a: &AnchorDistances| {
        let p = trilaterate(a, &filter, 24, 100_000);
        assert_eq!(p.len(), src.v.len());
        let e: Vec<(usize, f64)> = p
            .iter()
            .map(|q| {
                let s = q.source as usize;
                (s, tgt.v[q.target as usize].distance(tgt.v[s]))
            })
            .collect();
        let hand_err = e
            .iter()
            .filter(|(s, _)| parts[*s] == BodyPart::LeftHand)
            .map(|(_, d)| d)
            .sum::<f64>()
            / hand.len() as f64;
        let within = e.iter().filter(|(_, d)| *d <= 0.15).count() as f64 / e.len() as f64;
        (hand_err, within, p)
    };
    let (hand_clean, within_clean, placed) = errors(&select_anchors(&anchors, &kept));
    let (hand_all, _, _) = errors(&anchors);
    assert!(
        hand_clean < 0.05,
        "left hand placed {hand_clean} from the truth"
    );
    assert!(
        within_clean >= 0.98,
        "{within_clean} of the body within 0.15"
    );
    assert!(
        hand_all > 2.0 * hand_clean,
        "the wrong anchors should drag the hand: {hand_all} vs {hand_clean}"
    );
    // Every placement on a body this close to isometric is within the tolerance.
    let m = prior_matches(&placed, 1.0);
    assert!(m.len() as f64 >= 0.95 * src.v.len() as f64);
}
