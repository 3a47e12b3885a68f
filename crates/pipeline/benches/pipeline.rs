//! Whole-pipeline speed on a ~10k-face pair (the project's target: <= 60 s on a 2-core CPU):
//! render, 2D model + semantic flow, flow-guided registration (the shipped
//! coarse-to-fine schedule), correspondence, outputs. Both meshes are template bodies of different shape and pose, each re-triangulated
//! (edge collapses) to about 10k faces with different topologies.
//!
//! `cargo bench -p stablescore-pipeline --bench pipeline`
//! (`PIPELINE_BENCH_ITERS=N` overrides the iteration count, `PIPELINE_BENCH_COLLAPSE=f` the
//! fraction of template vertices collapsed away, `PIPELINE_BENCH_PLAN=FILE` the plan,
//! `PIPELINE_BENCH_CONFIG=FILE` the registration settings (TOML), `PIPELINE_BENCH_MAX_PIXELS=N` the flow pixels per view,
//! `PIPELINE_BENCH_PAIR=SOURCE,TARGET` two mesh files instead of the template pair.)
//!
//! On the template pair it ends with the ratio of this build's times to the ones recorded in
//! `benches/pipeline_baseline.json` (measured on the 2-core machine, nothing else running), so
//! that a slowdown shows; re-record the file when a change is meant to move them.

use std::time::Instant;

use burn::prelude::Device;
use rand::SeedableRng;
use rand::rngs::StdRng;
use stablescore_data_gen::TemplateModel;
use stablescore_data_gen::pairs::{PairConfig, PairTier, generate_pair};
use stablescore_data_gen::remesh::{RemeshConfig, remesh};
use stablescore_mesh::Mesh;
use stablescore_pipeline::{Plan, RunContext, correspondence_maps, run_pipeline, write_outputs};
use stablescore_register::RunControl;

