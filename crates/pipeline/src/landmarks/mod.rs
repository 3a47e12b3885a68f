//! Landmarks: point pairs a user picked on the source and the target, in the formats their
//! tools write ([`parse`]), checked against each other ([`check`]), and pulled together by
//! the registration ([`loss`]).
//!
//! A landmark is a surface point of each mesh (face, barycentrics), so it stays valid when
//! the stages turn the meshes. Files come from elsewhere: reads are bounded, and every error
//! names the file, the line or the point's name, and why.

pub mod check;
pub mod loss;
pub mod orient;
pub mod parse;

use glam::DVec3;
use serde::{Deserialize, Serialize};
use stablescore_mesh::Mesh;
use stablescore_mesh::geodesic::SurfacePoint;
use stablescore_mesh::io::untrusted::read_text_file;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub use check::{LandmarkCheck, check_landmarks};
pub use loss::LandmarkLoss;
pub use parse::{MAX_PROJECTION_DISTANCE, SideFormat, wrap_point};

/// Largest landmark file read: a thousand named points are some 100 kB; 16 MiB bounds a
/// mistaken device or runaway file.
pub const MAX_LANDMARK_FILE_BYTES: u64 = 16 << 20;
/// Most landmarks in one file (the consistency check runs a Dijkstra per landmark).
pub const MAX_LANDMARKS: usize = 1000;

/// The landmark settings of a plan (`[landmarks]`); the landmarks themselves are run-time
/// data, like the meshes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LandmarkConfig {
    /// Weight of the landmark term (mean distance of the deformed source landmarks to their
    /// targets, unit frame), constant from the first iteration in every registration stage.
    /// The flow term's is `register.lambda_flow` (10), the layout prior's starting weight
    /// 100. On dev pairs (gen-pairs seed 77, 5 landmarks) 20 gave a lower error and
    /// residual than 100, whose pull overshoots (docs/benchmarks.md).
    pub weight: f64,
    /// A landmark whose geodesic distances to the others disagree between the meshes by
    /// more than this share (median over the others of `|d_s - d_t| / max(d_s, d_t)`) is
    /// reported as wrong.
    pub max_disagreement: f64,
    /// The weight of a landmark reported as wrong is multiplied by this (0: ignored).
    pub wrong_weight: f64,
    /// A landmark reported as wrong is an error instead (`--strict-landmarks`).
    pub strict: bool,
    /// The patch fit keeps a patch only when it moves no landmark of the patch farther
    /// than this from its target than the registration left it (share of sqrt(target area)).
    pub patch_fit_slack: f64,
    /// A residual above this (x100 of sqrt(target area)) is drawn in another colour in
    /// preview.png.
    pub large_residual: f64,
    /// Orientation without a 2D model: a turn of the landmarks' fit below this (degrees)
    /// leaves the meshes as they are (a rigid fit of landmarks on two poses tilts by some
    /// degrees even when the bodies face the same way).
    pub aligned_deg: f64,
    /// Orientation with a 2D model: the search's turn is replaced by the landmarks' when
    /// the two differ by more than this (degrees): a body taken front to back, about 180.
    /// Smaller disagreements are left to the search, because the rigid fit of landmarks on
    /// two different poses can be tens of degrees off (on SCAPE dev pairs a straight body
    /// against a bent one: 85 degrees off where the search was right).
    pub override_deg: f64,
    /// Without the user's landmarks: when the orientation kept the turn of a sure intrinsic
    /// proposal, its map at this many of the source's geodesic extremities (hands, feet,
    /// head) joins the later stages as landmarks (checked like the user's; 0: off). The
    /// proposal's map comes from the surfaces' intrinsic geometry alone, where a bent scan's
    /// 2D matches are poor.
    pub from_proposal: usize,
    /// The weight of the proposal's landmarks, as a share of `weight`.
    pub proposal_weight: f64,
    /// A stage takes the proposal's landmarks only when the geodesic filter kept less than
    /// this share of its 2D matches (poor matches: a bent scan's); with good matches they
    /// add little and a wrong one costs (docs/benchmarks.md, "Proposal landmarks").
    pub proposal_max_kept: f64,
}

impl Default for LandmarkConfig {
    fn default() -> Self {
        Self {
            weight: 20.0,
            max_disagreement: 0.3,
            wrong_weight: 0.05,
            strict: false,
            patch_fit_slack: 0.01,
            large_residual: 5.0,
            aligned_deg: 20.0,
            override_deg: 120.0,
            from_proposal: 5,
            proposal_weight: 1.0,
            proposal_max_kept: 0.6,
        }
    }
}

