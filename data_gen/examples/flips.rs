//! Count skinning-flipped faces per dominant bone over sampled poses.
use std::collections::BTreeMap;

use rand::SeedableRng;
use rand::rngs::StdRng;
use stablescore_data_gen::quality::{expected_normals, quality_report};
use stablescore_data_gen::shape::{ShapeParams, ShapeTier};
use stablescore_data_gen::{Pose, PoseLimits, TemplateModel};

fn main() -> anyhow::Result<()> {
    let m = TemplateModel::load()?;
    let dom = m.rig.weights.dominant_bone();
    let mut rng = StdRng::seed_from_u64(1);
    let mut per_bone: BTreeMap<String, usize> = BTreeMap::new();
    let n = 200;
    let mut total = 0;
    let mut worst = 0;
    for _ in 0..n {
        let s = ShapeParams::sample(&mut rng, ShapeTier::Varied);
        let p = Pose::sample(&mut rng, &PoseLimits::default());
        let inst = m.instance(&s, &p);
        let lin = m.rig.blended_linear(&inst.deformations);
        let e = expected_normals(&inst.rest, &m.faces, &lin);
        let q = quality_report(&inst.posed, &m.faces, Some(&e));
        total += q.flipped_faces;
        worst = worst.max(q.flipped_faces);
        for (k, t) in m.faces.iter().enumerate() {
            let [a, b, c] = t.map(|i| inst.posed[i as usize]);
            if (b - a).cross(c - a).dot(e[k]) <= 0.0 {
                *per_bone
                    .entry(m.rig.bones[dom[t[0] as usize] as usize].clone())
                    .or_default() += 1;
            }
        }
    }
    println!("mean flipped {:.1} worst {worst}", total as f64 / n as f64);
    let mut v: Vec<_> = per_bone.into_iter().collect();
    v.sort_by_key(|b| std::cmp::Reverse(b.1));
    for (b, c) in v.iter().take(15) {
        println!("{b:20} {c}");
    }
    Ok(())
}
