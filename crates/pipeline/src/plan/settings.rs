//! The settings of single stages: what guides the registration, the frame, the retry,
//! the orientation search. Their defaults are the shipped ones ([`super::Plan::shipped`]).

use crate::consensus::ConsensusConfig;
use glam::DMat3;
use serde::{Deserialize, Serialize};

/// What guides the registration besides geometry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Guidance {
    /// Multi-view semantic flow from the 2D model (the paper's method).
    #[default]
    Flow,
    /// The 2D model's embeddings back-projected to the vertices and matched in 3D, the
    /// matches supervising the registration (the paper's Diff3F-style baseline, Table 4).
    Corr3d,
    /// Geometry only (Chamfer, normals, regularizers).
    None,
    /// Geometry and the user's landmarks, no 2D model (a shape the model cannot read):
    /// needs landmarks; with three or more the orientation stage takes its turn from them.
    Landmarks,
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
///
/// A map that fails the check may also come from a wrong turn of the orientation stage,
/// which no filter repairs: the proxy stage then runs from up to `other_turns` other turns
/// as well ([`crate::orientation::OrientationChoice::other_turns`]: the search's best
/// full-rig scores more than `other_turn_min_deg` from its choice and from each other),
/// each with its own flows, and a turn's map replaces the best so far only when it
/// distorts less than `other_turn_ratio` times as much (0.8: forced on every SCAPE pair, a
/// wrong turn's map distorted less than the right turn's on four of 16, at 0.89-0.97 of
/// it, while the one failing map that trips the check distorts 1.56 times as much as its
/// best other turn's). Not with landmarks (their turn is trusted). Geodesic distortion
/// does not change with a turn, so the maps compare as they stand; costs a proxy stage per
/// turn tried.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RetryConfig {
    pub ratio: f64,
    pub samples: usize,
    pub near_anchors: usize,
    pub near_agreement: f64,
    pub other_turns: usize,
    pub other_turn_min_deg: f64,
    pub other_turn_ratio: f64,
}

impl RetryConfig {
    /// Rejects settings that cannot work; `what` names the plan.
    pub fn check(&self, what: &str) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.ratio >= 0.0 && (1..=4096).contains(&self.samples),
            "{what}: the retry needs a `ratio` of 0 or more (infinity: never) and 1 to 4096 `samples`"
        );
        anyhow::ensure!(
            self.other_turns <= 8
                && (0.0..=180.0).contains(&self.other_turn_min_deg)
                && self.other_turn_ratio.is_finite()
                && self.other_turn_ratio > 0.0,
            "{what}: the retry tries at most 8 `other_turns`, more than `other_turn_min_deg` \
             (0 to 180 degrees) from the choice, kept below a positive `other_turn_ratio`"
        );
        Ok(())
    }
}

impl Default for RetryConfig {
    fn default() -> Self {
        Self {
            ratio: 1.3,
            samples: 32,
            near_anchors: 12,
            near_agreement: 0.75,
            other_turns: 2,
            other_turn_min_deg: 60.0,
            other_turn_ratio: 0.8,
        }
    }
}

/// An up axis of the input meshes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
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

impl UpAxis {
    /// The spelling [`UpAxis::parse`] reads (`+x`, `-z`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::PosX => "+x",
            Self::NegX => "-x",
            Self::PosY => "+y",
            Self::NegY => "-y",
            Self::PosZ => "+z",
            Self::NegZ => "-z",
        }
    }
}

impl TryFrom<String> for UpAxis {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        Self::parse(&s).map_err(|e| e.to_string())
    }
}

impl From<UpAxis> for String {
    fn from(a: UpAxis) -> String {
        a.name().to_string()
    }
}

/// The up axis the frame stage uses: detected from the source's shape, or given.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum UpChoice {
    /// The source's long principal axis when it is clearly along X or Z (a Z-up tool's
    /// file: taken as +X or +Z up), otherwise +Y.
    #[default]
    Auto,
    Axis(UpAxis),
}

