//! Diagnostic: where on the body the error of registrations sits. For a gen-pairs folder and
//! a `batch` output of it, every source vertex's geodesic error is grouped by the body part
//! of its dominant template bone (sources with the template's connectivity only), and each
//! part's mean error and share of the pair's total printed.
//!
//! `diagnose error-parts PAIRS_DIR BATCH_DIR` (`ERROR_PARTS_BONES=1`: per bone of the hands
//! too).

use std::path::Path;

use stablescore_data_gen::model::TemplateModel;
use stablescore_register::correspond::project_onto;
use stablescore_register::eval::geodesic_errors;

use crate::pair::registered_pairs;

pub fn run(a: &[String]) -> anyhow::Result<()> {
    anyhow::ensure!(a.len() >= 2, "usage: error-parts PAIRS_DIR BATCH_DIR");
    let (pairs, batch) = (Path::new(&a[0]), Path::new(&a[1]));
    let model = TemplateModel::load()?;
    let parts = model.body_parts();
    let names: Vec<String> = {
        let mut n: Vec<String> = parts.iter().map(|p| format!("{p:?}")).collect();
        n.sort();
        n.dedup();
        n
    };
    let mut total = vec![(0.0f64, 0usize); names.len()];
    // Per bone of the hands (ERROR_PARTS_BONES=1): which fingers carry the hands' error.
    let bones = model.rig.weights.dominant_bone();
    let by_bone = std::env::var("ERROR_PARTS_BONES").is_ok();
    let mut bone_err = vec![(0.0f64, 0usize); model.rig.bones.len()];
    for (pair, registered) in registered_pairs(pairs, batch)? {
        let (name, tgt) = (&pair.name, &pair.target);
        anyhow::ensure!(
            pair.source.v.len() == parts.len(),
            "{name}: the source is not the template's connectivity"
        );
        let gt = pair.dense()?;
        let pred = project_onto(&tgt.v, &tgt.f, &registered.v, "target")?;
        let err = geodesic_errors(&tgt.v, &tgt.f, &pred, &gt)?;
        let mean = err.iter().sum::<f64>() / err.len() as f64;
        if by_bone {
            hand_rigidity(tgt, &pred, &gt, &parts);
        }
        let mut per = vec![(0.0f64, 0usize); names.len()];
        for ((e, p), b) in err.iter().zip(&parts).zip(&bones) {
            bone_err[*b as usize].0 += e;
            bone_err[*b as usize].1 += 1;
            let k = names
                .iter()
                .position(|n| *n == format!("{p:?}"))
                .unwrap_or(0);
            per[k].0 += e;
            per[k].1 += 1;
            total[k].0 += e;
            total[k].1 += 1;
        }
        print!("{name}: mean {:.2} |", 100.0 * mean);
        for (n, (s, c)) in names.iter().zip(&per) {
            print!(
                " {n} {:.2} ({:.0}%)",
                100.0 * s / (*c).max(1) as f64,
                100.0 * s / (mean * err.len() as f64)
            );
        }
        println!();
    }
    if by_bone {
        for (b, (s, c)) in bone_err.iter().enumerate() {
            if *c > 0 {
                println!(
                    "bone {} {:?}: {:.2} over {c} vertices",
                    model.rig.bones[b],
                    stablescore_data_gen::rig::body_part(&model.rig.bones[b]),
                    100.0 * s / *c as f64
                );
            }
        }
    }
    let all: f64 = total.iter().map(|t| t.0).sum();
    print!("all |");
    for (n, (s, c)) in names.iter().zip(&total) {
        print!(
            " {n} {:.2} ({:.0}%, {:.0}% of vertices)",
            100.0 * s / (*c).max(1) as f64,
            100.0 * s / all,
            100.0 * *c as f64 / total.iter().map(|t| t.1).sum::<usize>() as f64
        );
    }
    println!();
    Ok(())
}

/// How much of each hand's error a rigid motion explains: predicted target points vs the
/// true ones, mean distance before and after the best rigid fit (Kabsch, by polar
/// decomposition of the cross-covariance), and the fit's rotation angle.
fn hand_rigidity(
    tgt: &stablescore_mesh::Mesh,
    pred: &[(u32, [f64; 3])],
    gt: &[u32],
    parts: &[stablescore_data_gen::rig::BodyPart],
) {
    use glam::{DMat3, DVec3};
    use stablescore_data_gen::rig::BodyPart;
    let scale = stablescore_mesh::ops::face_areas(&tgt.v, &tgt.f)
        .iter()
        .sum::<f64>()
        .sqrt();
    for hand in [BodyPart::LeftHand, BodyPart::RightHand] {
        let idx: Vec<usize> = (0..parts.len()).filter(|&i| parts[i] == hand).collect();
        let p: Vec<DVec3> = idx
            .iter()
            .map(|&i| {
                let (f, w) = pred[i];
                let c = tgt.f[f as usize];
                (0..3).map(|k| tgt.v[c[k] as usize] * w[k]).sum()
            })
            .collect();
        let q: Vec<DVec3> = idx.iter().map(|&i| tgt.v[gt[i] as usize]).collect();
        let n = p.len() as f64;
        let (pc, qc) = (p.iter().sum::<DVec3>() / n, q.iter().sum::<DVec3>() / n);
        let mut h = DMat3::ZERO;
        for (a, b) in p.iter().zip(&q) {
            let (a, b) = (*a - pc, *b - qc);
            h += DMat3::from_cols(b * a.x, b * a.y, b * a.z);
        }
        let mut r = h;
        for _ in 0..60 {
            r = (r + r.inverse().transpose()) * 0.5;
        }
        let before = p.iter().zip(&q).map(|(a, b)| a.distance(*b)).sum::<f64>() / n;
        let after = p
            .iter()
            .zip(&q)
            .map(|(a, b)| (r * (*a - pc) + qc).distance(*b))
            .sum::<f64>()
            / n;
        let trans = pc.distance(qc);
        let angle = ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) / 2.0)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        println!(
            "  {hand:?}: mean distance x100 {:.2}, after rigid fit {:.2} (rotation {angle:.0} deg, centroid offset {:.2}, det {:.2})",
            100.0 * before / scale,
            100.0 * after / scale,
            100.0 * trans / scale,
            r.determinant()
        );
    }
}
