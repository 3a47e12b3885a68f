//! `stablescore register`: NJF registration of SOURCE onto TARGET (paper Sec. 3.3).
//!
//! Writes into `--out DIR`:
//! - `registered.obj`: the source topology (and UVs) at the deformed positions, in the
//!   target's frame;
//! - `correspondence.txt`: per source vertex, the nearest target face and barycentrics;
//! - `target_to_source.txt`: per target vertex, the nearest face of the registered mesh
//!   (a source face) and barycentrics;
//! - `report.json`: settings, per-stage timings, final and sampled losses;
//! - `preview.png`: source coloured by position (top) and target coloured through the map.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, bail};
use burn::tensor::Device;
use stablescore_mesh::Mesh;
use stablescore_register::correspond::{project_onto, write_correspondence};
use stablescore_register::preview::{preview, save_png};
use stablescore_register::{RegisterConfig, Registrar, RunControl};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Guidance {
    /// Geometry only: Chamfer, rendered normals and the regularizers.
    None,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// Burn's pure-Rust CPU backend.
    Flex,
    /// burn-ndarray (CPU).
    Ndarray,
}

#[derive(clap::Args)]
pub struct Args {
    /// Source mesh (its topology and UVs are kept).
    pub source: PathBuf,
    /// Target mesh.
    pub target: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// TOML settings (see configs/register.toml); defaults to the paper's values.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override the number of iterations.
    #[arg(long)]
    pub iters: Option<usize>,
    /// Extra guidance beyond geometry (only `none` for now).
    #[arg(long, value_enum, default_value = "none")]
    pub guidance: Guidance,
    /// Burn backend.
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: Backend,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn load(path: &Path) -> anyhow::Result<Mesh> {
    Ok(stablescore_mesh::io::load(path)?)
}

#[allow(deprecated)] // Device::ndarray(): burn-ndarray is deprecated upstream, still supported.
fn device(b: Backend) -> Device {
    match b {
        Backend::Flex => Device::flex().autodiff(),
        Backend::Ndarray => Device::ndarray().autodiff(),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t_start = Instant::now();
    let cfg = match &args.config {
        Some(p) => RegisterConfig::load(p)?,
        None => RegisterConfig::default(),
    };
    if args.iters == Some(0) {
        bail!("--iters must be at least 1");
    }
    let source = load(&args.source)?;
    let target = load(&args.target)?;
    let t_loaded = Instant::now();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create output directory {}", args.out.display()))?;

    let names = (
        args.source.display().to_string(),
        args.target.display().to_string(),
    );
    let registrar = Registrar::new(
        &source,
        &target,
        cfg.clone(),
        device(args.backend),
        (&names.0, &names.1),
    )?;
    match args.guidance {
        Guidance::None => {}
    }

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second Ctrl-C while the flag is already set exits at once.
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
            eprintln!("\ninterrupted: stopping after this iteration and writing the result");
        });
    }
    let result = registrar.run(&RunControl {
        stop: Some(stop),
        progress: !args.quiet,
        iterations: args.iters,
    })?;
    let t_opt = Instant::now();

    let mut registered = source.clone();
    registered.v = result.vertices.clone();
    let obj = args.out.join("registered.obj");
    stablescore_mesh::io::save(&obj, &registered)?;

    let forward = project_onto(&target.v, &target.f, &registered.v, &names.1)?;
    let backward = project_onto(&registered.v, &registered.f, &target.v, "registered mesh")?;
    let header = |what: &str| {
        vec![
            format!("stablescore register: {what}"),
            format!(
                "source {} ({} vertices, {} faces)",
                names.0,
                source.v.len(),
                source.f.len()
            ),
            format!(
                "target {} ({} vertices, {} faces)",
                names.1,
                target.v.len(),
                target.f.len()
            ),
            "one line per query vertex: face b0 b1 b2 (0-based face, barycentrics)".to_string(),
        ]
    };
    write_correspondence(
        &args.out.join("correspondence.txt"),
        &header("each source vertex on a target face"),
        &forward,
    )?;
    write_correspondence(
        &args.out.join("target_to_source.txt"),
        &header("each target vertex on a source face (of the registered mesh)"),
        &backward,
    )?;
    let t_corr = Instant::now();

    let views = [(0.0, 10.0), (90.0, 10.0), (180.0, 10.0), (270.0, 10.0)];
    let img = preview(&source, &target, &backward, &views, 256)?;
    save_png(&args.out.join("preview.png"), &img)?;
    let t_prev = Instant::now();

    let report = serde_json::json!({
        "source": names.0,
        "target": names.1,
        "source_vertices": source.v.len(),
        "source_faces": source.f.len(),
        "target_vertices": target.v.len(),
        "target_faces": target.f.len(),
        "backend": format!("{:?}", args.backend).to_lowercase(),
        "guidance": "none",
        "config": cfg,
        "iterations_requested": args.iters.unwrap_or(cfg.iterations),
        "iterations_run": result.iterations_run,
        "stopped_early": result.stopped_early,
        "final_losses": result.final_losses,
        "history": result.history,
        "source_frame": result.source_frame,
        "target_frame": result.target_frame,
        "timings": {
            "load_s": (t_loaded - t_start).as_secs_f64(),
            "registration": result.timings,
            "correspondence_s": (t_corr - t_opt).as_secs_f64(),
            "preview_s": (t_prev - t_corr).as_secs_f64(),
            "total_s": t_prev.duration_since(t_start).as_secs_f64(),
        },
    });
    let text = serde_json::to_string_pretty(&report)?;
    stablescore_mesh::io::atomic_write(&args.out.join("report.json"), text.as_bytes())?;
    eprintln!(
        "registered {} onto {} in {:.1} s ({} iterations{}); wrote {}",
        names.0,
        names.1,
        result.timings.optimize_s,
        result.iterations_run,
        if result.stopped_early {
            ", stopped early"
        } else {
            ""
        },
        args.out.display()
    );
    Ok(())
}
