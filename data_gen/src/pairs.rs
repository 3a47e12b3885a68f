//! Source/target pairs with ground-truth correspondences, written as
//! `DIR/pair_XXX/{source.obj, target.obj, gt.txt}` plus `DIR/pairs.json`.
//!
//! - `iso`: one shape, two poses (near-isometric pair);
//! - `noniso`: two independent shapes (half of them drawn from the extreme archetypes) and poses;
//! - `remesh` (either tier): the target is re-triangulated ([`crate::remesh`]) and its vertices
//!   shuffled; otherwise the target shares the template topology and `gt` is the identity;
//! - `subdivide` / `faces`: after posing, both meshes are refined by midpoint subdivision and/or
//!   decimated, with the ground truth carried along ([`crate::resolution`]).
//!
//! - `--poses hard` ([`PairConfig::hard_poses`]): every pose is a hard one
//!   ([`Pose::sample_hard`]), and each target pose is the farthest from the source pose of
//!   [`HARD_TARGET_CANDIDATES`] draws ([`Pose::distance`]), so pairs lie far apart (arms down
//!   against arms up, standing against sitting).
//!
//! Every drawn pose is redrawn (up to 20 times, then the best is kept) while its skinning folds
//! more than `max_flipped_fraction` of the faces or makes more than `max_crossing_fraction` of
//! them cross another face ([`crate::quality::self_intersecting_faces`]); both counts go to
//! `pairs.json`.
//!
//! `gt.txt` has one line per source vertex: the 0-based index of the corresponding target
//! vertex. Every pair is seeded from `(seed, index)` alone, so output does not depend on the
//! thread count and pair `i` is the same whatever `n` is.

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::{Rng, RngExt};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use stablescore_mesh::Mesh;

use crate::model::{Instance, TemplateModel};
use crate::pose::{Pose, PoseLimits};
use crate::quality::QualityReport;
use crate::remesh::{RemeshConfig, remesh};
use crate::shape::{ShapeParams, ShapeTier};

/// Kind of pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PairTier {
    Iso,
    Noniso,
}

impl std::str::FromStr for PairTier {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "iso" => Ok(PairTier::Iso),
            "noniso" | "non-iso" => Ok(PairTier::Noniso),
            _ => Err(format!("unknown tier '{s}' (expected iso or noniso)")),
        }
    }
}

/// How pairs are generated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PairConfig {
    pub seed: u64,
    pub tier: PairTier,
    /// Re-triangulate the target.
    pub remesh: bool,
    pub remesh_config: RemeshConfig,
    pub pose_limits: PoseLimits,
    /// For `noniso`: probability that each shape is drawn from the extreme archetypes.
    pub p_extreme: f64,
    /// Poses folding more than this fraction of faces are redrawn (up to 20 times).
    pub max_flipped_fraction: f32,
    /// Poses making more than this fraction of faces cross another face are redrawn too (the
    /// rest pose has 0.2%, standard poses 0.4% on average and 1.5% at most).
    pub max_crossing_fraction: f32,
    /// Target poses drawn per pair; the one farthest from the source pose is kept (1: the
    /// first).
    pub target_pose_candidates: usize,
    /// Rounds of midpoint (1-to-4) subdivision of both posed meshes (0: none).
    pub subdivide: u32,
    /// Decimate both meshes (after any subdivision) to at most this many faces each.
    pub faces: Option<usize>,
}

impl Default for PairConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            tier: PairTier::Iso,
            remesh: false,
            remesh_config: RemeshConfig::default(),
            pose_limits: PoseLimits::default(),
            p_extreme: 0.5,
            max_flipped_fraction: 0.003,
            max_crossing_fraction: 0.015,
            subdivide: 0,
            faces: None,
            target_pose_candidates: 1,
        }
    }
}

/// Target poses drawn per hard pair (the farthest from the source pose is kept).
pub const HARD_TARGET_CANDIDATES: usize = 4;

impl PairConfig {
    /// The hard pose set: hard poses only ([`PoseLimits::hard`]), targets drawn far from the
    /// sources.
    pub fn hard_poses(self) -> Self {
        Self {
            pose_limits: PoseLimits::hard(),
            target_pose_candidates: HARD_TARGET_CANDIDATES,
            ..self
        }
    }
}

