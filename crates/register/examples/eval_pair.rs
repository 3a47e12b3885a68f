//! Registers DIR/source.obj onto DIR/target.obj (geometry only) and scores it against
//! DIR/gt.txt, like `stablescore register` + `stablescore eval` without the CLI.
//! `--example eval_pair -- DIR [CONFIG.toml] [ITERS]`
use stablescore_register::correspond::{project_onto, read_ground_truth};
use stablescore_register::eval::{geodesic_errors, summarize};
use stablescore_register::{RegisterConfig, Registrar, RunControl};
use std::path::Path;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = Path::new(&args[1]);
    let cfg = match args.get(2).filter(|s| !s.is_empty() && *s != "-") {
        Some(p) => RegisterConfig::load(Path::new(p))?,
        None => RegisterConfig::default(),
    };
    let iters = args.get(3).and_then(|s| s.parse().ok());
    let source = stablescore_mesh::io::load(&dir.join("source.obj"))?;
    let target = stablescore_mesh::io::load(&dir.join("target.obj"))?;
    let gt = read_ground_truth(&dir.join("gt.txt"), target.v.len())?;
    let reg = Registrar::new(
        &source,
        &target,
        cfg,
        burn::tensor::Device::flex().autodiff(),
        ("source", "target"),
    )?;
    let res = reg.run(&RunControl {
        iterations: iters,
        ..Default::default()
    })?;
    let pred = project_onto(&target.v, &target.f, &res.vertices, "target")?;
    let s = summarize(&geodesic_errors(&target.v, &target.f, &pred, &gt)?);
    println!(
        "{}: mean {:.3} median {:.3} pck5 {:.3} | {} iters, {:.2} ms/iter",
        dir.display(),
        s.mean,
        s.median,
        s.pck5,
        res.iterations_run,
        res.timings.iteration_ms
    );
    Ok(())
}
