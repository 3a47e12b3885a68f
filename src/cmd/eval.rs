//! `stablescore eval`: geodesic error of a predicted correspondence (paper Sec. 4.2 metric).
//!
//! `--pred` is a `correspondence.txt` (per source vertex: target face and barycentrics),
//! `--gt` has one 0-based target vertex index per source vertex. Prints the mean and
//! median geodesic error on the target divided by sqrt(target area), x100, and the fraction
//! of vertices with error x100 below 5 and 10 (PCK@5, PCK@10).

use std::path::PathBuf;

use super::common::InputArgs;
use anyhow::bail;
use stablescore_register::correspond::{read_correspondence, read_ground_truth};
use stablescore_register::eval::{geodesic_errors, summarize};

#[derive(clap::Args)]
pub struct Args {
    /// Source mesh (only its vertex count is checked against the files).
    #[arg(long)]
    pub source: PathBuf,
    /// Target mesh (geodesics are measured on it).
    #[arg(long)]
    pub target: PathBuf,
    /// Predicted correspondence (`face b0 b1 b2` per source vertex).
    #[arg(long)]
    pub pred: PathBuf,
    /// Ground truth (one target vertex index per source vertex).
    #[arg(long)]
    pub gt: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let source = args.inputs.load(&args.source)?;
    let target = args.inputs.load(&args.target)?;
    let pred = read_correspondence(&args.pred, target.f.len())?;
    let gt = read_ground_truth(&args.gt, target.v.len())?;
    // Both files have one line per source vertex.
    for (file, lines) in [(&args.pred, pred.len()), (&args.gt, gt.len())] {
        if lines != source.v.len() {
            bail!(
                "{}: {} lines, but the source {} has {} vertices",
                file.display(),
                lines,
                args.source.display(),
                source.v.len()
            );
        }
    }
    let errors = geodesic_errors(&target.v, &target.f, &pred, &gt)?;
    let s = summarize(&errors);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!("vertices            {}", s.n);
        println!("mean geodesic x100  {:.3}", s.mean);
        println!("median x100         {:.3}", s.median);
        println!("max x100            {:.3}", s.max);
        println!("PCK@5  (err x100<5)  {:.4}", s.pck5);
        println!("PCK@10 (err x100<10) {:.4}", s.pck10);
    }
    Ok(())
}
