//! The job as a plan: the settings every stage reads (what guides the registration, the
//! camera rig, the 2D model's flow and its filters, the registration's own settings), and
//! the ordered stages that run. [`Plan::shipped`] is the one definition of the default:
//! `register`, `batch`, `demo`, `bench-accuracy`, the benches and [`Plan::default`] all
//! start from it, and ablations are edits of it ([`Plan::with`], [`Plan::without`]).
//!
//! A plan is a TOML (or JSON) file: `stablescore register --plan plan.toml`, and
//! `--print-plan` writes the one a command line would run (configs/plan.toml is the shipped
//! one). `report.json` carries the plan that ran.

mod edits;
mod settings;
mod toggle;

pub use edits::PlanEdits;
pub use settings::*;

use crate::articulated_start::ArticulatedStartConfig;
use crate::geodesic_filter::GeodesicFilterConfig;
use crate::landmarks::LandmarkConfig;
use crate::layout_prior::LayoutPriorConfig;
use crate::patch_fit::PatchFitConfig;
use crate::spectral::SpectralConfig;
use serde::{Deserialize, Serialize};
use stablescore_infer::flow::FlowConfig;
use stablescore_register::RegisterConfig;
use std::path::Path;

/// The whole job: shared settings and the stages, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Plan {
    /// What guides the registration besides geometry.
    pub guidance: Guidance,
    /// Camera rig `(azimuth, elevation)` in degrees, shared by source and target.
    pub views: Vec<(f64, f64)>,
    /// Square render size of the views fed to the 2D model and of the flow maps.
    pub render_size: u32,
    pub flow: FlowConfig,
    /// Flow pixels whose match similarity is below this are not used.
    pub min_confidence: f32,
    /// At most this many flow pixels per view enter the loss (regular subsample).
    pub max_pixels_per_view: usize,
    /// Drop flow pixels whose 3D match breaks the geodesic distances to the consistent
    /// majority ([`crate::geodesic_consistency`]; `false`: keep all). It removes 94-97% of
    /// the wrong matches and 2.5-3.3% of all (docs/benchmarks.md).
    #[serde(with = "toggle")]
    pub geodesic_filter: Option<GeodesicFilterConfig>,
    /// A fading 3D pull of every source vertex towards its geodesic trilateration from the
    /// filter's inlier anchors ([`crate::layout_prior`]; `false`: none). Needs the geodesic
    /// filter; applied in the proxy stage and its retry (or the one full stage).
    #[serde(with = "toggle")]
    pub layout_prior: Option<LayoutPriorConfig>,
    /// Start the proxy stage (and its retry) from a piecewise-rigid pose of the source fitted
    /// to the layout prior's placements when the poses are articulated
    /// ([`crate::articulated_start`]; `false`: always from the rest pose). Needs the layout
    /// prior.
    #[serde(with = "toggle")]
    pub articulated_start: Option<ArticulatedStartConfig>,
    /// `corr3d` guidance: keep a vertex match when the cycle source -> target -> source
    /// comes back within this distance (unit frame; `false`: keep all).
    #[serde(with = "toggle")]
    pub corr3d_cycle_tolerance: Option<f64>,
    /// The registration's own settings (losses, optimiser, the coarse-to-fine schedule).
    pub register: RegisterConfig,
    /// How the user's landmarks (`register --landmarks`) are weighed and checked; without
    /// landmarks nothing reads it.
    pub landmarks: LandmarkConfig,
    /// What runs, in order (see [`Stage`]).
    pub stages: Vec<Stage>,
}

/// One step of the job. Allowed order: `frame`, `orient`, then either `register` at `full`
/// resolution or `register` at `proxy`, `retry`, `register` at `fine`, then `patch_fit`
/// and `spectral`. Each at most once.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "stage", rename_all = "snake_case")]
pub enum Stage {
    /// The up axis: both meshes turned once so it is +Y, results turned back at the end.
    Frame(FrameConfig),
    /// The target turned to face like the source ([`crate::orientation`]).
    Orient(OrientationSearch),
    /// A guided NJF registration at one resolution.
    Register(RegisterStage),
    /// The proxy stage again with a stricter filter when its map looks broken.
    Retry(RetryConfig),
    /// Local rigid fits of the registered mesh's parts ([`crate::patch_fit`]).
    PatchFit(PatchFitConfig),
    /// ZoomOut refinement of the map, then a short NJF stage pulled by it
    /// ([`crate::spectral`]).
    Spectral(SpectralConfig),
}

