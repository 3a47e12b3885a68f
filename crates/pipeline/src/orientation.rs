//! Orientation search: which rotation of the source makes it face like the target, for
//! meshes that come from other tools (another up axis, facing another way, turned by any
//! angle). The 2D model only matches meshes seen from the same side, so every candidate is
//! scored by how well the semantic flows of its renders agree across views (the share of
//! source pixels passing [`multiview_consensus`]), coarse to fine:
//!
//! 1. **Candidates**: the 24 axis-aligned rotations (every up axis x four yaws) and the 4
//!    rotations aligning the principal axes of the two meshes (area-weighted covariance; they
//!    catch turns that are not multiples of 90 degrees).
//! 2. **Coarse score** of every candidate on a few low-resolution views.
//! 3. The best `keep` re-scored with the full view rig; then the best one turned about the
//!    vertical axis by `refine_yaw_deg` (and kept if a turn scores higher).
//! 4. The **margin**: best score minus the best score of a candidate more than 30 degrees
//!    away from it; below `thin_margin` the choice is flagged as uncertain.

use burn::prelude::Device;
use glam::{DMat3, DVec3};
use stablescore_infer::ViewImage;
use stablescore_infer::flow::semantic_flows;
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_mesh::linalg::sym_eigen3;
use stablescore_render::{BACKGROUND, Raster};

use crate::consensus::{ConsensusConfig, multiview_consensus};
use crate::pipeline::{Input, PipelineConfig, render_pair};

/// Settings of [`search_orientation`].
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
    /// Turns about the vertical axis tried around the best candidate, degrees.
    pub refine_yaw_deg: Vec<f64>,
    /// Also try the principal-axis alignments.
    pub principal_axes: bool,
    /// A margin below this is reported as thin (a warning).
    pub thin_margin: f64,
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
            principal_axes: true,
            thin_margin: 0.03,
            consensus: ConsensusConfig::default(),
        }
    }
}

/// One scored candidate.
#[derive(Clone, Debug, serde::Serialize)]
pub struct OrientationCandidate {
    /// "axis", "principal" or "refined".
    pub kind: String,
    /// Row-major rotation turning the source to face like the target.
    pub rotation: [[f64; 3]; 3],
    /// Angle from the identity, degrees.
    pub angle_deg: f64,
    pub coarse_score: Option<f64>,
    pub full_score: Option<f64>,
}

/// The outcome of [`search_orientation`].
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
    pub candidates: Vec<OrientationCandidate>,
}

impl OrientationChoice {
    pub fn matrix(&self) -> DMat3 {
        from_rows(self.rotation)
    }
}

