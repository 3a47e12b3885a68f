//! The intrinsic orientation proposals of a pair against its ground truth:
//! `diagnose proposals SOURCE TARGET gt.txt|A.vts,B.vts [KEY=VALUE ...]` (fields of
//! `[stages.intrinsic]`; `DUMP=DIR` in the environment writes each proposal's map to
//! `DIR/proposal_K.txt`). Per proposal (every assignment and ZoomOut start), in the
//! ranking's order (curvature agreement, mirrored maps last): its turn's angle from the
//! truth's rigid fit, its map's distortion, orientation and curvature agreement, and the
//! map's error (Euclidean distance on the target from the true image, / sqrt(target area)
//! x100, over the mapped source vertices that have a truth).

use std::path::Path;

use glam::{DMat3, DVec3};
use stablescore_mesh::Mesh;
use stablescore_pipeline::geodesic_sketch::GeodesicSketch;
use stablescore_pipeline::intrinsic_orientation::{IntrinsicConfig, intrinsic_proposals};
use stablescore_pipeline::orientation::{SKETCH_SAMPLES, angle_deg};

use crate::pair::TruthPair;

/// The mesh centred and scaled to unit area (the orientation stage's frame, up to a turn).
fn unit_area(m: &Mesh) -> Mesh {
    let area: f64 = stablescore_mesh::ops::face_areas(&m.v, &m.f).iter().sum();
    let c = m.v.iter().copied().sum::<DVec3>() / m.v.len().max(1) as f64;
    let s = 1.0 / area.sqrt();
    Mesh {
        v: m.v.iter().map(|p| (*p - c) * s).collect(),
        ..m.clone()
    }
}

fn kabsch(p: &[DVec3], q: &[DVec3]) -> DMat3 {
    let n = p.len().max(1) as f64;
    let (cp, cq) = (p.iter().sum::<DVec3>() / n, q.iter().sum::<DVec3>() / n);
    let h = p.iter().zip(q).fold(DMat3::ZERO, |h, (a, b)| {
        let (a, b) = (*a - cp, *b - cq);
        h + DMat3::from_cols(b * a.x, b * a.y, b * a.z)
    });
    stablescore_mesh::linalg::closest_rotation(h)
}

pub fn run(a: &[String]) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.len() >= 3,
        "usage: proposals SOURCE TARGET gt.txt|A.vts,B.vts"
    );
    let pair = TruthPair::files(Path::new(&a[0]), Path::new(&a[1]), &a[2])?;
    let (src, tgt) = (unit_area(&pair.source), unit_area(&pair.target));
    let (ps, pt): (Vec<DVec3>, Vec<DVec3>) = pair
        .truth
        .iter()
        .map(|&(i, j)| (src.v[i as usize], tgt.v[j as usize]))
        .unzip();
    let truth_turn = kabsch(&ps, &pt);
    let mut image = vec![None; src.v.len()];
    for &(i, j) in &pair.truth {
        image[i as usize] = Some(j as usize);
    }
    let ss = GeodesicSketch::new(&src.v, &src.f, SKETCH_SAMPLES)?;
    let st = GeodesicSketch::new(&tgt.v, &tgt.f, SKETCH_SAMPLES)?;
    // KEY=VALUE arguments set `[stages.intrinsic]` fields (TOML values).
    let text: String = a[3..]
        .iter()
        .map(|kv| kv.replacen('=', " = ", 1) + "\n")
        .collect();
    let cfg: IntrinsicConfig = toml::from_str(&text)?;
    let props = intrinsic_proposals(&src, &tgt, &ss, &st, &cfg);
    println!("{}: {} proposals", pair.name, props.len());
    // DUMP=DIR (environment): each proposal's map as `DIR/proposal_K.txt`, "source target" lines.
    let dump = std::env::var_os("DUMP").map(std::path::PathBuf::from);
    for (k, p) in props.iter().enumerate() {
        if let Some(dir) = &dump {
            let text: String = p.map.iter().map(|(i, j)| format!("{i} {j}\n")).collect();
            std::fs::write(dir.join(format!("proposal_{k}.txt")), text)?;
        }
        let errs: Vec<f64> = p
            .map
            .iter()
            .filter_map(|&(i, j)| {
                image[i as usize].map(|t| (tgt.v[j as usize] - tgt.v[t]).length())
            })
            .collect();
        let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64 * 100.0;
        let wrong = errs.iter().filter(|&&e| e > 0.1).count() as f64 / errs.len().max(1) as f64;
        println!(
            "  {k} {:?}: {:5.1} deg off the truth's turn, distortion {:.4}, orientation {:+.2}, curvature {:.3}, map error {:.2} (beyond 0.1: {:.0}%, {} scored)",
            p.assignment,
            angle_deg(truth_turn.transpose() * p.rotation),
            p.distortion,
            p.orientation.unwrap_or(f64::NAN),
            p.curvature.unwrap_or(f64::NAN),
            mean,
            wrong * 100.0,
            errs.len()
        );
    }
    Ok(())
}
