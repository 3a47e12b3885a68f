//! `stablescore batch`: many registrations in one process, resumable and shardable.
//!
//! Pairs come from a manifest (JSON or TOML: `[{source, target, gt?, out?}]`), from
//! `--source S --targets DIR` (one source onto every mesh file of a folder) or from a
//! `gen-pairs` folder (`--pairs DIR`, ground truth included). Each pair gets
//! `OUT/<name>/` with the outputs of `register` and, written last and atomically,
//! `done.json` (the pair's summary): a re-run skips pairs whose marker is there (and was
//! made with the same source, target and settings) unless `--force`. A pair that fails
//! (bad file, pipeline error, panic) is recorded and the batch goes on.
//!
//! Each source mesh is loaded once per process and the 2D model once. `--jobs N` runs N
//! pairs at a time, each on its own rayon pool (the pipeline is parallel inside);
//! `--shard I/N` keeps the pairs k with k % N == I, for array jobs (docs/batch.md).

use std::collections::HashSet;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use stablescore_pipeline::batch_jobs::{BatchJob, BatchSummary, write_summary};
use stablescore_pipeline::batch_pairs::{Pair, folder_pairs, gen_pairs, read_manifest};

use super::common::{self, InputArgs};
use super::plan_args::RunArgs;

#[derive(clap::Args)]
pub struct Args {
    /// Manifest of pairs, JSON (`[{"source": .., "target": .., "gt": .., "out": ..}]` or
    /// `{"pairs": [..]}`) or TOML (`[[pairs]]` tables). Relative paths are relative to the
    /// manifest's folder; `out` (optional) is the pair's folder, relative to `--out`; a
    /// pair's landmarks: `landmarks` (one file of pairs) or `source_landmarks` and
    /// `target_landmarks` (as `register`'s flags).
    #[arg(conflicts_with_all = ["source", "pairs"])]
    pub manifest: Option<PathBuf>,
    /// One source registered onto every mesh of `--targets`.
    #[arg(long, requires = "targets", conflicts_with = "pairs")]
    pub source: Option<PathBuf>,
    /// Folder whose mesh files (obj, off, ply, gltf, glb) are the targets of `--source`.
    #[arg(long, requires = "source")]
    pub targets: Option<PathBuf>,
    /// Folder written by `stablescore gen-pairs` (pairs with ground truth).
    #[arg(long)]
    pub pairs: Option<PathBuf>,
    /// Output folder: `OUT/<pair>/` per pair and `OUT/batch_summary.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Pairs registered at the same time (each on its own thread pool).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Threads of each job's pool (default: the cores divided by --jobs, at least 1).
    #[arg(long)]
    pub threads_per_job: Option<usize>,
    /// Run only the pairs k with k % N == I ("I/N", 0-based), e.g. one array-job task.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Re-run pairs that are already done.
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub inputs: InputArgs,
}

fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("'{s}': expected I/N, e.g. 0/4"))?;
    let i: usize = i
        .trim()
        .parse()
        .map_err(|_| format!("'{s}': shard index is not a number"))?;
    let n: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("'{s}': shard count is not a number"))?;
    if n == 0 || i >= n {
        return Err(format!("'{s}': need 0 <= I < N"));
    }
    Ok((i, n))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t_start = Instant::now();
    if args.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    if args.threads_per_job == Some(0) {
        bail!("--threads-per-job must be at least 1");
    }
    let Some(plan) = args.run.plan_to_run()? else {
        return Ok(());
    };
    let out_dir = args.out.clone();
    let all = match (&args.manifest, &args.source, &args.targets, &args.pairs) {
        (Some(m), None, None, None) => read_manifest(m, &out_dir)?,
        (None, Some(s), Some(t), None) => folder_pairs(s, t, &out_dir)?,
        (None, None, None, Some(d)) => gen_pairs(d, &out_dir)?,
        _ => bail!("give a MANIFEST, or --source S --targets DIR, or --pairs DIR"),
    };
    if all.is_empty() {
        bail!("no pairs to run (empty manifest or no mesh files in the targets folder)");
    }
    let mut seen = HashSet::new();
    for p in &all {
        if !seen.insert(p.dir.clone()) {
            bail!(
                "two pairs write to {} (set distinct `out` in the manifest)",
                p.dir.display()
            );
        }
    }
    let (shard_i, shard_n) = args.shard.unwrap_or((0, 1));
    let mine: Vec<Pair> = all
        .iter()
        .enumerate()
        .filter(|(k, _)| k % shard_n == shard_i)
        .map(|(_, p)| p.clone())
        .collect();

    // A re-run with another plan or model redoes the pair.
    let settings = serde_json::json!({
        "plan": plan,
        "model": args.run.model.describe(),
    });
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create output directory {}", out_dir.display()))?;
    let infer = args.run.model.device()?;
    let extra = args.run.model.describe_with("batch", true.into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let mut job = BatchJob {
        plan: &plan,
        model: None,
        device: &infer,
        inputs: args.inputs.options(),
        settings,
        extra,
        jobs: args.jobs,
        threads: 1,
        force: args.force,
        quiet: args.run.quiet,
        stop: common::stop_flag(),
    };
    let todo = job.todo(&mine);
    let jobs = args.jobs.min(todo.len().max(1));
    job.jobs = jobs;
    job.threads = args
        .threads_per_job
        .unwrap_or_else(|| (cores / jobs).max(1));
    // The 2D model once per process, when there is a pair to run that needs it.
    let model = if todo.is_empty() {
        None
    } else {
        args.run.model.load_for(&plan, &infer)?
    };
    job.model = model.as_ref();
    let records = job.run(&mine)?;
    write_summary(
        &records,
        &BatchSummary {
            out: &out_dir,
            total: all.len(),
            shard: args.shard,
            jobs,
            threads: job.threads,
            wall: t_start.elapsed().as_secs_f64(),
            settings: &job.settings,
        },
    )
}
