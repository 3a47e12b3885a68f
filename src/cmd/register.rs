//! `stablescore register SOURCE TARGET --out DIR`: Stable-SCore registration of SOURCE onto
//! TARGET (paper Sec. 3.3): the shipped plan (or `--plan FILE`, edited by the flags) run on
//! the pair. Outputs are listed in `stablescore_pipeline::outputs`.

use std::path::PathBuf;
use std::time::Instant;

use stablescore_pipeline::{PairInput, PipelineOutput};

use super::common::InputArgs;
use super::plan_args::RunArgs;

#[derive(clap::Args)]
pub struct Args {
    /// Source mesh (its topology and UVs are kept).
    #[arg(required_unless_present = "print_plan")]
    pub source: Option<PathBuf>,
    /// Target mesh.
    #[arg(required_unless_present = "print_plan")]
    pub target: Option<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long, required_unless_present = "print_plan")]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t_start = Instant::now();
    let Some(plan) = args.run.plan_to_run()? else {
        return Ok(());
    };
    let (Some(source_path), Some(target_path), Some(out_dir)) =
        (&args.source, &args.target, &args.out)
    else {
        anyhow::bail!("register needs SOURCE, TARGET and --out");
    };
    let source = args.inputs.load(source_path)?;
    let target = args.inputs.load(target_path)?;
    let names = (
        source_path.display().to_string(),
        target_path.display().to_string(),
    );
    let done = args.run.run_pair(
        &plan,
        PairInput {
            source: &source,
            target: &target,
            names: (&names.0, &names.1),
            out: Some(out_dir),
            gt: None,
            extra: args.run.model.describe(),
        },
    )?;
    print_orientation(&done.out);
    let r = &done.out.result;
    eprintln!(
        "registered {} onto {} in {:.1} s ({} iterations{}); wrote {}",
        names.0,
        names.1,
        t_start.elapsed().as_secs_f64(),
        r.iterations_run,
        if r.stopped_early {
            ", stopped early"
        } else {
            ""
        },
        out_dir.display()
    );
    Ok(())
}

/// What the frame and orientation stages decided, on stderr.
pub fn print_orientation(out: &PipelineOutput) {
    if out.frame.detected {
        eprintln!(
            "frame: the source lies along {}; both meshes were turned to +Y up and the results turned back",
            out.frame.up
        );
    }
    let Some(o) = &out.orientation else {
        return;
    };
    let secs = out
        .timings
        .get("orientation_search_s")
        .copied()
        .unwrap_or(0.0);
    if o.path == "aligned" {
        eprintln!(
            "orientation: the meshes face the same way (consistency {:.3}, margin {:.3} over \
             the half and quarter turns; {secs:.1} s)",
            o.score, o.margin
        );
    } else {
        eprintln!(
            "orientation search ({}): kept a {} turn of {:.1} deg (consistency {:.3}, margin \
             {:.3} over the best turn more than 30 deg away; {secs:.1} s)",
            o.path, o.kind, o.angle_deg, o.score, o.margin
        );
    }
    if o.thin {
        eprintln!(
            "warning: the orientation is uncertain (margin {:.3}); check preview.png, or give \
             the meshes the same orientation and run with --orientation off",
            o.margin
        );
    }
}
