//! `stablescore register SOURCE TARGET --out DIR`: Stable-SCore registration of SOURCE onto
//! TARGET (paper Sec. 3.3): multi-view semantic flow from the 2D model guiding an NJF
//! deformation, with Chamfer, normal, shear and identity terms. `--guidance none` is the
//! geometry-only baseline. Outputs are listed in `stablescore_pipeline::outputs`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::bail;
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::park_unreferenced;
use stablescore_pipeline::{
    GeodesicFilterConfig, Guidance, LayoutPriorConfig, OrientationSearch, PatchFitConfig,
    PipelineConfig, RetryConfig, RotationSearch, SpectralConfig, UpAxis, correspondence_maps,
    run_pipeline, write_outputs,
};
use stablescore_register::correspond::project_onto;
use stablescore_register::{DeformKind, RegisterConfig, RunControl};

use super::common::InputArgs;
use super::common::{self, Backend};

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
    /// Deformation model (overrides the config's `deform`).
    #[arg(long, value_enum)]
    pub deform: Option<DeformKind>,
    /// Drop the shear-resistant term (ablation).
    #[arg(long)]
    pub no_shear: bool,
    /// Try the source turned about the vertical axis in 90-degree steps, and upside down,
    /// and keep the rotation whose semantic flows agree best across views (for meshes that
    /// are not facing the same way).
    #[arg(long)]
    pub search_rotation: bool,
    /// The up axis of both meshes: `auto` (default) takes the source as upright and turns
    /// the target to face like it when it does not (the cheap orientation handling, see
    /// `--orientation`); +x, -x, +y, -y, +z, -z force an axis: meshes from Z-up tools are
    /// turned to the renderer's +Y up and the results turned back, and they are then taken
    /// as facing the same way (no orientation search unless `--orientation` asks for one).
    #[arg(long, default_value = "auto")]
    pub up: String,
    /// Orientation handling of the target relative to the source: `auto` (default with
    /// `--up auto`, except with `--guidance none` or `--search-rotation`): a cheap check that the meshes are aligned (about 1-2 s), and only when
    /// it fails a search about the long axis, scored by multi-view flow consistency;
    /// `full`: 24 axis-aligned turns and the principal-axis alignments, coarse to fine,
    /// with a finer yaw; `off`: take the meshes as aligned.
    #[arg(long)]
    pub orientation: Option<String>,
    /// Same as `--orientation full`.
    #[arg(long)]
    pub search_orientation: bool,
    /// Same as `--orientation off`.
    #[arg(long, conflicts_with_all = ["search_orientation", "orientation"])]
    pub no_orientation_search: bool,
    /// Refine the map spectrally (ZoomOut from the registration's map, both directions),
    /// then pull the registered mesh onto the refined map with a short NJF stage.
    #[arg(long)]
    pub refine_spectral: bool,
    /// Keep every flow match (the geodesic consistency filter, on by default, drops the
    /// matches that break the geodesic distances to the consistent majority: a limb matched
    /// to the wrong limb).
    #[arg(long)]
    pub no_geodesic_filter: bool,
    /// Never retry the coarse stage (by default, when the coarse stage's map distorts the
    /// body's geodesic distances well beyond what the consistent matches show, i.e. a limb
    /// in the wrong place, the coarse stage runs again with a stricter match filter and
    /// the less distorted result is kept).
    #[arg(long)]
    pub no_retry: bool,
    /// Keep the registered mesh as the registration leaves it (by default each part of the
    /// source, hands turned about the forearm included, is fitted rigidly to the part of
    /// the target it was registered onto: the patch fit; `--refine-spectral` replaces it).
    #[arg(long)]
    pub no_patch_fit: bool,
    /// No layout prior (by default the coarse stage is pulled, early on and fading, towards
    /// a placement of every source vertex made from the geodesic distances to the matches
    /// that agree, so that a limb the 2D model sees poorly goes to the right limb).
    #[arg(long)]
    pub no_layout_prior: bool,
    /// Re-render the deformed source and match it to the target again this many times
    /// (the iterations are split evenly between the stages).
    #[arg(long, default_value_t = 0)]
    pub refine: usize,
    /// 2D correspondence model (default: the weights embedded in the binary).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// DINOv2 checkpoint directory (config.json + model.safetensors) that the `--model`
    /// adapter was trained on (docs/dinov2.md).
    #[arg(long)]
    pub backbone_weights: Option<PathBuf>,
    /// Views of the semantic flow, "azimuth:elevation,..." in degrees, or "default" / "paper".
    #[arg(long)]
    pub views: Option<String>,
    /// Burn backend.
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: Backend,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
    #[command(flatten)]
    pub inputs: InputArgs,
}

