//! Scoring of orientation candidates on one camera rig ([`crate::orientation`]): the
//! consensus share of the 2D model's flows onto the turned target.

use burn::prelude::Device;
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use stablescore_infer::ViewImage;
use stablescore_infer::flow::{embedding_grids, flow_from_matches};
use stablescore_infer::match_grids_on;
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_render::{BACKGROUND, Raster};

use crate::consensus::{ConsensusConfig, ViewedMesh, consensus_of_votes, flow_votes};
use crate::plan::Plan;
use crate::views::{render_rgb_views, render_views};

/// Scores candidate rotations on one camera rig. The source stays as it is (the
/// reference, upright); the *target* is turned by `R^T` about its centre, so a right
/// rotation shows the model two upright meshes. The rig frames a ball holding the target
/// in every turn, so the source's renders and embeddings are made once.
pub(crate) struct Scorer<'a> {
    tgt: &'a Mesh,
    model: &'a LoadedModel,
    flow: stablescore_infer::FlowConfig,
    consensus: &'a ConsensusConfig,
    device: &'a Device,
    cameras: Vec<stablescore_render::Camera>,
    src_rasters: Vec<Raster>,
    src_grids: Vec<stablescore_infer::EmbeddingMap>,
    src_views: Vec<ViewImage>,
    src_v: Vec<DVec3>,
    src_f: Vec<[u32; 3]>,
    fg: usize,
}

/// Largest distance from the origin of a vertex some face uses.
fn used_radius(m: &Mesh) -> f64 {
    m.f.iter()
        .flatten()
        .map(|&i| m.v[i as usize].length())
        .fold(0.0, f64::max)
}