impl LandmarkConfig {
    pub fn check(&self, what: &str) -> anyhow::Result<()> {
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        anyhow::ensure!(
            ok(self.weight)
                && ok(self.max_disagreement)
                && ok(self.patch_fit_slack)
                && ok(self.large_residual)
                && ok(self.proposal_weight)
                && (0.0..=1.0).contains(&self.proposal_max_kept)
                && (0.0..=1.0).contains(&self.wrong_weight)
                && (0.0..=180.0).contains(&self.aligned_deg)
                && (0.0..=180.0).contains(&self.override_deg),
            "{what}: [landmarks] weight, max_disagreement, patch_fit_slack, large_residual and \
             proposal_weight must be finite and >= 0, wrong_weight and proposal_max_kept in [0, 1], aligned_deg and override_deg \
             in [0, 180]"
        );
        Ok(())
    }
}

/// One landmark: a point of the source surface and its partner on the target surface.
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkPair {
    /// Its name in the file, or its number (1-based) when the files name none.
    pub name: String,
    pub source: SurfacePoint,
    pub target: SurfacePoint,
}

/// The landmarks of one pair of meshes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Landmarks {
    pub pairs: Vec<LandmarkPair>,
}

/// Where a pair's landmarks come from: one file of pairs, or a file per mesh.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum LandmarkFiles {
    #[default]
    None,
    /// `--landmarks FILE`.
    Pairs(PathBuf),
    /// `--source-landmarks S --target-landmarks T`.
    Sides(PathBuf, PathBuf),
}

impl LandmarkFiles {
    /// From the three optional paths of a command line or a manifest entry; `what` names
    /// them in the error (both forms, or one side alone).
    pub fn from_paths(
        pairs: Option<PathBuf>,
        source: Option<PathBuf>,
        target: Option<PathBuf>,
        what: &str,
    ) -> anyhow::Result<Self> {
        Ok(match (pairs, source, target) {
            (None, None, None) => Self::None,
            (Some(p), None, None) => Self::Pairs(p),
            (None, Some(s), Some(t)) => Self::Sides(s, t),
            (Some(_), _, _) => anyhow::bail!(
                "{what}: give the landmarks as one file of pairs or as a file per mesh, not both"
            ),
            _ => anyhow::bail!("{what}: source and target landmarks go together"),
        })
    }

    /// The files, each path resolved by `resolve` (a manifest's folder).
    pub fn map(self, resolve: impl Fn(&Path) -> PathBuf) -> Self {
        match self {
            Self::None => Self::None,
            Self::Pairs(p) => Self::Pairs(resolve(&p)),
            Self::Sides(s, t) => Self::Sides(resolve(&s), resolve(&t)),
        }
    }

    /// Reads them for these meshes (`None` without files).
    pub fn load(&self, source: &Mesh, target: &Mesh) -> anyhow::Result<Option<Landmarks>> {
        Ok(match self {
            Self::None => None,
            Self::Pairs(p) => Some(Landmarks::load(p, source, target)?),
            Self::Sides(s, t) => Some(Landmarks::load_sides(s, t, source, target)?),
        })
    }

    /// The files as one string (for records), `None` without files.
    pub fn describe(&self) -> Option<String> {
        match self {
            Self::None => None,
            Self::Pairs(p) => Some(p.display().to_string()),
            Self::Sides(s, t) => Some(format!("{} + {}", s.display(), t.display())),
        }
    }
}

/// One side's point as read, before pairing: its name, and where it is in the file.
#[derive(Clone, Debug)]
pub(crate) struct SidePoint {
    pub(crate) name: Option<String>,
    pub(crate) point: SurfacePoint,
    /// `line 3`, `point "hand_l"`, for errors.
    pub(crate) at: String,
}

/// The two sides of a `--landmarks` JSON file.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BothSides {
    source: parse::Json,
    target: parse::Json,
}

fn read(path: &Path) -> anyhow::Result<String> {
    read_text_file(path, MAX_LANDMARK_FILE_BYTES)
        .map_err(|e| anyhow::anyhow!("cannot read landmarks {}: {e}", path.display()))
}

impl Landmarks {
    /// One file of pairs (`register --landmarks FILE`): JSON `{"source": .., "target": ..}`
    /// by the `.json` ending, otherwise `source_vertex target_vertex` lines.
    pub fn load(path: &Path, source: &Mesh, target: &Mesh) -> anyhow::Result<Self> {
        let text = read(path)?;
        let json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        Self::parse_pairs(&text, &path.display().to_string(), json, source, target)
    }

