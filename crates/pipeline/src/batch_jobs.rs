//! Many pairs in one process (`stablescore batch`): each source loaded and decimated once,
//! the 2D model once; `jobs` pairs at a time, each on its own rayon pool; a pair that fails
//! (bad file, pipeline error, panic) is recorded and the batch goes on. Each pair gets
//! `OUT/<name>/` with the outputs of `register` and, written last and atomically,
//! `done.json` ([`Record`]): a re-run skips a pair whose marker is there and was made with
//! the same source, target and settings (the serialized plan and model).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::bail;
use burn::prelude::Device;
use serde::{Deserialize, Serialize};
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_mesh::io::LoadOptions;
use stablescore_register::RunControl;
use stablescore_register::correspond::read_ground_truth;

use crate::batch_pairs::Pair;
use crate::pipeline::{RunContext, SourcePreparation};
use crate::plan::Plan;
use crate::runner::{PairInput, PairRunner};

/// The marker written last into a finished pair's folder.
pub const DONE: &str = "done.json";

/// Outcome of one pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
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
pub struct Errors {
    pub mean: f64,
    pub median: f64,
    pub max: f64,
    pck5: f64,
    pck10: f64,
}

/// The per-pair record: `done.json` and a row of `batch_summary.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Record {
    pub name: String,
    pub status: Status,
    pub source: String,
    pub target: String,
    #[serde(default)]
    pub gt: Option<String>,
    /// The landmark files, when the pair has some.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub landmarks: Option<String>,
    pub out: String,
    /// Wall-clock seconds of the pair (load, pipeline, outputs).
    pub seconds: f64,
    #[serde(default)]
    pub iterations: Option<usize>,
    #[serde(default)]
    pub final_losses: Option<BTreeMap<String, f64>>,
    #[serde(default)]
    pub errors: Option<Errors>,
    #[serde(default)]
    pub error: Option<String>,
    /// The settings the pair was run with (a re-run with other settings redoes it).
    #[serde(default)]
    pub settings: serde_json::Value,
}

