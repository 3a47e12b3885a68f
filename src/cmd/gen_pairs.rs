//! `stablescore gen-pairs --out DIR --n N --seed S [--tier iso|noniso] [--remesh] [--preview]`:
//! source/target pairs with ground truth from the parametric MakeHuman template.

use std::path::PathBuf;

use anyhow::Context;
use stablescore_data_gen::pairs::{PairConfig, PairTier, write_pairs};
use stablescore_data_gen::{TemplateModel, ensure_assets};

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
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.n > 0, "--n must be at least 1");
    anyhow::ensure!(args.n <= 1_000_000, "--n must be at most 1000000");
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
    let index = write_pairs(&model, &args.out, n, &cfg, |pair, dir| {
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
        "wrote {} pairs to {} (tier {:?}{}); faces flipped by skinning: {:.1} per mesh, degenerate: {}",
        index.pairs.len(),
        args.out.display(),
        args.tier,
        if args.remesh {
            ", remeshed targets"
        } else {
            ""
        },
        flipped as f64 / (2 * index.pairs.len()) as f64,
        degenerate
    );
    Ok(())
}