/// What `pairs.json` records about one pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairRecord {
    pub name: String,
    pub index: usize,
    pub tier: PairTier,
    pub remeshed: bool,
    pub source_shape: ShapeParams,
    pub source_pose: Pose,
    pub target_shape: ShapeParams,
    pub target_pose: Pose,
    pub n_source_vertices: usize,
    pub n_target_vertices: usize,
    #[serde(default)]
    pub n_source_faces: usize,
    #[serde(default)]
    pub n_target_faces: usize,
    pub source_quality: QualityReport,
    pub target_quality: QualityReport,
    /// [`Pose::distance`] between the source and target poses, radians.
    #[serde(default)]
    pub pose_distance: f32,
    /// Mean distance between a source vertex's true target point and its `gt` vertex (0 without
    /// remeshing or decimation), metres.
    pub gt_mean_offset: f32,
}

/// One generated pair in memory.
#[derive(Clone, Debug)]
pub struct Pair {
    pub source: Mesh,
    pub target: Mesh,
    /// Target vertex index per source vertex.
    pub gt: Vec<u32>,
    pub record: PairRecord,
    /// Template-topology instances (for previews).
    pub source_instance: Instance,
    pub target_instance: Instance,
}

/// `splitmix64` of `seed` and `index`: independent per-pair seeds.
pub fn pair_seed(seed: u64, index: u64) -> u64 {
    stablescore_mesh::sample::splitmix64_mix(
        seed ^ index
            .wrapping_mul(0x9E3779B97F4A7C15)
            .wrapping_add(0xD1B54A32D192ED03),
    )
}

/// Sample a pose whose skinning folds at most `max_flipped_fraction` of the faces and makes at
/// most `max_crossing_fraction` cross another (best of 20 otherwise, by folds plus crossings).
fn clean_instance<R: Rng + ?Sized>(
    model: &TemplateModel,
    shape: &ShapeParams,
    rng: &mut R,
    cfg: &PairConfig,
) -> (Pose, Instance, QualityReport) {
    let n = model.faces.len() as f32;
    let limit = (cfg.max_flipped_fraction * n) as usize;
    let crossing_limit = (cfg.max_crossing_fraction * n) as usize;
    let badness = |q: &QualityReport| q.flipped_faces + q.self_intersecting_faces;
    let mut best: Option<(Pose, Instance, QualityReport)> = None;
    for _ in 0..20 {
        let pose = Pose::sample(rng, &cfg.pose_limits);
        let inst = model.instance(shape, &pose);
        let q = model.quality(&inst);
        let ok = q.non_finite_vertices == 0
            && q.degenerate_faces == 0
            && q.flipped_faces <= limit
            && q.self_intersecting_faces <= crossing_limit;
        let better = best.as_ref().is_none_or(|b| badness(&q) < badness(&b.2));
        if ok {
            return (pose, inst, q);
        }
        if better {
            best = Some((pose, inst, q));
        }
    }
    best.expect("at least one pose was drawn")
}

fn draw_shape<R: Rng + ?Sized>(rng: &mut R, p_extreme: f64) -> ShapeParams {
    let tier = if rng.random_bool(p_extreme.clamp(0.0, 1.0)) {
        ShapeTier::Extreme
    } else {
        ShapeTier::Varied
    };
    ShapeParams::sample(rng, tier)
}

/// Generate pair `index` (deterministic in `(cfg.seed, index)`). Panics where
/// [`try_generate_pair`] fails (only possible with `subdivide` or `faces`).
pub fn generate_pair(model: &TemplateModel, cfg: &PairConfig, index: usize) -> Pair {
    try_generate_pair(model, cfg, index).expect("pair generation")
}

/// Quality of a resampled mesh; `flipped_faces` stays the skinning folds counted on the
/// template topology of the same instance.
fn resampled_quality(m: &Mesh, before: &QualityReport) -> QualityReport {
    let v: Vec<glam::Vec3> = m.v.iter().map(|p| p.as_vec3()).collect();
    let mut q = crate::quality::quality_report(&v, &m.f, None);
    q.flipped_faces = before.flipped_faces;
    q
}