impl Record {
    pub fn new(p: &Pair, status: Status, settings: &serde_json::Value) -> Self {
        Record {
            name: p.name.clone(),
            status,
            source: p.source.display().to_string(),
            target: p.target.display().to_string(),
            gt: p.gt.as_ref().map(|g| g.display().to_string()),
            landmarks: p.landmarks.describe(),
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
pub fn completed(p: &Pair, settings: &serde_json::Value) -> Option<Record> {
    let text = std::fs::read_to_string(p.dir.join(DONE)).ok()?;
    let r: Record = serde_json::from_str(&text).ok()?;
    let same = r.status == Status::Ok
        && r.source == p.source.display().to_string()
        && r.target == p.target.display().to_string()
        && r.gt == p.gt.as_ref().map(|g| g.display().to_string())
        && r.landmarks == p.landmarks.describe()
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

/// A batch's settings and what its pairs share.
pub struct BatchJob<'a> {
    pub plan: &'a Plan,
    pub model: Option<&'a LoadedModel>,
    /// The plain device of the 2D model; the registrations run on its autodiff.
    pub device: &'a Device,
    pub inputs: LoadOptions,
    /// What a pair's `done.json` must hold to be skipped (the serialized plan and model).
    pub settings: serde_json::Value,
    /// More fields of each pair's `report.json`.
    pub extra: serde_json::Value,
    /// Pairs at a time, and threads of each one's pool.
    pub jobs: usize,
    pub threads: usize,
    /// Re-run pairs that are done.
    pub force: bool,
    pub quiet: bool,
    pub stop: Arc<AtomicBool>,
}

/// What every job shares.
struct Shared<'a> {
    job: &'a BatchJob<'a>,
    control: RunControl,
    sources: HashMap<PathBuf, Result<Mesh, String>>,
    /// Per source its decimations for the coarse-to-fine schedule, made once.
    prepared: HashMap<PathBuf, Arc<SourcePreparation>>,
}

/// The pairs whose marker says they are done, and the rest (indices into `pairs`).
pub fn split_done(
    pairs: &[Pair],
    settings: &serde_json::Value,
    force: bool,
) -> (Vec<Option<Record>>, Vec<usize>) {
    let mut records: Vec<Option<Record>> = vec![None; pairs.len()];
    let mut todo = Vec::new();
    for (k, p) in pairs.iter().enumerate() {
        match (force, completed(p, settings)) {
            (false, Some(mut r)) => {
                r.status = Status::Skipped;
                records[k] = Some(r);
            }
            _ => todo.push(k),
        }
    }
    (records, todo)
}

impl BatchJob<'_> {
    /// The pairs that need the 2D model loaded: any not done yet (see [`split_done`]).
    pub fn todo(&self, pairs: &[Pair]) -> Vec<usize> {
        split_done(pairs, &self.settings, self.force).1
    }

    /// Runs `pairs` (skipping the done ones) and returns one record per pair, in order.
    pub fn run(&self, mine: &[Pair]) -> anyhow::Result<Vec<Record>> {
        let (mut records, todo) = split_done(mine, &self.settings, self.force);
        // Once per process: the sources of the pairs to run ...
        let mut sources = HashMap::new();
        for &k in &todo {
            let s = &mine[k].source;
            if !sources.contains_key(s) {
                let m =
                    stablescore_mesh::io::load_with(s, &self.inputs).map_err(|e| format!("{e:#}"));
                sources.insert(s.clone(), m);
            }
        }
        // ... and their decimations (a source that cannot be prepared fails in its pairs).
        let mut prepared = HashMap::new();
        for (path, m) in &sources {
            let mr = &self.plan.register.multires;
            if let Ok(m) = m
                && mr.proxy_faces > 0
                && m.f.len() * 2 >= mr.proxy_faces * 3
                && let Ok(p) = SourcePreparation::new(m, mr)
            {
                prepared.insert(path.clone(), Arc::new(p));
            }
        }
        let shared = Shared {
            job: self,
            control: RunControl {
                stop: Some(self.stop.clone()),
                progress: false,
                iterations: None,
            },
            sources,
            prepared,
        };
        let (jobs, threads, stop) = (self.jobs.min(todo.len().max(1)), self.threads, &self.stop);
        let bar = if self.quiet {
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
            if self.quiet {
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
                                let mut r = Record::new(p, Status::Failed, &self.settings);
                                r.error = Some(format!("{e:#}"));
                                r.seconds = t.elapsed().as_secs_f64();
                                r
                            }
                            Err(panic) => {
                                let mut r = Record::new(p, Status::Failed, &self.settings);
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
            .zip(mine)
            .map(|(r, p)| r.unwrap_or_else(|| Record::new(p, Status::NotRun, &self.settings)))
            .collect();
        Ok(records)
    }
}

/// Reads the ground truth of the pair `source` -> `target` (one target vertex per line,
/// see [`read_ground_truth`]) and checks that it has a line per source vertex.
pub fn read_pair_ground_truth(
    path: &Path,
    source: &Mesh,
    target: &Mesh,
) -> anyhow::Result<Vec<u32>> {
    let gt = read_ground_truth(path, target.v.len())?;
    anyhow::ensure!(
        gt.len() == source.v.len(),
        "{}: {} lines but the source has {} vertices",
        path.display(),
        gt.len(),
        source.v.len()
    );
    Ok(gt)
}

/// Runs one pair; `Ok` carries the filled record (status Ok or Interrupted).
fn run_pair(p: &Pair, sh: &Shared) -> anyhow::Result<Record> {
    let t = Instant::now();
    let source = match sh.sources.get(&p.source) {
        Some(Ok(m)) => m,
        Some(Err(e)) => bail!("source {e}"),
        None => bail!("source {} was not loaded", p.source.display()),
    };
    let target = stablescore_mesh::io::load_with(&p.target, &sh.job.inputs)?;
    let gt = match &p.gt {
        Some(g) => Some(read_pair_ground_truth(g, source, &target)?),
        None => None,
    };
    let landmarks = p.landmarks.load(source, &target)?.map(Arc::new);
    let run = RunContext {
        control: sh.control.clone(),
        prepared: sh.prepared.get(&p.source).cloned(),
        landmarks,
        ..RunContext::default()
    };
    let runner = PairRunner {
        plan: sh.job.plan,
        model: sh.job.model,
        device: sh.job.device,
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
            extra: sh.job.extra.clone(),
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
    let mut r = Record::new(p, status, &sh.job.settings);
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

/// How a batch ran, for its summary.
pub struct BatchSummary<'a> {
    pub out: &'a Path,
    /// Pairs of the whole manifest (all shards).
    pub total: usize,
    pub shard: Option<(usize, usize)>,
    pub jobs: usize,
    pub threads: usize,
    pub wall: f64,
    pub settings: &'a serde_json::Value,
}

/// Prints the table of `records` and writes `OUT/batch_summary.json` (per shard
/// `batch_summary_shard_I_of_N.json`); an error when the batch was interrupted or every pair
/// failed.
pub fn write_summary(records: &[Record], s: &BatchSummary<'_>) -> anyhow::Result<()> {
    let (total, shard, wall) = (s.total, s.shard, s.wall);
    // Summary table and JSON.
    let count = |s: Status| records.iter().filter(|r| r.status == s).count();
    let (n_ok, n_failed, n_skipped, n_interrupted, n_not_run) = (
        count(Status::Ok),
        count(Status::Failed),
        count(Status::Skipped),
        count(Status::Interrupted),
        count(Status::NotRun),
    );
    println!("| pair | status | s | iterations | mean error x100 | PCK@5 | error |");
    println!("|---|---|---:|---:|---:|---:|---|");
    for r in records {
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
        records.len(),
        if let Some((shard_i, shard_n)) = shard.filter(|s| s.1 > 1) {
            format!(" (shard {shard_i}/{shard_n} of {total})")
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
        s.jobs,
        s.threads,
    );
    // The rows without their settings (given once, above them).
    let mut rows = serde_json::to_value(records)?;
    if let Some(a) = rows.as_array_mut() {
        for r in a {
            if let Some(o) = r.as_object_mut() {
                o.remove("settings");
            }
        }
    }
    let summary = serde_json::json!({
        "pairs_total": total,
        "shard": shard.map(|(i, n)| format!("{i}/{n}")),
        "pairs_in_shard": records.len(),
        "jobs": s.jobs,
        "threads_per_job": s.threads,
        "wall_s": wall,
        "ok": n_ok,
        "failed": n_failed,
        "skipped": n_skipped,
        "interrupted": n_interrupted,
        "not_run": n_not_run,
        "pairs_per_hour": if wall > 0.0 { n_ok as f64 * 3600.0 / wall } else { 0.0 },
        "settings": s.settings,
        "pairs": rows,
    });
    let summary_name = match shard {
        Some((i, n)) if n > 1 => format!("batch_summary_shard_{i}_of_{n}.json"),
        _ => "batch_summary.json".to_string(),
    };
    let summary_path = stablescore_mesh::io::output_path(s.out, Path::new(&summary_name))
        .map_err(anyhow::Error::msg)?;
    stablescore_mesh::io::atomic_write(
        &summary_path,
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    eprintln!("wrote {}", summary_path.display());
    if n_interrupted + n_not_run > 0 {
        bail!("interrupted: a re-run goes on with the pairs not done");
    }
    if !records.is_empty() && n_failed == records.len() {
        bail!("all {} pairs failed", records.len());
    }
    Ok(())
}
