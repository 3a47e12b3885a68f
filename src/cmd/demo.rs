//! `stablescore demo --out DIR`: the main job on an embedded default. Makes a source and a
//! clearly different target from the parametric template (other body shape and pose),
//! registers them with the default 2D model and semantic-flow guidance, writes the outputs
//! of `register` plus the pair itself, and scores the map against the known ground truth.
//! The source also comes as a textured, skinned character (`source_character.glb`); texture
//! transfer (to the target) and rig transfer run on it into `OUT/texture` and `OUT/rig`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use stablescore_data_gen::pairs::{PairConfig, PairTier, generate_pair, gt_to_string};
use stablescore_data_gen::{TemplateModel, ensure_assets};
use stablescore_pipeline::PairInput;

use super::plan_args::RunArgs;

#[derive(clap::Args)]
pub struct Args {
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the demo pair (0 is the documented default).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Re-triangulate the target (different topology from the source).
    #[arg(long)]
    pub remesh: bool,
    #[command(flatten)]
    pub run: RunArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let Some(plan) = args.run.plan_to_run()? else {
        return Ok(());
    };
    let paths = ensure_assets().context("the demo needs the MakeHuman template assets")?;
    let template = TemplateModel::load_from(&paths).context("cannot load the template")?;
    let pair_cfg = PairConfig {
        seed: args.seed,
        tier: PairTier::Noniso,
        remesh: args.remesh,
        p_extreme: 1.0,
        ..Default::default()
    };
    let pair = generate_pair(&template, &pair_cfg, 0);
    super::common::create_out_dir(&args.out)?;
    stablescore_mesh::io::save(&out_file(&args.out, "source.obj")?, &pair.source)?;
    stablescore_mesh::io::save(&out_file(&args.out, "target.obj")?, &pair.target)?;
    stablescore_mesh::io::atomic_write(
        &out_file(&args.out, "gt.txt")?,
        gt_to_string(&pair.gt).as_bytes(),
    )?;
    let character = super::gen_pairs::source_character(&template, &pair, 1024)?;
    stablescore_mesh::io::save(&out_file(&args.out, "source_character.glb")?, &character)?;
    eprintln!(
        "demo pair: source {} vertices / {} faces, target {} vertices / {} faces",
        pair.source.v.len(),
        pair.source.f.len(),
        pair.target.v.len(),
        pair.target.f.len()
    );

    let extra = args.run.model.describe_with(
        "demo",
        serde_json::json!({ "seed": args.seed, "remesh": args.remesh, "pair": pair.record }),
    );
    let done = args.run.run_pair(
        &plan,
        PairInput {
            source: &pair.source,
            target: &pair.target,
            names: ("source.obj", "target.obj"),
            out: Some(&args.out),
            gt: Some(&pair.gt),
            extra,
        },
        None,
    )?;
    super::register::print_orientation(&done.out);
    let summary = done
        .errors
        .ok_or_else(|| anyhow::anyhow!("the demo pair has a ground truth"))?;
    println!(
        "mean geodesic error x100: {:.2} (median {:.2}, PCK@5 {:.1}%, PCK@10 {:.1}%)",
        summary.mean,
        summary.median,
        100.0 * summary.pck5,
        100.0 * summary.pck10
    );
    applications(&args.out, args.remesh)?;
    println!(
        "wrote {} in {:.1} s (see preview.png and flow/)",
        args.out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Texture transfer (source character -> target's UVs, or vertex colours for a remeshed
/// target) into `out/texture` and rig transfer into `out/rig`, from the files written above.
fn applications(out: &Path, remesh: bool) -> anyhow::Result<()> {
    use stablescore_apply::jobs::{Direction, RigJob, TextureJob};
    use stablescore_apply::preview::PreviewConfig;
    let character = out_file(out, "source_character.glb")?;
    let target = out_file(out, "target.obj")?;
    let back = out_file(out, "target_to_source.txt")?;
    let tex = TextureJob {
        inputs: Default::default(),
        source: character.clone(),
        target: target.clone(),
        corr: back.clone(),
        direction: Direction::ToTarget,
        out: out_file(out, "texture")?,
        bake: Default::default(),
        vertex_colors: remesh,
        preview: Some(PreviewConfig::default()),
    }
    .run()
    .context("demo texture transfer")?;
    println!(
        "texture transfer: {} -> {} ({})",
        character.display(),
        out_file(out, "texture")?.display(),
        if tex.vertex_colors {
            "vertex colours on the remeshed target".to_string()
        } else {
            format!("{} texels baked into the target's UVs", tex.texels_covered)
        }
    );
    let rig = RigJob {
        inputs: Default::default(),
        source: character.clone(),
        registered: out_file(out, "registered.obj")?,
        target: Some(target),
        corr_back: Some(back),
        out: out_file(out, "rig")?,
        config: Default::default(),
        preview: Some(PreviewConfig::default()),
    }
    .run()
    .context("demo rig transfer")?;
    let moved = rig
        .joints
        .iter()
        .map(|j| glam::DVec3::from(j.refit).distance(glam::DVec3::from(j.rest)))
        .sum::<f64>()
        / rig.joints.len().max(1) as f64;
    println!(
        "rig transfer: {} joints refitted (mean move {:.3} m) -> {}",
        rig.joints.len(),
        moved,
        out_file(out, "rig")?.display()
    );
    Ok(())
}

/// `out/name` through the one output-path check.
fn out_file(out: &Path, name: &str) -> anyhow::Result<std::path::PathBuf> {
    stablescore_mesh::io::output_path(out, Path::new(name)).map_err(anyhow::Error::msg)
}