/// Generate pair `index` (deterministic in `(cfg.seed, index)`).
pub fn try_generate_pair(
    model: &TemplateModel,
    cfg: &PairConfig,
    index: usize,
) -> anyhow::Result<Pair> {
    let mut rng = StdRng::seed_from_u64(pair_seed(cfg.seed, index as u64));
    let source_shape = match cfg.tier {
        PairTier::Iso => ShapeParams::sample(&mut rng, ShapeTier::Varied),
        PairTier::Noniso => draw_shape(&mut rng, cfg.p_extreme),
    };
    let target_shape = match cfg.tier {
        PairTier::Iso => source_shape.clone(),
        PairTier::Noniso => draw_shape(&mut rng, cfg.p_extreme),
    };
    let (source_pose, source_instance, mut source_quality) =
        clean_instance(model, &source_shape, &mut rng, cfg);
    let (target_pose, target_instance, mut target_quality) = (0..cfg.target_pose_candidates.max(1))
        .map(|_| clean_instance(model, &target_shape, &mut rng, cfg))
        .reduce(|a, b| {
            if b.0.distance(&source_pose) > a.0.distance(&source_pose) {
                b
            } else {
                a
            }
        })
        .expect("at least one target pose is drawn");
    let pose_distance = source_pose.distance(&target_pose);
    let mut source = model.to_mesh(&source_instance.posed);
    let (mut target, mut gt, mut gt_mean_offset) = if cfg.remesh {
        let rest = model.body_of(&model.base_rest);
        let r = remesh(&rest, &model.faces, &cfg.remesh_config, &mut rng);
        let pos = r.positions(&target_instance.posed);
        let gt = r.ground_truth(&target_instance.posed, &pos);
        let offset = gt
            .iter()
            .enumerate()
            .map(|(i, &g)| target_instance.posed[i].distance(pos[g as usize]) as f64)
            .sum::<f64>()
            / gt.len().max(1) as f64;
        // Remeshed triangles are checked for NaN/degenerate/slivers; skinning folds are
        // counted on the template topology of the same instance.
        let skin_flipped = target_quality.flipped_faces;
        target_quality = crate::quality::quality_report(&pos, &r.faces, None);
        target_quality.flipped_faces = skin_flipped;
        let mesh = Mesh::new(pos.iter().map(|p| p.as_dvec3()).collect(), r.faces);
        (mesh, gt, offset as f32)
    } else {
        let gt: Vec<u32> = (0..model.n_vertices() as u32).collect();
        (model.to_mesh(&target_instance.posed), gt, 0.0)
    };
    if cfg.subdivide > 0 || cfg.faces.is_some() {
        let truth = target_instance.posed.iter().map(|p| p.as_dvec3()).collect();
        let p = crate::resolution::resample(
            crate::resolution::TruthPair {
                source,
                target,
                gt,
                truth,
            },
            cfg.subdivide,
            cfg.faces,
        )?;
        gt_mean_offset = p.mean_offset() as f32;
        source_quality = resampled_quality(&p.source, &source_quality);
        target_quality = resampled_quality(&p.target, &target_quality);
        (source, target, gt) = (p.source, p.target, p.gt);
    }
    let record = PairRecord {
        name: pair_name(index),
        index,
        tier: cfg.tier,
        remeshed: cfg.remesh,
        source_shape,
        source_pose,
        target_shape,
        target_pose,
        n_source_vertices: source.v.len(),
        n_target_vertices: target.v.len(),
        n_source_faces: source.f.len(),
        n_target_faces: target.f.len(),
        source_quality,
        target_quality,
        pose_distance,
        gt_mean_offset,
    };
    Ok(Pair {
        source,
        target,
        gt,
        record,
        source_instance,
        target_instance,
    })
}

/// `pair_000`, `pair_001`, ...
pub fn pair_name(index: usize) -> String {
    format!("pair_{index:03}")
}

