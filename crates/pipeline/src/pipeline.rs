//! The whole Stable-SCore job: renders, semantic flow, flow-guided registration.

use std::collections::BTreeMap;
use std::time::Instant;

use burn::prelude::Device;
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use stablescore_infer::flow::{
    FlowConfig, SemanticFlow, embedding_grids, flows_from_grids, pair_grids,
};
use stablescore_infer::model::LoadedModel;
use stablescore_infer::{ImageKind, ViewImage};
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::{CleanOptions, clean};
use stablescore_mesh::decimate::{DecimateOptions, decimate};
use stablescore_register::frame::Similarity;
use stablescore_register::multires::{ProxyDeformation, carry_over};
use stablescore_register::{RegisterConfig, Registrar, RegistrationResult, RunControl};
use stablescore_render::{self as render, BACKGROUND, Camera, Raster, RigConfig, ViewRig};

use crate::consensus::{ConsensusConfig, flow_votes, multiview_consensus};
use crate::corr3d::{Corr3dLoss, back_project, match_vertices};
use crate::flow_loss::{FlowLoss, FlowTarget};
use crate::geodesic_filter::{AnchorDistances, GeodesicFilterConfig, geodesic_consistency};
use crate::layout_prior::{
    LayoutPriorConfig, consistent_anchors, prior_matches, select_anchors, trilaterate,
};
use crate::oracle::OracleMap;
use crate::orientation::{
    OrientationChoice, OrientationSearch, consistency_score, search_orientation,
};
use crate::patch_fit::{PatchFitConfig, fit_patches};
use crate::rematch::{RematchView, rematch_unmatched};
use crate::spectral::{SpectralConfig, refine_spectral};
use stablescore_mesh::geodesic::SurfacePoint;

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

/// The outcome of a [`RotationSearch`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct RotationChoice {
    /// Degrees about `+Y` of the kept candidate.
    pub yaw_deg: f64,
    /// Whether the kept candidate is turned upside down.
    pub flipped: bool,
    /// Its consistency score.
    pub score: f64,
    /// `(yaw_deg, flipped, score)` of every candidate.
    pub candidates: Vec<(f64, bool, f64)>,
}

impl RotationChoice {
    /// The rotation `R = R_y(yaw) R_x(flip ? pi : 0)`.
    pub fn matrix(&self) -> DMat3 {
        candidate_rotation(self.yaw_deg, self.flipped)
    }
}

/// `R_y(yaw) R_x(pi if flipped)`.
pub fn candidate_rotation(yaw_deg: f64, flipped: bool) -> DMat3 {
    let flip = if flipped {
        DMat3::from_rotation_x(std::f64::consts::PI)
    } else {
        DMat3::IDENTITY
    };
    DMat3::from_rotation_y(yaw_deg.to_radians()) * flip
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

/// Metric distortion (unit frames) of the map `source -> target` that sends each source
/// vertex to the target vertex nearest its registered position `registered` (the target's
/// frame), measured from `samples` geodesic farthest-point samples of the source.
pub fn registration_distortion(
    source: &Mesh,
    registered: &[DVec3],
    target: &Mesh,
    samples: usize,
) -> anyhow::Result<f64> {
    use stablescore_mesh::geodesic::{EdgeGraph, map_distortion};
    anyhow::ensure!(
        registered.len() == source.v.len(),
        "registration_distortion: {} registered positions for {} source vertices",
        registered.len(),
        source.v.len()
    );
    let knn = stablescore_mesh::knn::PointKnn::new(&target.v)?;
    let map: Vec<u32> = knn
        .nearest_many(registered)
        .iter()
        .map(|h| h.0 as u32)
        .collect();
    let (gs, gt) = rayon::join(
        || EdgeGraph::new(&source.v, &source.f),
        || EdgeGraph::new(&target.v, &target.f),
    );
    let (gs, gt) = (gs?, gt?);
    let samples = gs.farthest_point_sampling(samples, 0);
    let scale = |m: &Mesh| {
        stablescore_mesh::ops::face_areas(&m.v, &m.f)
            .iter()
            .sum::<f64>()
            .sqrt()
    };
    Ok(map_distortion(
        &gs,
        &gt,
        &map,
        &samples,
        scale(source),
        scale(target),
    ))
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

/// What the coarse-to-fine schedule derives from the source alone (cleaning and the
/// decimations; QEM on a 428k-face source takes ~2.4 s), made once and shared by every
/// registration of that source ([`PipelineConfig::prepared`]).
#[derive(Debug)]
pub struct SourcePreparation {
    /// The fine stage's mesh when the source is above `fine_max_faces` (else the source).
    pub fine: Option<Mesh>,
    /// The proxy of the coarse stage.
    pub proxy: Mesh,
    pub decimate_s: f64,
    /// What it was made from: a hash of the source's vertices and faces, and the settings.
    source_hash: u64,
    settings: (usize, usize),
}

impl SourcePreparation {
    /// Cleans `source` and decimates it as [`MultiresConfig`] asks.
    pub fn new(
        source: &Mesh,
        mr: &stablescore_register::config::MultiresConfig,
    ) -> anyhow::Result<Self> {
        let t = Instant::now();
        let cleaned = clean(source, &CleanOptions::default());
        // The fine stage's mesh: the source itself, or for a large one its decimation to
        // `fine_max_faces` (the proxy is then decimated from that, which is cheaper).
        let large = mr.fine_max_faces > 0 && cleaned.mesh.f.len() * 2 > mr.fine_max_faces * 3;
        let decimated = |m: &Mesh, faces: usize| -> anyhow::Result<Mesh> {
            let d = decimate(
                &m.v,
                &m.f,
                &DecimateOptions {
                    target_faces: faces,
                    ..Default::default()
                },
            )?;
            Ok(Mesh::new(d.vertices(&m.v), d.faces))
        };
        let fine = if large {
            Some(decimated(&cleaned.mesh, mr.fine_max_faces)?)
        } else {
            None
        };
        let proxy = decimated(fine.as_ref().unwrap_or(&cleaned.mesh), mr.proxy_faces)?;
        Ok(Self {
            fine,
            proxy,
            decimate_s: t.elapsed().as_secs_f64(),
            source_hash: mesh_hash(source),
            settings: (mr.proxy_faces, mr.fine_max_faces),
        })
    }

    /// Whether it was made from `source` (same vertices and faces) with these settings.
    pub fn fits(&self, source: &Mesh, mr: &stablescore_register::config::MultiresConfig) -> bool {
        self.settings == (mr.proxy_faces, mr.fine_max_faces)
            && self.source_hash == mesh_hash(source)
    }
}

/// FNV-1a over the vertex coordinates' bits and the face indices.
fn mesh_hash(m: &Mesh) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        h ^= x;
        h = h.wrapping_mul(0x0100_0000_01b3);
    };
    eat(m.v.len() as u64);
    for p in &m.v {
        for c in p.to_array() {
            eat(c.to_bits());
        }
    }
    eat(m.f.len() as u64);
    for &i in m.f.iter().flatten() {
        eat(u64::from(i));
    }
    h
}

