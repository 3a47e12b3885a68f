//! `stablescore bench-accuracy --pairs DIR`: runs the pipeline and its ablation variants on
//! a folder written by `gen-pairs` and prints a markdown table: variant x tier -> mean
//! geodesic error x100 (the paper's metric), worst pair, PCK@5, opposed faces, the turns
//! more than 60 degrees off the truth's rigid fit, seconds per pair.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use glam::{DMat3, DVec3};
use stablescore_data_gen::pairs::PairsIndex;
use stablescore_mesh::Mesh;
use stablescore_mesh::geodesic::SurfacePoint;
use stablescore_pipeline::batch_jobs::read_pair_ground_truth;
use stablescore_pipeline::landmarks::Landmarks;
use stablescore_pipeline::orientation::angle_deg;
use stablescore_pipeline::plan::{OrientationSearch, Plan, Stage, StageKind, UpAxis};
use stablescore_pipeline::{
    Diagnostics, GeodesicFilterConfig, Guidance, OracleMap, PairInput, PairRunner, PipelineOutput,
    RunContext, SpectralConfig,
};
use stablescore_register::correspond::{project_onto, read_vts};
use stablescore_register::eval::{EvalSummary, geodesic_errors, opposed_face_fraction, summarize};
use stablescore_register::{DeformKind, RunControl};

use super::common::{self, ModelArgs};
use super::plan_args::PlanArgs;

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
    /// Semantic flow after the full orientation search (24 axis-aligned + principal axes).
    FlowOrient,
    /// Semantic flow, then the spectral (ZoomOut) refinement of the map.
    FlowSpectral,
    /// Geometry only, then the spectral refinement.
    NoneSpectral,
    /// Oracle diagnostic: the semantic flow computed from the ground-truth map instead of
    /// the 2D model (the registration's ceiling with perfect 2D matches).
    FlowOracle,
    /// Oracle diagnostic: the target turned beforehand by the rigid fit of the ground truth
    /// (onto the source: Kabsch over the true pairs, both centred) and no orientation stage
    /// (what the plan makes of the right orientation).
    FlowOrientOracle,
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
    /// Semantic flow started from the source's rest pose (no articulated start).
    FlowNoArticulated,
    /// Geometry and the ground-truth landmarks, no 2D model (`--guidance landmarks`: the
    /// orientation from the landmarks); runs only with --landmarks N > 0.
    Landmarks,
}

/// The variant as spelled on the command line (`flow-orient`, `no-shear`, ...).
fn variant_name(v: Variant) -> String {
    use clap::ValueEnum;
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_else(|| format!("{v:?}").to_lowercase())
}

