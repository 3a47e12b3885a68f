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

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_pipeline::batch_pairs::{Pair, folder_pairs, gen_pairs, read_manifest};
use stablescore_pipeline::{PairInput, PairRunner, Plan, RunContext, SourcePreparation};
use stablescore_register::RunControl;
use stablescore_register::correspond::read_ground_truth;

use super::common::{self, InputArgs, ModelArgs};
use super::plan_args::PlanArgs;

/// The marker written last into a finished pair's folder.
const DONE: &str = "done.json";

#[derive(clap::Args)]
pub struct Args {
    /// Manifest of pairs, JSON (`[{"source": .., "target": .., "gt": .., "out": ..}]` or
    /// `{"pairs": [..]}`) or TOML (`[[pairs]]` tables). Relative paths are relative to the
    /// manifest's folder; `out` (optional) is the pair's folder, relative to `--out`.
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
    pub plan: PlanArgs,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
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

/// Outcome of one pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Status {
    /// Registered in this run.
    Ok,
    /// Failed in this run (see `error`).
    Failed,
    /// Done by an earlier run (its `done.json`); the figures are that run's.
    Skipped,
    /// Stopped by Ctrl-C (outputs written, no `done.json`: a re-run redoes it).
    Interrupted,
    /// Not started (the batch was interrupted first).
    NotRun,
}

/// Error statistics against the ground truth (x100, as `eval`).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Errors {
    mean: f64,
    median: f64,
    max: f64,
    pck5: f64,
    pck10: f64,
}

/// The per-pair record: `done.json` and a row of `batch_summary.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Record {
    name: String,
    status: Status,
    source: String,
    target: String,
    #[serde(default)]
    gt: Option<String>,
    out: String,
    /// Wall-clock seconds of the pair (load, pipeline, outputs).
    seconds: f64,
    #[serde(default)]
    iterations: Option<usize>,
    #[serde(default)]
    final_losses: Option<BTreeMap<String, f64>>,
    #[serde(default)]
    errors: Option<Errors>,
    #[serde(default)]
    error: Option<String>,
    /// The settings the pair was run with (a re-run with other settings redoes it).
    #[serde(default)]
    settings: serde_json::Value,
}

impl Record {
    fn new(p: &Pair, status: Status, settings: &serde_json::Value) -> Self {
        Record {
            name: p.name.clone(),
            status,
            source: p.source.display().to_string(),
            target: p.target.display().to_string(),
            gt: p.gt.as_ref().map(|g| g.display().to_string()),
            out: p.dir.display().to_string(),
            seconds: 0.0,
            iterations: None,
            final_losses: None,
            errors: None,
            error: None,
            settings: settings.clone(),
        }
    }
}

/// The pair's `done.json`, if it is complete for these settings.
fn completed(p: &Pair, settings: &serde_json::Value) -> Option<Record> {
    let text = std::fs::read_to_string(p.dir.join(DONE)).ok()?;
    let r: Record = serde_json::from_str(&text).ok()?;
    let same = r.status == Status::Ok
        && r.source == p.source.display().to_string()
        && r.target == p.target.display().to_string()
        && r.gt == p.gt.as_ref().map(|g| g.display().to_string())
        && &r.settings == settings;
    let files_there = [
        "registered.obj",
        "correspondence.txt",
        "target_to_source.txt",
    ]
    .iter()
    .all(|f| p.dir.join(f).is_file());
    (same && files_there).then_some(r)
}

/// What every job shares.
struct Shared<'a> {
    plan: Plan,
    inputs: InputArgs,
    model: Option<&'a LoadedModel>,
    infer: burn::tensor::Device,
    control: RunControl,
    sources: HashMap<PathBuf, Result<Mesh, String>>,
    /// Per source its decimations for the coarse-to-fine schedule, made once.
    prepared: HashMap<PathBuf, Arc<SourcePreparation>>,
    settings: serde_json::Value,
    extra: serde_json::Value,
}