    /// [`Self::load`] of the text of a file; `what` names it in errors.
    pub fn parse_pairs(
        text: &str,
        what: &str,
        json: bool,
        source: &Mesh,
        target: &Mesh,
    ) -> anyhow::Result<Self> {
        if json {
            let both: BothSides = serde_json::from_str(text).map_err(|e| {
                anyhow::anyhow!("{what}: expected {{\"source\": POINTS, \"target\": POINTS}}: {e}")
            })?;
            let s = parse::json_side(&both.source, &format!("{what} (source)"), source)?;
            let t = parse::json_side(&both.target, &format!("{what} (target)"), target)?;
            return pair_up(s, t, (what, what));
        }
        let pairs = parse::vertex_pairs(text, what, source, target)?;
        let (s, t) = pairs.into_iter().unzip();
        pair_up(s, t, (what, what))
    }

    /// Two files, one per mesh (`--source-landmarks S --target-landmarks T`), each in any
    /// one-side format ([`SideFormat`]), paired by name when both name their points,
    /// otherwise by order.
    pub fn load_sides(
        source_file: &Path,
        target_file: &Path,
        source: &Mesh,
        target: &Mesh,
    ) -> anyhow::Result<Self> {
        let (sf, tf) = (SideFormat::of(source_file)?, SideFormat::of(target_file)?);
        let (sw, tw) = (
            source_file.display().to_string(),
            target_file.display().to_string(),
        );
        Self::parse_sides(
            (&read(source_file)?, &sw, sf),
            (&read(target_file)?, &tw, tf),
            source,
            target,
        )
    }

    /// [`Self::load_sides`] of the files' texts: `(text, name, format)` per side.
    pub fn parse_sides(
        s: (&str, &str, SideFormat),
        t: (&str, &str, SideFormat),
        source: &Mesh,
        target: &Mesh,
    ) -> anyhow::Result<Self> {
        let sp = parse::parse_side(s.0, s.1, s.2, source)?;
        let tp = parse::parse_side(t.0, t.1, t.2, target)?;
        pair_up(sp, tp, (s.1, t.1))
    }

    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// The source points on `source` and the target points on `target` (any meshes of the
    /// inputs' topology, e.g. turned by the stages).
    pub fn positions(&self, source: &Mesh, target: &Mesh) -> (Vec<DVec3>, Vec<DVec3>) {
        self.pairs
            .iter()
            .map(|p| (eval(source, p.source), eval(target, p.target)))
            .unzip()
    }

    /// Errs unless every point's face is a face of its mesh (the landmarks were read for
    /// meshes of this size).
    pub fn check_meshes(&self, source: &Mesh, target: &Mesh) -> anyhow::Result<()> {
        for p in &self.pairs {
            anyhow::ensure!(
                (p.source.0 as usize) < source.f.len() && (p.target.0 as usize) < target.f.len(),
                "landmark {:?}: its face is not a face of the meshes registered",
                p.name
            );
        }
        Ok(())
    }
}

/// What the landmarks did in one run (`report.json`'s `landmarks`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct LandmarkReport {
    pub check: LandmarkCheck,
    /// Seconds of the check (the geodesic distances).
    pub check_s: f64,
    pub residuals: Vec<LandmarkResidual>,
}

/// How far one landmark ended from its target after the registration.
#[derive(Clone, Debug, Serialize)]
pub struct LandmarkResidual {
    pub name: String,
    /// Distance from the registered source point to the target point, in target units.
    pub distance: f64,
    /// The same ×100 / sqrt(target area) (the unit of the geodesic error).
    pub distance_x100: f64,
    /// Its weight in the landmark term (below 1: the check found it wrong).
    pub weight: f64,
    /// Above the plan's `large_residual`.
    pub large: bool,
    /// The landmark as a point of each mesh (face, barycentrics on its corners).
    pub source_point: SurfacePoint,
    pub target_point: SurfacePoint,
    /// The landmark on the source, its registered position and its target point (the
    /// input meshes' frames).
    pub source_position: [f64; 3],
    pub registered_position: [f64; 3],
    pub target_position: [f64; 3],
}

impl LandmarkReport {
    /// Fills the residuals: `registered` is the source topology on the target's shape,
    /// `target` the target (both in the target's frame), `source` the input source.
    pub fn measure(
        &mut self,
        landmarks: &Landmarks,
        (source, registered, target): (&Mesh, &Mesh, &Mesh),
        cfg: &LandmarkConfig,
    ) {
        let scale = target.area().sqrt().max(1e-300);
        self.residuals = landmarks
            .pairs
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let (x, y) = (eval(registered, p.source), eval(target, p.target));
                let d = x.distance(y);
                let x100 = 100.0 * d / scale;
                LandmarkResidual {
                    name: p.name.clone(),
                    distance: d,
                    distance_x100: x100,
                    weight: self.check.weights.get(i).copied().unwrap_or(1.0),
                    large: x100 > cfg.large_residual,
                    source_point: p.source,
                    target_point: p.target,
                    source_position: eval(source, p.source).to_array(),
                    registered_position: x.to_array(),
                    target_position: y.to_array(),
                }
            })
            .collect();
    }
}