#[derive(clap::Args)]
pub struct Args {
    /// Folder written by `stablescore gen-pairs` (several folders: repeat the flag).
    #[arg(long, required_unless_present_any = ["scape", "vts_set", "print_plan"])]
    pub pairs: Vec<PathBuf>,
    /// A real-scan set laid out as ../shared/data/scape: `shapes/*.off`, `corres/*.vts`
    /// (1-based template vertex -> mesh vertex lines) and `pairs.txt` (`A B` per line);
    /// scored on the sparse ground truth of the `.vts` pairs.
    #[arg(long)]
    pub scape: Option<PathBuf>,
    /// A set of meshes with `.vts` ground truth laid out as ../shared/data/smal: meshes
    /// `DIR/NAME.off` (NAME may start with one subfolder, e.g. `test/cow2`) and
    /// `DIR/corres/BASENAME.vts`; the pairs come from --vts-pairs.
    #[arg(long, requires = "vts_pairs")]
    pub vts_set: Option<PathBuf>,
    /// The pair list of --vts-set: `A B` per line (`#` comments), e.g.
    /// configs/smal-test-pairs.txt.
    #[arg(long, requires = "vts_set")]
    pub vts_pairs: Option<PathBuf>,
    /// Variants to run, comma separated; each is an edit of the plan (`flow` runs it as
    /// it is).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "flow,none")]
    pub variants: Vec<Variant>,
    /// At most this many pairs per folder.
    #[arg(long)]
    pub max_pairs: Option<usize>,
    /// Skip this many pairs of each folder first (with --max-pairs: a window).
    #[arg(long, default_value_t = 0)]
    pub skip_pairs: usize,
    #[command(flatten)]
    pub plan: PlanArgs,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Also write the table and per-pair rows as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Landmark counts, comma separated: each variant runs once per count with that many
    /// ground-truth landmarks (geodesic farthest points of the source and their true
    /// targets, with a sparse `.vts` truth the nearest points that have one; 0: none), its
    /// rows named `VARIANT+lmN`.
    #[arg(long, value_delimiter = ',')]
    pub landmarks: Vec<usize>,
    /// With --landmarks: one landmark of each run is deliberately wrong, its target the
    /// truth of its left-right mirror on the source (a left hand paired with a right hand);
    /// the rows say whether the check reported it.
    #[arg(long)]
    pub wrong_landmark: bool,
    /// Also write each run's `register` outputs to OUT/<variant>/<pair>/ (for diagnostics
    /// on the same registrations, e.g. `diagnose spectral`, `crates/pipeline/examples/diagnose`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The plan of a variant: `plan` edited.
fn variant_plan(plan: &Plan, v: Variant) -> Plan {
    let mut p = plan.clone();
    let geometry_only = |p: Plan| Plan {
        guidance: Guidance::None,
        ..p.without(StageKind::Orient)
    };
    let spectral = |p: Plan| {
        p.without(StageKind::PatchFit)
            .with(Stage::Spectral(SpectralConfig::default()))
    };
    match v {
        Variant::Flow | Variant::FlowOracle => p,
        Variant::None => geometry_only(p),
        Variant::NoShear => {
            p.register.lambda_shear = 0.0;
            p
        }
        Variant::Vertex => {
            p.register.deform = DeformKind::Vertex;
            p
        }
        Variant::Corr3d => Plan {
            guidance: Guidance::Corr3d,
            ..p
        },
        Variant::Landmarks => Plan {
            guidance: Guidance::Landmarks,
            ..p
        },
        Variant::FlowOrient => p.with(Stage::Orient(OrientationSearch::default())),
        Variant::FlowOrientOracle => p.without(StageKind::Orient),
        Variant::FlowSpectral => spectral(p),
        Variant::NoneSpectral => spectral(geometry_only(p)),
        Variant::FlowNogeo => {
            p.geodesic_filter = None;
            p
        }
        Variant::FlowNear => {
            p.geodesic_filter = p.geodesic_filter.map(|g| GeodesicFilterConfig {
                near_anchors: 12,
                near_agreement: 0.75,
                ..g
            });
            p
        }
        Variant::FlowNoRematch => {
            p.geodesic_filter = p.geodesic_filter.map(|g| GeodesicFilterConfig {
                rematch: false,
                ..g
            });
            p
        }
        Variant::FlowNoRetry => p.without(StageKind::Retry),
        Variant::FlowNoPatchFit => p.without(StageKind::PatchFit),
        Variant::FlowNoPrior => {
            p.layout_prior = None;
            p
        }
        Variant::FlowNoArticulated => {
            p.articulated_start = None;
            p
        }
    }
}

/// A pair's ground truth: per source vertex its target vertex (template pairs), or sparse
/// pairs of vertices (real scans).
enum Truth {
    Dense(Vec<u32>),
    Sparse(Vec<(u32, u32)>),
}

/// One pair to score.
struct BenchPair {
    name: String,
    /// The name of the folder it came from (outputs go to `OUT/<variant>/<folder>/<name>`).
    folder: String,
    tier: String,
    source: PathBuf,
    target: PathBuf,
    /// Where its ground truth comes from (read when the pair runs).
    truth: TruthFile,
}

enum TruthFile {
    /// gen-pairs `gt.txt`.
    Gt(PathBuf),
    /// Two `.vts` files (source, target).
    Vts(PathBuf, PathBuf),
}

/// The last component of `dir` (`pairs` where it has none).
fn folder_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "pairs".to_string())
}

/// The text of a folder's list of pairs (at most a config file's size); `hint` ends the
/// error message.
fn read_list(path: &Path, hint: &str) -> anyhow::Result<String> {
    stablescore_mesh::io::untrusted::read_text_file(
        path,
        stablescore_mesh::io::untrusted::MAX_CONFIG_FILE_BYTES,
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}{hint}", path.display()))
}

