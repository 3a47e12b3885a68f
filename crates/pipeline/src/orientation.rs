//! Orientation search: which rotation of the source makes it face like the target, for
//! meshes that come from other tools (another up axis, facing another way, turned by any
//! angle). The 2D model only matches meshes seen from the same side, so every candidate is
//! scored by how well the semantic flows of its renders agree across views (the share of
//! source pixels passing [`multiview_consensus`]). The source stays upright in the renders;
//! the target is turned back by the candidate. Coarse to fine:
//!
//! 0. **Aligned fast path** ([`OrientationSearch::auto`], the default of `register`): when
//!    both meshes' longest principal axes are near the vertical, the identity is scored
//!    against the quarter and half yaws and the two upside-down turns on the coarse rig (the
//!    half yaw, which the coarse rig hardly tells from the identity, again on the full rig);
//!    a clear lead keeps the meshes as they are, about 1-3 s. A clear lead of the half yaw
//!    (over those and the eighth yaws on the coarse rig, and over the identity by
//!    `turn_prior` on the full rig) keeps the half turn, refined about the vertical
//!    (`quick_half_turn`), about 1 s.
//! 1. **Candidates**: with a clear long axis (humans are tall) the turns taking the source's
//!    long axis onto the target's, either sign, at `yaw_steps` yaws about it (the axes
//!    snapped to the nearest coordinate axis, and unsnapped when one is more than
//!    `raw_axis_min_deg` off it); otherwise the
//!    24 axis-aligned rotations (every up axis x four yaws). Both with the 4 rotations
//!    aligning the principal axes of the two meshes (area-weighted covariance; they catch
//!    turns that are not multiples of 90 degrees).
//! 2. **Coarse score** of every candidate on a few low-resolution views.
//! 3. The best `keep` (more than 30 degrees apart) re-scored with the full view rig; then
//!    the best turned about its vertical axis by `refine_yaw_deg`, step by step.
//!
//! With intrinsic proposals on ([`crate::intrinsic_orientation`], pose-blind rigid fits
//! of geodesic maps; the plan turns them on for files whose up axis had to be detected),
//! the proposals join the candidates, only candidates within `radius_deg` of one are
//! scored, the best near each proposal gets a full score and the choice is made among
//! them, and the fast path and the identity prior apply only when the identity is near
//! one.
//!
//! 4. The identity prior (a turn must beat the identity by `turn_prior`) and the
//!    **margin**: best score minus the best score of a candidate more than 30 degrees away
//!    (full rig); below `thin_margin` the choice is flagged as uncertain.

use burn::prelude::Device;
use glam::{DMat3, DVec3};
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_mesh::linalg::{rotation_between, sym_eigen3};

use crate::geodesic_sketch::GeodesicSketch;
use crate::intrinsic_orientation::{intrinsic_proposals, settle_ranking};
use crate::orientation_scorer::Scorer;
pub use crate::plan::OrientationSearch;
use crate::plan::{Plan, UpAxis};

/// Samples of each mesh's [`GeodesicSketch`].
pub const SKETCH_SAMPLES: usize = 128;

/// One scored candidate.
#[derive(Clone, Debug, serde::Serialize)]
pub struct OrientationCandidate {
    /// "axis", "up-axis", "principal" or "refined".
    pub kind: String,
    /// Row-major rotation turning the source to face like the target.
    pub rotation: [[f64; 3]; 3],
    /// Angle from the identity, degrees.
    pub angle_deg: f64,
    pub coarse_score: Option<f64>,
    pub full_score: Option<f64>,
    /// An intrinsic proposal's map distortion ([`intrinsic_proposals`]).
    pub proposal_distortion: Option<f64>,
    /// Its map's orientation agreement (negative: mirrored).
    pub proposal_orientation: Option<f64>,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct OrientationChoice {
    pub kind: String,
    pub rotation: [[f64; 3]; 3],
    pub angle_deg: f64,
    /// Full-rig consistency score of the kept rotation.
    pub score: f64,
    /// Its lead over the best candidate more than 30 degrees away.
    pub margin: f64,
    /// `margin < thin_margin`: the choice is uncertain.
    pub thin: bool,
    /// How it was decided: "aligned" (the fast path kept the identity), "up-axis search"
    /// (candidates about the long axis) or "full search".
    pub path: String,
    /// The meshes' variance ratios of the longest to the second principal axis (source,
    /// target) and the angles of those axes from the vertical, degrees.
    pub elongation: [f64; 2],
    pub long_axis_tilt_deg: [f64; 2],
    /// The up axis both meshes were turned from before the search ("+y": none; "+z" or
    /// "+x" when the source's long axis lies along that axis, see [`long_axis_up`]).
    pub source_up: String,
    pub candidates: Vec<OrientationCandidate>,
    /// The lowest map distortion of the intrinsic proposals (every ZoomOut start), when
    /// they were made; when the best-ranked is not sure and the first start's best is above
    /// `intrinsic.max_distortion`, the search went without them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub proposals_best_distortion: Option<f64>,
    /// Whether the first proposal was sure by curvature ([`settle_ranking`]), when there
    /// were proposals.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub proposal_sure: Option<bool>,
    /// When the kept turn is the sure proposal's own: its map at the source's geodesic
    /// extremities, `(source vertex, target vertex)` of the searched meshes (the
    /// pipeline's proposal landmarks, `landmarks.from_proposal`); else empty.
    #[serde(skip)]
    pub proposal_extremities: Vec<(u32, u32)>,
}

impl OrientationChoice {
    pub fn matrix(&self) -> DMat3 {
        from_rows(self.rotation)
    }