impl<'a> Scorer<'a> {
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        src: &'a Mesh,
        tgt: &'a Mesh,
        model: &'a LoadedModel,
        cfg: &Plan,
        views: &[(f64, f64)],
        size: u32,
        match_size: usize,
        consensus: &'a ConsensusConfig,
        device: &'a Device,
    ) -> anyhow::Result<Self> {
        let rig_cfg = stablescore_render::RigConfig {
            width: size,
            height: size,
            ..Default::default()
        };
        let r = used_radius(src).max(used_radius(tgt));
        let rig = stablescore_render::ViewRig::orbit(views, DVec3::ZERO, r, &rig_cfg)?;
        let cameras = rig.cameras.clone();
        let mut s = render_views(&src.v, &src.f, &cameras);
        if model.config.image_kind == stablescore_infer::ImageKind::Rgb {
            for (x, img) in s.iter_mut().zip(render_rgb_views(src, &cameras)) {
                x.1 = img;
            }
        }
        let flow = stablescore_infer::FlowConfig {
            match_size,
            ..cfg.flow
        };
        let views_only: Vec<&ViewImage> = s.iter().map(|x| &x.1).collect();
        let src_grids = embedding_grids(model, &views_only, flow.match_size, flow.batch, device)?;
        let fg = s
            .iter()
            .map(|x| x.0.face.iter().filter(|&&k| k != BACKGROUND).count())
            .sum();
        let src_views = s.iter().map(|x| x.1.clone()).collect();
        Ok(Self {
            tgt,
            model,
            flow,
            consensus,
            device,
            cameras,
            src_rasters: s.into_iter().map(|x| x.0).collect(),
            src_grids,
            src_views,
            src_v: src.v.clone(),
            src_f: src.f.clone(),
            fg,
        })
    }

    /// The share of source foreground pixels whose flow onto the target turned by `r^T`
    /// passes the multi-view consensus.
    pub(crate) fn score(&self, r: DMat3) -> anyhow::Result<f64> {
        Ok(self.score_many(&[r])?[0])
    }

    /// [`Scorer::score`] of every rotation in `rs`. The turned target seen by a camera is
    /// the target seen by that camera turned back, so a view two candidates share (the
    /// quarter yaws of a rig at quarter azimuths, the yaw steps about a vertical long axis)
    /// is rendered and embedded once; the views are embedded in two parallel halves and the
    /// candidates matched in parallel. (An RGB model's shading is not checked to be
    /// camera-relative: its candidates render the turned target as they are.)
    pub(crate) fn score_many(&self, rs: &[DMat3]) -> anyhow::Result<Vec<f64>> {
        if self.model.config.image_kind == stablescore_infer::ImageKind::Rgb {
            return rs.par_iter().map(|&r| self.score_turned(r)).collect();
        }
        let (unique, slots) = shared_views(&self.cameras, rs);
        let half = unique.len().div_ceil(2);
        let embed = |cams: &[stablescore_render::Camera]| -> anyhow::Result<_> {
            let t = render_views(&self.tgt.v, &self.tgt.f, cams);
            let grids = self.embed(&t)?;
            Ok((t, grids))
        };
        let (first, second) = rayon::join(|| embed(&unique[..half]), || embed(&unique[half..]));
        let (mut views, mut grids) = first?;
        let (v2, g2) = second?;
        views.extend(v2);
        grids.extend(g2);
        rs.par_iter()
            .zip(&slots)
            .map(|(r, row)| {
                let tv: Vec<&(Raster, ViewImage)> = row.iter().map(|&k| &views[k]).collect();
                let tg: Vec<&stablescore_infer::EmbeddingMap> =
                    row.iter().map(|&k| &grids[k]).collect();
                Ok(self.consistency(*r, &tv, &tg))
            })
            .collect()
    }

    /// The 2D model's embeddings of the target views `t`, at the rig's matching size.
    fn embed(
        &self,
        t: &[(Raster, ViewImage)],
    ) -> anyhow::Result<Vec<stablescore_infer::EmbeddingMap>> {
        let views_only: Vec<&ViewImage> = t.iter().map(|x| &x.1).collect();
        embedding_grids(
            self.model,
            &views_only,
            self.flow.match_size,
            self.flow.batch,
            self.device,
        )
    }

    /// One candidate rendered as the turned target itself (any image kind).
    pub(crate) fn score_turned(&self, r: DMat3) -> anyhow::Result<f64> {
        let rt = r.transpose();
        let turned = Mesh {
            v: self.tgt.v.iter().map(|p| rt * *p).collect(),
            ..self.tgt.clone()
        };
        let mut t = render_views(&turned.v, &turned.f, &self.cameras);
        if self.model.config.image_kind == stablescore_infer::ImageKind::Rgb {
            for (x, img) in t.iter_mut().zip(render_rgb_views(&turned, &self.cameras)) {
                x.1 = img;
            }
        }
        let tgt_grids = self.embed(&t)?;
        let tv: Vec<&(Raster, ViewImage)> = t.iter().collect();
        let tg: Vec<&stablescore_infer::EmbeddingMap> = tgt_grids.iter().collect();
        Ok(self.consistency(r, &tv, &tg))
    }

    /// The consensus share of the flows from the source's views onto the turned target's
    /// (`tv`: its rasters and images, `tg`: their embeddings, one per camera).
    fn consistency(
        &self,
        r: DMat3,
        tv: &[&(Raster, ViewImage)],
        tg: &[&stablescore_infer::EmbeddingMap],
    ) -> f64 {
        let rt = r.transpose();
        let turned_v: Vec<DVec3> = self.tgt.v.iter().map(|p| rt * *p).collect();
        let flows: Vec<_> = self
            .src_grids
            .iter()
            .zip(tg)
            .zip(self.src_views.iter().zip(tv))
            .map(|((gs, gt), (s, (_, t)))| {
                let m = match_grids_on(self.device, gs, gt, &self.flow.filter);
                flow_from_matches(
                    &m,
                    (gt.width, gt.height),
                    (s.width, s.height, &s.mask),
                    (t.width, t.height),
                )
            })
            .collect();
        let tgt_r: Vec<Raster> = tv.iter().map(|x| x.0.clone()).collect();
        let votes = flow_votes(
            ViewedMesh::new(&self.src_rasters, &self.src_v, &self.src_f),
            ViewedMesh::new(&tgt_r, &turned_v, &self.tgt.f),
            &flows,
        );
        let keep = consensus_of_votes(&votes, self.consensus);
        let kept = keep.iter().filter(|k| **k).count();
        kept as f64 / self.fg.max(1) as f64
    }
}

/// The cameras that see the target as every rotation of `rs` turns it (`r^T` about the
/// origin), each once: camera `k` of rotation `r` is `cameras[k]` turned by `r`
/// (world -> camera `view * r^T`, centre `r * eye`). Returns the distinct cameras and, per
/// rotation, the index of each of its views among them.
pub(crate) fn shared_views(
    cameras: &[stablescore_render::Camera],
    rs: &[DMat3],
) -> (Vec<stablescore_render::Camera>, Vec<Vec<usize>>) {
    let mut unique: Vec<stablescore_render::Camera> = Vec::new();
    let slots = rs
        .iter()
        .map(|r| {
            let back = glam::DMat4::from_mat3(r.transpose());
            cameras
                .iter()
                .map(|cam| {
                    let view = cam.view * back;
                    match unique.iter().position(|c| c.view.abs_diff_eq(view, 1e-9)) {
                        Some(k) => k,
                        None => {
                            unique.push(stablescore_render::Camera {
                                eye: *r * cam.eye,
                                view,
                                ..cam.clone()
                            });
                            unique.len() - 1
                        }
                    }
                })
                .collect()
        })
        .collect();
    (unique, slots)
}