/// The kinds of [`Stage`], in their allowed order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum StageKind {
    Frame,
    Orient,
    Proxy,
    Full,
    Retry,
    Fine,
    PatchFit,
    Spectral,
}

impl StageKind {
    /// The name in plans and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Frame => "frame",
            Self::Orient => "orient",
            Self::Proxy => "register_proxy",
            Self::Full => "register_full",
            Self::Retry => "retry",
            Self::Fine => "register_fine",
            Self::PatchFit => "patch_fit",
            Self::Spectral => "spectral",
        }
    }
}

/// A registration stage: which resolution of the source it registers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegisterStage {
    pub resolution: Resolution,
}

/// The coarse-to-fine schedule ([`RegisterConfig::multires`]): a decimated proxy of the
/// source takes all but the last `fine_iterations`, its deformation is carried to the
/// source, and a short stage follows at full resolution. `full` runs every iteration on
/// the source itself. A source too small for a proxy gets one full stage from `proxy`
/// (and `retry` and `fine` then have nothing to do).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Resolution {
    #[default]
    Proxy,
    Fine,
    Full,
}

impl Stage {
    pub fn kind(&self) -> StageKind {
        match self {
            Self::Frame(_) => StageKind::Frame,
            Self::Orient(_) => StageKind::Orient,
            Self::Register(r) => match r.resolution {
                Resolution::Proxy => StageKind::Proxy,
                Resolution::Fine => StageKind::Fine,
                Resolution::Full => StageKind::Full,
            },
            Self::Retry(_) => StageKind::Retry,
            Self::PatchFit(_) => StageKind::PatchFit,
            Self::Spectral(_) => StageKind::Spectral,
        }
    }
}

impl Default for Plan {
    /// [`Plan::shipped`].
    fn default() -> Self {
        Self::shipped()
    }
}

