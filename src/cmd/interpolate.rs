//! `stablescore interpolate --a DIRA/registered.obj --b DIRB/registered.obj --out DIR`:
//! shape interpolation between two registrations of one source (paper Fig. 6).

use std::path::PathBuf;

use stablescore_apply::jobs::{Blend, InterpolateJob};
use stablescore_apply::preview::Shading;

use super::common::InputArgs;
use super::transfer::PreviewArgs;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ShadingArg {
    /// Lambert-shaded texture / vertex colours.
    Rgb,
    /// Camera-space normals.
    Normal,
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("amount").args(["t", "frames"])))]
pub struct Args {
    /// First registration (the source registered onto target A), t = 0.
    #[arg(long)]
    pub a: PathBuf,
    /// Second registration of the same source (onto target B), t = 1.
    #[arg(long)]
    pub b: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// One blend (1 - t) A + t B with t in 0..1; writes OUT/blend_t<t>.obj.
    #[arg(long)]
    pub t: Option<f64>,
    /// N evenly spaced frames from A to B inclusive; writes OUT/frame_000.obj ...
    /// (default when --t is not given: 8).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Shading of OUT/interpolation_preview.png (frames side by side).
    #[arg(long, value_enum, default_value_t = ShadingArg::Normal)]
    pub shading: ShadingArg,
    #[command(flatten)]
    pub preview: PreviewArgs,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let blend = match (args.t, args.frames) {
        (Some(t), _) => Blend::At(t),
        (None, Some(n)) => Blend::Frames(n),
        (None, None) => Blend::Frames(8),
    };
    let shading = match args.shading {
        ShadingArg::Rgb => Shading::Rgb,
        ShadingArg::Normal => Shading::Normal,
    };
    let out = InterpolateJob {
        inputs: args.inputs.options(),
        a: args.a,
        b: args.b,
        out: args.out,
        blend,
        preview: args.preview.config(shading)?,
    }
    .run()?;
    let times: Vec<String> = out.times.iter().map(|t| format!("{t:.3}")).collect();
    println!("t = {}", times.join(", "));
    super::transfer::print_files(&out.files);
    Ok(())
}