/// The pairs of a gen-pairs folder.
fn gen_pairs_folder(dir: &Path) -> anyhow::Result<Vec<BenchPair>> {
    let index_path = dir.join("pairs.json");
    let text = read_list(&index_path, " (run gen-pairs first)")?;
    let index: PairsIndex = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a gen-pairs index", index_path.display()))?;
    let mut out = Vec::new();
    let hard = if index.config.pose_limits.p_hard > 0.0 {
        "+hard"
    } else {
        ""
    };
    for rec in &index.pairs {
        let pdir = stablescore_mesh::io::output_path(dir, Path::new(&rec.name))
            .map_err(|e| anyhow::anyhow!("{}: pair {:?}: {e}", index_path.display(), rec.name))?;
        out.push(BenchPair {
            name: rec.name.clone(),
            folder: folder_name(dir),
            tier: format!(
                "{}{hard}{}",
                serde_json::to_value(rec.tier)?.as_str().unwrap_or("?"),
                if rec.remeshed { "+remesh" } else { "" }
            ),
            source: pdir.join("source.obj"),
            target: pdir.join("target.obj"),
            truth: TruthFile::Gt(pdir.join("gt.txt")),
        });
    }
    Ok(out)
}

/// The pairs of a SCAPE-style real-scan folder (`pairs.txt` of mesh names).
fn scape_folder(dir: &Path) -> anyhow::Result<Vec<BenchPair>> {
    vts_folder(dir, &dir.join("pairs.txt"), "shapes", "scape")
}

/// The pairs of `list` (`A B` lines of mesh names) in a `.vts` set: meshes
/// `dir/mesh_sub/NAME.off`, ground truth `dir/corres/BASENAME.vts`.
fn vts_folder(
    dir: &Path,
    list: &Path,
    mesh_sub: &str,
    tier: &str,
) -> anyhow::Result<Vec<BenchPair>> {
    let text = read_list(list, "")?;
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let names: Vec<&str> = line.split_whitespace().collect();
        let [a, b] = names[..] else {
            anyhow::bail!(
                "{} line {}: expected `A B`, got {line:?}",
                list.display(),
                ln + 1
            );
        };
        let file = |sub: &str, name: &str, ext: &str| {
            let base = if sub.is_empty() {
                dir.to_path_buf()
            } else {
                dir.join(sub)
            };
            stablescore_mesh::io::output_path(&base, Path::new(&format!("{name}.{ext}")))
                .map_err(|e| anyhow::anyhow!("{} line {}: {name:?}: {e}", list.display(), ln + 1))
        };
        let base = |name: &str| name.rsplit('/').next().unwrap_or(name).to_string();
        out.push(BenchPair {
            name: format!("{}-{}", base(a), base(b)),
            tier: tier.to_string(),
            folder: folder_name(dir),
            source: file(mesh_sub, a, "off")?,
            target: file(mesh_sub, b, "off")?,
            truth: TruthFile::Vts(
                file("corres", &base(a), "vts")?,
                file("corres", &base(b), "vts")?,
            ),
        });
    }
    Ok(out)
}

impl BenchPair {
    fn load(&self) -> anyhow::Result<(Mesh, Mesh, Truth)> {
        let source = stablescore_mesh::io::load(&self.source)?;
        let target = stablescore_mesh::io::load(&self.target)?;
        let truth = match &self.truth {
            TruthFile::Gt(p) => Truth::Dense(read_pair_ground_truth(p, &source, &target)?),
            TruthFile::Vts(a, b) => {
                let (va, vb) = (read_vts(a, source.v.len())?, read_vts(b, target.v.len())?);
                anyhow::ensure!(
                    va.len() == vb.len(),
                    "{} and {} have {} and {} lines",
                    a.display(),
                    b.display(),
                    va.len(),
                    vb.len()
                );
                Truth::Sparse(va.into_iter().zip(vb).collect())
            }
        };
        Ok((source, target, truth))
    }
}