/// What the job returns besides the registration itself.
pub struct PipelineOutput {
    pub result: RegistrationResult,
    /// Per view: source and target renders (unit frame) and the semantic flow (empty
    /// without flow guidance).
    pub source_views: Vec<ViewImage>,
    pub target_views: Vec<ViewImage>,
    pub flows: Vec<SemanticFlow>,
    pub cameras: Vec<Camera>,
    /// Seconds per stage.
    pub timings: BTreeMap<String, f64>,
    /// The initial rotation applied to the source, when searched.
    pub rotation: Option<RotationChoice>,
    /// The outcome of the full orientation search, when run.
    pub orientation: Option<OrientationChoice>,
    /// Number of 3D vertex matches (`corr3d` guidance).
    pub corr3d_matches: usize,
    /// The spectrally refined maps (forward: per source vertex a target point; backward:
    /// per target vertex a source point), when [`PipelineConfig::spectral`] is set.
    pub refined_maps: Option<(Vec<SurfacePoint>, Vec<SurfacePoint>)>,
    /// The registered vertices before the patch fit, when it ran (benchmarks compare both).
    pub before_patch_fit: Option<Vec<DVec3>>,
}

/// Whether `m` carries an appearance the RGB renders can show: a UV texture (with UVs for
/// every face) or one colour per vertex.
pub fn has_appearance(m: &Mesh) -> bool {
    m.has_texture_layout() || m.has_vertex_colors()
}

/// Lambert-shaded colour renders of `m` (texture or vertex colours) under every camera, in
/// `[0, 1]` (the model's "RGB" input).
pub fn render_rgb_views(m: &Mesh, cameras: &[Camera]) -> Vec<ViewImage> {
    let light = render::Light::default();
    cameras
        .iter()
        .map(|cam| {
            let raster = render::rasterize(&m.v, &m.f, cam);
            let pixels = render::rgb(&raster, m, cam, &light)
                .into_iter()
                .map(|c| c.map(|x| x.clamp(0.0, 1.0)))
                .collect();
            ViewImage {
                width: raster.width as usize,
                height: raster.height as usize,
                pixels,
                mask: raster.face.iter().map(|&x| x != BACKGROUND).collect(),
            }
        })
        .collect()
}

/// What the 2D model sees: normal maps, or colour renders of these unit-frame meshes (same
/// geometry as the rasterized ones, with their textures or colours).
#[derive(Clone, Copy)]
pub(crate) enum Input<'a> {
    Normal,
    Rgb(&'a Mesh, &'a Mesh),
}

/// Checks both meshes can be shown to a model of kind `kind`.
fn check_input(kind: ImageKind, source: &Mesh, target: &Mesh) -> anyhow::Result<()> {
    if kind == ImageKind::Rgb {
        for (m, what) in [(source, "source"), (target, "target")] {
            anyhow::ensure!(
                has_appearance(m),
                "the 2D model takes RGB renders, but the {what} mesh has neither a UV texture \
                 nor vertex colours (use a model trained on normal maps, or give the {what} \
                 an appearance)"
            );
        }
    }
    Ok(())
}

/// The shared camera rig of `src` and `tgt` (unit frames) at `size` pixels, and both meshes'
/// rasterizations and model inputs under it.
#[allow(clippy::type_complexity)]
pub(crate) fn render_pair(
    src: &Mesh,
    tgt: &Mesh,
    views: &[(f64, f64)],
    size: u32,
    input: Input,
) -> anyhow::Result<(
    Vec<Camera>,
    Vec<(Raster, ViewImage)>,
    Vec<(Raster, ViewImage)>,
)> {
    let rig_cfg = RigConfig {
        width: size,
        height: size,
        ..Default::default()
    };
    let rig = ViewRig::for_meshes(&[src, tgt], views, &rig_cfg)?;
    let cameras = rig.cameras.clone();
    let (mut s, mut t) = rayon::join(
        || render_views(&src.v, &src.f, &cameras),
        || render_views(&tgt.v, &tgt.f, &cameras),
    );
    if let Input::Rgb(sa, ta) = input {
        let (si, ti) = rayon::join(
            || render_rgb_views(sa, &cameras),
            || render_rgb_views(ta, &cameras),
        );
        for (x, img) in s.iter_mut().zip(si) {
            x.1 = img;
        }
        for (x, img) in t.iter_mut().zip(ti) {
            x.1 = img;
        }
    }
    Ok((cameras, s, t))
}