impl UpChoice {
    /// `auto`, or an axis as [`UpAxis::parse`] reads it.
    pub fn parse(s: &str) -> anyhow::Result<Self> {
        if s.trim().eq_ignore_ascii_case("auto") {
            Ok(Self::Auto)
        } else {
            Ok(Self::Axis(UpAxis::parse(s)?))
        }
    }
}

impl TryFrom<String> for UpChoice {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        Self::parse(&s).map_err(|e| format!("{e} or auto"))
    }
}

impl From<UpChoice> for String {
    fn from(u: UpChoice) -> String {
        match u {
            UpChoice::Auto => "auto".to_string(),
            UpChoice::Axis(a) => a.name().to_string(),
        }
    }
}

/// The frame stage: both meshes are turned once so that the up axis points along +Y (the
/// renders assume it), and every result is turned back once at the end.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrameConfig {
    pub up: UpChoice,
    /// `auto`: the long axis counts only when its variance is at least this times the
    /// second's (humans are tall) ...
    pub min_elongation: f64,
    /// ... and it lies within this many degrees of X or Z.
    pub up_tolerance_deg: f64,
}

impl Default for FrameConfig {
    fn default() -> Self {
        Self {
            up: UpChoice::Auto,
            min_elongation: 1.5,
            up_tolerance_deg: 25.0,
        }
    }
}

/// Settings of [`crate::orientation::search_orientation`]. [`Default`] is the full search (`register
/// --orientation full`); [`OrientationSearch::auto`] the cheap default of `register`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OrientationSearch {
    /// Views of the coarse round, `(azimuth, elevation)` degrees.
    pub coarse_views: Vec<(f64, f64)>,
    /// Render size of the coarse round.
    pub coarse_size: u32,
    /// Matching grid of the coarse round (the flow's `match_size`; smaller is cheaper).
    pub coarse_match_size: usize,
    /// Candidates re-scored with the full rig.
    pub keep: usize,
    /// Turns about the vertical axis tried around the best candidate, degrees, two at a
    /// time (a pair is scored in parallel around the best so far, then the next pair).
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
    /// The fast path's half turn: when the half yaw leads the quarter yaws and the
    /// upside-down turns on the coarse rig and beats the identity on the full rig by
    /// `turn_prior`, keep it (refined) without the long-axis search.
    pub quick_half_turn: bool,
    /// When the longest principal axes are clear (variance ratio to the second at least
    /// `min_elongation`: humans are tall), only candidates that take the source's long
    /// axis onto the target's (either sign) are searched, at `yaw_steps` turns about it,
    /// instead of the 24 axis-aligned rotations.
    pub up_from_shape: bool,
    pub up_tolerance_deg: f64,
    /// The unsnapped long axes are searched too only when one of them is more than this
    /// from its coordinate axis (degrees; 0: always).
    pub raw_axis_min_deg: f64,
    pub min_elongation: f64,
    pub yaw_steps: usize,
    /// A turn replaces the identity only when its score exceeds the identity's by this
    /// (aligned meshes stay unturned whatever the noise of the scores).
    pub turn_prior: f64,
    pub consensus: ConsensusConfig,
    /// Pose-blind proposals from geodesics ([`crate::intrinsic_orientation`]): the choice
    /// is made among turns near one of them, and the fast path is skipped when the
    /// identity is near none.
    pub intrinsic: crate::intrinsic_orientation::IntrinsicConfig,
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
            quick_half_turn: false,
            up_from_shape: false,
            up_tolerance_deg: 25.0,
            raw_axis_min_deg: 0.0,
            min_elongation: 1.5,
            yaw_steps: 8,
            turn_prior: 0.02,
            consensus: ConsensusConfig::default(),
            intrinsic: Default::default(),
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
            refine_coarse: true,
            quick_half_turn: true,
            raw_axis_min_deg: 10.0,
            refine_yaw_deg: vec![-20.0, 20.0, -10.0, 10.0],
            turn_prior: 0.05,
            keep: 2,
            ..Self::default()
        }
    }
}
