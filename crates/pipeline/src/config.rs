//! Settings of the end-to-end job: what guides the registration, the stages that are on,
//! their own settings, and the up axis of the inputs. `PipelineConfig::default()` is the
//! library default.

use crate::consensus::ConsensusConfig;
use crate::geodesic_filter::GeodesicFilterConfig;
use crate::layout_prior::LayoutPriorConfig;
use crate::oracle::OracleMap;
use crate::patch_fit::PatchFitConfig;
use crate::prepare::SourcePreparation;
use crate::spectral::SpectralConfig;
use glam::DMat3;
use stablescore_infer::flow::FlowConfig;
use stablescore_register::RegisterConfig;
use stablescore_render::{self as render};

/// What guides the registration besides geometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Guidance {
    /// Multi-view semantic flow from the 2D model (the paper's method).
    Flow,
    /// The 2D model's embeddings back-projected to the vertices and matched in 3D, the
    /// matches supervising the registration (the paper's Diff3F-style baseline, Table 4).
    Corr3d,
    /// Geometry only (Chamfer, normals, regularizers).
    None,
}

/// Candidate initial rotations of the source (the paper's first limitation: the 2D model
/// assumes both meshes roughly upright and facing the same way). Each candidate rotates the
/// source about the vertical axis (`+Y`) by `k * 360 / yaw_steps` degrees, optionally after
/// turning it upside down (180 degrees about `+X`); the one whose semantic flows agree best
/// across views (the share of source pixels passing [`multiview_consensus`]) is kept.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RotationSearch {
    pub yaw_steps: usize,
    pub flip: bool,
    pub consensus: ConsensusConfig,
}

impl Default for RotationSearch {
    fn default() -> Self {
        Self {
            yaw_steps: 4,
            flip: true,
            consensus: ConsensusConfig::default(),
        }
    }
}

/// Settings of the end-to-end job (the registration's own settings are in `register`).
#[derive(Clone, Debug)]
pub struct PipelineConfig {
    pub register: RegisterConfig,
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
    /// Drop flow pixels that disagree with the other views (`None`: keep all). Off by
    /// default: on two template pairs it did not lower the error (the 2D model's left/right
    /// confusions are consistent across views; see docs/benchmarks.md).
    pub consensus: Option<ConsensusConfig>,
    /// Drop flow pixels whose 3D match breaks the geodesic distances to the consistent
    /// majority ([`geodesic_consistency`]; `None`: keep all). On by default: it removes
    /// 94-97% of the wrong matches and 2.5-3.3% of all (docs/benchmarks.md).
    pub geodesic_filter: Option<GeodesicFilterConfig>,
    /// Benchmarks only: measure the share of flow pixels whose match is wrong against this
    /// ground truth (more than [`WRONG_MATCH_DISTANCE`] from the true point), before and after
    /// the filters; recorded in the output's timings as `match_*`. Changes nothing else.
    pub match_truth: Option<std::sync::Arc<OracleMap>>,
    /// Try candidate initial rotations of the source first (`None`: assume aligned, as the
    /// paper does).
    pub rotation_search: Option<RotationSearch>,
    /// `corr3d` guidance: keep a vertex match when the cycle source -> target -> source
    /// comes back within this distance (unit frame; `None`: keep all).
    pub corr3d_cycle_tolerance: Option<f64>,
    /// Re-render and re-match the deformed source this many times (see [`run_pipeline`]).
    pub refine_rounds: usize,
    /// Spectral (ZoomOut) refinement of the final map (`None`: the registration's map).
    pub spectral: Option<SpectralConfig>,
    /// The patch fit after the registration ([`crate::patch_fit`]; on by default, `None`
    /// keeps the registered mesh as the registration left it). Not applied with
    /// [`spectral`](Self::spectral), whose final stage replaces the registered mesh.
    pub patch_fit: Option<PatchFitConfig>,
    /// The orientation search ([`OrientationSearch`]: [`OrientationSearch::auto`], the
    /// cheap default of `register`, or the full search of 24 axis-aligned + principal-axis
    /// candidates, coarse to fine); takes precedence over `rotation_search`. `None` here
    /// (the library default): the meshes are taken as aligned.
    pub orientation: Option<OrientationSearch>,
    /// The up axis of both input meshes (the renders assume +Y up): they are turned so that
    /// it points along +Y, and the results turned back.
    pub up: UpAxis,
    /// The source's decimations made beforehand ([`SourcePreparation`], e.g. once for a
    /// batch of targets); used when they were made from this source with these settings,
    /// otherwise they are made again.
    pub prepared: Option<std::sync::Arc<SourcePreparation>>,
    /// Benchmarks only: take the semantic flows from this ground-truth map instead of the 2D
    /// model (the oracle diagnostic, [`crate::oracle`]). Needs the input meshes as they are
    /// (no rotation or orientation search, no refinement stages, +Y up).
    pub oracle: Option<std::sync::Arc<OracleMap>>,
    /// Check the coarse-to-fine proxy stage's map for a broken layout and, when it looks
    /// broken, run the proxy stage again with the stricter filter ([`RetryConfig`];
    /// `None`: no check). On by default: on the dev pairs it fired on the three limb
    /// failures of 20 pairs and on none of the others (docs/benchmarks.md).
    pub retry: Option<RetryConfig>,
    /// A fading 3D pull of every source vertex towards its geodesic trilateration from the
    /// filter's inlier anchors ([`crate::layout_prior`]; `None`: none). Needs the geodesic
    /// filter; applied in the coarse-to-fine schedule's proxy stage (and its retry), not in
    /// the full-resolution stage (a source too small for the proxy gets it in its one
    /// stage, and `refine_rounds` stages each get it). On by default: on the dev pairs it put every limb that the
    /// registration alone put in the wrong place on the right limb (docs/benchmarks.md).
    pub layout_prior: Option<LayoutPriorConfig>,
}