/// Scores the candidate rotations of `search` for the source `src` against `tgt` (both in
/// their unit frames, with their appearance for an RGB model) and returns the best (ties:
/// the earlier candidate, i.e. no rotation).
pub fn search_rotation(
    src: &Mesh,
    tgt: &Mesh,
    model: &LoadedModel,
    cfg: &PipelineConfig,
    search: &RotationSearch,
    infer_device: &Device,
) -> anyhow::Result<RotationChoice> {
    anyhow::ensure!(
        search.yaw_steps >= 1,
        "rotation search needs yaw_steps >= 1"
    );
    let mut candidates = Vec::new();
    for flipped in [false, true] {
        if flipped && !search.flip {
            continue;
        }
        for k in 0..search.yaw_steps {
            let yaw = 360.0 * k as f64 / search.yaw_steps as f64;
            let score = consistency_score(
                src,
                tgt,
                candidate_rotation(yaw, flipped),
                model,
                cfg,
                &cfg.views,
                cfg.render_size,
                &search.consensus,
                infer_device,
            )?;
            candidates.push((yaw, flipped, score));
        }
    }
    let best = candidates
        .iter()
        .copied()
        .fold(None::<(f64, bool, f64)>, |acc, c| match acc {
            Some(a) if a.2 >= c.2 => Some(a),
            _ => Some(c),
        })
        .expect("at least one candidate");
    Ok(RotationChoice {
        yaw_deg: best.0,
        flipped: best.1,
        score: best.2,
        candidates,
    })
}

/// Renders `v`/`f` as two-sided camera-space normal maps (the model's "Normal" input) under
/// every camera, with the rasterization kept for the flow loss.
pub fn render_views(v: &[DVec3], f: &[[u32; 3]], cameras: &[Camera]) -> Vec<(Raster, ViewImage)> {
    cameras
        .iter()
        .map(|cam| {
            let raster = render::rasterize(v, f, cam);
            let mut normal = render::normal_map(&raster, v, f, cam, true);
            render::face_camera(&mut normal, &raster);
            let mask = raster.face.iter().map(|&x| x != BACKGROUND).collect();
            let view = ViewImage {
                width: raster.width as usize,
                height: raster.height as usize,
                pixels: normal,
                mask,
            };
            (raster, view)
        })
        .collect()
}

/// Registers `source` onto `target`. `device` runs the registration (autodiff), and
/// `infer_device` the 2D model (plain). `model` is needed for flow guidance.
///
/// With `cfg.refine_rounds = k > 0` the iterations are split into `k + 1` stages: after each
/// stage the *deformed* source is re-rendered and matched to the target again, and the next
/// stage registers that deformed mesh (source topology) with the new flows. Once the poses
/// roughly agree, the 2D matches are between near-identical views and so more reliable
/// than the first ones.
pub fn run_pipeline(
    source: &Mesh,
    target: &Mesh,
    model: Option<&LoadedModel>,
    cfg: &PipelineConfig,
    device: Device,
    infer_device: &Device,
    control: &RunControl,
) -> anyhow::Result<PipelineOutput> {
    if cfg.oracle.is_some() {
        anyhow::ensure!(
            cfg.up == UpAxis::PosY
                && cfg.rotation_search.is_none()
                && cfg.orientation.as_ref().is_none_or(|o| o.quick)
                && cfg.refine_rounds == 0
                && cfg.guidance == Guidance::Flow,
            "the oracle flow needs the flow guidance on the meshes as given (no rotation or orientation search, no refinement stages, +Y up)"
        );
    }
    // The default orientation handling also stands a source from a Z-up tool upright
    // (both meshes turned, as with `up`), before the target is turned to face like it.
    if cfg.up == UpAxis::PosY
        && model.is_some()
        && cfg.oracle.is_none()
        && let Some(o) = cfg.orientation.as_ref().filter(|o| o.quick)
        && let Some(up) = crate::orientation::source_up_axis(source, o)
    {
        let inner = PipelineConfig { up, ..cfg.clone() };
        let mut out = run_pipeline(source, target, model, &inner, device, infer_device, control)?;
        if let Some(c) = &mut out.orientation {
            c.source_up = if up == UpAxis::PosX { "+x" } else { "+z" }.to_string();
        }
        return Ok(out);
    }
    if cfg.up != UpAxis::PosY {
        // Turn both meshes so the given up axis is +Y, run, and turn the results back.
        let u = cfg.up.to_y_up();
        let turn = |m: &Mesh| Mesh {
            v: m.v.iter().map(|p| u * *p).collect(),
            ..m.clone()
        };
        let inner = PipelineConfig {
            up: UpAxis::PosY,
            ..cfg.clone()
        };
        let mut out = run_pipeline(
            &turn(source),
            &turn(target),
            model,
            &inner,
            device,
            infer_device,
            control,
        )?;
        let ut = u.transpose();
        for p in &mut out.result.vertices {
            *p = ut * *p;
        }
        out.result.target_frame = Similarity::unit_frame(&target.v, &target.f);
        return Ok(out);
    }
    let job = Job {
        model,
        cfg,
        device,
        infer_device,
        control,
    };
    // The cheap default orientation handling (`quick`) steps aside where it cannot run:
    // without a 2D model, and for the oracle flows (the meshes as given).
    let orientation = cfg
        .orientation
        .as_ref()
        .filter(|o| !(o.quick && (model.is_none() || cfg.oracle.is_some())));
    let mut out = match (orientation, &cfg.rotation_search) {
        (Some(o), _) => job.with_orientation_search(source, target, o)?,
        (None, Some(search)) => job.with_rotation_search(source, target, search)?,
        (None, None) => job.resolutions(source, target)?,
    };
    // The spectral refinement (opt-in) continues the registration's own Jacobians and
    // replaces the registered mesh: it takes the place of the patch fit.
    if let Some(pc) = &cfg.patch_fit
        && cfg.spectral.is_none()
        && !out.result.stopped_early
    {
        let fit = fit_patches(source, target, &out.result.vertices, pc)?;
        out.before_patch_fit = Some(std::mem::replace(&mut out.result.vertices, fit.vertices));
        // The registration's Jacobian field no longer describes the vertices.
        out.result.field = None;
        let r = &fit.report;
        for (k, v) in [
            ("patch_fit_s", r.seconds),
            ("patch_fit_patches", r.patches as f64),
            ("patch_fit_turned", r.turned as f64),
            ("patch_fit_score", r.mean_score),
            ("patch_fit_shift", r.mean_shift),
        ] {
            out.timings.insert(k.to_string(), v);
        }
    }
    if let Some(sc) = &cfg.spectral {
        let t = Instant::now();
        // The final stage continues the registration's own Jacobians, which describe a map
        // of the input source onto the input target only without rotation search and
        // refinement stages; otherwise only the maps are refined.
        let sc = SpectralConfig {
            final_iterations: if cfg.rotation_search.is_none()
                && out.orientation.as_ref().is_none_or(|o| o.angle_deg == 0.0)
                && cfg.refine_rounds == 0
            {
                sc.final_iterations
            } else {
                0
            },
            ..sc.clone()
        };
        let r = refine_spectral(
            source,
            target,
            &out.result,
            &cfg.register,
            &sc,
            job.device.clone(),
            control,
        )?;
        for (k, v) in r.timings {
            out.timings.insert(format!("spectral_{k}"), v);
        }
        out.timings
            .insert("spectral_s".to_string(), t.elapsed().as_secs_f64());
        out.result.vertices = r.vertices;
        out.refined_maps = Some((r.forward, r.backward));
    }
    Ok(out)
}