/// Accessors `fn name(&self) -> Option<&Config>`: the settings of the plan's stage
/// `Stage::Variant`, `None` when the plan has no such stage.
macro_rules! stage_settings {
    ($($(#[$doc:meta])* $name:ident: $variant:ident($config:ty),)*) => {
        $(
            $(#[$doc])*
            pub fn $name(&self) -> Option<&$config> {
                self.stages.iter().find_map(|s| match s {
                    Stage::$variant(c) => Some(c),
                    _ => None,
                })
            }
        )*
    };
}

impl Plan {
    /// The default job: the up axis from the source's shape, the cheap orientation check
    /// (a search only when it fails), the coarse-to-fine registration guided by the
    /// filtered semantic flow with the layout prior, the retry, and the patch fit.
    pub fn shipped() -> Self {
        Self {
            guidance: Guidance::Flow,
            views: stablescore_render::default_views(),
            render_size: 256,
            flow: FlowConfig::default(),
            min_confidence: 0.0,
            max_pixels_per_view: 4000,
            geodesic_filter: Some(GeodesicFilterConfig::default()),
            layout_prior: Some(LayoutPriorConfig::default()),
            articulated_start: Some(ArticulatedStartConfig::default()),
            corr3d_cycle_tolerance: Some(0.1),
            register: RegisterConfig::default(),
            landmarks: LandmarkConfig::default(),
            stages: vec![
                Stage::Frame(FrameConfig::default()),
                Stage::Orient(OrientationSearch::auto()),
                Stage::Register(RegisterStage {
                    resolution: Resolution::Proxy,
                }),
                Stage::Retry(RetryConfig::default()),
                Stage::Register(RegisterStage {
                    resolution: Resolution::Fine,
                }),
                Stage::PatchFit(PatchFitConfig::default()),
            ],
        }
    }

    /// The stage of this kind, if the plan has it.
    pub fn stage(&self, kind: StageKind) -> Option<&Stage> {
        self.stages.iter().find(|s| s.kind() == kind)
    }

    pub fn has(&self, kind: StageKind) -> bool {
        self.stage(kind).is_some()
    }

    /// The plan without the stage of this kind.
    pub fn without(mut self, kind: StageKind) -> Self {
        self.stages.retain(|s| s.kind() != kind);
        self
    }

    /// The plan with `stage` in its place (replacing one of its kind). `register` at
    /// `full` replaces the proxy, retry and fine stages, and `proxy` or `fine` replaces
    /// `full`.
    pub fn with(mut self, stage: Stage) -> Self {
        let kind = stage.kind();
        self.stages.retain(|s| {
            let k = s.kind();
            k != kind
                && !(kind == StageKind::Full
                    && matches!(k, StageKind::Proxy | StageKind::Fine | StageKind::Retry))
                && !(matches!(kind, StageKind::Proxy | StageKind::Fine) && k == StageKind::Full)
        });
        let at = self
            .stages
            .iter()
            .position(|s| s.kind() > kind)
            .unwrap_or(self.stages.len());
        self.stages.insert(at, stage);
        self
    }

    /// Whether the plan needs the 2D model: flow or corr3d guidance, or an orientation
    /// stage.
    pub fn needs_model(&self) -> bool {
        match self.guidance {
            Guidance::Flow | Guidance::Corr3d => true,
            Guidance::None => self.has(StageKind::Orient),
            // Its orientation comes from the landmarks.
            Guidance::Landmarks => false,
        }
    }

    stage_settings! {
        /// The frame stage's settings (`None`: the meshes are taken with +Y up).
        frame: Frame(FrameConfig),
        orientation: Orient(OrientationSearch),
        retry: Retry(RetryConfig),
        patch_fit: PatchFit(PatchFitConfig),
        spectral: Spectral(SpectralConfig),
    }

    /// Rejects plans whose stages cannot run in that order, and settings that cannot work.
    /// `what` names the plan in messages (a file, or the command line).
    pub fn check(&self, what: &str) -> anyhow::Result<()> {
        let kinds: Vec<StageKind> = self.stages.iter().map(Stage::kind).collect();
        for w in kinds.windows(2) {
            anyhow::ensure!(
                w[0] < w[1],
                "{what}: stage `{}` cannot come after `{}` (the order is frame, orient, \
                 register proxy | full, retry, register fine, patch_fit, spectral; each once)",
                w[1].name(),
                w[0].name()
            );
        }
        let has = |k| kinds.contains(&k);
        anyhow::ensure!(
            has(StageKind::Full) || has(StageKind::Proxy),
            "{what}: the plan has no registration stage (register at `proxy` then `fine`, or at `full`)"
        );
        anyhow::ensure!(
            !(has(StageKind::Full) && (has(StageKind::Proxy) || has(StageKind::Fine))),
            "{what}: register at `full` excludes the `proxy` and `fine` stages"
        );
        anyhow::ensure!(
            has(StageKind::Proxy) == has(StageKind::Fine),
            "{what}: register at `proxy` and at `fine` go together (the proxy's deformation is carried to the source by the fine stage)"
        );
        anyhow::ensure!(
            !has(StageKind::Retry) || has(StageKind::Proxy),
            "{what}: `retry` re-runs the proxy stage, which the plan does not have"
        );
        anyhow::ensure!(
            (16..=4096).contains(&self.render_size) && (1..=64).contains(&self.views.len()),
            "{what}: the camera rig needs 1 to 64 views and a render size of 16 to 4096 (has {} views at {})",
            self.views.len(),
            self.render_size
        );
        anyhow::ensure!(
            self.views
                .iter()
                .all(|(a, e)| a.is_finite() && e.is_finite()),
            "{what}: a view's azimuth or elevation is not a finite number"
        );
        self.register
            .validate(what)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        self.landmarks.check(what)?;
        if let Some(a) = &self.articulated_start {
            a.check(what)?;
        }
        for stage in &self.stages {
            match stage {
                Stage::Orient(search) => search
                    .intrinsic
                    .check()
                    .map_err(|e| anyhow::anyhow!("{what}: {e}"))?,
                Stage::Retry(rc) => rc.check(what)?,
                _ => {}
            }
        }
        Ok(())
    }

    /// Reads a plan (TOML, or JSON by the `.json` ending) and checks it; errors name the
    /// file. Missing fields take the shipped values.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        use stablescore_mesh::io::untrusted::{MAX_CONFIG_FILE_BYTES, read_text_file};
        let what = path.display().to_string();
        let text = read_text_file(path, MAX_CONFIG_FILE_BYTES)
            .map_err(|e| anyhow::anyhow!("{what}: {e}"))?;
        let json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        if json {
            let plan: Self =
                serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{what}: {e}"))?;
            plan.check(&what)?;
            Ok(plan)
        } else {
            Self::from_toml_str(&text, &what)
        }
    }

    /// Parses and checks a TOML plan; errors name `what`.
    pub fn from_toml_str(text: &str, what: &str) -> anyhow::Result<Self> {
        let plan: Self = toml::from_str(text).map_err(|e| anyhow::anyhow!("{what}: {e}"))?;
        plan.check(what)?;
        Ok(plan)
    }

    /// The plan as TOML (what [`Plan::load`] reads back).
    pub fn to_toml(&self) -> anyhow::Result<String> {
        Ok(toml::to_string(self)?)
    }

    /// The names of the stages, in order (`frame, orient, register_proxy, ...`).
    pub fn summary(&self) -> String {
        let names: Vec<&str> = self.stages.iter().map(|s| s.kind().name()).collect();
        format!("{:?} guidance; stages: {}", self.guidance, names.join(", ")).to_lowercase()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_plan_file_is_the_shipped_plan_and_round_trips() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/plan.toml");
        let text = std::fs::read_to_string(path).expect("configs/plan.toml");
        let file = Plan::from_toml_str(&text, "plan.toml").expect("the shipped plan loads");
        assert_eq!(
            file,
            Plan::shipped(),
            "configs/plan.toml differs from Plan::shipped()"
        );
        let again = Plan::from_toml_str(&file.to_toml().unwrap(), "again").unwrap();
        assert_eq!(again, file);
        // An empty file is the shipped plan too (every field defaults).
        assert_eq!(Plan::from_toml_str("", "empty").unwrap(), Plan::shipped());
    }

    #[test]
    fn the_quadruped_plan_file_is_the_shipped_plan_with_a_5000_face_proxy() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../configs/plan-quadruped.toml"
        );
        let text = std::fs::read_to_string(path).expect("configs/plan-quadruped.toml");
        let file = Plan::from_toml_str(&text, "plan-quadruped.toml").expect("it loads");
        let mut expected = Plan::shipped();
        expected.register.multires.proxy_faces = 5000;
        expected.register.multires.fine_iterations = 300;
        assert_eq!(file, expected);
        assert_ne!(file, Plan::shipped());
    }

    #[test]
    fn edits_keep_the_stage_order_and_the_schedule_consistent() {
        let p = Plan::shipped()
            .without(StageKind::PatchFit)
            .with(Stage::Spectral(SpectralConfig::default()));
        let kinds: Vec<StageKind> = p.stages.iter().map(Stage::kind).collect();
        use StageKind::*;
        assert_eq!(kinds, [Frame, Orient, Proxy, Retry, Fine, Spectral]);
        // `full` replaces the coarse-to-fine stages, and `proxy` brings it back.
        let full = p.clone().with(Stage::Register(RegisterStage {
            resolution: Resolution::Full,
        }));
        let kinds: Vec<StageKind> = full.stages.iter().map(Stage::kind).collect();
        assert_eq!(kinds, [Frame, Orient, Full, Spectral]);
        full.check("full").unwrap();
        // A lone proxy stage cannot run: its deformation has no fine stage to go to.
        let lone = full.with(Stage::Register(RegisterStage::default()));
        let err = lone.check("lone").unwrap_err().to_string();
        assert!(err.contains("go together"), "{err}");
        // Without a registration there is nothing to refine.
        let none = Plan {
            stages: vec![Stage::PatchFit(PatchFitConfig::default())],
            ..Plan::shipped()
        };
        let err = none.check("none").unwrap_err().to_string();
        assert!(err.contains("no registration stage"), "{err}");
    }

    #[test]
    fn off_settings_are_written_as_false_and_read_back() {
        let p = Plan {
            geodesic_filter: None,
            layout_prior: None,
            ..Plan::shipped()
        };
        let text = p.to_toml().unwrap();
        assert!(text.contains("geodesic_filter = false"), "{text}");
        assert_eq!(Plan::from_toml_str(&text, "off").unwrap(), p);
    }
}
