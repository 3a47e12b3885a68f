//! `stablescore train --config configs/train.toml [--backend flex|ndarray|wgpu] [--resume CKPT]
//! [--out DIR] [--steps N]`: trains the 2D correspondence model on pairs rendered on the fly.
//!
//! Ctrl-C saves a checkpoint and stops after the current step (a second Ctrl-C exits at once).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use stablescore_train::{TrainConfig, TrainOptions, build_source, train};

use super::common::{Backend, device};

#[derive(clap::Args)]
pub struct Args {
    /// Training configuration (TOML; missing keys take their defaults).
    #[arg(long, default_value = "configs/train.toml")]
    pub config: PathBuf,
    #[arg(long, value_enum, default_value_t = Backend::Flex)]
    pub backend: Backend,
    /// Checkpoint directory (`OUT/checkpoint`) to continue from.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Fine-tune from this model file (e.g. `models/corr2d.ssc`): its weights, a fresh
    /// optimiser and learning-rate schedule.
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Output directory (logs, plot, checkpoints, final half-precision model.ssc).
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    /// Override `train.steps` (total steps, counted from 0 also when resuming).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Hide the progress bar (for logs).
    #[arg(long)]
    pub no_progress: bool,
    /// The collection folder of a `[data] source = "collection"` configuration: the
    /// `[data.collection]` paths (`meshes`, `corres`) are inside it. See
    /// docs/train-your-domain.md.
    #[arg(long)]
    pub collection: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut config = TrainConfig::load(&args.config)?;
    if let Some(n) = args.steps {
        config.train.steps = n;
    }
    let device = device(args.backend)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                eprintln!("second interrupt: exiting without a checkpoint");
                std::process::exit(130);
            }
            eprintln!("interrupt: saving a checkpoint after this step (Ctrl-C again to abort)");
        })
        .context("cannot install the Ctrl-C handler")?;
    }
    let source = build_source(&config, args.collection.as_deref())?;
    eprintln!(
        "training on {} for {} steps ({} pairs/step) -> {}",
        source.describe(),
        config.train.steps,
        config.train.batch_pairs,
        args.out.display()
    );
    let opts = TrainOptions {
        config,
        out: args.out.clone(),
        resume: args.resume,
        init: args.init,
        device,
        stop,
        progress: !args.no_progress,
    };
    let r = train(&opts, source)?;
    let b = r.baseline;
    println!(
        "raw normal-colour NN baseline: PCK@5% {:.3} PCK@10% {:.3} flip {:.3}",
        b.pck05, b.pck10, b.flip_rate
    );
    let id = r.identity;
    println!(
        "identity (pred = source pixel) baseline: PCK@5% {:.3} PCK@10% {:.3}",
        id.pck05, id.pck10
    );
    for (step, m) in &r.val {
        println!(
            "step {step:>6}: PCK@5% {:.3} PCK@10% {:.3} flip {:.3} (n = {})",
            m.pck05, m.pck10, m.flip_rate, m.n_points
        );
    }
    println!(
        "{} steps ({} this run) in {:.0} s, {:.2} s/step, final loss {:.4}{}",
        r.steps,
        r.steps - r.start_step,
        r.wall_s,
        r.mean_step_s,
        r.final_loss,
        if r.interrupted { " (interrupted)" } else { "" }
    );
    println!("model: {}", args.out.join("model.ssc").display());
    Ok(())
}
