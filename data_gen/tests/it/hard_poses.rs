//! The hard pose set of `gen-pairs --poses hard` on the real template.

use stablescore_data_gen::pairs::{PairConfig, PairTier, generate_pair};
use stablescore_data_gen::quality::self_intersecting_faces;

use crate::pairs::{model, tier_config};

#[test]
fn hard_pairs_lie_far_apart_and_stay_plausible() {
    let m = model();
    let standard = tier_config(41, PairTier::Noniso);
    let hard = standard.clone().hard_poses();
    let one_draw = PairConfig {
        target_pose_candidates: 1,
        ..hard.clone()
    };
    let n = m.faces.len() as f64;
    let (mut far, mut first, mut calm) = (0.0, 0.0, 0.0);
    for i in 0..3 {
        let p = generate_pair(m, &hard, i);
        let q = generate_pair(m, &one_draw, i);
        // The same source, and a target at least as far as the first draw (the first draw is
        // one of the candidates).
        assert_eq!(p.record.source_pose, q.record.source_pose);
        assert!(p.record.pose_distance >= q.record.pose_distance - 1e-6);
        assert!(
            (p.record.source_pose.distance(&p.record.target_pose) - p.record.pose_distance).abs()
                < 1e-5
        );
        // The recorded crossings are those of the written meshes, within the limit.
        for (mesh, quality) in [
            (&p.source, &p.record.source_quality),
            (&p.target, &p.record.target_quality),
        ] {
            let v: Vec<glam::Vec3> = mesh.v.iter().map(|x| x.as_vec3()).collect();
            assert_eq!(
                self_intersecting_faces(&v, &mesh.f),
                quality.self_intersecting_faces
            );
            assert!(
                quality.self_intersecting_faces as f64 <= hard.max_crossing_fraction as f64 * n
            );
        }
        far += p.record.pose_distance as f64;
        first += q.record.pose_distance as f64;
        calm += generate_pair(m, &standard, i).record.pose_distance as f64;
    }
    assert!(far > first, "{far} vs {first}");
    assert!(far > 1.5 * calm, "hard pairs {far} vs standard {calm}");
}
