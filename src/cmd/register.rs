//! `stablescore register SOURCE TARGET --out DIR`: Stable-SCore registration of SOURCE onto
//! TARGET (paper Sec. 3.3): the shipped plan (or `--plan FILE`, edited by the flags) run on
//! the pair. Outputs are listed in `stablescore_pipeline::outputs`.

use std::path::PathBuf;
use std::time::Instant;

use stablescore_pipeline::landmarks::LandmarkFiles;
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
    /// Landmarks, one file of pairs: `source_vertex target_vertex` lines (0-based), or JSON
    /// `{"source": POINTS, "target": POINTS}` (POINTS: Wrap's `[[face, u, v], ...]` or
    /// `{"name": [face, u, v]}`, or `{"points": [[x, y, z], ...]}`). Each source landmark is
    /// pulled onto its target point from the first iteration (docs/inputs.md#landmarks).
    #[arg(long, conflicts_with_all = ["source_landmarks", "target_landmarks"])]
    pub landmarks: Option<PathBuf>,
    /// Landmarks on the source, one file per mesh: Wrap point JSON (`.json`), MeshLab
    /// picked points (`.pp`) or 3D points (`.csv`, or JSON `{"points": ...}`); paired with
    /// --target-landmarks by name when both name their points, otherwise by order.
    #[arg(long, requires = "target_landmarks")]
    pub source_landmarks: Option<PathBuf>,
    /// Landmarks on the target (see --source-landmarks).
    #[arg(long, requires = "source_landmarks")]
    pub target_landmarks: Option<PathBuf>,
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
    let landmarks = LandmarkFiles::from_paths(
        args.landmarks.clone(),
        args.source_landmarks.clone(),
        args.target_landmarks.clone(),
        "register",
    )?
    .load(&source, &target)?;
    if let Some(l) = &landmarks {
        eprintln!("landmarks: {} pairs", l.len());
    }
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
        landmarks,
    )?;
    print_orientation(&done.out);
    print_landmarks(&done.out);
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

/// Each landmark's residual, on stderr (the wrong ones were said before the run).
pub fn print_landmarks(out: &PipelineOutput) {
    let Some(r) = &out.landmarks else {
        return;
    };
    let worst = r
        .residuals
        .iter()
        .max_by(|a, b| a.distance_x100.total_cmp(&b.distance_x100));
    let mean =
        r.residuals.iter().map(|x| x.distance_x100).sum::<f64>() / r.residuals.len().max(1) as f64;
    if let Some(w) = worst {
        eprintln!(
            "landmarks: mean residual {mean:.2} (x100 of sqrt(target area)), largest {:.2} ({:?}); {} found wrong",
            w.distance_x100,
            w.name,
            r.check.wrong.len()
        );
    }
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
    if o.path.starts_with("landmarks") {
        eprintln!(
            "orientation from the landmarks ({}): the target turned {:.1} deg (fit score {:.3}: 1 is a rigid copy)",
            o.path, o.angle_deg, o.score
        );
        return;
    }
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