/// Runs one pair; `Ok` carries the filled record (status Ok or Interrupted).
fn run_pair(p: &Pair, sh: &Shared) -> anyhow::Result<Record> {
    let t = Instant::now();
    let source = match sh.sources.get(&p.source) {
        Some(Ok(m)) => m,
        Some(Err(e)) => bail!("source {e}"),
        None => bail!("source {} was not loaded", p.source.display()),
    };
    let target = sh.inputs.load(&p.target)?;
    let gt = match &p.gt {
        Some(g) => {
            let gt = read_ground_truth(g, target.v.len())?;
            anyhow::ensure!(
                gt.len() == source.v.len(),
                "{}: {} lines but the source has {} vertices",
                g.display(),
                gt.len(),
                source.v.len()
            );
            Some(gt)
        }
        None => None,
    };
    let run = RunContext {
        control: sh.control.clone(),
        prepared: sh.prepared.get(&p.source).cloned(),
        ..RunContext::default()
    };
    let runner = PairRunner {
        plan: &sh.plan,
        model: sh.model,
        device: &sh.infer,
    };
    let names = (
        p.source.display().to_string(),
        p.target.display().to_string(),
    );
    let done = runner.run(
        PairInput {
            source,
            target: &target,
            names: (&names.0, &names.1),
            out: Some(&p.dir),
            gt: gt.as_deref(),
            extra: sh.extra.clone(),
        },
        &run,
    )?;
    let out = &done.out;
    let errors = done.errors.map(|s| Errors {
        mean: s.mean,
        median: s.median,
        max: s.max,
        pck5: s.pck5,
        pck10: s.pck10,
    });
    let status = if out.result.stopped_early {
        Status::Interrupted
    } else {
        Status::Ok
    };
    let mut r = Record::new(p, status, &sh.settings);
    r.iterations = Some(out.result.iterations_run);
    r.final_losses = Some(out.result.final_losses.clone());
    r.errors = errors;
    r.seconds = t.elapsed().as_secs_f64();
    if status == Status::Ok {
        // Written last: its presence means the folder is complete.
        stablescore_mesh::io::atomic_write(
            &p.dir.join(DONE),
            serde_json::to_string_pretty(&r)?.as_bytes(),
        )?;
    }
    Ok(r)
}

fn panic_message(e: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = e.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = e.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic".into()
    }
}

