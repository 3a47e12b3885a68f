//! `stablescore bench-accuracy --pairs DIR`: runs the pipeline and its ablation variants on
//! a folder written by `gen-pairs` and prints a markdown table: variant x tier -> mean
//! geodesic error x100 (the paper's metric), PCK@5, seconds per pair.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use stablescore_data_gen::pairs::PairsIndex;
use stablescore_pipeline::{
    GeodesicFilterConfig, Guidance, OracleMap, OrientationSearch, PipelineConfig, RotationSearch,
    SpectralConfig, correspondence_maps, run_pipeline,
};
use stablescore_register::correspond::{project_onto, read_ground_truth};
use stablescore_register::eval::{geodesic_errors, opposed_face_fraction, summarize};
use stablescore_register::{DeformKind, RegisterConfig, RunControl};

use super::common::{self, Backend};

/// An ablation variant (paper Tables 2-4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Variant {
    /// Stable-SCore: semantic flow + geometry + shear-resistant term.
    Flow,
    /// Geometry only (Chamfer, normals, regularizers).
    None,
    /// Semantic flow without the shear-resistant term.
    NoShear,
    /// Semantic flow with per-vertex displacements + Laplacian smoothing instead of NJF.
    Vertex,
    /// Back-projected embeddings matched in 3D instead of the semantic flow.
    Corr3d,
    /// Semantic flow after the initial-rotation search.
    FlowRot,
    /// Semantic flow with one re-render / re-match refinement stage.
    FlowRefine,
    /// Semantic flow after the full orientation search (24 axis-aligned + principal axes).
    FlowOrient,
    /// Semantic flow, then the spectral (ZoomOut) refinement of the map.
    FlowSpectral,
    /// Geometry only, then the spectral refinement.
    NoneSpectral,
    /// Oracle diagnostic: the semantic flow computed from the ground-truth map instead of
    /// the 2D model (the registration's ceiling with perfect 2D matches).
    FlowOracle,
    /// Semantic flow without the geodesic consistency filter (every match kept; the
    /// shipped default drops the matches that break the geodesic distances to the
    /// consistent majority and re-matches those cells).
    FlowNogeo,
    /// Semantic flow with the geodesic filter but without the guided re-matching.
    FlowNoRematch,
    /// Semantic flow with the geodesic filter's near-anchor check on from the start
    /// (12 nearest inlier anchors, share 0.75; the default uses it only in the retry).
    FlowNear,
    /// Semantic flow without the retry of a proxy stage whose map looks broken.
    FlowNoRetry,
    /// Semantic flow without the patch fit (the registered mesh as the registration
    /// leaves it).
    FlowNoPatchFit,
    /// Semantic flow without the layout prior (the geodesic trilateration pull of the proxy
    /// stage).
    FlowNoPrior,
}

/// The variant as spelled on the command line (`flow-rot`, `no-shear`, ...).
fn variant_name(v: Variant) -> String {
    use clap::ValueEnum;
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_else(|| format!("{v:?}").to_lowercase())
}

