//! The patch fit ([`stablescore_pipeline::patch_fit`]) on finished registrations, scored
//! against the ground truth, for comparing its settings without registering again:
//! `cargo run --release -p stablescore-pipeline --example patch_fit_eval -- PAIRS_DIR BATCH_DIR [KEY=VALUE ...]`
//! (PAIRS_DIR from `gen-pairs`, BATCH_DIR a `batch --no-patch-fit` output of it; keys are
//! `PatchFitConfig` fields, e.g. `cover_radius=0.1 turns=1`; `PATCH_FIT_OUT=DIR` also writes
//! the refined `registered.obj` of each pair under `DIR`).

use std::path::PathBuf;

use stablescore_pipeline::{PatchFitConfig, fit_patches};
use stablescore_register::correspond::{project_onto, read_ground_truth};
use stablescore_register::eval::{geodesic_errors, opposed_face_fraction, summarize};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        a.len() >= 3,
        "usage: patch_fit_eval PAIRS_DIR BATCH_DIR [KEY=VALUE ...]"
    );
    let (pairs, batch) = (PathBuf::from(&a[1]), PathBuf::from(&a[2]));
    let mut cfg = PatchFitConfig::default();
    for kv in &a[3..] {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("expected KEY=VALUE, got {kv}"))?;
        let f: f64 = v.parse()?;
        match k {
            "extremities" => cfg.extremities = f as usize,
            "extremity_radius" => cfg.extremity_radius = f,
            "cover_radius" => cfg.cover_radius = f,
            "cover_spacing" => cfg.cover_spacing = f,
            "max_patches" => cfg.max_patches = f as usize,
            "turns" => cfg.turns = f as usize,
            "turn_min_score" => cfg.turn_min_score = f,
            "turn_margin" => cfg.turn_margin = f,
            "iterations" => cfg.iterations = f as usize,
            "max_points" => cfg.max_points = f as usize,
            "normal_min_dot" => cfg.normal_min_dot = f,
            "rounds" => cfg.rounds = f as usize,
            "tolerance" => cfg.tolerance = f,
            _ => anyhow::bail!("unknown key {k}"),
        }
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&pairs)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("gt.txt").exists())
        .collect();
    dirs.sort();
    let (mut s0, mut s1, mut n) = (0.0, 0.0, 0usize);
    for dir in dirs {
        let name = dir.file_name().unwrap_or_default().to_owned();
        let reg = batch.join(&name);
        if !reg.join("registered.obj").exists() {
            continue;
        }
        let src = stablescore_mesh::io::load(&dir.join("source.obj"))?;
        let tgt = stablescore_mesh::io::load(&dir.join("target.obj"))?;
        let gt = read_ground_truth(&dir.join("gt.txt"), tgt.v.len())?;
        let x = stablescore_mesh::io::load(&reg.join("registered.obj"))?;
        let score = |v: &[glam::DVec3]| -> anyhow::Result<(f64, f64)> {
            let pred = project_onto(&tgt.v, &tgt.f, v, "target")?;
            let e = summarize(&geodesic_errors(&tgt.v, &tgt.f, &pred, &gt)?);
            let opposed = opposed_face_fraction(v, &src.f, &tgt.v, &tgt.f)?;
            Ok((e.mean, opposed))
        };
        let (e0, o0) = score(&x.v)?;
        let fit = fit_patches(&src, &tgt, &x.v, &cfg)?;
        let (e1, o1) = score(&fit.vertices)?;
        // PATCH_FIT_OUT=DIR: also write DIR/<pair>/registered.obj (e.g. for error_parts).
        if let Ok(out) = std::env::var("PATCH_FIT_OUT") {
            let d = PathBuf::from(out).join(&name);
            std::fs::create_dir_all(&d)?;
            let mut m = x.clone();
            m.v = fit.vertices.clone();
            stablescore_mesh::io::save(&d.join("registered.obj"), &m)?;
        }
        let r = &fit.report;
        println!(
            "{}: {e0:.2} -> {e1:.2} (opposed {:.2}% -> {:.2}%; {} patches, {} turned, score {:.4}, shift {:.4}, {:.2} s)",
            name.to_string_lossy(),
            100.0 * o0,
            100.0 * o1,
            r.patches,
            r.turned,
            r.mean_score,
            r.mean_shift,
            r.seconds
        );
        s0 += e0;
        s1 += e1;
        n += 1;
    }
    println!(
        "mean {:.2} -> {:.2} over {n} pairs",
        s0 / n.max(1) as f64,
        s1 / n.max(1) as f64
    );
    Ok(())
}