/// A second attempt at the proxy stage when its map breaks the body's geodesic distances
/// (beyond the paper). A limb registered onto the wrong limb (or folded into the chest)
/// distorts the distances from the rest of the body to it, so the map's metric distortion
/// ([`stablescore_mesh::geodesic::map_distortion`], from `samples` source points, unit
/// frames) rises well above what the consistent 2D matches show on the same pair (the
/// geodesic filter's `inlier_distortion`, how non-isometric the two bodies are). Above
/// `ratio` times that reference (1.3: the dev pairs' correct maps reach 0.70-1.29, their
/// limb failures 1.41-2.25) the proxy stage runs again with the geodesic filter's
/// near-anchor check (`near_anchors`, `near_agreement`), and the stage whose map distorts
/// less is kept (the full-resolution stage then uses its filter). Needs the coarse-to-fine
/// schedule and the geodesic filter; costs one proxy stage on the pairs that trip it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RetryConfig {
    pub ratio: f64,
    pub samples: usize,
    pub near_anchors: usize,
    pub near_agreement: f64,
}

impl Default for RetryConfig {
    fn default() -> Self {
        Self {
            ratio: 1.3,
            samples: 32,
            near_anchors: 12,
            near_agreement: 0.75,
        }
    }
}

/// An up axis of the input meshes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum UpAxis {
    PosX,
    NegX,
    #[default]
    PosY,
    NegY,
    PosZ,
    NegZ,
}

impl UpAxis {
    /// Parses `+x`, `-x`, `+y`, `-y`, `+z`, `-z` (also without `+`).
    pub fn parse(s: &str) -> anyhow::Result<Self> {
        Ok(match s.trim().to_ascii_lowercase().as_str() {
            "+x" | "x" => Self::PosX,
            "-x" => Self::NegX,
            "+y" | "y" => Self::PosY,
            "-y" => Self::NegY,
            "+z" | "z" => Self::PosZ,
            "-z" => Self::NegZ,
            other => anyhow::bail!("unknown up axis {other:?} (use +x, -x, +y, -y, +z or -z)"),
        })
    }