fn main() -> anyhow::Result<()> {
    // `None`: the shipped schedule (`RegisterConfig::iterations`).
    let iters: Option<usize> = std::env::var("PIPELINE_BENCH_ITERS")
        .ok()
        .and_then(|s| s.parse().ok());
    let collapse: f32 = std::env::var("PIPELINE_BENCH_COLLAPSE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.62);
    let model = TemplateModel::load()?;
    let pair = generate_pair(
        &model,
        &PairConfig {
            seed: 3,
            tier: PairTier::Noniso,
            ..Default::default()
        },
        0,
    );
    let rest = model.body_of(&model.base_rest);
    let cfg = RemeshConfig {
        collapse,
        split: 0.0,
        ..Default::default()
    };
    let coarse = |posed: &[glam::Vec3], seed: u64| {
        let r = remesh(&rest, &model.faces, &cfg, &mut StdRng::seed_from_u64(seed));
        let pos = r.positions(posed);
        Mesh::new(pos.iter().map(|p| p.as_dvec3()).collect(), r.faces)
    };
    let (source, target, recorded) = match std::env::var("PIPELINE_BENCH_PAIR") {
        Ok(files) => {
            let (a, b) = files
                .split_once(',')
                .ok_or_else(|| anyhow::anyhow!("PIPELINE_BENCH_PAIR is SOURCE,TARGET"))?;
            let read = |p: &str| stablescore_mesh::io::load(std::path::Path::new(p));
            (read(a)?, read(b)?, false)
        }
        Err(_) => (
            coarse(&pair.source_instance.posed, 1),
            coarse(&pair.target_instance.posed, 2),
            true,
        ),
    };

    let infer = Device::flex();
    let t = Instant::now();
    let net = stablescore_infer::model::load_default_model(&infer)?;
    let load_s = t.elapsed().as_secs_f64();
    // The shipped plan (`PIPELINE_BENCH_PLAN=FILE`: another one), with optional overrides to
    // compare settings: a register TOML and the flow pixel budget.
    let mut pcfg = match std::env::var("PIPELINE_BENCH_PLAN") {
        Ok(p) => Plan::load(std::path::Path::new(&p))?,
        Err(_) => Plan::shipped(),
    };
    if let Ok(path) = std::env::var("PIPELINE_BENCH_CONFIG") {
        pcfg.register = stablescore_register::RegisterConfig::load(std::path::Path::new(&path))?;
    }
    if let Ok(n) = std::env::var("PIPELINE_BENCH_MAX_PIXELS") {
        pcfg.max_pixels_per_view = n.parse()?;
    }
    let control = RunControl {
        stop: None,
        progress: false,
        iterations: iters,
    };
    let t_all = Instant::now();
    let out = run_pipeline(
        &source,
        &target,
        Some(&net),
        &pcfg,
        &RunContext::new(control),
        infer.clone().autodiff(),
        &infer,
    )?;
    let t = Instant::now();
    let maps = correspondence_maps(&source, &target, &out)?;
    let corr_s = t.elapsed().as_secs_f64();
    let dir = tempfile::tempdir()?;
    let out_s = write_outputs(
        dir.path(),
        ("source", "target"),
        &source,
        &target,
        &out,
        &maps,
        serde_json::json!({}),
    )?;
    let total = t_all.elapsed().as_secs_f64();
    let r = &out.result.timings;
    // A stage's seconds: single-stage runs report `k`, the coarse-to-fine schedule
    // `proxy_k` and `fine_k` (summed here).
    let g = |k: &str| {
        ["", "proxy_", "fine_"]
            .iter()
            .filter_map(|p| out.timings.get(&format!("{p}{k}")).copied())
            .fold(0.0, |a, b| a + b)
    };
    println!(
        "source {} vertices / {} faces, target {} vertices / {} faces, {} views at {} px, {} iterations, {} threads\n",
        source.v.len(),
        source.f.len(),
        target.v.len(),
        target.f.len(),
        pcfg.views.len(),
        pcfg.render_size,
        out.result.iterations_run,
        rayon::current_num_threads()
    );
    println!("| stage | seconds |");
    println!("|---|---:|");
    println!("| load 2D model | {load_s:.2} |");
    println!(
        "| setup (clean, normalise, factorise, samples) | {:.2} |",
        g("setup_s")
    );
    println!(
        "| render 2 x {} views | {:.2} |",
        pcfg.views.len(),
        g("render_s")
    );
    println!("| 2D model + semantic flow | {:.2} |", g("flow_s"));
    match out.timings.get("proxy_iteration_ms") {
        Some(proxy_ms) => println!(
            "| registration ({} iterations: proxy {:.2} ms each, full resolution {:.2} ms each) | {:.2} |",
            out.result.iterations_run,
            proxy_ms,
            r.iteration_ms,
            g("register_s")
        ),
        None => println!(
            "| registration ({} iterations, {:.2} ms each) | {:.2} |",
            out.result.iterations_run,
            r.iteration_ms,
            g("register_s")
        ),
    }
    let t = |k: &str| out.timings.get(k).copied().unwrap_or(0.0);
    println!(
        "| patch fit ({:.0} patches, {:.0} turned) | {:.2} |",
        t("patch_fit_patches"),
        t("patch_fit_turned"),
        t("patch_fit_s")
    );
    println!("| correspondence (both directions) | {corr_s:.2} |");
    println!("| outputs (OBJ, maps, previews, report) | {out_s:.2} |");
    println!("| **total (after model load)** | **{total:.2}** |");
    println!(
        "\nper iteration (ms): solve {:.2}, host terms side by side {:.2} (losses {:?}, regularizers {:.2}), backward {:.2}, optimizer {:.2}",
        r.solve_ms, r.host_terms_ms, r.losses_ms, r.regularizers_ms, r.backward_ms, r.optimizer_ms
    );
    let stages: Vec<String> = out
        .stages
        .iter()
        .map(|s| format!("{} {:.2}", s.stage, s.seconds))
        .collect();
    println!("stages (s): {}", stages.join(", "));
    let proxy_ms = out.timings.get("proxy_iteration_ms").copied();
    if recorded && iters.is_none() && std::env::var("PIPELINE_BENCH_PLAN").is_err() {
        let baseline: serde_json::Value =
            serde_json::from_str(include_str!("pipeline_baseline.json"))?;
        let ratio = |now: f64, key: &str| match baseline[key].as_f64() {
            Some(was) if was > 0.0 => format!("{key} {now:.2} / {was:.2} = {:.2}", now / was),
            _ => format!("{key}: no recorded figure"),
        };
        println!(
            "ratio to the recorded baseline: {}; {}",
            ratio(total, "total_s"),
            ratio(proxy_ms.unwrap_or(r.iteration_ms), "proxy_iteration_ms")
        );
    }
    Ok(())
}