/// Named points on triangles as Wrap's *Named Point On Triangle* JSON (`{"name": [face, u,
/// v]}`, `u`, `v` the barycentrics of the face's first two corners), which Wrap's
/// LoadPoints and [`Landmarks::load_sides`] read back.
pub fn wrap_json<'a>(points: impl IntoIterator<Item = (&'a str, SurfacePoint)>) -> String {
    let entries: Vec<String> = points
        .into_iter()
        .map(|(name, (face, b))| {
            let key = serde_json::to_string(name).unwrap_or_else(|_| "\"?\"".to_string());
            format!("  {key}: [{face}, {}, {}]", b[0], b[1])
        })
        .collect();
    format!("{{\n{}\n}}\n", entries.join(",\n"))
}

/// Named 3D points as MeshLab's picked points (`.pp`), which MeshLab's PickPoints and
/// [`Landmarks::load_sides`] read back.
pub fn meshlab_pp<'a>(points: impl IntoIterator<Item = (&'a str, [f64; 3])>) -> String {
    let escape = |s: &str| {
        s.replace('&', "&amp;")
            .replace('"', "&quot;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    let mut out = String::from("<!DOCTYPE PickedPoints>\n<PickedPoints>\n");
    for (name, [x, y, z]) in points {
        out.push_str(&format!(
            " <point x=\"{x}\" y=\"{y}\" z=\"{z}\" active=\"1\" name=\"{}\"/>\n",
            escape(name)
        ));
    }
    out.push_str("</PickedPoints>\n");
    out
}

/// The point `p` of `mesh`.
pub fn eval(mesh: &Mesh, (face, b): SurfacePoint) -> DVec3 {
    let f = mesh.f[face as usize];
    mesh.v[f[0] as usize] * b[0] + mesh.v[f[1] as usize] * b[1] + mesh.v[f[2] as usize] * b[2]
}

/// Pairs the two sides: by name when both sides name every point, otherwise by order.
/// `files` name the two files (the same file for a file of pairs).
fn pair_up(s: Vec<SidePoint>, t: Vec<SidePoint>, files: (&str, &str)) -> anyhow::Result<Landmarks> {
    let named = |v: &[SidePoint]| !v.is_empty() && v.iter().all(|p| p.name.is_some());
    let duplicate = |v: &[SidePoint], file: &str| -> anyhow::Result<()> {
        let mut seen = HashMap::new();
        for p in v {
            if let Some(n) = &p.name
                && let Some(first) = seen.insert(n.clone(), p.at.clone())
            {
                anyhow::bail!("{file}: {}: the name {n:?} is also used by {first}", p.at);
            }
        }
        Ok(())
    };
    duplicate(&s, files.0)?;
    duplicate(&t, files.1)?;
    let pairs = if named(&s) && named(&t) {
        let by_name: HashMap<&str, &SidePoint> = t
            .iter()
            .filter_map(|p| p.name.as_deref().map(|n| (n, p)))
            .collect();
        for p in &t {
            let n = p.name.as_deref().unwrap_or_default();
            anyhow::ensure!(
                s.iter().any(|q| q.name.as_deref() == Some(n)),
                "{}: {}: the name {n:?} has no partner in {}",
                files.1,
                p.at,
                files.0
            );
        }
        s.iter()
            .map(|p| {
                let n = p.name.as_deref().unwrap_or_default();
                let q = by_name.get(n).ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: {}: the name {n:?} has no partner in {}",
                        files.0,
                        p.at,
                        files.1
                    )
                })?;
                Ok(LandmarkPair {
                    name: n.to_string(),
                    source: p.point,
                    target: q.point,
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?
    } else {
        anyhow::ensure!(
            s.len() == t.len(),
            "landmarks paired by order (not every point is named on both sides): {} has {} \
             points, {} has {}",
            files.0,
            s.len(),
            files.1,
            t.len()
        );
        s.iter()
            .zip(&t)
            .enumerate()
            .map(|(k, (p, q))| LandmarkPair {
                name: p
                    .name
                    .clone()
                    .or_else(|| q.name.clone())
                    .unwrap_or_else(|| (k + 1).to_string()),
                source: p.point,
                target: q.point,
            })
            .collect()
    };
    Ok(Landmarks { pairs })
}

#[cfg(test)]
mod tests;
