//! The patch fit ([`stablescore_pipeline::patch_fit`]) on finished registrations, scored
//! against the ground truth, for comparing its settings without registering again:
//! `diagnose patch-fit PAIRS_DIR BATCH_DIR [KEY=VALUE ...]`
//! (PAIRS_DIR from `gen-pairs`, BATCH_DIR a `batch --no-patch-fit` output of it; keys are
//! `PatchFitConfig` fields, e.g. `cover_radius=0.1 turns=1`; `PATCH_FIT_OUT=DIR` also writes
//! the refined `registered.obj` of each pair under `DIR`).

use std::path::{Path, PathBuf};

use stablescore_pipeline::{PatchFitConfig, fit_patches};
use stablescore_register::eval::opposed_face_fraction;

use crate::pair::registered_pairs;

pub fn run(a: &[String]) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.len() >= 2,
        "usage: patch-fit PAIRS_DIR BATCH_DIR [KEY=VALUE ...]"
    );
    let (pairs, batch) = (Path::new(&a[0]), Path::new(&a[1]));
    let mut cfg = PatchFitConfig::default();
    for kv in &a[2..] {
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
    let (mut s0, mut s1, mut n) = (0.0, 0.0, 0usize);
    for (pair, x) in registered_pairs(pairs, batch)? {
        let (name, src, tgt) = (&pair.name, &pair.source, &pair.target);
        let score = |v: &[glam::DVec3]| -> anyhow::Result<(f64, f64)> {
            let e = pair.score(v)?;
            let opposed = opposed_face_fraction(v, &src.f, &tgt.v, &tgt.f)?;
            Ok((e.mean, opposed))
        };
        let (e0, o0) = score(&x.v)?;
        let fit = fit_patches(src, tgt, &x.v, &cfg)?;
        let (e1, o1) = score(&fit.vertices)?;
        // PATCH_FIT_OUT=DIR: also write DIR/<pair>/registered.obj (e.g. for `diagnose error-parts`).
        if let Ok(out) = std::env::var("PATCH_FIT_OUT") {
            let d = PathBuf::from(out).join(name);
            std::fs::create_dir_all(&d)?;
            let mut m = x.clone();
            m.v = fit.vertices.clone();
            stablescore_mesh::io::save(&d.join("registered.obj"), &m)?;
        }
        let r = &fit.report;
        println!(
            "{name}: {e0:.2} -> {e1:.2} (opposed {:.2}% -> {:.2}%; {} patches, {} turned, score {:.4}, shift {:.4}, {:.2} s)",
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
