//! `stablescore gen-pairs --out DIR --n N --seed S [--tier iso|noniso] [--remesh] [--preview]
//! [--character]`: source/target pairs with ground truth from the parametric MakeHuman template;
//! with `--character` each source also comes as a textured, skinned GLB character.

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
    let paths = ensure_assets().context("gen-pairs needs the MakeHuman assets")?;
    let model = TemplateModel::load_from(&paths).context("cannot load the template")?;
    let cfg = PairConfig {
        seed: args.seed,
        tier: args.tier,
        remesh: args.remesh,
        ..Default::default()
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
    println!(
        "wrote {} pairs to {} (tier {:?}{}{}); faces flipped by skinning: {:.1} per mesh, degenerate: {}",
        index.pairs.len(),
        args.out.display(),
        args.tier,
        if args.remesh {
            ", remeshed targets"
        } else {
            ""
        },
        if args.character {
            ", textured + skinned source_character.glb"
        } else {
            ""
        },
        flipped as f64 / (2 * index.pairs.len()) as f64,
        degenerate
    );
    Ok(())
}