/// What every stage of one [`run_pipeline`] call shares.
struct Job<'a> {
    model: Option<&'a LoadedModel>,
    cfg: &'a PipelineConfig,
    device: Device,
    infer_device: &'a Device,
    control: &'a RunControl,
}

/// The semantic guidance of one stage: the loss term and what it was made from.
struct Guide {
    loss: Box<dyn stablescore_register::Loss>,
    prior: Option<Prior>,
    record: GuideRecord,
}

/// The layout prior's pull: its term, starting weight and the share of the run over which
/// the weight fades to 0.
struct Prior {
    loss: Box<dyn stablescore_register::Loss>,
    weight: f64,
    fade: f64,
}

/// What a guidance term was made from (reported in [`PipelineOutput`]).
#[derive(Default)]
struct GuideRecord {
    source_views: Vec<ViewImage>,
    target_views: Vec<ViewImage>,
    flows: Vec<SemanticFlow>,
    cameras: Vec<Camera>,
    corr3d_matches: usize,
}

/// Both meshes rendered under the shared rig (unit frames) for the 2D model.
struct Renders {
    cameras: Vec<Camera>,
    source_rasters: Vec<Raster>,
    source_images: Vec<ViewImage>,
    target_rasters: Vec<Raster>,
    target_images: Vec<ViewImage>,
}