/// `gt.txt` contents: one target index per line.
pub fn gt_to_string(gt: &[u32]) -> String {
    let mut s = String::with_capacity(gt.len() * 6);
    for g in gt {
        s.push_str(&g.to_string());
        s.push('\n');
    }
    s
}

/// Parse `gt.txt` (errors name the line).
pub fn parse_gt(text: &str, n_target: usize) -> Result<Vec<u32>, String> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let g: u32 = l
                .trim()
                .parse()
                .map_err(|_| format!("line {}: not a vertex index: '{l}'", i + 1))?;
            if g as usize >= n_target {
                return Err(format!(
                    "line {}: index {g} >= {n_target} target vertices",
                    i + 1
                ));
            }
            Ok(g)
        })
        .collect()
}

/// The `pairs.json` index.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PairsIndex {
    pub version: u32,
    pub generator: String,
    pub config: PairConfig,
    pub pairs: Vec<PairRecord>,
}

/// Write one pair's files into `dir/<name>/` (atomic writes).
pub fn write_pair(dir: &Path, pair: &Pair) -> anyhow::Result<PathBuf> {
    let pdir = dir.join(&pair.record.name);
    std::fs::create_dir_all(&pdir).map_err(|e| anyhow::anyhow!("{}: {e}", pdir.display()))?;
    stablescore_mesh::io::save(&pdir.join("source.obj"), &pair.source)?;
    stablescore_mesh::io::save(&pdir.join("target.obj"), &pair.target)?;
    stablescore_mesh::io::atomic_write(&pdir.join("gt.txt"), gt_to_string(&pair.gt).as_bytes())?;
    Ok(pdir)
}

/// Generate and write `n` pairs in parallel; `on_pair` runs after each pair is written (for
/// previews and progress). Returns the index that was also written to `dir/pairs.json`.
pub fn write_pairs<F>(
    model: &TemplateModel,
    dir: &Path,
    n: usize,
    cfg: &PairConfig,
    on_pair: F,
) -> anyhow::Result<PairsIndex>
where
    F: Fn(&Pair, &Path) -> anyhow::Result<()> + Sync,
{
    std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let records: Vec<PairRecord> = (0..n)
        .into_par_iter()
        .map(|i| {
            let pair = try_generate_pair(model, cfg, i)
                .map_err(|e| anyhow::anyhow!("{}: {e}", pair_name(i)))?;
            let pdir = write_pair(dir, &pair)?;
            on_pair(&pair, &pdir)?;
            Ok(pair.record)
        })
        .collect::<anyhow::Result<_>>()?;
    let index = PairsIndex {
        version: 1,
        generator: format!(
            "stablescore-data-gen {} (anny {})",
            env!("CARGO_PKG_VERSION"),
            crate::assets::ANNY_VERSION
        ),
        config: cfg.clone(),
        pairs: records,
    };
    let json = serde_json::to_string_pretty(&index)?;
    stablescore_mesh::io::atomic_write(&dir.join("pairs.json"), json.as_bytes())?;
    Ok(index)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_differ_and_are_stable() {
        assert_eq!(pair_seed(1, 2), pair_seed(1, 2));
        assert_ne!(pair_seed(1, 2), pair_seed(1, 3));
        assert_ne!(pair_seed(1, 2), pair_seed(2, 2));
        assert_eq!(pair_name(7), "pair_007");
        assert_eq!(pair_name(1234), "pair_1234");
    }

    #[test]
    fn gt_text_roundtrip_and_errors() {
        let gt = vec![3, 0, 2];
        let s = gt_to_string(&gt);
        assert_eq!(s, "3\n0\n2\n");
        assert_eq!(parse_gt(&s, 4).unwrap(), gt);
        assert!(parse_gt(&s, 3).unwrap_err().contains("line 1"));
        assert!(parse_gt("1\nx\n", 4).unwrap_err().contains("line 2"));
    }

    #[test]
    fn tier_parses() {
        assert_eq!("iso".parse::<PairTier>().unwrap(), PairTier::Iso);
        assert_eq!("NonIso".parse::<PairTier>().unwrap(), PairTier::Noniso);
        assert!("x".parse::<PairTier>().is_err());
    }
}
