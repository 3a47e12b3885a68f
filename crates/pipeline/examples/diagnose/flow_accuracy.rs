//! Diagnostic: how right is the semantic flow the registration is given? For a gen-pairs
//! folder (ground truth known), every valid flow pixel is compared with the true match (the
//! source surface point's true target point, projected; pixels whose true point is hidden
//! in the target view are skipped). Optionally, with a registration's output folder, the
//! flow's accuracy is split between source vertices the registration got right and wrong.
//!
//! `diagnose flow-accuracy PAIR_DIR [REG_DIR]`

use std::path::Path;

use burn::prelude::Device;
use glam::DVec3;
use stablescore_infer::flow::{FlowConfig, semantic_flows};
use stablescore_infer::model::load_default_model;
use stablescore_pipeline::render_views;
use stablescore_register::frame::Similarity;
use stablescore_render::{BACKGROUND, RigConfig, ViewRig, default_views};

use crate::pair::{TruthPair, unit};

pub fn run(a: &[String]) -> anyhow::Result<()> {
    anyhow::ensure!(!a.is_empty(), "usage: flow-accuracy PAIR_DIR [REG_DIR]");
    let pair = TruthPair::gen_pairs(Path::new(&a[0]))?;
    let gt = pair.dense()?;
    let (src, tgt) = (unit(&pair.source), unit(&pair.target));
    // Source vertices the registration placed badly (geodesic-free proxy: > 0.1 unit from
    // the true target vertex, i.e. ~13 cm on an adult body).
    let wrong: Option<Vec<bool>> = match a.get(1) {
        Some(out) => {
            let reg = stablescore_mesh::io::load(&Path::new(out).join("registered.obj"))?;
            let tf = Similarity::unit_frame(&pair.target.v, &pair.target.f);
            Some(
                reg.v
                    .iter()
                    .zip(&gt)
                    .map(|(p, &g)| (tf.to_unit(*p) - tgt.v[g as usize]).length() > 0.1)
                    .collect(),
            )
        }
        None => None,
    };
    let device = Device::flex();
    let model = load_default_model(&device)?;
    let rig = ViewRig::for_meshes(
        &[&src, &tgt],
        &default_views(),
        &RigConfig {
            width: 256,
            height: 256,
            ..Default::default()
        },
    )?;
    let s = render_views(&src.v, &src.f, &rig.cameras);
    let t = render_views(&tgt.v, &tgt.f, &rig.cameras);
    let pairs: Vec<_> = s.iter().zip(&t).map(|(a, b)| (&a.1, &b.1)).collect();
    let flows = semantic_flows(&model, &pairs, &FlowConfig::default(), &device)?;
    let tol = 0.05 * 256.0;
    // Per source vertex: barycentric-weighted votes (right, total).
    let mut votes = vec![(0.0f64, 0.0f64); src.v.len()];
    // Per source vertex: seen in some source view / covered by a valid flow pixel.
    let mut seen = vec![false; src.v.len()];
    let mut flowed = vec![false; src.v.len()];
    println!("| view | valid px | checked | within 5% | median err px |");
    println!("|---|---:|---:|---:|---:|");
    for (k, fl) in flows.iter().enumerate() {
        let (sr, tr) = (&s[k].0, &t[k].0);
        let cam = &rig.cameras[k];
        let mut errs = Vec::new();
        for p in 0..fl.valid.len() {
            if sr.face[p] == BACKGROUND {
                continue;
            }
            let face = src.f[sr.face[p] as usize];
            for c in face {
                seen[c as usize] = true;
                if fl.valid[p] {
                    flowed[c as usize] = true;
                }
            }
            if !fl.valid[p] {
                continue;
            }
            let b = sr.bary[p];
            let x: DVec3 = (0..3)
                .map(|c| tgt.v[gt[face[c] as usize] as usize] * b[c] as f64)
                .sum();
            let q = cam.project(x);
            let (qx, qy) = (q.x.floor() as i64, q.y.floor() as i64);
            if qx < 0 || qy < 0 || qx >= tr.width as i64 || qy >= tr.height as i64 {
                continue;
            }
            let qi = qy as usize * tr.width as usize + qx as usize;
            if tr.face[qi] == BACKGROUND || (tr.depth[qi] as f64 - q.depth).abs() > 0.03 {
                continue; // the true point is hidden in this target view
            }
            let (px, py) = ((p % fl.width) as f64 + 0.5, (p / fl.width) as f64 + 0.5);
            let (mx, my) = (px + fl.flow[p][0] as f64, py + fl.flow[p][1] as f64);
            let e = ((mx - q.x).powi(2) + (my - q.y).powi(2)).sqrt();
            errs.push(e);
            for c in 0..3 {
                let v = &mut votes[face[c] as usize];
                v.1 += b[c] as f64;
                if e <= tol {
                    v.0 += b[c] as f64;
                }
            }
        }
        let n_ok = errs.iter().filter(|&&e| e <= tol).count();
        errs.sort_by(|a, b| a.total_cmp(b));
        println!(
            "| {k} | {} | {} | {:.1}% | {:.1} |",
            fl.n_valid(),
            errs.len(),
            100.0 * n_ok as f64 / errs.len().max(1) as f64,
            errs.get(errs.len() / 2).copied().unwrap_or(f64::NAN)
        );
    }
    if let Some(wrong) = wrong {
        for (label, want) in [("registered right", false), ("registered wrong", true)] {
            let (mut right, mut total, mut n, mut unseen) = (0.0, 0.0, 0, 0);
            let (mut n_seen, mut n_flowed) = (0, 0);
            for (v, &(r, t)) in votes.iter().enumerate() {
                if wrong[v] != want {
                    continue;
                }
                n += 1;
                n_seen += usize::from(seen[v]);
                n_flowed += usize::from(flowed[v]);
                if t == 0.0 {
                    unseen += 1;
                }
                right += r;
                total += t;
            }
            println!(
                "{label}: {n} vertices, {n_seen} seen in a source view, {n_flowed} with a valid \
                 flow pixel, {unseen} without checked flow votes, flow votes within 5%: {:.1}%",
                100.0 * right / total.max(1e-12)
            );
        }
    }
    Ok(())
}
