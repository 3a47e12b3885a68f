//! The plan flags that `register`, `batch`, `demo` and `bench-accuracy` share: they start
//! from the shipped plan (or `--plan FILE`) and edit it, so that the same flags give the
//! same plan in every command (`--print-plan` shows it).

use std::path::PathBuf;

use stablescore_pipeline::landmarks::Landmarks;
use stablescore_pipeline::plan::{Guidance, Plan, PlanEdits};
use stablescore_pipeline::{PairInput, PairResult, PairRunner, RunContext};
use stablescore_register::{DeformKind, RunControl};

use super::common::{self, ModelArgs};

#[derive(clap::Args, Clone, Debug, Default)]
pub struct PlanArgs {
    /// A whole plan (TOML, or JSON by its ending; configs/plan.toml is the shipped one).
    /// The flags below edit it.
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// Print the plan this command line runs (TOML, readable by --plan) and exit.
    #[arg(long)]
    pub print_plan: bool,
    /// The registration's settings (TOML, see configs/register.toml), in place of the
    /// plan's `[register]` table.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override the number of iterations.
    #[arg(long)]
    pub iters: Option<usize>,
    /// What guides the registration besides geometry (default: flow). `none` also drops
    /// the orientation stage unless --orientation asks for it; `landmarks` needs
    /// --landmarks (or --source-landmarks and --target-landmarks), uses no 2D model, and
    /// takes the orientation from the landmarks' fit.
    #[arg(long, value_enum)]
    pub guidance: Option<Guidance>,
    /// Deformation model (overrides the config's `deform`).
    #[arg(long, value_enum)]
    pub deform: Option<DeformKind>,
    /// Drop the shear-resistant term (ablation).
    #[arg(long)]
    pub no_shear: bool,
    /// The up axis of both meshes: `auto` (default) takes the source's long axis when it is
    /// clearly along X or Z (a Z-up tool's file), the target's when the source has no clear
    /// long axis (a crouch), otherwise +Y; +x, -x, +y, -y, +z, -z force an axis. Both meshes are turned so that it is +Y (the renders assume it) and the
    /// results turned back. A forced axis also takes the meshes as facing the same way (no
    /// orientation stage unless --orientation asks for one).
    #[arg(long)]
    pub up: Option<String>,
    /// Orientation of the target relative to the source: `auto` (default): a cheap check
    /// that the meshes are aligned (about 1-2 s), and only when it fails a search about
    /// the long axis, scored by multi-view flow consistency (a --plan file's own
    /// orientation settings when it has them); `full`: 24 axis-aligned turns
    /// and the principal-axis alignments, coarse to fine, with a finer yaw; `off`: take
    /// the meshes as aligned.
    #[arg(long)]
    pub orientation: Option<String>,
    /// Same as `--orientation full`.
    #[arg(long, visible_alias = "search-rotation")]
    pub search_orientation: bool,
    /// Same as `--orientation off`.
    #[arg(long, conflicts_with_all = ["search_orientation", "orientation"])]
    pub no_orientation_search: bool,
    /// Refine the map spectrally (ZoomOut from the registration's map, both directions),
    /// then pull the registered mesh onto the refined map with a short NJF stage; replaces
    /// the patch fit.
    #[arg(long)]
    pub refine_spectral: bool,
    /// Keep every flow match (the geodesic consistency filter, on by default, drops the
    /// matches that break the geodesic distances to the consistent majority: a limb
    /// matched to the wrong limb).
    #[arg(long)]
    pub no_geodesic_filter: bool,
    /// Never retry the proxy stage (by default, when its map distorts the body's geodesic
    /// distances well beyond what the consistent matches show, i.e. a limb in the wrong
    /// place, it runs again from the same flows with a stricter match filter, and from the
    /// orientation search's two best other turns with their own flows; the less distorted
    /// result is kept, another turn's only when clearly less distorted, with that turn).
    #[arg(long)]
    pub no_retry: bool,
    /// Keep the registered mesh as the registration leaves it (by default each part of the
    /// source, hands turned about the forearm included, is fitted rigidly to the part of
    /// the target it was registered onto: the patch fit).
    #[arg(long)]
    pub no_patch_fit: bool,
    /// No layout prior (by default the proxy stage is pulled, early on and fading,
    /// towards a placement of every source vertex made from the geodesic distances to the
    /// matches that agree, so that a limb the 2D model sees poorly goes to the right limb).
    #[arg(long)]
    pub no_layout_prior: bool,
    /// Start the registration from the source's rest pose (by default, when the poses are
    /// articulated, e.g. arms down against arms raised, the proxy stage starts from the
    /// source cut into near-rigid cells, each turned onto the layout prior's placements).
    #[arg(long)]
    pub no_articulated_start: bool,
    /// Add pose-blind orientation proposals from geodesics (head, hands and feet matched by
    /// their geodesic distances, a ZoomOut map, its rigid fit; about 1.5 s per pair) on every
    /// pair. The shipped plan adds them only where the up axis was detected (files lying
    /// along another axis, as the SCAPE scans do): on standing posed template bodies they are
    /// wrong or tens of degrees off (docs/benchmarks.md, "Intrinsic orientation proposals").
    #[arg(long)]
    pub intrinsic_orientation: bool,
    /// Views of the semantic flow, "azimuth:elevation,..." in degrees, or "default" / "paper".
    #[arg(long)]
    pub views: Option<String>,
    /// A landmark found wrong (its geodesic distances to the other landmarks disagree
    /// between the meshes, e.g. a left hand paired with a right hand) is an error instead of
    /// a warning and a lower weight.
    #[arg(long)]
    pub strict_landmarks: bool,
    /// Weight of the landmark term (the plan's `landmarks.weight`; 0: no term, the landmarks
    /// are still checked, measured, kept by the patch fit and anchors of the layout prior).
    #[arg(long)]
    pub landmark_weight: Option<f64>,
}

