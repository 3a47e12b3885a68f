//! Runs the pipeline on one gen-pairs folder and prints the geodesic error:
//! `cargo run --release -p stablescore-pipeline --example pair -- PAIR_DIR MODEL [flow|none] [ITERS]`

use std::path::PathBuf;

use burn::prelude::Device;
use stablescore_pipeline::{Guidance, PipelineConfig, run_pipeline};
use stablescore_register::RunControl;
use stablescore_register::correspond::{project_onto, read_ground_truth};
use stablescore_register::eval::{geodesic_errors, summarize};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(&a[1]);
    let model_path = PathBuf::from(&a[2]);
    let guidance = if a.get(3).map(|s| s.as_str()) == Some("none") {
        Guidance::None
    } else {
        Guidance::Flow
    };
    let iters: usize = a.get(4).map(|s| s.parse().unwrap()).unwrap_or(1000);
    let src = stablescore_mesh::io::load(&dir.join("source.obj"))?;
    let tgt = stablescore_mesh::io::load(&dir.join("target.obj"))?;
    let gt = read_ground_truth(&dir.join("gt.txt"), tgt.v.len())?;
    let infer = Device::flex();
    let model = stablescore_infer::model::load_model(&model_path, &infer)?;
    let mut cfg = PipelineConfig {
        guidance,
        ..Default::default()
    };
    if let Some(c) = a.get(5) {
        cfg.register = stablescore_register::RegisterConfig::load(std::path::Path::new(c))?;
    }
    let ctl = RunControl {
        stop: None,
        progress: false,
        iterations: Some(iters),
    };
    let out = run_pipeline(
        &src,
        &tgt,
        Some(&model),
        &cfg,
        Device::flex().autodiff(),
        &infer,
        &ctl,
    )?;
    let pred = project_onto(&tgt.v, &tgt.f, &out.result.vertices, "target")?;
    let e = summarize(&geodesic_errors(&tgt.v, &tgt.f, &pred, &gt)?);
    println!(
        "{guidance:?} iters {iters}: mean {:.2} median {:.2} pck5 {:.3} timings {:?} reg {:?}",
        e.mean, e.median, e.pck5, out.timings, out.result.final_losses
    );
    Ok(())
}
