//! Count skinning-flipped faces per dominant bone over sampled poses, and the faces that cross
//! another face. Usage: `flips [standard|hard]`.
use std::collections::BTreeMap;

use rand::SeedableRng;
use rand::rngs::StdRng;
use stablescore_data_gen::quality::{expected_normals, quality_report};
use stablescore_data_gen::shape::{ShapeParams, ShapeTier};
use stablescore_data_gen::{Pose, PoseLimits, TemplateModel};

fn main() -> anyhow::Result<()> {
    let m = TemplateModel::load()?;
    let dom = m.rig.weights.dominant_bone();
    let limits = match std::env::args().nth(1).as_deref() {
        Some("hard") => PoseLimits::hard(),
        _ => PoseLimits::default(),
    };
    let mut rng = StdRng::seed_from_u64(1);
    let rest = m.instance(&ShapeParams::default(), &Pose::rest());
    println!(
        "rest pose: {} of {} faces cross another",
        quality_report(&rest.posed, &m.faces, None).self_intersecting_faces,
        m.faces.len()
    );
    let mut crossing = Vec::new();
    let t0 = std::time::Instant::now();
    let mut per_bone: BTreeMap<String, usize> = BTreeMap::new();
    let n = 200;
    let mut total = 0;
    let mut worst = 0;
    for _ in 0..n {
        let s = ShapeParams::sample(&mut rng, ShapeTier::Varied);
        let p = Pose::sample(&mut rng, &limits);
        let inst = m.instance(&s, &p);
        let lin = m.rig.blended_linear(&inst.deformations);
        let e = expected_normals(&inst.rest, &m.faces, &lin);
        let q = quality_report(&inst.posed, &m.faces, Some(&e));
        total += q.flipped_faces;
        crossing.push(q.self_intersecting_faces as f64 / m.faces.len() as f64);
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
    println!(
        "mean flipped {:.1} worst {worst}; {:.1} ms per pose",
        total as f64 / n as f64,
        1e3 * t0.elapsed().as_secs_f64() / n as f64
    );
    crossing.sort_by(f64::total_cmp);
    let at = |q: f64| 100.0 * crossing[((crossing.len() - 1) as f64 * q) as usize];
    println!(
        "faces crossing another: mean {:.2}%, median {:.2}%, 90th {:.2}%, max {:.2}%; poses over 1%: {}",
        100.0 * crossing.iter().sum::<f64>() / n as f64,
        at(0.5),
        at(0.9),
        at(1.0),
        crossing.iter().filter(|&&c| c > 0.01).count()
    );
    let mut v: Vec<_> = per_bone.into_iter().collect();
    v.sort_by_key(|b| std::cmp::Reverse(b.1));
    for (b, c) in v.iter().take(15) {
        println!("{b:20} {c}");
    }
    Ok(())
}