impl PlanArgs {
    /// The plan these flags ask for (checked).
    pub fn plan(&self) -> anyhow::Result<Plan> {
        let plan = match &self.plan {
            Some(p) => Plan::load(p)?,
            None => Plan::shipped(),
        };
        self.edits().apply(plan, "the command line's plan")
    }

    /// The flags as edits of a plan (the one home of what each flag does).
    pub fn edits(&self) -> PlanEdits {
        let orientation = if self.no_orientation_search {
            Some("off".to_string())
        } else if self.search_orientation {
            Some("full".to_string())
        } else {
            self.orientation.clone()
        };
        PlanEdits {
            register_config: self.config.clone(),
            iterations: self.iters,
            guidance: self.guidance,
            deform: self.deform,
            no_shear: self.no_shear,
            up: self.up.clone(),
            orientation,
            refine_spectral: self.refine_spectral,
            no_geodesic_filter: self.no_geodesic_filter,
            no_retry: self.no_retry,
            no_patch_fit: self.no_patch_fit,
            no_layout_prior: self.no_layout_prior,
            no_articulated_start: self.no_articulated_start,
            intrinsic_orientation: self.intrinsic_orientation,
            views: self.views.clone(),
            strict_landmarks: self.strict_landmarks,
            landmark_weight: self.landmark_weight,
        }
    }

    /// With `--print-plan`: writes the plan to stdout and says so (the command then exits).
    pub fn print_if_asked(&self, plan: &Plan) -> anyhow::Result<bool> {
        if self.print_plan {
            print!("{}", plan.to_toml()?);
        }
        Ok(self.print_plan)
    }
}

/// The flags of the commands that run the pipeline on pairs (`register`, `batch`, `demo`):
/// the plan, the 2D model and backend, and the progress bar.
#[derive(clap::Args, Clone, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub plan: PlanArgs,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

impl RunArgs {
    /// The plan to run, or `None` when `--print-plan` printed it (the command then exits).
    pub fn plan_to_run(&self) -> anyhow::Result<Option<Plan>> {
        let plan = self.plan.plan()?;
        if self.plan.print_if_asked(&plan)? {
            return Ok(None);
        }
        Ok(Some(plan))
    }

    /// Runs `plan` on one pair (with its landmarks, if any) with the chosen 2D model and
    /// backend (loaded when the plan needs it) under [`Self::control`], after saying which
    /// plan runs.
    pub fn run_pair(
        &self,
        plan: &Plan,
        pair: PairInput,
        landmarks: Option<Landmarks>,
    ) -> anyhow::Result<PairResult> {
        let infer = self.model.device()?;
        let model = self.model.load_for(plan, &infer)?;
        eprintln!("plan: {}", plan.summary());
        let run = RunContext {
            landmarks: landmarks.map(std::sync::Arc::new),
            ..RunContext::new(self.control())
        };
        let runner = PairRunner {
            plan,
            model: model.as_ref(),
            device: &infer,
        };
        runner.run(pair, &run)
    }

    /// The run's control: stopped by Ctrl-C, a progress bar unless `--quiet`.
    pub fn control(&self) -> RunControl {
        RunControl {
            stop: Some(common::stop_flag()),
            progress: !self.quiet,
            iterations: None,
        }
    }
}
