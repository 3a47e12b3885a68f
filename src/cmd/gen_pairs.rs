//! `stablescore gen-pairs --out DIR --n N --seed S [--tier iso|noniso] [--poses standard|hard]
//! [--remesh] [--preview] [--character] [--subdivide K] [--faces N]`: source/target pairs with ground truth from the
//! parametric MakeHuman template; with `--character` each source also comes as a textured,
//! skinned GLB character; `--subdivide` / `--faces` give pairs at other resolutions (e.g.
//! `--faces 10000` for 10k-face bodies like human scans, `--subdivide 2` for ~428k faces).

use std::path::PathBuf;

use anyhow::Context;
use stablescore_data_gen::pairs::{Pair, PairConfig, PairTier, write_pairs};
use stablescore_data_gen::{CharacterConfig, TemplateModel, ensure_assets, template_character};

#[derive(clap::Args)]
pub struct Args {
    /// Output directory (created if missing): DIR/pair_XXX/{source.obj,target.obj,gt.txt}, DIR/pairs.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of pairs.
    #[arg(long, default_value_t = 10)]
    pub n: usize,
    /// Random seed (pair i depends only on the seed and i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// iso: same body, two poses; noniso: two different bodies and poses.
    #[arg(long, default_value = "iso")]
    pub tier: PairTier,
    /// standard: the sampler's usual joint ranges; hard: arms overhead or behind the back,
    /// hands on head, hips or chest, crossed arms, deep forward/back/side bends, sitting,
    /// kneeling, lunges, crossed legs, a raised knee, and each target pose the farthest from
    /// its source pose of 4 draws. Works with every tier and resolution.
    #[arg(long, value_enum, default_value_t = PoseSet::Standard)]
    pub poses: PoseSet,
    /// Re-triangulate the target (different topology, shuffled vertices; gt = nearest vertex).
    #[arg(long)]
    pub remesh: bool,
    /// Also write DIR/pair_XXX/preview.png (renders and a few hundred matches as lines).
    #[arg(long)]
    pub preview: bool,
    /// Also write DIR/pair_XXX/source_character.glb: the source (same vertices and pose as
    /// source.obj) with the template's UVs, a procedural body-region texture and the Mixamo
    /// skin bound to its pose, for `transfer texture` / `transfer rig`.
    #[arg(long)]
    pub character: bool,
    /// Texture size in texels of the --character GLBs.
    #[arg(long, default_value_t = 1024)]
    pub texture_size: u32,
    /// K rounds of midpoint (1-to-4) subdivision of both posed meshes (no smoothing: vertices
    /// stay on the surface; 26756 x 4^K template faces, e.g. 428k with K = 2). A new source
    /// vertex on edge (a, b) has the true point midway between those of a and b, and gt is the
    /// nearest target vertex near gt(a) and gt(b): without --remesh it stays exact (the
    /// identity). Max 4.
    #[arg(long, default_value_t = 0)]
    pub subdivide: u32,
    /// Decimate source and target, each on its own (QEM, after any --subdivide), to at most N
    /// faces (N >= 100, below the template's 26756 x 4^K faces; a mesh already at most N faces,
    /// e.g. a remeshed target, is left as is). The decimated source keeps a subset of its
    /// vertices; gt maps each to the Euclidean-nearest decimated-target vertex to its true
    /// target point (among those around its previous gt vertex, like --remesh: no jumps across
    /// touching limbs), so gt_mean_offset in pairs.json is no longer 0. E.g. `--n 4 --seed 100
    /// --tier noniso --faces 10000` for 10k-face (5k-vertex) bodies like human scans.
    #[arg(long)]
    pub faces: Option<usize>,
}

/// Which poses `gen-pairs` draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PoseSet {
    Standard,
    Hard,
}