fn rows(m: DMat3) -> [[f64; 3]; 3] {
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
    sym_eigen3(cov).1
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

/// Consistency score of the source turned by `r` against the target (both unit frames): the
/// share of source foreground pixels whose flow passes the multi-view consensus.
#[allow(clippy::too_many_arguments)]
pub fn consistency_score(
    src: &Mesh,
    tgt: &Mesh,
    r: DMat3,
    model: &LoadedModel,
    cfg: &PipelineConfig,
    views: &[(f64, f64)],
    size: u32,
    consensus: &ConsensusConfig,
    device: &Device,
) -> anyhow::Result<f64> {
    let rotated = Mesh {
        v: src.v.iter().map(|p| r * *p).collect(),
        ..src.clone()
    };
    let input = match model.config.image_kind {
        stablescore_infer::ImageKind::Rgb => Input::Rgb(&rotated, tgt),
        stablescore_infer::ImageKind::Normal => Input::Normal,
    };
    let (_, s, t) = render_pair(&rotated, tgt, views, size, input)?;
    let pairs: Vec<(&ViewImage, &ViewImage)> =
        s.iter().zip(&t).map(|(a, b)| (&a.1, &b.1)).collect();
    let flows = semantic_flows(model, &pairs, &cfg.flow, device)?;
    let src_r: Vec<Raster> = s.into_iter().map(|x| x.0).collect();
    let tgt_r: Vec<Raster> = t.into_iter().map(|x| x.0).collect();
    let keep = multiview_consensus(
        &src_r, &rotated.v, &rotated.f, &tgt_r, &tgt.v, &tgt.f, &flows, consensus,
    );
    let kept: usize = keep.iter().flatten().filter(|k| **k).count();
    let fg: usize = src_r
        .iter()
        .map(|r| r.face.iter().filter(|&&x| x != BACKGROUND).count())
        .sum();
    Ok(kept as f64 / fg.max(1) as f64)
}

/// Finds the rotation of `src` that makes it face like `tgt` (both in their unit frames,
/// with their appearance for an RGB model). Ties go to the earlier candidate (identity
/// first).
pub fn search_orientation(
    src: &Mesh,
    tgt: &Mesh,
    model: &LoadedModel,
    cfg: &PipelineConfig,
    search: &OrientationSearch,
    device: &Device,
) -> anyhow::Result<OrientationChoice> {
    anyhow::ensure!(
        !search.coarse_views.is_empty() && search.keep >= 1,
        "orientation search needs coarse views and keep >= 1"
    );
    let mut cands: Vec<OrientationCandidate> = Vec::new();
    let add = |kind: &str, r: DMat3, cands: &mut Vec<OrientationCandidate>| {
        if cands
            .iter()
            .any(|c| angle_deg(from_rows(c.rotation).transpose() * r) < 5.0)
        {
            return;
        }
        cands.push(OrientationCandidate {
            kind: kind.to_string(),
            rotation: rows(r),
            angle_deg: angle_deg(r),
            coarse_score: None,
            full_score: None,
        });
    };
    for r in axis_aligned_rotations() {
        add("axis", r, &mut cands);
    }
    if search.principal_axes {
        for r in principal_rotations(src, tgt) {
            add("principal", r, &mut cands);
        }
    }
    let score = |r: DMat3, views: &[(f64, f64)], size: u32| {
        consistency_score(
            src,
            tgt,
            r,
            model,
            cfg,
            views,
            size,
            &search.consensus,
            device,
        )
    };
    for c in &mut cands {
        c.coarse_score = Some(score(
            from_rows(c.rotation),
            &search.coarse_views,
            search.coarse_size,
        )?);
    }
    let mut order: Vec<usize> = (0..cands.len()).collect();
    order.sort_by(|&a, &b| {
        cands[b]
            .coarse_score
            .unwrap_or(0.0)
            .total_cmp(&cands[a].coarse_score.unwrap_or(0.0))
            .then(a.cmp(&b))
    });
    for &i in order.iter().take(search.keep) {
        cands[i].full_score = Some(score(
            from_rows(cands[i].rotation),
            &cfg.views,
            cfg.render_size,
        )?);
    }
    let best_full = |cands: &[OrientationCandidate]| {
        (0..cands.len())
            .filter(|&i| cands[i].full_score.is_some())
            .fold(None::<usize>, |acc, i| match acc {
                Some(a) if cands[a].full_score >= cands[i].full_score => Some(a),
                _ => Some(i),
            })
    };
    let first = best_full(&cands).expect("keep >= 1 candidates scored");
    let base = from_rows(cands[first].rotation);
    for &yaw in &search.refine_yaw_deg {
        let r = DMat3::from_rotation_y(yaw.to_radians()) * base;
        let s = score(r, &cfg.views, cfg.render_size)?;
        cands.push(OrientationCandidate {
            kind: "refined".to_string(),
            rotation: rows(r),
            angle_deg: angle_deg(r),
            coarse_score: None,
            full_score: Some(s),
        });
    }
    let best = best_full(&cands).expect("scored");
    let br = from_rows(cands[best].rotation);
    let bs = cands[best].full_score.unwrap_or(0.0);
    // The lead over anything far from the choice: full scores where available, otherwise
    // the coarse ones (a candidate the coarse round ruled out).
    let rival = cands
        .iter()
        .filter(|c| angle_deg(from_rows(c.rotation).transpose() * br) > 30.0)
        .filter_map(|c| c.full_score)
        .fold(f64::NEG_INFINITY, f64::max);
    let margin = if rival.is_finite() { bs - rival } else { bs };
    Ok(OrientationChoice {
        kind: cands[best].kind.clone(),
        rotation: cands[best].rotation,
        angle_deg: cands[best].angle_deg,
        score: bs,
        margin,
        thin: margin < search.thin_margin,
        candidates: cands,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cube_group_has_24_distinct_proper_rotations() {
        let rs = axis_aligned_rotations();
        assert_eq!(rs.len(), 24);
        assert_eq!(rs[0], DMat3::IDENTITY);
        for (i, a) in rs.iter().enumerate() {
            assert!((a.determinant() - 1.0).abs() < 1e-12);
            assert!((*a * a.transpose() - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-12));
            for b in &rs[i + 1..] {
                assert!(angle_deg(a.transpose() * *b) > 80.0);
            }
        }
    }

    #[test]
    fn principal_rotations_undo_a_turn_of_an_elongated_shape() {
        // A box-like ellipsoid with distinct axes, turned by an arbitrary rotation: one of the
        // 4 candidates is that rotation.
        let (v, f) = stablescore_mesh::ops::primitives::icosphere(3);
        let src = Mesh::new(
            v.iter().map(|p| *p * DVec3::new(3.0, 2.0, 1.0)).collect(),
            f.clone(),
        );
        let turn = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 0.8);
        let tgt = Mesh::new(src.v.iter().map(|p| turn * *p).collect(), f);
        let cands = principal_rotations(&src, &tgt);
        assert_eq!(cands.len(), 4);
        let best = cands
            .iter()
            .map(|r| angle_deg(r.transpose() * turn))
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-6, "{best}");
        assert!(cands.iter().all(|r| (r.determinant() - 1.0).abs() < 1e-9));
    }
}