impl Job<'_> {
    /// The 2D model, required for semantic guidance and the rotation search.
    fn model(&self, what: &str) -> anyhow::Result<&LoadedModel> {
        self.model
            .ok_or_else(|| anyhow::anyhow!("{what} needs a 2D model"))
    }

    /// The candidate rotation R turns the source to face like the target. The *target* is
    /// turned by R^T instead (about its centre), so the camera rig keeps seeing the source
    /// (the mesh the user supplies as the reference, usually facing the front view) as it
    /// is; the registered vertices are turned back by R at the end. Correspondences are
    /// barycentric on the target's faces, which the rotation does not change.
    fn with_rotation_search(
        &self,
        source: &Mesh,
        target: &Mesh,
        search: &RotationSearch,
    ) -> anyhow::Result<PipelineOutput> {
        let model = self.model("the rotation search")?;
        let t = Instant::now();
        let sf = Similarity::unit_frame(&source.v, &source.f);
        let tf = Similarity::unit_frame(&target.v, &target.f);
        let choice = search_rotation(
            &sf.map_mesh(source),
            &tf.map_mesh(target),
            model,
            self.cfg,
            search,
            self.infer_device,
        )?;
        let search_s = t.elapsed().as_secs_f64();
        let mut out = self.turned(source, target, choice.matrix())?;
        out.timings
            .insert("rotation_search_s".to_string(), search_s);
        out.rotation = Some(choice);
        Ok(out)
    }

    /// [`with_rotation_search`](Self::with_rotation_search) with the full
    /// [`OrientationSearch`].
    fn with_orientation_search(
        &self,
        source: &Mesh,
        target: &Mesh,
        search: &OrientationSearch,
    ) -> anyhow::Result<PipelineOutput> {
        let model = self.model("the orientation search")?;
        let t = Instant::now();
        let sf = Similarity::unit_frame(&source.v, &source.f);
        let tf = Similarity::unit_frame(&target.v, &target.f);
        let choice = search_orientation(
            &sf.map_mesh(source),
            &tf.map_mesh(target),
            model,
            self.cfg,
            search,
            self.infer_device,
        )?;
        let search_s = t.elapsed().as_secs_f64();
        let mut out = if choice.angle_deg == 0.0 {
            self.resolutions(source, target)?
        } else {
            self.turned(source, target, choice.matrix())?
        };
        out.timings
            .insert("orientation_search_s".to_string(), search_s);
        out.orientation = Some(choice);
        Ok(out)
    }

    /// Registers `source` onto `target` turned by `r^T` about its centre (`r` turns the
    /// source to face like the target), and turns the registered vertices back by `r`.
    fn turned(&self, source: &Mesh, target: &Mesh, r: DMat3) -> anyhow::Result<PipelineOutput> {
        let tf = Similarity::unit_frame(&target.v, &target.f);
        let turned = Mesh {
            v: target
                .v
                .iter()
                .map(|p| tf.from_unit(r.transpose() * tf.to_unit(*p)))
                .collect(),
            ..target.clone()
        };
        let mut out = self.resolutions(source, &turned)?;
        let tf_turned = Similarity::unit_frame(&turned.v, &turned.f);
        for p in &mut out.result.vertices {
            *p = tf.from_unit(r * tf_turned.to_unit(*p));
        }
        out.result.target_frame = tf;
        Ok(out)
    }

    /// The refinement stages (one without `refine_rounds`).
    fn stages(&self, source: &Mesh, target: &Mesh) -> anyhow::Result<PipelineOutput> {
        let cfg = self.cfg;
        let stages = cfg.refine_rounds + 1;
        if stages == 1 || cfg.guidance == Guidance::None {
            return self.stage(source, target, self.control, None);
        }
        let total = self.control.iterations.unwrap_or(cfg.register.iterations);
        anyhow::ensure!(
            total >= stages,
            "{total} iterations cannot be split into {stages} refinement stages"
        );
        let mut current = source.clone();
        let mut timings = BTreeMap::new();
        let mut iterations_run = 0;
        for stage in 0..stages {
            let iters = total / stages + usize::from(stage < total % stages);
            let ctl = RunControl {
                iterations: Some(iters),
                ..self.control.clone()
            };
            let mut out = self.stage(&current, target, &ctl, None)?;
            for (k, v) in &out.timings {
                *timings.entry(k.clone()).or_insert(0.0) += v;
            }
            iterations_run += out.result.iterations_run;
            if stage + 1 == stages || out.result.stopped_early {
                out.result.iterations_run = iterations_run;
                out.timings = timings;
                out.timings
                    .insert("refine_stages".to_string(), (stage + 1) as f64);
                return Ok(out);
            }
            current = Mesh {
                v: out.result.vertices.clone(),
                ..source.clone()
            };
        }
        unreachable!("the last stage returns")
    }

    /// The coarse-to-fine schedule ([`MultiresConfig`]): the refinement stages on a
    /// decimated proxy of the source, its deformation carried to the full source, and a
    /// short full-resolution stage. Plain [`stages`](Self::stages) when it is off or the
    /// source is small.
    fn resolutions(&self, source: &Mesh, target: &Mesh) -> anyhow::Result<PipelineOutput> {
        let mr = &self.cfg.register.multires;
        let total = self
            .control
            .iterations
            .unwrap_or(self.cfg.register.iterations);
        if mr.proxy_faces == 0
            || source.f.len() * 2 < mr.proxy_faces * 3
            || self.cfg.register.deform != stablescore_register::DeformKind::Jacobian
            || total < 2 * mr.fine_iterations.max(1)
        {
            return self.stages(source, target);
        }
        // Reused when made beforehand for this source (decimate_s is then 0).
        let (prep, decimate_s) = match &self.cfg.prepared {
            Some(p) if p.fits(source, mr) => (p.clone(), 0.0),
            _ => {
                let p = SourcePreparation::new(source, mr)?;
                let s = p.decimate_s;
                (std::sync::Arc::new(p), s)
            }
        };
        let (fine_mesh, proxy) = (&prep.fine, &prep.proxy);

        // The proxy stage, with the sampling densities of the losses scaled to its size.
        let coarse_iters = total - mr.fine_iterations;
        let coarse_ctl = RunControl {
            iterations: Some(coarse_iters),
            ..self.control.clone()
        };
        let mut coarse_cfg = self.cfg.clone();
        if mr.proxy_target_samples > 0 {
            coarse_cfg.register.chamfer.target_samples = mr.proxy_target_samples;
        }
        if mr.proxy_flow_pixels > 0 {
            coarse_cfg.max_pixels_per_view = mr.proxy_flow_pixels;
        }
        let coarse_job = Job {
            cfg: &coarse_cfg,
            control: &coarse_ctl,
            ..self.clone_ref()
        };
        let mut coarse = coarse_job.stages(proxy, target)?;
        let mut fine_filter = self.cfg.geodesic_filter;
        if let (Some(rc), Some(g)) = (&self.cfg.retry, &self.cfg.geodesic_filter)
            && let Some(&reference) = coarse.timings.get("geo_inlier_distortion")
            && reference > 0.0
            && !coarse.result.stopped_early
        {
            let t = Instant::now();
            let d1 = registration_distortion(proxy, &coarse.result.vertices, target, rc.samples)?;
            let mut checks = vec![
                ("check_distortion", d1),
                ("check_reference", reference),
                ("check_s", t.elapsed().as_secs_f64()),
            ];
            if d1 > rc.ratio * reference {
                let t = Instant::now();
                let strict = GeodesicFilterConfig {
                    near_anchors: rc.near_anchors,
                    near_agreement: rc.near_agreement,
                    ..*g
                };
                let retry_cfg = PipelineConfig {
                    geodesic_filter: Some(strict),
                    ..coarse_cfg.clone()
                };
                let retry_job = Job {
                    cfg: &retry_cfg,
                    control: &coarse_ctl,
                    ..self.clone_ref()
                };
                let second = retry_job.stages(proxy, target)?;
                let d2 =
                    registration_distortion(proxy, &second.result.vertices, target, rc.samples)?;
                let kept = d2 < d1 && !second.result.stopped_early;
                checks.push(("retry_distortion", d2));
                checks.push(("retry_kept", if kept { 1.0 } else { 0.0 }));
                checks.push(("retry_s", t.elapsed().as_secs_f64()));
                if kept {
                    coarse = second;
                    fine_filter = Some(strict);
                }
            }
            for (k, v) in checks {
                coarse.timings.insert(k.to_string(), v);
            }
        }
        let carry = ProxyDeformation::of(proxy, &coarse.result)?;
        // Stopped during the proxy stage: the full stage sees the stop at once and returns
        // the carried deformation.

        let fine_cfg = PipelineConfig {
            register: RegisterConfig {
                learning_rate: self.cfg.register.learning_rate * mr.fine_lr_scale,
                lambda_identity_start: self.cfg.register.lambda_identity_end,
                ..self.cfg.register.clone()
            },
            geodesic_filter: fine_filter,
            layout_prior: None,
            ..self.cfg.clone()
        };
        let fine_ctl = RunControl {
            iterations: Some(mr.fine_iterations),
            ..self.control.clone()
        };
        let fine_job = Job {
            cfg: &fine_cfg,
            control: &fine_ctl,
            ..self.clone_ref()
        };
        let fine_source = fine_mesh.as_ref().unwrap_or(source);
        let mut out = fine_job.stage(fine_source, target, &fine_ctl, Some(&carry))?;
        let mut timings = BTreeMap::new();
        if let Some(mid) = fine_mesh {
            // The full source follows the fine stage's deformation through its own Poisson
            // system: one solve, no optimisation (and no guidance) at full resolution.
            let t = Instant::now();
            let carry = ProxyDeformation::of(mid, &out.result)?;
            let full_ctl = RunControl {
                iterations: Some(0),
                ..self.control.clone()
            };
            let mut full = fine_job.stage(source, target, &full_ctl, Some(&carry))?;
            full.result.iterations_run = out.result.iterations_run;
            full.result.stopped_early = out.result.stopped_early;
            full.result.converged_at = out.result.converged_at;
            full.result.final_losses = std::mem::take(&mut out.result.final_losses);
            full.result.history = std::mem::take(&mut out.result.history);
            full.result.timings = out.result.timings.clone();
            for (k, v) in &full.timings {
                timings.insert(format!("full_{k}"), *v);
            }
            timings.insert("full_s".to_string(), t.elapsed().as_secs_f64());
            timings.insert("fine_faces".to_string(), mid.f.len() as f64);
            full.source_views = std::mem::take(&mut out.source_views);
            full.target_views = std::mem::take(&mut out.target_views);
            full.flows = std::mem::take(&mut out.flows);
            full.cameras = std::mem::take(&mut out.cameras);
            // The fine stage's views, flows and timings describe the guided run.
            full.timings = std::mem::take(&mut out.timings);
            out = full;
        }
        timings.insert("decimate_s".to_string(), decimate_s);
        timings.insert("proxy_faces".to_string(), proxy.f.len() as f64);
        for (k, v) in &coarse.timings {
            timings.insert(format!("proxy_{k}"), *v);
        }
        let rt = &coarse.result.timings;
        timings.insert("proxy_iteration_ms".to_string(), rt.iteration_ms);
        for (k, v) in [
            ("solve", rt.solve_ms),
            ("regularizers", rt.regularizers_ms),
            ("backward", rt.backward_ms),
            ("optimizer", rt.optimizer_ms),
        ]
        .into_iter()
        .chain(rt.losses_ms.iter().map(|(k, v)| (k.as_str(), *v)))
        {
            timings.insert(format!("proxy_{k}_ms"), v);
        }
        for (k, v) in &out.timings {
            timings.insert(format!("fine_{k}"), *v);
        }
        out.timings = timings;
        out.result.iterations_run += coarse.result.iterations_run;
        Ok(out)
    }

    /// A copy of the shared references (for a job with other settings).
    fn clone_ref(&self) -> Job<'_> {
        Job {
            model: self.model,
            cfg: self.cfg,
            device: self.device.clone(),
            infer_device: self.infer_device,
            control: self.control,
        }
    }

    /// One registration: set-up (started from `carry` when given), the guidance term, the
    /// run.
    fn stage(
        &self,
        source: &Mesh,
        target: &Mesh,
        control: &RunControl,
        carry: Option<&ProxyDeformation>,
    ) -> anyhow::Result<PipelineOutput> {
        let mut timings = BTreeMap::new();
        let t = Instant::now();
        let mut reg = Registrar::new(
            source,
            target,
            self.cfg.register.clone(),
            self.device.clone(),
            ("source", "target"),
        )?;
        if let Some(c) = carry {
            let field = carry_over(c, &reg)?;
            reg.start_from(field)?;
        }
        timings.insert("setup_s".to_string(), t.elapsed().as_secs_f64());
        let guide = match self.cfg.guidance {
            // A carried deformation with no iterations to run needs no guidance.
            _ if control.iterations == Some(0) && carry.is_some() => None,
            Guidance::None => None,
            Guidance::Flow | Guidance::Corr3d => {
                Some(self.guidance(&reg, source, target, &mut timings)?)
            }
        };
        let record = match guide {
            Some(g) => {
                reg.add_loss(self.cfg.register.lambda_flow, g.loss);
                if let Some(p) = g.prior {
                    reg.add_fading_loss(p.weight, p.fade, p.loss);
                }
                g.record
            }
            None => GuideRecord::default(),
        };
        let t = Instant::now();
        let result = reg.run(control)?;
        timings.insert("register_s".to_string(), t.elapsed().as_secs_f64());
        Ok(PipelineOutput {
            result,
            source_views: record.source_views,
            target_views: record.target_views,
            flows: record.flows,
            cameras: record.cameras,
            timings,
            rotation: None,
            orientation: None,
            corr3d_matches: record.corr3d_matches,
            refined_maps: None,
            before_patch_fit: None,
        })
    }

    /// Renders both meshes (unit frames of `reg`) for the 2D model: normal maps, or colour
    /// renders of the input meshes' appearance for an RGB model.
    fn render(
        &self,
        model: &LoadedModel,
        reg: &Registrar,
        source: &Mesh,
        target: &Mesh,
    ) -> anyhow::Result<Renders> {
        let kind = model.config.image_kind;
        check_input(kind, source, target)?;
        let src = Mesh::new(reg.source_vertices().to_vec(), reg.source_faces().to_vec());
        let tgt = Mesh::new(reg.target_vertices().to_vec(), reg.target_faces().to_vec());
        let appearance = (kind == ImageKind::Rgb).then(|| {
            (
                reg.source_frame().map_mesh(source),
                reg.target_frame().map_mesh(target),
            )
        });
        let input = match &appearance {
            Some((a, b)) => Input::Rgb(a, b),
            None => Input::Normal,
        };
        let (cameras, s, t) =
            render_pair(&src, &tgt, &self.cfg.views, self.cfg.render_size, input)?;
        let (source_rasters, source_images) = s.into_iter().unzip();
        let (target_rasters, target_images) = t.into_iter().unzip();
        Ok(Renders {
            cameras,
            source_rasters,
            source_images,
            target_rasters,
            target_images,
        })
    }

    /// The guidance term of the configured kind (semantic flow, or 3D matches).
    fn guidance(
        &self,
        reg: &Registrar,
        source: &Mesh,
        target: &Mesh,
        timings: &mut BTreeMap<String, f64>,
    ) -> anyhow::Result<Guide> {
        let model = self.model("semantic guidance")?;
        let t = Instant::now();
        let renders = self.render(model, reg, source, target)?;
        timings.insert("render_s".to_string(), t.elapsed().as_secs_f64());
        match self.cfg.guidance {
            Guidance::Corr3d => self.corr3d_guidance(model, reg, renders, timings),
            _ => self.flow_guidance(model, reg, renders, timings),
        }
    }

    /// The paper's Diff3F-style baseline: embeddings back-projected to the vertices and
    /// matched in 3D.
    fn corr3d_guidance(
        &self,
        model: &LoadedModel,
        reg: &Registrar,
        r: Renders,
        timings: &mut BTreeMap<String, f64>,
    ) -> anyhow::Result<Guide> {
        let cfg = self.cfg;
        let t = Instant::now();
        let views: Vec<&ViewImage> = r.source_images.iter().chain(&r.target_images).collect();
        let grids = embedding_grids(
            model,
            &views,
            cfg.flow.match_size,
            cfg.flow.batch,
            self.infer_device,
        )?;
        let k = r.source_images.len();
        let (sv, sf) = (reg.source_vertices(), reg.source_faces());
        let (tv, tf) = (reg.target_vertices(), reg.target_faces());
        let (se, te) = rayon::join(
            || back_project(sv.len(), sf, &r.source_rasters, &grids[..k]),
            || back_project(tv.len(), tf, &r.target_rasters, &grids[k..]),
        );
        let matches = match_vertices(
            &se?,
            sv,
            &te?,
            cfg.corr3d_cycle_tolerance,
            self.infer_device,
        );
        let loss = Corr3dLoss::new(&matches, tv, cfg.register.chamfer.eps, &self.device)?;
        timings.insert("corr3d_s".to_string(), t.elapsed().as_secs_f64());
        Ok(Guide {
            loss: Box::new(loss),
            prior: None,
            record: GuideRecord {
                source_views: r.source_images,
                target_views: r.target_images,
                flows: Vec::new(),
                cameras: r.cameras,
                corr3d_matches: matches.len(),
            },
        })
    }

    /// The paper's method: multi-view semantic flow (optionally filtered by the multi-view
    /// consensus) as a 2D flow loss.
    fn flow_guidance(
        &self,
        model: &LoadedModel,
        reg: &Registrar,
        r: Renders,
        timings: &mut BTreeMap<String, f64>,
    ) -> anyhow::Result<Guide> {
        let cfg = self.cfg;
        let t = Instant::now();
        let pairs: Vec<(&ViewImage, &ViewImage)> =
            r.source_images.iter().zip(&r.target_images).collect();
        let (sv, sf) = (reg.source_vertices(), reg.source_faces());
        let mut grids = None;
        let mut flows = match &cfg.oracle {
            Some(o) => {
                let truth = o.truth_of(sv, &reg.source_frame(), &reg.target_frame());
                o.flows(sf, &truth, &r.cameras, &r.source_rasters, &r.target_rasters)
            }
            None => {
                let g = pair_grids(model, &pairs, &cfg.flow, self.infer_device)?;
                let f = flows_from_grids(&g, &pairs, &cfg.flow, self.infer_device);
                grids = Some(g);
                f
            }
        };
        timings.insert("flow_s".to_string(), t.elapsed().as_secs_f64());
        let filtered = cfg.consensus.is_some() || cfg.geodesic_filter.is_some();
        let before = match &cfg.match_truth {
            Some(truth) if filtered => Some(wrong_matches(truth, reg, &r, &flows)),
            _ => None,
        };
        if let Some(c) = &cfg.consensus {
            let t = Instant::now();
            let keep = multiview_consensus(
                &r.source_rasters,
                sv,
                sf,
                &r.target_rasters,
                reg.target_vertices(),
                reg.target_faces(),
                &flows,
                c,
            );
            keep_only(&mut flows, &keep);
            timings.insert("consensus_s".to_string(), t.elapsed().as_secs_f64());
        }
        let mut prior = None;
        if let Some(g) = &cfg.geodesic_filter {
            let t = Instant::now();
            let (keep, report, anchors) = geodesic_consistency(
                &r.source_rasters,
                sv,
                sf,
                &r.target_rasters,
                reg.target_vertices(),
                reg.target_faces(),
                &flows,
                g,
            )?;
            // Pixels the filter drops (valid before, not after): the re-matching's work.
            let dropped: Vec<Vec<bool>> = flows
                .iter()
                .zip(&keep)
                .map(|(fl, k)| fl.valid.iter().zip(k).map(|(&v, &ok)| v && !ok).collect())
                .collect();
            keep_only(&mut flows, &keep);
            timings.insert("geo_s".to_string(), t.elapsed().as_secs_f64());
            timings.insert("geo_votes".to_string(), report.votes as f64);
            timings.insert("geo_kept".to_string(), report.kept as f64);
            timings.insert(
                "geo_inlier_anchors".to_string(),
                report.inlier_anchors as f64,
            );
            timings.insert(
                "geo_inlier_distortion".to_string(),
                report.inlier_distortion,
            );
            if let (true, Some(anchors), Some(grids)) = (g.rematch, &anchors, &grids) {
                let t = Instant::now();
                let views: Vec<RematchView<'_>> = (0..pairs.len())
                    .map(|k| RematchView {
                        source_grid: &grids[2 * k],
                        target_grid: &grids[2 * k + 1],
                        source_raster: &r.source_rasters[k],
                        target_raster: &r.target_rasters[k],
                        source_view: &r.source_images[k],
                        target_view: &r.target_images[k],
                    })
                    .collect();
                let n = rematch_unmatched(
                    &views,
                    &mut flows,
                    &dropped,
                    sf,
                    reg.target_faces(),
                    anchors,
                    g,
                );
                timings.insert("geo_rematched".to_string(), n as f64);
                timings.insert("geo_rematch_s".to_string(), t.elapsed().as_secs_f64());
            }
            if let (Some(lp), Some(anchors)) = (&cfg.layout_prior, &anchors) {
                prior = self.layout_prior(reg, anchors, g, lp, timings)?;
            }
        }
        if let Some(truth) = &cfg.match_truth {
            let (n, wrong, err, coverage) = wrong_matches(truth, reg, &r, &flows);
            timings.insert("match_coverage".to_string(), coverage);
            timings.insert("match_votes".to_string(), n as f64);
            timings.insert("match_wrong".to_string(), wrong as f64);
            timings.insert("match_error".to_string(), err);
            if let Some((n0, w0, e0, _)) = before {
                timings.insert("match_votes_unfiltered".to_string(), n0 as f64);
                timings.insert("match_wrong_unfiltered".to_string(), w0 as f64);
                timings.insert("match_error_unfiltered".to_string(), e0);
            }
        }
        let targets: Vec<FlowTarget> = flows
            .par_iter()
            .map(|fl| FlowTarget::from_flow(fl, cfg.min_confidence))
            .collect();
        let loss = FlowLoss::new(
            sv,
            sf,
            &r.cameras,
            &r.source_rasters,
            &targets,
            cfg.max_pixels_per_view,
            &self.device,
        )?;
        Ok(Guide {
            loss: Box::new(loss),
            prior,
            record: GuideRecord {
                source_views: r.source_images,
                target_views: r.target_images,
                flows,
                cameras: r.cameras,
                corr3d_matches: 0,
            },
        })
    }

    /// The layout prior's pull ([`crate::layout_prior`]) from the filter's inlier anchors:
    /// the anchors checked on both meshes, every source vertex trilaterated, the placements
    /// as a 3D correspondence term (`None` when nothing could be placed). With
    /// `match_truth`, the anchors' and placements' errors go into `timings` (`prior_*`).
    fn layout_prior(
        &self,
        reg: &Registrar,
        anchors: &AnchorDistances,
        filter: &GeodesicFilterConfig,
        lp: &LayoutPriorConfig,
        timings: &mut BTreeMap<String, f64>,
    ) -> anyhow::Result<Option<Prior>> {
        let t = Instant::now();
        let keep = consistent_anchors(anchors, filter, lp.check_near, lp.check_share);
        let clean = select_anchors(anchors, &keep);
        let placements = trilaterate(&clean, filter, lp.near, lp.max_candidates);
        let matches = prior_matches(&placements, lp.max_residual);
        timings.insert("prior_anchors".to_string(), keep.len() as f64);
        timings.insert("prior_matches".to_string(), matches.len() as f64);
        let tv = reg.target_vertices();
        if let Some(truth) = &self.cfg.match_truth {
            let truth = truth.truth_of(
                reg.source_vertices(),
                &reg.source_frame(),
                &reg.target_frame(),
            );
            let off = |s: u32, t: u32| tv[t as usize].distance(truth[s as usize]);
            let wrong = |pairs: &[(u32, u32)]| {
                pairs
                    .iter()
                    .filter(|(s, t)| off(*s, *t) > WRONG_MATCH_DISTANCE)
                    .count() as f64
            };
            let d: Vec<f64> = matches.iter().map(|m| off(m.source, m.target)).collect();
            let n = d.len().max(1) as f64;
            let far = d.iter().filter(|&&x| x > WRONG_MATCH_DISTANCE).count() as f64;
            timings.insert("prior_anchors_in".to_string(), anchors.pairs.len() as f64);
            timings.insert("prior_anchors_in_wrong".to_string(), wrong(&anchors.pairs));
            timings.insert("prior_anchors_wrong".to_string(), wrong(&clean.pairs));
            timings.insert("prior_match_error".to_string(), d.iter().sum::<f64>() / n);
            timings.insert("prior_match_wrong".to_string(), far / n);
        }
        let prior = if matches.is_empty() {
            None
        } else {
            let loss = Corr3dLoss::new(&matches, tv, self.cfg.register.chamfer.eps, &self.device)?
                .named("layout_prior");
            Some(Prior {
                loss: Box::new(loss),
                weight: lp.weight,
                fade: lp.fade,
            })
        };
        timings.insert("prior_s".to_string(), t.elapsed().as_secs_f64());
        Ok(prior)
    }
}

