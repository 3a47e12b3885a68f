//! The geodesic consistency filter on real renders of the template: perfect (oracle) flows
//! between two bodies of different shape pass almost whole; the same flows with one arm
//! matched to the other arm (the 2D model's typical confusion) lose that arm's matches.

use glam::DVec3;
use stablescore_data_gen::Pose;

use crate::common::template_pair;
use stablescore_mesh::knn::PointKnn;
use stablescore_pipeline::consensus::{ViewedMesh, flow_votes};
use stablescore_pipeline::{GeodesicFilterConfig, OracleMap, geodesic_consistency, render_views};
use stablescore_register::frame::Similarity;
use stablescore_render::{Raster, RigConfig, ViewRig, default_views};

#[test]
fn oracle_flows_pass_and_a_swapped_arm_is_dropped() {
    // Both in the T pose, so that the arms are clearly apart; the target is another body.
    let (_, src, tgt) = template_pair(&Pose::t_pose(), &Pose::t_pose(), |s| s.height = 0.3);
    // Unit frames (area 1), as the pipeline registers them.
    let (sf, tf) = (
        Similarity::unit_frame(&src.v, &src.f),
        Similarity::unit_frame(&tgt.v, &tgt.f),
    );
    let (src, tgt) = (sf.map_mesh(&src), tf.map_mesh(&tgt));
    let gt: Vec<u32> = (0..src.v.len() as u32).collect();
    let oracle = OracleMap::from_vertex_map(&src, &tgt, &gt).expect("oracle");
    let unit = Similarity {
        center: [0.0; 3],
        scale: 1.0,
    };
    let truth = oracle.truth_of(&src.v, &unit, &unit);
    let cfg = RigConfig {
        width: 128,
        height: 128,
        ..Default::default()
    };
    let cams = ViewRig::for_meshes(&[&src, &tgt], &default_views(), &cfg)
        .expect("rig")
        .cameras;
    let sr: Vec<Raster> = render_views(&src.v, &src.f, &cams)
        .into_iter()
        .map(|(r, _)| r)
        .collect();
    let tr: Vec<Raster> = render_views(&tgt.v, &tgt.f, &cams)
        .into_iter()
        .map(|(r, _)| r)
        .collect();
    let filter = GeodesicFilterConfig::default();
    let kept_share = |truth: &[DVec3], arm: &dyn Fn(DVec3) -> bool| {
        let flows = oracle.flows(&src.f, truth, &cams, &sr, &tr);
        let (vs, vt) = (
            ViewedMesh::new(&sr, &src.v, &src.f),
            ViewedMesh::new(&tr, &tgt.v, &tgt.f),
        );
        let (keep, report, anchors) =
            geodesic_consistency(vs, vt, &flows, &filter).expect("filter");
        let votes = flow_votes(vs, vt, &flows);
        assert_eq!(report.votes, votes.len());
        assert!(anchors.is_some_and(|a| a.ds.len() == report.inlier_anchors));
        let (mut on_arm, mut arm_kept, mut rest, mut rest_kept) = (0, 0, 0, 0);
        for v in &votes {
            let k = keep[v.view][v.pixel];
            if arm(v.p) {
                on_arm += 1;
                arm_kept += k as usize;
            } else {
                rest += 1;
                rest_kept += k as usize;
            }
        }
        (
            arm_kept as f64 / on_arm.max(1) as f64,
            rest_kept as f64 / rest.max(1) as f64,
            on_arm,
        )
    };
    // The source's +x arm beyond the shoulder (T pose: the arms lie along x).
    let half_width = src.v.iter().map(|p| p.x.abs()).fold(0.0, f64::max);
    let arm = move |p: DVec3| p.x > 0.45 * half_width;

    let (arm_ok, rest_ok, n_arm) = kept_share(&truth, &arm);
    assert!(n_arm > 200, "the arm is seen ({n_arm} votes)");
    assert!(
        arm_ok > 0.97 && rest_ok > 0.97,
        "oracle flows kept: arm {arm_ok:.3}, rest {rest_ok:.3}"
    );

    // The +x arm matched to the -x arm: each of its vertices to the target point of the
    // source vertex mirrored through x = 0.
    let knn = PointKnn::new(&src.v).expect("knn");
    let swapped: Vec<DVec3> = src
        .v
        .iter()
        .enumerate()
        .map(|(i, p)| {
            if arm(*p) {
                truth[knn.nearest(DVec3::new(-p.x, p.y, p.z)).0]
            } else {
                truth[i]
            }
        })
        .collect();
    let (arm_ok, rest_ok, _) = kept_share(&swapped, &arm);
    assert!(arm_ok < 0.1, "swapped arm kept {arm_ok:.3}");
    assert!(rest_ok > 0.95, "rest kept {rest_ok:.3}");
}