#[derive(clap::Args)]
pub struct Args {
    /// Folder written by `stablescore gen-pairs` (several folders: repeat the flag).
    #[arg(long, required = true)]
    pub pairs: Vec<PathBuf>,
    /// Variants to run, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "flow,none")]
    pub variants: Vec<Variant>,
    /// Override the number of registration iterations.
    #[arg(long)]
    pub iters: Option<usize>,
    /// Registration settings (TOML).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// At most this many pairs per folder.
    #[arg(long)]
    pub max_pairs: Option<usize>,
    /// 2D model (default: the embedded weights).
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: Backend,
    /// Also write the table and per-pair rows as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(serde::Serialize)]
struct Row {
    variant: String,
    tier: String,
    pair: String,
    mean: f64,
    pck5: f64,
    /// Area share of registered faces pointing against the target.
    opposed: f64,
    seconds: f64,
    /// Flow matches of the last guided stage measured against the ground truth
    /// (`match_wrong` of `match_votes` wrong; `_unfiltered`: before the filters).
    matches: BTreeMap<String, f64>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let base = match &args.config {
        Some(p) => RegisterConfig::load(p)?,
        None => RegisterConfig::default(),
    };
    let infer = common::device(args.backend)?;
    let model = if args.variants.iter().any(|v| *v != Variant::None) {
        Some(common::model(args.model.as_deref(), &infer)?)
    } else {
        None
    };
    let stop = common::stop_flag();
    let mut rows: Vec<Row> = Vec::new();
    let mut indexes = Vec::new();
    for dir in &args.pairs {
        let index_path = dir.join("pairs.json");
        let text = std::fs::read_to_string(&index_path).with_context(|| {
            format!("cannot read {} (run gen-pairs first)", index_path.display())
        })?;
        let index: PairsIndex = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a gen-pairs index", index_path.display()))?;
        indexes.push((dir, index));
    }
    let limit = args.max_pairs.unwrap_or(usize::MAX);
    let total: usize = indexes
        .iter()
        .map(|(_, i)| i.pairs.len().min(limit) * args.variants.len())
        .sum();
    let bar = indicatif::ProgressBar::new(total as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} runs [{elapsed_precise} < {eta}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    'outer: for (dir, index) in &indexes {
        let n = limit.min(index.pairs.len());
        for rec in &index.pairs[..n] {
            let pdir = dir.join(&rec.name);
            let source = stablescore_mesh::io::load(&pdir.join("source.obj"))?;
            let target = stablescore_mesh::io::load(&pdir.join("target.obj"))?;
            let gt = read_ground_truth(&pdir.join("gt.txt"), target.v.len())?;
            anyhow::ensure!(
                gt.len() == source.v.len(),
                "{}: {} lines but the source has {} vertices",
                pdir.join("gt.txt").display(),
                gt.len(),
                source.v.len()
            );
            let tier = format!(
                "{}{}",
                serde_json::to_value(rec.tier)?.as_str().unwrap_or("?"),
                if rec.remeshed { "+remesh" } else { "" }
            );
            let truth = std::sync::Arc::new(
                OracleMap::from_vertex_map(&source, &target, &gt)
                    .with_context(|| format!("{}", pdir.join("gt.txt").display()))?,
            );
            for &variant in &args.variants {
                let mut register = base.clone();
                let mut rotation_search = None;
                let mut refine_rounds = 0;
                let mut spectral = None;
                let mut orientation = None;
                let mut oracle = None;
                let mut geodesic_filter = PipelineConfig::default().geodesic_filter;
                let mut retry = PipelineConfig::default().retry;
                let mut patch_fit = PipelineConfig::default().patch_fit;
                let mut layout_prior = PipelineConfig::default().layout_prior;
                let guidance = match variant {
                    Variant::Flow => Guidance::Flow,
                    Variant::None => Guidance::None,
                    Variant::NoShear => {
                        register.lambda_shear = 0.0;
                        Guidance::Flow
                    }
                    Variant::Vertex => {
                        register.deform = DeformKind::Vertex;
                        Guidance::Flow
                    }
                    Variant::Corr3d => Guidance::Corr3d,
                    Variant::FlowRot => {
                        rotation_search = Some(RotationSearch::default());
                        Guidance::Flow
                    }
                    Variant::FlowRefine => {
                        refine_rounds = 1;
                        Guidance::Flow
                    }
                    Variant::FlowOrient => {
                        orientation = Some(OrientationSearch::default());
                        Guidance::Flow
                    }
                    Variant::FlowSpectral => {
                        spectral = Some(SpectralConfig::default());
                        Guidance::Flow
                    }
                    Variant::NoneSpectral => {
                        spectral = Some(SpectralConfig::default());
                        Guidance::None
                    }
                    Variant::FlowOracle => {
                        oracle = Some(truth.clone());
                        Guidance::Flow
                    }
                    Variant::FlowNogeo => {
                        geodesic_filter = None;
                        Guidance::Flow
                    }
                    Variant::FlowNear => {
                        geodesic_filter = geodesic_filter.map(|g| GeodesicFilterConfig {
                            near_anchors: 12,
                            near_agreement: 0.75,
                            ..g
                        });
                        Guidance::Flow
                    }
                    Variant::FlowNoRetry => {
                        retry = None;
                        Guidance::Flow
                    }
                    Variant::FlowNoPatchFit => {
                        patch_fit = None;
                        Guidance::Flow
                    }
                    Variant::FlowNoPrior => {
                        layout_prior = None;
                        Guidance::Flow
                    }
                    Variant::FlowNoRematch => {
                        geodesic_filter = geodesic_filter.map(|g| GeodesicFilterConfig {
                            rematch: false,
                            ..g
                        });
                        Guidance::Flow
                    }
                };
                let cfg = PipelineConfig {
                    register,
                    guidance,
                    rotation_search,
                    refine_rounds,
                    spectral,
                    orientation,
                    oracle,
                    geodesic_filter,
                    retry,
                    patch_fit,
                    layout_prior,
                    match_truth: Some(truth.clone()),
                    ..Default::default()
                };
                let control = RunControl {
                    stop: Some(stop.clone()),
                    progress: false,
                    iterations: args.iters,
                };
                let t = Instant::now();
                let out = run_pipeline(
                    &source,
                    &target,
                    model.as_ref(),
                    &cfg,
                    infer.clone().autodiff(),
                    &infer,
                    &control,
                )?;
                let maps = correspondence_maps(&source, &target, &out)?;
                let seconds = t.elapsed().as_secs_f64();
                let s = summarize(&geodesic_errors(&target.v, &target.f, &maps.forward, &gt)?);
                let opposed = opposed_face_fraction(
                    &maps.registered.v,
                    &maps.registered.f,
                    &target.v,
                    &target.f,
                )?;
                let name = variant_name(variant);
                let mut matches: BTreeMap<String, f64> = out
                    .timings
                    .iter()
                    .filter(|(k, _)| {
                        ["match_", "geo_", "check_", "retry_", "patch_fit_", "prior_"]
                            .iter()
                            .any(|p| k.contains(p))
                    })
                    .map(|(k, v)| (k.clone(), *v))
                    .collect();
                // The same registration before the patch fit (one run gives both figures).
                let before = match &out.before_patch_fit {
                    Some(v) => {
                        let pred = project_onto(&target.v, &target.f, v, "target")?;
                        let b = summarize(&geodesic_errors(&target.v, &target.f, &pred, &gt)?);
                        let o = opposed_face_fraction(v, &source.f, &target.v, &target.f)?;
                        matches.insert("patch_fit_before_mean".to_string(), b.mean);
                        matches.insert("patch_fit_before_opposed".to_string(), o);
                        format!(
                            " (before the patch fit {:.2}, opposed {:.2}%)",
                            b.mean,
                            100.0 * o
                        )
                    }
                    None => String::new(),
                };
                let share = |w: &str, n: &str| {
                    let key = |s: &str| {
                        matches
                            .keys()
                            .rfind(|k| k.ends_with(s) && !k.starts_with("proxy_"))
                            .cloned()
                    };
                    match (key(w), key(n)) {
                        (Some(w), Some(n)) if matches[&n] > 0.0 => {
                            format!("{:.1}%", 100.0 * matches[&w] / matches[&n])
                        }
                        _ => "-".to_string(),
                    }
                };
                let line = format!(
                    "{} {name} [{tier}]: mean {:.2}{before}, PCK@5 {:.1}%, opposed faces {:.2}%, {seconds:.1} s, \
                     wrong matches {} (unfiltered {})",
                    rec.name,
                    s.mean,
                    100.0 * s.pck5,
                    100.0 * opposed,
                    share("match_wrong", "match_votes"),
                    share("match_wrong_unfiltered", "match_votes_unfiltered"),
                );
                // A hidden bar (stderr not a terminal) drops println: log plainly then.
                if bar.is_hidden() {
                    eprintln!("{line}");
                } else {
                    bar.println(line);
                }
                bar.inc(1);
                rows.push(Row {
                    variant: name,
                    tier: tier.clone(),
                    pair: format!("{}/{}", dir.display(), rec.name),
                    mean: s.mean,
                    pck5: s.pck5,
                    opposed,
                    seconds,
                    matches,
                });
                if stop.load(std::sync::atomic::Ordering::SeqCst) {
                    eprintln!("interrupted: reporting the pairs done so far");
                    break 'outer;
                }
            }
        }
    }
    bar.finish_and_clear();
    anyhow::ensure!(!rows.is_empty(), "no pair was run");
    // variant -> tier -> rows
    let mut groups: BTreeMap<(String, String), Vec<&Row>> = BTreeMap::new();
    for r in &rows {
        groups
            .entry((r.variant.clone(), r.tier.clone()))
            .or_default()
            .push(r);
    }
    println!(
        "| variant | tier | pairs | mean geodesic error x100 | PCK@5 | opposed faces | s / pair |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|");
    let mut table = Vec::new();
    for ((variant, tier), rs) in &groups {
        let k = rs.len() as f64;
        let mean = rs.iter().map(|r| r.mean).sum::<f64>() / k;
        let pck5 = rs.iter().map(|r| r.pck5).sum::<f64>() / k;
        let secs = rs.iter().map(|r| r.seconds).sum::<f64>() / k;
        let opposed = rs.iter().map(|r| r.opposed).sum::<f64>() / k;
        println!(
            "| {variant} | {tier} | {} | {mean:.2} | {:.1}% | {:.2}% | {secs:.1} |",
            rs.len(),
            100.0 * pck5,
            100.0 * opposed
        );
        table.push(
            serde_json::json!({"variant": variant, "tier": tier, "pairs": rs.len(),
            "mean": mean, "pck5": pck5, "opposed_faces": opposed, "seconds": secs}),
        );
    }
    if let Some(p) = &args.json {
        let j = serde_json::json!({ "table": table, "rows": rows });
        stablescore_mesh::io::atomic_write(p, serde_json::to_string_pretty(&j)?.as_bytes())?;
    }
    Ok(())
}