/// `n` ground-truth landmarks: the source's geodesic farthest points (after the start
/// vertex), each taken to the nearest source vertex that has a truth (itself with a dense
/// truth, the nearest `.vts` point with a sparse one), and their true target vertices.
/// With `wrong`, the first landmark well off the source's left-right mid-plane (x of its
/// centroid) gets the truth of its mirror point instead; its name is returned with the
/// landmarks.
fn truth_landmarks(
    source: &Mesh,
    target: &Mesh,
    truth: &Truth,
    n: usize,
    wrong: bool,
) -> anyhow::Result<(Landmarks, Option<String>)> {
    let known: Vec<(u32, u32)> = match truth {
        Truth::Dense(gt) => gt.iter().enumerate().map(|(i, &t)| (i as u32, t)).collect(),
        Truth::Sparse(p) => p.clone(),
    };
    let known_at: Vec<glam::DVec3> = known.iter().map(|(s, _)| source.v[*s as usize]).collect();
    let knn = stablescore_mesh::knn::PointKnn::new(&known_at)?;
    let truth_near = |p: glam::DVec3| known[knn.nearest(p).0];
    let graph = stablescore_mesh::geodesic::EdgeGraph::new(&source.v, &source.f)?;
    let mut pairs: Vec<(u32, u32)> = Vec::new();
    for s in graph.farthest_point_sampling(n + 1, 0).into_iter().skip(1) {
        let pair = truth_near(source.v[s]);
        if !pairs.iter().any(|p| p.0 == pair.0) {
            pairs.push(pair);
        }
    }
    let mut wrong_name = None;
    if wrong {
        let cx = source.v.iter().map(|p| p.x).sum::<f64>() / source.v.len().max(1) as f64;
        let far = 0.2 * source.area().sqrt();
        for (k, pair) in pairs.iter_mut().enumerate() {
            let p = source.v[pair.0 as usize];
            let mirror = truth_near(glam::DVec3::new(2.0 * cx - p.x, p.y, p.z));
            if source.v[mirror.0 as usize].distance(p) > far {
                pair.1 = mirror.1;
                wrong_name = Some((k + 1).to_string());
                break;
            }
        }
    }
    let text: String = pairs.iter().map(|(s, t)| format!("{s} {t}\n")).collect();
    let l = Landmarks::parse_pairs(&text, "ground-truth landmarks", false, source, target)?;
    Ok((l, wrong_name))
}

/// The rigid fit of the truth: the rotation that best carries the source's true points onto
/// their target points (Kabsch: the closest rotation to `sum (t_i - t) (s_i - s)^T`), and
/// the centroid `t` of the target's.
fn true_turn(source: &Mesh, target: &Mesh, truth: &Truth) -> (DMat3, DVec3) {
    let pairs: Vec<(DVec3, DVec3)> = match truth {
        Truth::Dense(gt) => gt
            .iter()
            .enumerate()
            .map(|(i, &t)| (source.v[i], target.v[t as usize]))
            .collect(),
        Truth::Sparse(p) => p
            .iter()
            .map(|&(s, t)| (source.v[s as usize], target.v[t as usize]))
            .collect(),
    };
    let n = pairs.len().max(1) as f64;
    let cs = pairs.iter().map(|p| p.0).sum::<DVec3>() / n;
    let ct = pairs.iter().map(|p| p.1).sum::<DVec3>() / n;
    let h = pairs.iter().fold(DMat3::ZERO, |h, (s, t)| {
        let (a, b) = (*s - cs, *t - ct);
        h + DMat3::from_cols(b * a.x, b * a.y, b * a.z)
    });
    (stablescore_mesh::linalg::closest_rotation(h), ct)
}

/// The target turned about the centroid of its true points by the inverse of
/// [`true_turn`], so that it faces like the source. Geodesic distances, and so the score,
/// are unchanged.
fn target_facing_source(source: &Mesh, target: &Mesh, truth: &Truth) -> Mesh {
    let (q, ct) = true_turn(source, target, truth);
    Mesh {
        v: target
            .v
            .iter()
            .map(|p| ct + q.transpose() * (*p - ct))
            .collect(),
        ..target.clone()
    }
}