    /// The rotation taking this axis to +Y (the shortest turn; a half turn about +X for -Y).
    pub fn to_y_up(self) -> DMat3 {
        let h = std::f64::consts::FRAC_PI_2;
        match self {
            Self::PosY => DMat3::IDENTITY,
            Self::NegY => DMat3::from_rotation_x(std::f64::consts::PI),
            Self::PosX => DMat3::from_rotation_z(h),
            Self::NegX => DMat3::from_rotation_z(-h),
            Self::PosZ => DMat3::from_rotation_x(-h),
            Self::NegZ => DMat3::from_rotation_x(h),
        }
    }
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            register: RegisterConfig::default(),
            guidance: Guidance::Flow,
            views: render::default_views(),
            render_size: 256,
            flow: FlowConfig::default(),
            min_confidence: 0.0,
            max_pixels_per_view: 4000,
            consensus: None,
            geodesic_filter: Some(GeodesicFilterConfig::default()),
            match_truth: None,
            rotation_search: None,
            corr3d_cycle_tolerance: Some(0.1),
            refine_rounds: 0,
            spectral: None,
            patch_fit: Some(PatchFitConfig::default()),
            orientation: None,
            up: UpAxis::PosY,
            oracle: None,
            prepared: None,
            retry: Some(RetryConfig::default()),
            layout_prior: Some(LayoutPriorConfig::default()),
        }
    }
}

/// Settings of [`search_orientation`]. [`Default`] is the full search (`register
/// --orientation full`); [`OrientationSearch::auto`] the cheap default of `register`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct OrientationSearch {
    /// Views of the coarse round, `(azimuth, elevation)` degrees.
    pub coarse_views: Vec<(f64, f64)>,
    /// Render size of the coarse round.
    pub coarse_size: u32,
    /// Matching grid of the coarse round (the flow's `match_size`; smaller is cheaper).
    pub coarse_match_size: usize,
    /// Candidates re-scored with the full rig.
    pub keep: usize,
    /// Turns about the vertical axis tried around the best candidate, degrees (one round
    /// after the other, each around the best so far).
    pub refine_yaw_deg: Vec<f64>,
    /// Refinement turns are scored on the coarse rig (cheap) instead of the full one.
    pub refine_coarse: bool,
    /// Also try the principal-axis alignments.
    pub principal_axes: bool,
    /// A margin below this is reported as thin (a warning).
    pub thin_margin: f64,
    /// The aligned fast path: unless a mesh's long principal axis is clear
    /// (`min_elongation`) and more than `up_tolerance_deg` off the vertical, score the identity against the half and quarter
    /// yaws and the two upside-down turns on the coarse rig (the close ones again on the
    /// full rig), and keep the identity (no search) when it leads them all by
    /// `quick_margin` and scores at least `quick_min_score`.
    pub quick: bool,
    pub quick_margin: f64,
    pub quick_min_score: f64,
    /// Rivals whose coarse score comes within this of the identity's are compared with it
    /// on the full rig.
    pub quick_band: f64,
    /// When the longest principal axes are clear (variance ratio to the second at least
    /// `min_elongation`: humans are tall), only candidates that take the source's long
    /// axis onto the target's (either sign) are searched, at `yaw_steps` turns about it,
    /// instead of the 24 axis-aligned rotations.
    pub up_from_shape: bool,
    pub up_tolerance_deg: f64,
    pub min_elongation: f64,
    pub yaw_steps: usize,
    /// A turn replaces the identity only when its score exceeds the identity's by this
    /// (aligned meshes stay unturned whatever the noise of the scores).
    pub turn_prior: f64,
    pub consensus: ConsensusConfig,
}

impl Default for OrientationSearch {
    fn default() -> Self {
        Self {
            coarse_views: vec![(0.0, 0.0), (90.0, 0.0), (180.0, 0.0), (270.0, 0.0)],
            coarse_size: 128,
            coarse_match_size: 64,
            keep: 2,
            refine_yaw_deg: vec![-15.0, 15.0],
            refine_coarse: false,
            principal_axes: true,
            thin_margin: 0.03,
            quick: false,
            quick_margin: 0.03,
            quick_min_score: 0.5,
            quick_band: 0.1,
            up_from_shape: false,
            up_tolerance_deg: 25.0,
            min_elongation: 1.5,
            yaw_steps: 8,
            turn_prior: 0.02,
            consensus: ConsensusConfig::default(),
        }
    }
}

impl OrientationSearch {
    /// The cheap default: the aligned fast path, then (only when it fails) the search
    /// restricted by the long axis, refined on the coarse rig.
    pub fn auto() -> Self {
        Self {
            quick: true,
            up_from_shape: true,
            refine_coarse: false,
            refine_yaw_deg: vec![-20.0, 20.0, -10.0, 10.0],
            turn_prior: 0.05,
            keep: 2,
            ..Self::default()
        }
    }
}
