//! `stablescore register SOURCE TARGET --out DIR`: Stable-SCore registration of SOURCE onto
//! TARGET (paper Sec. 3.3): multi-view semantic flow from the 2D model guiding an NJF
//! deformation, with Chamfer, normal, shear and identity terms. `--guidance none` is the
//! geometry-only baseline. Outputs are listed in `stablescore_pipeline::outputs`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::bail;
use stablescore_mesh::Mesh;
use stablescore_pipeline::{
    Guidance as PipelineGuidance, PipelineConfig, correspondence_maps, run_pipeline, write_outputs,
};
use stablescore_register::{RegisterConfig, RunControl};

use super::common::{self, Backend};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Guidance {
    /// Multi-view semantic flow from the 2D model (Stable-SCore).
    Flow,
    /// Geometry only: Chamfer, rendered normals and the regularizers.
    None,
}

#[derive(clap::Args)]
pub struct Args {
    /// Source mesh (its topology and UVs are kept).
    pub source: PathBuf,
    /// Target mesh.
    pub target: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// TOML settings (see configs/register.toml); defaults to the paper's values.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override the number of iterations.
    #[arg(long)]
    pub iters: Option<usize>,
    /// What guides the registration besides geometry.
    #[arg(long, value_enum, default_value = "flow")]
    pub guidance: Guidance,
    /// 2D correspondence model (default: the weights embedded in the binary).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Views of the semantic flow, "azimuth:elevation,..." in degrees, or "default" / "paper".
    #[arg(long)]
    pub views: Option<String>,
    /// Burn backend.
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: Backend,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn load(path: &Path) -> anyhow::Result<Mesh> {
    Ok(stablescore_mesh::io::load(path)?)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t_start = Instant::now();
    let register = match &args.config {
        Some(p) => RegisterConfig::load(p)?,
        None => RegisterConfig::default(),
    };
    if args.iters == Some(0) {
        bail!("--iters must be at least 1");
    }
    let source = load(&args.source)?;
    let target = load(&args.target)?;
    let infer = common::device(args.backend)?;
    let model = match args.guidance {
        Guidance::Flow => Some(common::model(args.model.as_deref(), &infer)?),
        Guidance::None => None,
    };
    let mut cfg = PipelineConfig {
        register,
        guidance: match args.guidance {
            Guidance::Flow => PipelineGuidance::Flow,
            Guidance::None => PipelineGuidance::None,
        },
        ..Default::default()
    };
    if let Some(v) = &args.views {
        cfg.views = stablescore_render::parse_views(v)?;
    }
    let names = (
        args.source.display().to_string(),
        args.target.display().to_string(),
    );
    let control = RunControl {
        stop: Some(common::stop_flag()),
        progress: !args.quiet,
        iterations: args.iters,
    };
    let out = run_pipeline(
        &source,
        &target,
        model.as_ref(),
        &cfg,
        infer.clone().autodiff(),
        &infer,
        &control,
    )?;
    let maps = correspondence_maps(&source, &target, &out)?;
    let extra = serde_json::json!({
        "guidance": format!("{:?}", args.guidance).to_lowercase(),
        "backend": format!("{:?}", args.backend).to_lowercase(),
        "config": cfg.register,
        "views": cfg.views,
        "total_s": t_start.elapsed().as_secs_f64(),
    });
    write_outputs(
        &args.out,
        (&names.0, &names.1),
        &source,
        &target,
        &out,
        &maps,
        extra,
    )?;
    eprintln!(
        "registered {} onto {} in {:.1} s ({} iterations{}); wrote {}",
        names.0,
        names.1,
        t_start.elapsed().as_secs_f64(),
        out.result.iterations_run,
        if out.result.stopped_early {
            ", stopped early"
        } else {
            ""
        },
        args.out.display()
    );
    Ok(())
}