/// Invalidates the flow pixels that `keep` (per view, per pixel) does not keep.
fn keep_only(flows: &mut [SemanticFlow], keep: &[Vec<bool>]) {
    for (fl, k) in flows.iter_mut().zip(keep) {
        for (valid, &ok) in fl.valid.iter_mut().zip(k) {
            *valid &= ok;
        }
    }
}

/// A flow match farther than this from the true point (unit frame of the target, area 1) is
/// counted as wrong by [`PipelineConfig::match_truth`] (about a hand's length).
pub const WRONG_MATCH_DISTANCE: f64 = 0.15;

/// `(matches, wrong matches, mean distance to the true point, share of the source's vertices
/// with a match)` of the flows' 3D votes against the ground truth (unit frame of the target).
fn wrong_matches(
    truth: &OracleMap,
    reg: &Registrar,
    r: &Renders,
    flows: &[SemanticFlow],
) -> (usize, usize, f64, f64) {
    let (sv, sf) = (reg.source_vertices(), reg.source_faces());
    let votes = flow_votes(
        &r.source_rasters,
        sv,
        sf,
        &r.target_rasters,
        reg.target_vertices(),
        reg.target_faces(),
        flows,
    );
    let true_points = truth.truth_of(sv, &reg.source_frame(), &reg.target_frame());
    let d: Vec<f64> = votes
        .iter()
        .map(|v| v.x.distance(true_points[v.s_vertex as usize]))
        .collect();
    let wrong = d.iter().filter(|&&x| x > WRONG_MATCH_DISTANCE).count();
    let mut seen = vec![false; sv.len()];
    for v in &votes {
        seen[v.s_vertex as usize] = true;
    }
    let coverage = seen.iter().filter(|s| **s).count() as f64 / sv.len().max(1) as f64;
    (
        votes.len(),
        wrong,
        d.iter().sum::<f64>() / d.len().max(1) as f64,
        coverage,
    )
}