fn fmt_opt(x: Option<f64>, digits: usize) -> String {
    x.map(|v| format!("{v:.digits$}"))
        .unwrap_or_else(|| "-".into())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t_start = Instant::now();
    if args.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    if args.threads_per_job == Some(0) {
        bail!("--threads-per-job must be at least 1");
    }
    let plan = args.plan.plan()?;
    if args.plan.print_if_asked(&plan)? {
        return Ok(());
    }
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
        "model": args.model.describe(),
    });

    // Pairs already done are skipped (their records kept); the rest are run.
    let mut records: Vec<Option<Record>> = vec![None; mine.len()];
    let mut todo = Vec::new();
    for (k, p) in mine.iter().enumerate() {
        match (args.force, completed(p, &settings)) {
            (false, Some(mut r)) => {
                r.status = Status::Skipped;
                records[k] = Some(r);
            }
            _ => todo.push(k),
        }
    }
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create output directory {}", out_dir.display()))?;

    // Once per process: the sources of the pairs to run and the 2D model.
    let mut sources = HashMap::new();
    for &k in &todo {
        let s = &mine[k].source;
        if !sources.contains_key(s) {
            let m = args.inputs.load(s).map_err(|e| format!("{e:#}"));
            sources.insert(s.clone(), m);
        }
    }
    // ... and their decimations (a source that cannot be prepared fails in its pairs).
    let mut prepared = HashMap::new();
    for (path, m) in &sources {
        let mr = &plan.register.multires;
        if let Ok(m) = m
            && mr.proxy_faces > 0
            && m.f.len() * 2 >= mr.proxy_faces * 3
            && let Ok(p) = SourcePreparation::new(m, mr)
        {
            prepared.insert(path.clone(), Arc::new(p));
        }
    }
    let infer = args.model.device()?;
    let model = if todo.is_empty() {
        None
    } else {
        args.model.load_for(&plan, &infer)?
    };
    let stop = common::stop_flag();
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let jobs = args.jobs.min(todo.len().max(1));
    let threads = args
        .threads_per_job
        .unwrap_or_else(|| (cores / jobs).max(1));
    let shared = Shared {
        plan,
        inputs: args.inputs,
        model: model.as_ref(),
        infer,
        control: RunControl {
            stop: Some(stop.clone()),
            progress: false,
            iterations: None,
        },
        sources,
        prepared,
        settings: settings.clone(),
        extra: {
            let mut e = args.model.describe();
            if let Some(o) = e.as_object_mut() {
                o.insert("batch".into(), true.into());
            }
            e
        },
    };

    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(mine.len() as u64).with_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} pairs [{elapsed_precise} < {eta}] {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        )
    };
    bar.inc((mine.len() - todo.len()) as u64);
    let log = |line: String| {
        if args.quiet {
        } else if bar.is_hidden() {
            eprintln!("{line}");
        } else {
            bar.println(line);
        }
    };
    if todo.len() < mine.len() {
        log(format!(
            "{} of {} pairs already done (skipped; --force re-runs them)",
            mine.len() - todo.len(),
            mine.len()
        ));
    }

    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, Record)>> = Mutex::new(Vec::new());
    let pool_error: Mutex<Option<String>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
                    Ok(p) => p,
                    Err(e) => {
                        if let Ok(mut g) = pool_error.lock() {
                            *g = Some(format!("cannot start a thread pool: {e}"));
                        }
                        return;
                    }
                };
                loop {
                    if stop.load(Ordering::SeqCst) {
                        return;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&k) = todo.get(i) else { return };
                    let p = &mine[k];
                    // A stale marker must not vouch for outputs this run rewrites.
                    let _ = std::fs::remove_file(p.dir.join(DONE));
                    let t = Instant::now();
                    let res = pool.install(|| {
                        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                            run_pair(p, &shared)
                        }))
                    });
                    let rec = match res {
                        Ok(Ok(r)) => r,
                        Ok(Err(e)) => {
                            let mut r = Record::new(p, Status::Failed, &shared.settings);
                            r.error = Some(format!("{e:#}"));
                            r.seconds = t.elapsed().as_secs_f64();
                            r
                        }
                        Err(panic) => {
                            let mut r = Record::new(p, Status::Failed, &shared.settings);
                            r.error = Some(format!("panic: {}", panic_message(panic.as_ref())));
                            r.seconds = t.elapsed().as_secs_f64();
                            r
                        }
                    };
                    let line = match rec.status {
                        Status::Failed => format!(
                            "{}: FAILED after {:.1} s: {}",
                            rec.name,
                            rec.seconds,
                            rec.error.as_deref().unwrap_or("")
                        ),
                        s => format!(
                            "{}: {:?} in {:.1} s{}",
                            rec.name,
                            s,
                            rec.seconds,
                            rec.errors
                                .as_ref()
                                .map(|e| format!(", mean error {:.2}", e.mean))
                                .unwrap_or_default()
                        ),
                    };
                    log(line);
                    bar.inc(1);
                    if let Ok(mut g) = results.lock() {
                        g.push((k, rec));
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    if let Some(e) = pool_error.into_inner().ok().flatten() {
        bail!("{e}");
    }
    for (k, r) in results.into_inner().unwrap_or_default() {
        records[k] = Some(r);
    }
    let records: Vec<Record> = records
        .into_iter()
        .zip(&mine)
        .map(|(r, p)| r.unwrap_or_else(|| Record::new(p, Status::NotRun, &settings)))
        .collect();

    // Summary table and JSON.
    let count = |s: Status| records.iter().filter(|r| r.status == s).count();
    let (n_ok, n_failed, n_skipped, n_interrupted, n_not_run) = (
        count(Status::Ok),
        count(Status::Failed),
        count(Status::Skipped),
        count(Status::Interrupted),
        count(Status::NotRun),
    );
    let wall = t_start.elapsed().as_secs_f64();
    println!("| pair | status | s | iterations | mean error x100 | PCK@5 | error |");
    println!("|---|---|---:|---:|---:|---:|---|");
    for r in &records {
        println!(
            "| {} | {} | {:.1} | {} | {} | {} | {} |",
            r.name,
            serde_json::to_value(r.status)?.as_str().unwrap_or("?"),
            r.seconds,
            r.iterations
                .map(|i| i.to_string())
                .unwrap_or_else(|| "-".into()),
            fmt_opt(r.errors.as_ref().map(|e| e.mean), 2),
            fmt_opt(r.errors.as_ref().map(|e| 100.0 * e.pck5), 1),
            r.error
                .as_deref()
                .map(|e| e.replace(['|', '\n'], " "))
                .unwrap_or_default()
        );
    }
    println!(
        "{} pairs{}: {n_ok} ok, {n_failed} failed, {n_skipped} skipped{}{} in {wall:.1} s ({} jobs x {} threads)",
        mine.len(),
        if shard_n > 1 {
            format!(" (shard {shard_i}/{shard_n} of {})", all.len())
        } else {
            String::new()
        },
        if n_interrupted > 0 {
            format!(", {n_interrupted} interrupted")
        } else {
            String::new()
        },
        if n_not_run > 0 {
            format!(", {n_not_run} not run")
        } else {
            String::new()
        },
        jobs,
        threads,
    );
    // The rows without their settings (given once, above them).
    let mut rows = serde_json::to_value(&records)?;
    if let Some(a) = rows.as_array_mut() {
        for r in a {
            if let Some(o) = r.as_object_mut() {
                o.remove("settings");
            }
        }
    }
    let summary = serde_json::json!({
        "pairs_total": all.len(),
        "shard": args.shard.map(|(i, n)| format!("{i}/{n}")),
        "pairs_in_shard": mine.len(),
        "jobs": jobs,
        "threads_per_job": threads,
        "wall_s": wall,
        "ok": n_ok,
        "failed": n_failed,
        "skipped": n_skipped,
        "interrupted": n_interrupted,
        "not_run": n_not_run,
        "pairs_per_hour": if wall > 0.0 { n_ok as f64 * 3600.0 / wall } else { 0.0 },
        "settings": settings,
        "pairs": rows,
    });
    let summary_name = match args.shard {
        Some((i, n)) if n > 1 => format!("batch_summary_shard_{i}_of_{n}.json"),
        _ => "batch_summary.json".to_string(),
    };
    let summary_path = stablescore_mesh::io::output_path(&out_dir, Path::new(&summary_name))
        .map_err(anyhow::Error::msg)?;
    stablescore_mesh::io::atomic_write(
        &summary_path,
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    eprintln!("wrote {}", summary_path.display());
    if n_interrupted + n_not_run > 0 {
        bail!("interrupted: a re-run goes on with the pairs not done");
    }
    if !mine.is_empty() && n_failed == mine.len() {
        bail!("all {} pairs failed", mine.len());
    }
    Ok(())
}