/// A chosen turn this far from the true one counts as a wrong turn in the table.
const WRONG_TURN_DEG: f64 = 60.0;

/// Degrees between the turn the job chose and the true one ([`true_turn`]). The job turned
/// both meshes by its frame's `U` (up onto +Y) and then the target by `R^T`, so that it faces
/// like the source: in the input frames the source is taken onto the target by `U^T R U`
/// (the identity without an orientation stage).
fn orientation_error_deg(out: &PipelineOutput, q: DMat3) -> anyhow::Result<f64> {
    let up = UpAxis::parse(&out.frame.up)?;
    let r = out
        .orientation
        .as_ref()
        .map_or(DMat3::IDENTITY, |o| o.matrix());
    Ok(angle_deg(chosen_turn(up, r).transpose() * q))
}

/// The input-frame turn `U^T R U` of a working-frame orientation `r` ([`orientation_error_deg`]).
fn chosen_turn(up: UpAxis, r: DMat3) -> DMat3 {
    let u = up.to_y_up();
    u.transpose() * r * u
}

/// The error of a forward map against the truth.
fn score(target: &Mesh, forward: &[SurfacePoint], truth: &Truth) -> anyhow::Result<EvalSummary> {
    Ok(match truth {
        Truth::Dense(gt) => summarize(&geodesic_errors(&target.v, &target.f, forward, gt)?),
        Truth::Sparse(pairs) => {
            let pred: Vec<SurfacePoint> = pairs.iter().map(|(s, _)| forward[*s as usize]).collect();
            let gt: Vec<u32> = pairs.iter().map(|(_, t)| *t).collect();
            summarize(&geodesic_errors(&target.v, &target.f, &pred, &gt)?)
        }
    })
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
    let plan = args.plan.plan()?;
    if args.plan.print_if_asked(&plan)? {
        return Ok(());
    }
    let infer = args.model.device()?;
    let model = if args
        .variants
        .iter()
        .any(|v| variant_plan(&plan, *v).needs_model())
    {
        Some(args.model.load(&infer)?)
    } else {
        None
    };
    let stop = common::stop_flag();
    let mut rows: Vec<Row> = Vec::new();
    let mut pairs = Vec::new();
    let limit = args.max_pairs.unwrap_or(usize::MAX);
    let folders = args
        .pairs
        .iter()
        .map(|d| gen_pairs_folder(d))
        .chain(args.scape.iter().map(|d| scape_folder(d)))
        .chain(
            args.vts_set
                .iter()
                .zip(&args.vts_pairs)
                .map(|(d, list)| vts_folder(d, list, "", &folder_name(d))),
        );
    for folder in folders {
        pairs.extend(folder?.into_iter().skip(args.skip_pairs).take(limit));
    }
    let total = pairs.len() * args.variants.len();
    let bar = indicatif::ProgressBar::new(total as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} runs [{elapsed_precise} < {eta}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    'outer: for pair in &pairs {
        let (source, loaded_target, truth) = pair.load()?;
        let tier = pair.tier.clone();
        let oracle_of = |target: &Mesh| -> anyhow::Result<_> {
            Ok(Some(std::sync::Arc::new(
                match &truth {
                    Truth::Dense(gt) => OracleMap::from_vertex_map(&source, target, gt),
                    Truth::Sparse(pairs) => OracleMap::from_vertex_pairs(&source, target, pairs),
                }
                .with_context(|| pair.name.clone())?,
            )))
        };
        let loaded_oracle = oracle_of(&loaded_target)?;
        let counts: Vec<Option<usize>> = if args.landmarks.is_empty() {
            vec![None]
        } else {
            args.landmarks.iter().map(|&n| Some(n)).collect()
        };
        for (&variant, count) in args
            .variants
            .iter()
            .flat_map(|v| counts.iter().map(move |c| (v, *c)))
        {
            let vplan = variant_plan(&plan, variant);
            let (target, oracle_map) = match variant {
                Variant::FlowOrientOracle => {
                    let t = target_facing_source(&source, &loaded_target, &truth);
                    let o = oracle_of(&t)?;
                    (t, o)
                }
                _ => (loaded_target.clone(), loaded_oracle.clone()),
            };
            let landmarks = match count {
                Some(n) if n > 0 => Some(truth_landmarks(
                    &source,
                    &target,
                    &truth,
                    n,
                    args.wrong_landmark,
                )?),
                _ => None,
            };
            if vplan.guidance == Guidance::Landmarks && landmarks.is_none() {
                eprintln!(
                    "{}: {} skipped: the landmarks guidance needs --landmarks N > 0",
                    pair.name,
                    variant_name(variant)
                );
                continue;
            }
            let wrong_name = landmarks.as_ref().and_then(|(_, w)| w.clone());
            let oracle = match variant {
                Variant::FlowOracle => oracle_map.clone(),
                _ => None,
            };
            let run = RunContext {
                control: RunControl {
                    stop: Some(stop.clone()),
                    progress: false,
                    iterations: None,
                },
                prepared: None,
                landmarks: landmarks.map(|(l, _)| std::sync::Arc::new(l)),
                diagnostics: Diagnostics {
                    oracle,
                    match_truth: oracle_map.clone(),
                },
            };
            let runner = PairRunner {
                plan: &vplan,
                model: model.as_ref(),
                device: &infer,
            };
            let names = (
                pair.source.display().to_string(),
                pair.target.display().to_string(),
            );
            let out_dir = match &args.out {
                Some(o) => Some(
                    stablescore_mesh::io::output_path(
                        o,
                        &Path::new(&variant_name(variant))
                            .join(&pair.folder)
                            .join(&pair.name),
                    )
                    .map_err(|e| anyhow::anyhow!("{}: {e}", pair.name))?,
                ),
                None => None,
            };
            let done = runner.run(
                PairInput {
                    source: &source,
                    target: &target,
                    names: (&names.0, &names.1),
                    out: out_dir.as_deref(),
                    gt: None,
                    extra: serde_json::Value::Null,
                },
                &run,
            )?;
            let (out, maps, seconds) = (&done.out, &done.maps, done.seconds);
            let s = score(&target, &maps.forward, &truth)?;
            let opposed = opposed_face_fraction(
                &maps.registered.v,
                &maps.registered.f,
                &target.v,
                &target.f,
            )?;
            let name = match count {
                Some(n) => format!("{}+lm{n}", variant_name(variant)),
                None => variant_name(variant),
            };
            let mut matches: BTreeMap<String, f64> = out
                .timings
                .iter()
                .filter(|(k, _)| {
                    [
                        "match_",
                        "geo_",
                        "check_",
                        "retry_",
                        "patch_fit_",
                        "prior_",
                        "landmarks_",
                    ]
                    .iter()
                    .any(|p| k.contains(p))
                })
                .map(|(k, v)| (k.clone(), *v))
                .collect();
            let (q, _) = true_turn(&source, &target, &truth);
            let turn_error = orientation_error_deg(out, q)?;
            matches.insert("orientation_error_deg".to_string(), turn_error);
            // The same registration before the patch fit (one run gives both figures).
            let before = match &out.before_patch_fit {
                Some(v) => {
                    let pred = project_onto(&target.v, &target.f, v, "target")?;
                    let b = score(&target, &pred, &truth)?;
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
            let mut landmark_note = String::new();
            if let Some(r) = &out.landmarks {
                let res: Vec<f64> = r.residuals.iter().map(|x| x.distance_x100).collect();
                let mean = res.iter().sum::<f64>() / res.len().max(1) as f64;
                let worst = res.iter().copied().fold(0.0, f64::max);
                let reported: Vec<&str> = r.check.wrong.iter().map(|w| w.name.as_str()).collect();
                matches.insert("landmarks_residual_mean".to_string(), mean);
                matches.insert("landmarks_residual_max".to_string(), worst);
                matches.insert("landmarks_check_s".to_string(), r.check_s);
                matches.insert("landmarks_reported".to_string(), reported.len() as f64);
                landmark_note = format!(
                    ", landmark residual mean {mean:.2} max {worst:.2}, reported wrong: [{}]",
                    reported.join(", ")
                );
                if let Some(w) = &wrong_name {
                    let hit = reported.contains(&w.as_str());
                    matches.insert(
                        "landmarks_wrong_found".to_string(),
                        f64::from(u8::from(hit)),
                    );
                    landmark_note.push_str(&format!(" (the swapped one: {w:?})"));
                }
            }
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
                     turn {turn_error:.0} deg off the truth's, wrong matches {} (unfiltered {}){landmark_note}",
                pair.name,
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
                pair: pair.name.clone(),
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
        "| variant | tier | pairs | mean geodesic error x100 | worst pair | PCK@5 | opposed faces | turns > {WRONG_TURN_DEG} deg off | s / pair |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|");
    let mut table = Vec::new();
    for ((variant, tier), rs) in &groups {
        let k = rs.len() as f64;
        let mean = rs.iter().map(|r| r.mean).sum::<f64>() / k;
        let pck5 = rs.iter().map(|r| r.pck5).sum::<f64>() / k;
        let secs = rs.iter().map(|r| r.seconds).sum::<f64>() / k;
        let opposed = rs.iter().map(|r| r.opposed).sum::<f64>() / k;
        let worst = rs.iter().map(|r| r.mean).fold(0.0, f64::max);
        let wrong_turns = rs
            .iter()
            .filter(|r| {
                r.matches
                    .get("orientation_error_deg")
                    .is_some_and(|&e| e > WRONG_TURN_DEG)
            })
            .count();
        println!(
            "| {variant} | {tier} | {} | {mean:.2} | {worst:.2} | {:.1}% | {:.2}% | {wrong_turns} | {secs:.1} |",
            rs.len(),
            100.0 * pck5,
            100.0 * opposed
        );
        table.push(
            serde_json::json!({"variant": variant, "tier": tier, "pairs": rs.len(),
            "mean": mean, "worst": worst, "pck5": pck5, "opposed_faces": opposed,
            "wrong_turns": wrong_turns, "seconds": secs}),
        );
    }
    if let Some(p) = &args.json {
        let j = serde_json::json!({ "table": table, "rows": rows });
        stablescore_mesh::io::atomic_write(p, serde_json::to_string_pretty(&j)?.as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_true_rigid_fit_turns_the_target_back_to_face_the_source() {
        // A stretched sphere turned by 130 degrees about a tilted axis and moved: with the
        // dense identity truth, or a sparse subset of it, the turned-back target is the
        // source, moved.
        let (v, f) = stablescore_mesh::ops::primitives::icosphere(2);
        let source = Mesh::new(
            v.iter().map(|p| *p * DVec3::new(0.4, 1.0, 0.2)).collect(),
            f,
        );
        let r = DMat3::from_axis_angle(DVec3::new(0.3, 1.0, -0.2).normalize(), 130f64.to_radians());
        let shift = DVec3::new(2.0, -1.0, 0.5);
        let target = Mesh {
            v: source.v.iter().map(|p| r * *p + shift).collect(),
            ..source.clone()
        };
        let n = source.v.len() as u32;
        let c = source.v.iter().sum::<DVec3>() / source.v.len() as f64;
        for truth in [
            Truth::Dense((0..n).collect()),
            Truth::Sparse((0..n).step_by(7).map(|i| (i, i)).collect()),
        ] {
            let back = target_facing_source(&source, &target, &truth);
            let ct = back.v.iter().sum::<DVec3>() / back.v.len() as f64;
            let worst = back
                .v
                .iter()
                .zip(&source.v)
                .map(|(b, s)| ((*b - ct) - (*s - c)).length())
                .fold(0.0, f64::max);
            assert!(worst < 1e-9, "largest offset {worst}");
            // The working-frame turn of the true one (both meshes framed by `u`) is read
            // back as the true turn in the input frame; no turn is 130 degrees off it.
            let (q, _) = true_turn(&source, &target, &truth);
            assert!(angle_deg(q.transpose() * r) < 1e-6);
            for up in [UpAxis::PosX, UpAxis::NegY, UpAxis::PosZ] {
                let u = up.to_y_up();
                let working = u * r * u.transpose();
                assert!(angle_deg(chosen_turn(up, working).transpose() * q) < 1e-6);
                assert!(angle_deg(chosen_turn(up, DMat3::IDENTITY).transpose() * q) > 129.0);
            }
        }
    }
}