/// The textured, skinned source character of `pair` (Mixamo rig, bound in the source pose);
/// an error if it does not reproduce the pair's source vertices.
pub fn source_character(
    model: &TemplateModel,
    pair: &Pair,
    texture_size: u32,
) -> anyhow::Result<stablescore_mesh::Mesh> {
    let cfg = CharacterConfig {
        pose: Some(pair.record.source_pose.clone()),
        texture_size,
        ..CharacterConfig::default()
    };
    let c = template_character(model, &pair.record.source_shape, &model.mixamo, &cfg)?;
    anyhow::ensure!(
        c.v == pair.source.v && c.f == pair.source.f,
        "{}: the character does not reproduce the source mesh",
        pair.record.name
    );
    Ok(c)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.n > 0, "--n must be at least 1");
    anyhow::ensure!(args.n <= 1_000_000, "--n must be at most 1000000");
    anyhow::ensure!(
        (16..=8192).contains(&args.texture_size),
        "--texture-size must be between 16 and 8192, got {}",
        args.texture_size
    );
    anyhow::ensure!(
        args.subdivide <= 4,
        "--subdivide must be at most 4 (26756 x 4^K faces), got {}",
        args.subdivide
    );
    anyhow::ensure!(
        !args.character || (args.subdivide == 0 && args.faces.is_none()),
        "--character is not combined with --subdivide or --faces (the GLB carries the \
         template's UVs and skin on the template vertices)"
    );
    let paths = ensure_assets().context("gen-pairs needs the MakeHuman assets")?;
    let model = TemplateModel::load_from(&paths).context("cannot load the template")?;
    let template_faces = model.faces.len() << (2 * args.subdivide);
    if let Some(n) = args.faces {
        anyhow::ensure!(
            (100..template_faces).contains(&n),
            "--faces must be at least 100 and below the template's {template_faces} faces{}, got {n}",
            if args.subdivide > 0 {
                " after --subdivide"
            } else {
                " (use --subdivide for more)"
            }
        );
    }
    let cfg = PairConfig {
        seed: args.seed,
        tier: args.tier,
        remesh: args.remesh,
        subdivide: args.subdivide,
        faces: args.faces,
        ..Default::default()
    };
    let cfg = match args.poses {
        PoseSet::Standard => cfg,
        PoseSet::Hard => cfg.hard_poses(),
    };
    let n = args.n;
    let bar = indicatif::ProgressBar::new(n as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} pairs [{elapsed_precise} < {eta}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let preview = args.preview;
    let (character, texture_size) = (args.character, args.texture_size);
    let index = write_pairs(&model, &args.out, n, &cfg, |pair, dir| {
        if character {
            let c = source_character(&model, pair, texture_size)?;
            stablescore_mesh::io::save(&dir.join("source_character.glb"), &c)?;
        }
        if preview {
            let img = stablescore_data_gen::preview::pair_preview(
                pair,
                512,
                300,
                pair.record.index as u64,
            )?;
            let mut bytes = Vec::new();
            img.write_to(
                &mut std::io::Cursor::new(&mut bytes),
                image::ImageFormat::Png,
            )?;
            stablescore_mesh::io::atomic_write(&dir.join("preview.png"), &bytes)?;
        }
        bar.inc(1);
        Ok(())
    })
    .with_context(|| format!("writing pairs to {}", args.out.display()))?;
    bar.finish_and_clear();
    let flipped: usize = index
        .pairs
        .iter()
        .map(|p| p.source_quality.flipped_faces + p.target_quality.flipped_faces)
        .sum();
    let degenerate: usize = index
        .pairs
        .iter()
        .map(|p| p.source_quality.degenerate_faces + p.target_quality.degenerate_faces)
        .sum();
    let resolution = match (args.subdivide, args.faces) {
        (0, None) => String::new(),
        (k, None) => format!(", subdivided x{k}"),
        (0, Some(n)) => format!(", decimated to <= {n} faces"),
        (k, Some(n)) => format!(", subdivided x{k} and decimated to <= {n} faces"),
    };
    let mean = |f: &dyn Fn(&stablescore_data_gen::pairs::PairRecord) -> usize| {
        index.pairs.iter().map(f).sum::<usize>() as f64 / index.pairs.len() as f64
    };
    if !resolution.is_empty() {
        println!(
            "mean faces (vertices): source {:.0} ({:.0}), target {:.0} ({:.0}); mean gt offset {:.2} mm",
            mean(&|p| p.n_source_faces),
            mean(&|p| p.n_source_vertices),
            mean(&|p| p.n_target_faces),
            mean(&|p| p.n_target_vertices),
            1000.0
                * index
                    .pairs
                    .iter()
                    .map(|p| p.gt_mean_offset as f64)
                    .sum::<f64>()
                / index.pairs.len() as f64
        );
    }
    let crossing: f64 = index
        .pairs
        .iter()
        .map(|p| {
            p.source_quality.self_intersecting_faces as f64 / p.n_source_faces.max(1) as f64
                + p.target_quality.self_intersecting_faces as f64 / p.n_target_faces.max(1) as f64
        })
        .sum::<f64>()
        / (2 * index.pairs.len()) as f64;
    println!(
        "wrote {} pairs to {} (tier {:?}, {:?} poses{}{}{}); faces flipped by skinning: {:.1} per mesh, \
         crossing another face: {:.2}% per mesh, degenerate: {}",
        index.pairs.len(),
        args.out.display(),
        args.tier,
        args.poses,
        if args.remesh {
            ", remeshed targets"
        } else {
            ""
        },
        resolution,
        if args.character {
            ", textured + skinned source_character.glb"
        } else {
            ""
        },
        flipped as f64 / (2 * index.pairs.len()) as f64,
        100.0 * crossing,
        degenerate
    );
    Ok(())
}