    /// The turns the search scored on the full rig more than `min_deg` from the choice and
    /// from each other, best score first, at most `n`: `(rotation, full score)`. The
    /// registration's retry tries them when the chosen turn's map fails its check.
    pub fn other_turns(&self, n: usize, min_deg: f64) -> Vec<(DMat3, f64)> {
        let mut scored: Vec<(DMat3, f64)> = self
            .candidates
            .iter()
            .filter_map(|c| Some((from_rows(c.rotation), c.full_score?)))
            .collect();
        scored.sort_by(|a, b| b.1.total_cmp(&a.1));
        let mut kept: Vec<(DMat3, f64)> = Vec::new();
        let chosen = self.matrix();
        for (r, s) in scored {
            if kept.len() >= n {
                break;
            }
            let far = |q: DMat3| angle_deg(q.transpose() * r) > min_deg;
            if far(chosen) && kept.iter().all(|k| far(k.0)) {
                kept.push((r, s));
            }
        }
        kept
    }
}

pub(crate) fn rows(m: DMat3) -> [[f64; 3]; 3] {
    let t = m.transpose();
    [
        t.x_axis.to_array(),
        t.y_axis.to_array(),
        t.z_axis.to_array(),
    ]
}

fn from_rows(r: [[f64; 3]; 3]) -> DMat3 {
    DMat3::from_cols(
        DVec3::from_array(r[0]),
        DVec3::from_array(r[1]),
        DVec3::from_array(r[2]),
    )
    .transpose()
}

/// Rotation angle of `m`, degrees.
pub fn angle_deg(m: DMat3) -> f64 {
    let c = ((m.x_axis.x + m.y_axis.y + m.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// The 24 rotations that map the coordinate axes onto signed coordinate axes (the rotation
/// group of the cube), identity first.
pub fn axis_aligned_rotations() -> Vec<DMat3> {
    let axes = [
        DVec3::X,
        DVec3::NEG_X,
        DVec3::Y,
        DVec3::NEG_Y,
        DVec3::Z,
        DVec3::NEG_Z,
    ];
    let mut out = vec![DMat3::IDENTITY];
    for &a in &axes {
        for &b in &axes {
            if a.dot(b).abs() > 0.5 {
                continue;
            }
            let m = DMat3::from_cols(a, b, a.cross(b));
            if (m - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-12) {
                continue;
            }
            out.push(m);
        }
    }
    out
}

/// Area-weighted covariance eigenvectors (columns, decreasing variance) of a unit-frame mesh.
fn principal_axes(m: &Mesh) -> DMat3 {
    principal(m).1
}

/// The 4 proper rotations `R = E_t D E_s^T` (`D` a diagonal of signs, `det R = 1`) taking the
/// source's principal axes onto the target's.
pub fn principal_rotations(src: &Mesh, tgt: &Mesh) -> Vec<DMat3> {
    let (es, et) = (principal_axes(src), principal_axes(tgt));
    let mut out = Vec::new();
    for sx in [1.0, -1.0] {
        for sy in [1.0, -1.0] {
            let d = DMat3::from_diagonal(DVec3::new(sx, sy, 1.0));
            let mut r = et * d * es.transpose();
            if r.determinant() < 0.0 {
                r = et * d * DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0)) * es.transpose();
            }
            out.push(r);
        }
    }
    out
}

/// Area-weighted principal variances (decreasing) and axes (columns) of a unit-frame mesh.
fn principal(m: &Mesh) -> ([f64; 3], DMat3) {
    let mut cov = DMat3::ZERO;
    let mut total = 0.0;
    let mut mean = DVec3::ZERO;
    for t in &m.f {
        let [a, b, c] = t.map(|i| m.v[i as usize]);
        let w = 0.5 * (b - a).cross(c - a).length();
        let p = (a + b + c) / 3.0;
        mean += w * p;
        total += w;
        cov += w * DMat3::from_cols(p * p.x, p * p.y, p * p.z);
    }
    let total = total.max(1e-300);
    mean /= total;
    let cov = cov / total - DMat3::from_cols(mean * mean.x, mean * mean.y, mean * mean.z);
    sym_eigen3(cov)
}

/// The coordinate axis a mesh's body lies along: its longest principal axis, when clear
/// (variance at least `min_elongation` times the second's) and within `up_tolerance_deg` of
/// X, Y or Z, taken with the tools' sign convention (+X, +Y, +Z up). `None`: no clear long
/// axis (a crouch, a sitting pose, a T-pose seen from above).
pub fn long_axis_up(mesh: &Mesh, min_elongation: f64, up_tolerance_deg: f64) -> Option<UpAxis> {
    let f = stablescore_register::frame::Similarity::unit_frame(&mesh.v, &mesh.f);
    let (l, e) = principal(&f.map_mesh(mesh));
    if l[0] < min_elongation * l[1].max(1e-300) {
        return None;
    }
    let a = snap(e.col(0), up_tolerance_deg)?;
    Some(if a.x.abs() > 0.5 {
        UpAxis::PosX
    } else if a.z.abs() > 0.5 {
        UpAxis::PosZ
    } else {
        UpAxis::PosY
    })
}

/// The signed coordinate axis within `tol_deg` of unit `u`, if any.
fn snap(u: DVec3, tol_deg: f64) -> Option<DVec3> {
    [DVec3::X, DVec3::Y, DVec3::Z]
        .into_iter()
        .map(|a| a * u.dot(a).signum())
        .find(|a| a.dot(u) >= tol_deg.to_radians().cos())
}

/// Finds the rotation of `src` that makes it face like `tgt` (both in their unit frames,
/// with their appearance for an RGB model). Ties go to the earlier candidate (identity
/// first), and a turn must beat the identity by `turn_prior`.
pub fn search_orientation(
    src: &Mesh,
    tgt: &Mesh,
    model: &LoadedModel,
    cfg: &Plan,
    search: &OrientationSearch,
    device: &Device,
) -> anyhow::Result<OrientationChoice> {
    anyhow::ensure!(
        !search.coarse_views.is_empty() && search.keep >= 1,
        "orientation search needs coarse views and keep >= 1"
    );
    let (ls, es) = principal(src);
    let (lt, et) = principal(tgt);
    let (us, ut) = (es.col(0), et.col(0));
    let elongation = [ls[0] / ls[1].max(1e-300), lt[0] / lt[1].max(1e-300)];
    let tilt = |u: DVec3| u.dot(DVec3::Y).abs().clamp(0.0, 1.0).acos().to_degrees();
    let long_axis_tilt_deg = [tilt(us), tilt(ut)];
    let clear = elongation.iter().all(|&e| e >= search.min_elongation);
    // The fast path is tried unless a mesh's long axis is clearly off the vertical: a
    // character with its arms spread has no clear long axis (elongation ~1.4), and sending
    // it to the search cost 7-8 s on aligned pairs; the fast path's own score tests (the
    // identity must lead every rival and score `quick_min_score`) still guard it.
    let upright = (0..2).all(|k| {
        elongation[k] < search.min_elongation || long_axis_tilt_deg[k] <= search.up_tolerance_deg
    });

    // The geodesic sketches (for the intrinsic proposals) only when the proposals are
    // asked for: they cost a few hundred Dijkstra runs.
    let sketches = if search.intrinsic.enabled {
        let (ss, st) = rayon::join(
            || GeodesicSketch::new(&src.v, &src.f, SKETCH_SAMPLES),
            || GeodesicSketch::new(&tgt.v, &tgt.f, SKETCH_SAMPLES),
        );
        Some((ss?, st?))
    } else {
        None
    };
    let mut all_proposals = match &sketches {
        Some((ss, st)) => intrinsic_proposals(src, tgt, ss, st, &search.intrinsic),
        None => Vec::new(),
    };
    // Maps that keep no geodesic distances well say nothing of the turn.
    let proposals_best_distortion = all_proposals.iter().map(|p| p.distortion).reduce(f64::min);
    // Unsure proposals fall back to the distortion ranking, and are set aside when even
    // the best of those keeps no geodesic distances well.
    let sure = settle_ranking(&mut all_proposals, &search.intrinsic);
    let proposal_sure = (!all_proposals.is_empty()).then_some(sure);
    let proposals: Vec<DMat3> = all_proposals.iter().map(|p| p.rotation).collect();
    // Whether `r` is within `radius_deg` of one of `ps`.
    let near_one = |ps: &[DMat3], r: DMat3| {
        ps.iter()
            .any(|p| angle_deg(p.transpose() * r) <= search.intrinsic.radius_deg)
    };
    // Whether `r` is near an intrinsic proposal (any turn is, without proposals).
    let near_proposal = |r: DMat3| proposals.is_empty() || near_one(&proposals, r);
    let coarse = Scorer::new(
        src,
        tgt,
        model,
        cfg,
        &search.coarse_views,
        search.coarse_size,
        search.coarse_match_size,
        &search.consensus,
        device,
    )?;
    let mut cands: Vec<OrientationCandidate> = Vec::new();
    // Adds a candidate unless one within 5 degrees is there; returns its index.
    let add = |kind: &str, r: DMat3, cands: &mut Vec<OrientationCandidate>| -> Option<usize> {
        if cands
            .iter()
            .any(|c| angle_deg(from_rows(c.rotation).transpose() * r) < 5.0)
        {
            return None;
        }
        cands.push(OrientationCandidate {
            kind: kind.to_string(),
            rotation: rows(r),
            angle_deg: angle_deg(r),
            coarse_score: None,
            full_score: None,
            proposal_distortion: None,
            proposal_orientation: None,
        });
        Some(cands.len() - 1)
    };
    // Candidates are scored in parallel (each renders, embeds and matches on its own).
    let score_coarse = |cands: &mut Vec<OrientationCandidate>| -> anyhow::Result<()> {
        let todo: Vec<usize> = (0..cands.len())
            .filter(|&i| cands[i].coarse_score.is_none())
            .collect();
        let rs: Vec<DMat3> = todo.iter().map(|&i| from_rows(cands[i].rotation)).collect();
        for (i, s) in todo.into_iter().zip(coarse.score_many(&rs)?) {
            cands[i].coarse_score = Some(s);
        }
        Ok(())
    };
    // Best score among candidates more than 30 degrees from `r` (`key` picks the score).
    let rival = |cands: &[OrientationCandidate],
                 r: DMat3,
                 key: &dyn Fn(&OrientationCandidate) -> Option<f64>| {
        cands
            .iter()
            .filter(|c| angle_deg(from_rows(c.rotation).transpose() * r) > 30.0)
            .filter_map(key)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let choice =
        |cands: Vec<OrientationCandidate>, best: usize, score: f64, margin: f64, path: &str| {
            OrientationChoice {
                kind: cands[best].kind.clone(),
                rotation: cands[best].rotation,
                angle_deg: cands[best].angle_deg,
                score,
                margin,
                thin: margin < search.thin_margin,
                path: path.to_string(),
                elongation,
                long_axis_tilt_deg,
                source_up: "+y".to_string(),
                candidates: cands,
                proposals_best_distortion,
                proposal_sure,
                proposal_extremities: Vec::new(),
            }
        };
    // The full rig's source renders and embeddings are made on first use: the fast path
    // mostly decides on the coarse rig alone.
    let full_rig = std::sync::OnceLock::new();
    let full = || -> anyhow::Result<&Scorer> {
        if let Some(s) = full_rig.get() {
            return Ok(s);
        }
        let s = Scorer::new(
            src,
            tgt,
            model,
            cfg,
            &cfg.views,
            cfg.render_size,
            cfg.flow.match_size,
            &search.consensus,
            device,
        )?;
        Ok(full_rig.get_or_init(|| s))
    };
    add("axis", DMat3::IDENTITY, &mut cands);
    // The turned source's up axis, about which refinements turn.
    let up_s = if clear {
        snap(us, search.up_tolerance_deg).unwrap_or(us)
    } else {
        DVec3::Y
    };

    // 1. The aligned fast path.
    if search.quick && upright && near_proposal(DMat3::IDENTITY) {
        let pi = std::f64::consts::PI;
        for r in [
            DMat3::from_rotation_y(pi),
            DMat3::from_rotation_y(pi / 2.0),
            DMat3::from_rotation_y(-pi / 2.0),
            DMat3::from_rotation_x(pi),
            DMat3::from_rotation_z(pi),
        ] {
            add("axis", r, &mut cands);
        }
        score_coarse(&mut cands)?;
        // The coarse rig tells the quarter turns and upside down apart, but hardly front
        // from back (the half yaw scores within a few hundredths of the identity on aligned
        // pairs): when the half yaw comes within `quick_band`, it is scored again on the
        // full rig with the identity. Every other rival must lose on the coarse rig.
        let id = cands[0].coarse_score.unwrap_or(0.0);
        let close: Vec<usize> = (1..cands.len())
            .filter(|&i| {
                let c = cands[i].coarse_score.unwrap_or(0.0);
                i == 1 && c > id - search.quick_band && c < id + search.quick_band
            })
            .collect();
        let far = (1..cands.len())
            .filter(|i| !close.contains(i))
            .filter_map(|i| cands[i].coarse_score)
            .fold(f64::NEG_INFINITY, f64::max);
        if id - far >= search.quick_margin {
            let mut full_id = None;
            let mut lead = id - far;
            if !close.is_empty() {
                let rotations: Vec<(usize, DMat3)> = std::iter::once((0, DMat3::IDENTITY))
                    .chain(close.iter().map(|&i| (i, from_rows(cands[i].rotation))))
                    .collect();
                let rs: Vec<DMat3> = rotations.iter().map(|x| x.1).collect();
                let scores = full()?.score_many(&rs)?;
                let f0 = scores[0];
                full_id = Some(f0);
                for (&(i, _), &f) in rotations.iter().zip(&scores) {
                    cands[i].full_score = Some(f);
                    if i != 0 {
                        lead = lead.min(f0 - f);
                    }
                }
            }
            let score = full_id.unwrap_or(id);
            if score >= search.quick_min_score && lead >= search.quick_margin {
                return Ok(choice(cands, 0, score, lead, "aligned"));
            }
        }
        // The half turn: a body that faces the other way. When the half yaw leads every
        // rival on the coarse rig by `quick_margin` (the identity, the quarter yaws, the
        // upside-down turns, and the eighth yaws, scored now), and beats the identity on
        // the full rig by `turn_prior`, it is kept (refined about the vertical) without the
        // long-axis search.
        let lead_of_half = |cands: &[OrientationCandidate]| {
            let others = (0..cands.len())
                .filter(|&i| i != 1)
                .filter_map(|i| cands[i].coarse_score)
                .fold(f64::NEG_INFINITY, f64::max);
            cands[1].coarse_score.unwrap_or(0.0) - others
        };
        if search.quick_half_turn && lead_of_half(&cands) >= search.quick_margin {
            for k in [1.0, 3.0, 5.0, 7.0] {
                add("axis", DMat3::from_rotation_y(k * pi / 4.0), &mut cands);
            }
            score_coarse(&mut cands)?;
        }
        if search.quick_half_turn
            && lead_of_half(&cands) >= search.quick_margin
            && let Some((best, score, margin)) =
                half_turn(&mut cands, search, &coarse, full()?, up_s)?
        {
            return Ok(choice(cands, best, score, margin, "aligned, half turn"));
        }
    }

    // 2. The candidates: about the long axis when it is clear, else the cube group. With
    // proposals, only those near one: the choice is made among them, so the others would
    // be rendered and scored for nothing.
    let add = |kind: &str, r: DMat3, cands: &mut Vec<OrientationCandidate>| {
        if near_proposal(r) {
            add(kind, r, cands)
        } else {
            None
        }
    };
    let path = if search.up_from_shape && clear {
        // Long axes within `up_tolerance_deg` of a coordinate axis are also tried snapped to
        // it: files from other tools are mostly turned by whole axes, and two bodies' long
        // axes differ by several degrees. The long axes themselves only when one is more
        // than `raw_axis_min_deg` from its snap: nearer, their turns repeat the snapped ones
        // within a few degrees, at more than half the search's renders (no view of a tilted
        // axis's yaws is shared).
        let mut pairs = vec![(us, ut)];
        if let (Some(a), Some(b)) = (
            snap(us, search.up_tolerance_deg),
            snap(ut, search.up_tolerance_deg),
        ) {
            let off = |u: DVec3, s: DVec3| u.dot(s).clamp(-1.0, 1.0).acos().to_degrees();
            if off(us, a).max(off(ut, b)) <= search.raw_axis_min_deg {
                pairs.clear();
            }
            pairs.insert(0, (a, b));
        }
        for (a, b) in pairs {
            for sign in [1.0, -1.0] {
                let q = rotation_between(a, sign * b);
                for k in 0..search.yaw_steps.max(1) {
                    let yaw =
                        2.0 * std::f64::consts::PI * k as f64 / search.yaw_steps.max(1) as f64;
                    add(
                        "up-axis",
                        DMat3::from_axis_angle(sign * b, yaw) * q,
                        &mut cands,
                    );
                }
            }
        }
        "up-axis search"
    } else {
        for r in axis_aligned_rotations() {
            add("axis", r, &mut cands);
        }
        "full search"
    };
    if search.principal_axes {
        for r in principal_rotations(src, tgt) {
            add("principal", r, &mut cands);
        }
    }
    for p in &all_proposals {
        if let Some(i) = add("intrinsic", p.rotation, &mut cands) {
            cands[i].proposal_distortion = Some(p.distortion);
            cands[i].proposal_orientation = p.orientation;
        }
    }
    score_coarse(&mut cands)?;

    // 3. Refinement about the turned source's up axis, then the full rig for the best.
    let best_by = |cands: &[OrientationCandidate], full: bool| {
        (0..cands.len())
            .filter(|&i| !full || cands[i].full_score.is_some())
            .filter(|&i| near_proposal(from_rows(cands[i].rotation)))
            .fold(None::<usize>, |acc, i| {
                let s = |k: usize| {
                    if full {
                        cands[k].full_score
                    } else {
                        cands[k].coarse_score
                    }
                };
                match acc {
                    Some(a) if s(a) >= s(i) => Some(a),
                    _ => Some(i),
                }
            })
            .expect("scored candidates")
    };
    // Refinement turns about the turned source's up axis, two at a time (in parallel: the
    // listed order pairs -d with +d) around the best so far.
    let refine = |cands: &mut Vec<OrientationCandidate>, on_full: bool| -> anyhow::Result<()> {
        for yaws in search.refine_yaw_deg.chunks(2) {
            let base = from_rows(cands[best_by(cands, on_full)].rotation);
            let added: Vec<(usize, DMat3)> = yaws
                .iter()
                .filter_map(|yaw| {
                    let r = DMat3::from_axis_angle(base * up_s, yaw.to_radians()) * base;
                    add("refined", r, cands).map(|i| (i, r))
                })
                .collect();
            let scorer = if on_full { full()? } else { &coarse };
            let rs: Vec<DMat3> = added.iter().map(|x| x.1).collect();
            let scores = scorer.score_many(&rs)?;
            for (&(i, _), s) in added.iter().zip(scores) {
                if on_full {
                    cands[i].full_score = Some(s);
                } else {
                    cands[i].coarse_score = Some(s);
                }
            }
        }
        Ok(())
    };
    if search.refine_coarse {
        refine(&mut cands, false)?;
    }
    let mut order: Vec<usize> = (0..cands.len()).collect();
    order.sort_by(|&a, &b| {
        cands[b]
            .coarse_score
            .unwrap_or(0.0)
            .total_cmp(&cands[a].coarse_score.unwrap_or(0.0))
            .then(a.cmp(&b))
    });
    // The best `keep` that are more than 30 degrees apart get full scores; with proposals,
    // the best near each proposal instead (more than 30 degrees from those picked before).
    let mut picked: Vec<usize> = Vec::new();
    let apart = |picked: &[usize], r: DMat3| {
        picked
            .iter()
            .all(|&j| angle_deg(from_rows(cands[j].rotation).transpose() * r) > 30.0)
    };
    if proposals.is_empty() {
        for &i in &order {
            if picked.len() >= search.keep {
                break;
            }
            if apart(&picked, from_rows(cands[i].rotation)) {
                picked.push(i);
            }
        }
    } else {
        // The search's own proposals first, a sure one last: its picks are those of the
        // search without it, and the sure one's best gets a full score however near a
        // pick it is (it is judged apart from them).
        let order_p: Vec<(&DMat3, bool)> = if sure {
            proposals[1..]
                .iter()
                .map(|p| (p, false))
                .chain(std::iter::once((&proposals[0], true)))
                .collect()
        } else {
            proposals.iter().map(|p| (p, false)).collect()
        };
        for (p, is_sure) in order_p {
            let near = |i: usize| {
                angle_deg(p.transpose() * from_rows(cands[i].rotation))
                    <= search.intrinsic.radius_deg
            };
            if let Some(&i) = order.iter().find(|&&i| near(i)) {
                let r = from_rows(cands[i].rotation);
                if (is_sure && !picked.contains(&i)) || apart(&picked, r) {
                    picked.push(i);
                }
            }
        }
    }
    let todo: Vec<usize> = picked
        .iter()
        .copied()
        .filter(|&i| cands[i].full_score.is_none())
        .collect();
    let rs: Vec<DMat3> = todo.iter().map(|&i| from_rows(cands[i].rotation)).collect();
    for (i, s) in todo.into_iter().zip(full()?.score_many(&rs)?) {
        cands[i].full_score = Some(s);
    }
    if !search.refine_coarse {
        refine(&mut cands, true)?;
    }
    // The best full-scored candidate whose turn `keep` admits (ties to the earlier).
    let best_scored = |keep: &dyn Fn(DMat3) -> bool| {
        (0..cands.len())
            .filter(|&i| cands[i].full_score.is_some() && keep(from_rows(cands[i].rotation)))
            .fold(None::<usize>, |acc, i| match acc {
                Some(a) if cands[a].full_score >= cands[i].full_score => Some(a),
                _ => Some(i),
            })
    };
    let mut best = best_scored(&near_proposal).expect("scored");
    // A sure proposal (by curvature) holds unless the 2D scores near the others (the
    // search as it was without it) are high enough to be trusted: they cannot tell a bent
    // scan's turns apart, but they do know a template body's front from its back, whose
    // bends say less.
    if sure {
        let others = best_scored(&|r| near_one(&proposals[1..], r));
        let held = best_scored(&|r| near_one(&proposals[..1], r));
        best = match (others, held) {
            (Some(o), _) if cands[o].full_score.unwrap_or(0.0) >= search.intrinsic.trust_score => o,
            (_, Some(h)) => h,
            (Some(o), None) => o,
            (None, None) => best,
        };
    }
    let bs = cands[best].full_score.unwrap_or(0.0);
    // The identity prior: a turn must beat the meshes as they are by `turn_prior` on the
    // full rig (a symmetric shape, or a turn within the noise, stays unturned), unless the
    // identity is far from every intrinsic proposal.
    if best != 0 && near_proposal(DMat3::IDENTITY) {
        let id = match cands[0].full_score {
            Some(s) => s,
            None => {
                let s = full()?.score(DMat3::IDENTITY)?;
                cands[0].full_score = Some(s);
                s
            }
        };
        if bs - id < search.turn_prior {
            best = 0;
        }
    }
    // The proposal's own turn: the best-scored turn near proposals chose them, but the 2D
    // scores are nearly flat over tens of degrees of yaw, and the rigid fit of a right
    // intrinsic map is the nearer one (diagnostic in docs/benchmarks.md).
    let mut adopted = None;
    if search.intrinsic.turn_from_proposal {
        let r = from_rows(cands[best].rotation);
        // The first in rank order (least distorted) of those near it whose map keeps the
        // surface's orientation: a mirrored map's fit is no better than the 2D scores.
        let near = all_proposals
            .iter()
            .enumerate()
            .filter(|(_, p)| p.orientation.is_none_or(|o| o >= 0.0))
            .map(|(k, p)| (angle_deg(p.rotation.transpose() * r), p.rotation, k))
            .find(|(d, _, _)| *d <= search.intrinsic.radius_deg);
        adopted = near.map(|x| x.2);
        if let Some((d, p, _)) = near
            && d > 0.0
        {
            // It carries the full score of the turn that chose it.
            let score = cands[best].full_score;
            cands.push(OrientationCandidate {
                kind: "intrinsic".to_string(),
                rotation: rows(p),
                angle_deg: angle_deg(p),
                coarse_score: None,
                full_score: score,
                proposal_distortion: None,
                proposal_orientation: None,
            });
            best = cands.len() - 1;
        }
    }
    let br = from_rows(cands[best].rotation);
    let bs = cands[best].full_score.unwrap_or(0.0);
    // The lead over anything far from the choice: on the full rig when a rival has a full
    // score (the best `keep` more than 30 degrees apart do), else on the coarse one.
    let rf = rival(&cands, br, &|c| c.full_score);
    let margin = if rf.is_finite() {
        bs - rf
    } else {
        let rc = rival(&cands, br, &|c| c.coarse_score);
        let bc = cands[best].coarse_score.unwrap_or(bs);
        if rc.is_finite() { bc - rc } else { bs }
    };
    let mut out = choice(cands, best, bs, margin, path);
    if let (true, Some(0), Some((ss, _))) = (sure, adopted, &sketches) {
        let n = search.intrinsic.extremities.min(ss.samples.len());
        out.proposal_extremities = map_at(&all_proposals[0].map, &ss.samples[..n], &src.v);
    }
    Ok(out)
}

/// The images under `map` (`(source vertex, target vertex)` pairs) of the source vertices
/// `at`: each from the pair whose source vertex is nearest it (the proposals' maps cover a
/// subset of the vertices).
fn map_at(map: &[(u32, u32)], at: &[usize], v: &[DVec3]) -> Vec<(u32, u32)> {
    at.iter()
        .filter_map(|&a| {
            map.iter()
                .min_by(|x, y| {
                    let d = |p: &(u32, u32)| v[p.0 as usize].distance_squared(v[a]);
                    d(x).total_cmp(&d(y))
                })
                .map(|&(_, t)| (a as u32, t))
        })
        .collect()
}

/// The fast path's half turn (`cands[1]`, after the identity `cands[0]`): both get full
/// scores; unless the half turn beats the identity by `turn_prior` (and scores
/// `quick_min_score`) it is `None`. Else the half turn is refined by `refine_yaw_deg` about
/// `up` on the coarse rig (pairs around the best so far), the best refinement gets a full
/// score, and the better of the two is returned: `(index, full score, lead over the
/// identity)`.
fn half_turn(
    cands: &mut Vec<OrientationCandidate>,
    search: &OrientationSearch,
    coarse: &Scorer,
    full: &Scorer,
    up: DVec3,
) -> anyhow::Result<Option<(usize, f64, f64)>> {
    let todo: Vec<usize> = (0..2).filter(|&i| cands[i].full_score.is_none()).collect();
    let rs: Vec<DMat3> = todo.iter().map(|&i| from_rows(cands[i].rotation)).collect();
    for (i, s) in todo.into_iter().zip(full.score_many(&rs)?) {
        cands[i].full_score = Some(s);
    }
    let (f0, fh) = (
        cands[0].full_score.unwrap_or(0.0),
        cands[1].full_score.unwrap_or(0.0),
    );
    if fh - f0 < search.turn_prior || fh < search.quick_min_score {
        return Ok(None);
    }
    let mut best = 1;
    for yaws in search.refine_yaw_deg.chunks(2) {
        let base = from_rows(cands[best].rotation);
        let rs: Vec<DMat3> = yaws
            .iter()
            .map(|y| DMat3::from_axis_angle(base * up, y.to_radians()) * base)
            .filter(|r| {
                cands
                    .iter()
                    .all(|c| angle_deg(from_rows(c.rotation).transpose() * *r) >= 5.0)
            })
            .collect();
        for (r, s) in rs.iter().zip(coarse.score_many(&rs)?) {
            cands.push(OrientationCandidate {
                kind: "refined".to_string(),
                rotation: rows(*r),
                angle_deg: angle_deg(*r),
                coarse_score: Some(s),
                full_score: None,
                proposal_distortion: None,
                proposal_orientation: None,
            });
            if s > cands[best].coarse_score.unwrap_or(0.0) {
                best = cands.len() - 1;
            }
        }
    }
    if best != 1 {
        let s = full.score(from_rows(cands[best].rotation))?;
        cands[best].full_score = Some(s);
        if s < fh {
            best = 1;
        }
    }
    let score = cands[best].full_score.unwrap_or(0.0);
    Ok(Some((best, score, score - f0)))
}

#[cfg(test)]
#[path = "orientation_tests.rs"]
mod tests;