/// The orientation handling asked for by `--orientation`, `--search-orientation`,
/// `--no-orientation-search` and `--up`.
fn orientation_mode(args: &Args, auto_up: bool) -> anyhow::Result<Option<OrientationSearch>> {
    if args.no_orientation_search {
        return Ok(None);
    }
    if args.search_orientation {
        return Ok(Some(OrientationSearch::default()));
    }
    Ok(
        match args
            .orientation
            .as_deref()
            .map(|s| s.trim().to_ascii_lowercase())
        {
            // `--search-rotation` asks for the older yaw-and-flip search instead, and the
            // geometry-only baseline (`--guidance none`) takes the meshes as given.
            None if auto_up && !args.search_rotation && args.guidance != Guidance::None => {
                Some(OrientationSearch::auto())
            }
            None => None,
            Some(s) => match s.as_str() {
                "auto" => Some(OrientationSearch::auto()),
                "full" => Some(OrientationSearch::default()),
                "off" | "none" => None,
                other => bail!("unknown --orientation {other:?} (use auto, full or off)"),
            },
        },
    )
}

/// The mesh with its unreferenced vertices parked on the surface
/// ([`park_unreferenced`]), and their numbers; says so on stderr when there are any.
fn park(mesh: &Mesh, path: &Path) -> (Mesh, Vec<u32>) {
    let (parked, moved) = park_unreferenced(mesh);
    if moved.is_empty() {
        return (parked, moved);
    }
    eprintln!(
        "note: {}: {} vertices are used by no face; they are left out of the registration \
         (their lines in the outputs are kept, the numbering is unchanged)",
        path.display(),
        moved.len()
    );
    (parked, moved)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t_start = Instant::now();
    let mut register = match &args.config {
        Some(p) => RegisterConfig::load(p)?,
        None => RegisterConfig::default(),
    };
    if let Some(d) = args.deform {
        register.deform = d;
    }
    if args.no_shear {
        register.lambda_shear = 0.0;
    }
    if args.iters == Some(0) {
        bail!("--iters must be at least 1");
    }
    let source = args.inputs.load(&args.source)?;
    let target = args.inputs.load(&args.target)?;
    // Vertices no face uses take no part in the registration, but cameras and bounds are
    // made from all vertices: a far stray would shrink the meshes in every view. The
    // registration cleans the source itself (its strays follow the rough alignment in
    // registered.obj); the target and the previews get them parked on the surface.
    let (source_parked, _) = park(&source, &args.source);
    let (target_parked, parked_target) = park(&target, &args.target);
    let infer = common::device(args.backend)?;
    let auto_up = args.up.trim().eq_ignore_ascii_case("auto");
    let up = if auto_up {
        UpAxis::PosY
    } else {
        UpAxis::parse(&args.up)?
    };
    let orientation = orientation_mode(&args, auto_up)?;
    let model = if args.guidance != Guidance::None || args.search_rotation || orientation.is_some()
    {
        Some(common::model_with_backbone(
            args.model.as_deref(),
            args.backbone_weights.as_deref(),
            &infer,
        )?)
    } else {
        None
    };
    let mut cfg = PipelineConfig {
        register,
        guidance: args.guidance,
        rotation_search: args.search_rotation.then(RotationSearch::default),
        refine_rounds: args.refine,
        spectral: args.refine_spectral.then(SpectralConfig::default),
        geodesic_filter: (!args.no_geodesic_filter).then(GeodesicFilterConfig::default),
        retry: (!args.no_retry).then(RetryConfig::default),
        patch_fit: (!args.no_patch_fit).then(PatchFitConfig::default),
        layout_prior: (!args.no_layout_prior).then(LayoutPriorConfig::default),
        orientation,
        up,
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
        &target_parked,
        model.as_ref(),
        &cfg,
        infer.clone().autodiff(),
        &infer,
        &control,
    )?;
    let mut maps = correspondence_maps(&source, &target_parked, &out)?;
    // The parked target vertices' lines in target_to_source.txt: their own positions
    // projected onto the registered mesh, like every other target vertex.
    if !parked_target.is_empty() {
        let points: Vec<_> = parked_target
            .iter()
            .map(|&i| target.v[i as usize])
            .collect();
        let reg = &maps.registered;
        let back = project_onto(&reg.v, &reg.f, &points, "registered mesh")?;
        for (&i, p) in parked_target.iter().zip(back) {
            maps.backward[i as usize] = p;
        }
    }
    let extra = serde_json::json!({
        "guidance": format!("{:?}", args.guidance).to_lowercase(),
        "backend": format!("{:?}", args.backend).to_lowercase(),
        "config": cfg.register,
        "views": cfg.views,
        "rotation": out.rotation,
        "orientation": out.orientation,
        "up": if auto_up { "auto".to_string() } else { format!("{up:?}") },
        "corr3d_matches": out.corr3d_matches,
        "total_s": t_start.elapsed().as_secs_f64(),
    });
    write_outputs(
        &args.out,
        (&names.0, &names.1),
        &source_parked,
        &target_parked,
        &out,
        &maps,
        extra,
    )?;
    if let Some(r) = &out.rotation {
        eprintln!(
            "rotation search: kept yaw {:.0} deg{} (consistency {:.3}; candidates {})",
            r.yaw_deg,
            if r.flipped { ", upside down" } else { "" },
            r.score,
            r.candidates
                .iter()
                .map(|(y, f, s)| format!("{y:.0}{}:{s:.3}", if *f { "F" } else { "" }))
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    if let Some(o) = &out.orientation {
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
