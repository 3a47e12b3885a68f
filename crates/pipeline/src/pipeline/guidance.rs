//! The semantic guidance of a stage: flows from the 2D model (filtered, re-matched), 3D
//! correspondences, and the layout prior.

use super::GuideSummary;
use super::job::*;
use crate::consensus::{ViewedMesh, flow_votes};
use crate::corr3d::{Corr3dLoss, back_project, match_vertices};
use crate::flow_loss::{FlowLoss, FlowTarget};
use crate::geodesic_filter::{AnchorDistances, GeodesicFilterConfig, geodesic_consistency};
use crate::layout_prior::{
    LayoutPriorConfig, consistent_anchors, prior_matches, select_anchors, trilaterate,
};
use crate::oracle::OracleMap;
use crate::plan::*;
use crate::rematch::{RematchView, rematch_unmatched};
use rayon::prelude::*;
use stablescore_infer::EmbeddingMap;
use stablescore_infer::ViewImage;
use stablescore_infer::flow::{SemanticFlow, embedding_grids, flows_from_grids, pair_grids};
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_register::Registrar;
use std::collections::BTreeMap;
use std::time::Instant;

/// A stage's renders and the flows of the 2D model (or the oracle) on them, before any
/// filter: the same for a stage run again on the same meshes (the retry).
pub(super) struct RawFlows {
    renders: Renders,
    flows: Vec<SemanticFlow>,
    /// The embedding grids (two per view), for the re-matching; none for the oracle.
    grids: Option<Vec<EmbeddingMap>>,
}

impl Job<'_> {
    /// The guidance term of the configured kind (semantic flow, or 3D matches). With
    /// `cache`, the flow guidance's raw flows are taken from it when filled, and left in it.
    pub(super) fn guidance(
        &self,
        reg: &Registrar,
        source: &Mesh,
        target: &Mesh,
        timings: &mut BTreeMap<String, f64>,
        cache: Option<&mut Option<RawFlows>>,
    ) -> anyhow::Result<Guide> {
        let model = self.model("semantic guidance")?;
        if self.cfg.guidance == Guidance::Corr3d {
            let t = Instant::now();
            let renders = self.render(model, reg, source, target)?;
            timings.insert("render_s".to_string(), t.elapsed().as_secs_f64());
            return self.corr3d_guidance(model, reg, renders, timings);
        }
        let mut own = None;
        let slot = cache.unwrap_or(&mut own);
        let flows_cached = slot.is_some();
        if !flows_cached {
            *slot = Some(self.raw_flows(model, reg, source, target, timings)?);
        }
        let raw = slot.as_ref().ok_or_else(|| anyhow::anyhow!("no flows"))?;
        let mut guide = self.flow_guidance(reg, raw, timings)?;
        guide.record.summary.flows_cached = flows_cached;
        Ok(guide)
    }

    /// Renders both meshes and computes the flow of every view pair.
    fn raw_flows(
        &self,
        model: &LoadedModel,
        reg: &Registrar,
        source: &Mesh,
        target: &Mesh,
        timings: &mut BTreeMap<String, f64>,
    ) -> anyhow::Result<RawFlows> {
        let t = Instant::now();
        let r = self.render(model, reg, source, target)?;
        timings.insert("render_s".to_string(), t.elapsed().as_secs_f64());
        let t = Instant::now();
        let pairs: Vec<(&ViewImage, &ViewImage)> =
            r.source_images.iter().zip(&r.target_images).collect();
        let (sv, sf) = (reg.source_vertices(), reg.source_faces());
        let (flows, grids) = match &self.diagnostics.oracle {
            Some(o) => {
                let truth = o.truth_of(sv, &reg.source_frame(), &reg.target_frame());
                let f = o.flows(sf, &truth, &r.cameras, &r.source_rasters, &r.target_rasters);
                (f, None)
            }
            None => {
                let g = pair_grids(model, &pairs, &self.cfg.flow, self.infer_device)?;
                let f = flows_from_grids(&g, &pairs, &self.cfg.flow, self.infer_device);
                (f, Some(g))
            }
        };
        timings.insert("flow_s".to_string(), t.elapsed().as_secs_f64());
        Ok(RawFlows {
            renders: r,
            flows,
            grids,
        })
    }

    /// The paper's Diff3F-style baseline: embeddings back-projected to the vertices and
    /// matched in 3D.
    pub(super) fn corr3d_guidance(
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
            proposal_agreed: None,
            record: GuideRecord {
                source_views: r.source_images,
                target_views: r.target_images,
                flows: Vec::new(),
                cameras: r.cameras,
                corr3d_matches: matches.len(),
                summary: GuideSummary::default(),
            },
        })
    }

    /// The paper's method: multi-view semantic flow, filtered by the geodesic consistency
    /// (with re-matching and the layout prior), as a 2D flow loss.
    pub(super) fn flow_guidance(
        &self,
        reg: &Registrar,
        raw: &RawFlows,
        timings: &mut BTreeMap<String, f64>,
    ) -> anyhow::Result<Guide> {
        let cfg = self.cfg;
        let r = &raw.renders;
        let mut flows = raw.flows.clone();
        let grids = &raw.grids;
        let (sv, sf) = (reg.source_vertices(), reg.source_faces());
        let match_truth = &self.diagnostics.match_truth;
        let filtered = cfg.geodesic_filter.is_some();
        let before = match match_truth {
            Some(truth) if filtered => Some(wrong_matches(truth, reg, r, &flows)),
            _ => None,
        };
        let mut prior = None;
        let mut inlier_distortion = None;
        let mut proposal_agreed = None;
        if let Some(g) = &cfg.geodesic_filter {
            let t = Instant::now();
            let (src, tgt) = viewed_meshes(reg, r);
            let (keep, report, mut anchors) = geodesic_consistency(src, tgt, &flows, g)?;
            // The landmarks join the inlier anchors (the re-matching's and the layout
            // prior's), as rows the layout prior's check never drops; the proposal's only
            // where the inlier anchors near them agree.
            let kept_share = report.kept as f64 / report.votes.max(1) as f64;
            let agreed = match (&anchors, &self.landmarks) {
                (_, Some(l))
                    if l.from_proposal && kept_share >= cfg.landmarks.proposal_max_kept =>
                {
                    Some(vec![false; l.source.len()])
                }
                (Some(a), Some(l)) if l.from_proposal => {
                    let lp = cfg.layout_prior.unwrap_or_default();
                    Some(proposal_agreement(
                        reg,
                        l,
                        a,
                        g,
                        lp.check_near,
                        lp.check_share,
                    )?)
                }
                _ => None,
            };
            let landmark_rows = match (&mut anchors, &self.landmarks) {
                (Some(a), Some(l)) => landmark_anchors(reg, l, agreed.as_deref(), a)?,
                _ => 0..0,
            };
            proposal_agreed = agreed;
            timings.insert(
                "geo_landmark_anchors".to_string(),
                landmark_rows.len() as f64,
            );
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
            inlier_distortion = Some(report.inlier_distortion);
            if let (true, Some(anchors), Some(grids)) = (g.rematch, &anchors, &grids) {
                let t = Instant::now();
                let views: Vec<RematchView<'_>> = (0..r.source_images.len())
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
                prior = self.layout_prior(reg, anchors, landmark_rows, g, lp, timings)?;
            }
        }
        if let Some(truth) = match_truth {
            let (n, wrong, err, coverage) = wrong_matches(truth, reg, r, &flows);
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
        )?;
        Ok(Guide {
            loss: Box::new(loss),
            prior,
            proposal_agreed,
            record: GuideRecord {
                source_views: r.source_images.clone(),
                target_views: r.target_images.clone(),
                flows,
                cameras: r.cameras.clone(),
                corr3d_matches: 0,
                summary: GuideSummary {
                    inlier_distortion,
                    flows_cached: false,
                },
            },
        })
    }

    /// The layout prior's pull ([`crate::layout_prior`]) from the filter's inlier anchors:
    /// the anchors checked on both meshes (the rows `kept_rows`, the landmarks, always kept), every source vertex trilaterated, the placements
    /// as a 3D correspondence term (`None` when nothing could be placed). With
    /// `match_truth`, the anchors' and placements' errors go into `timings` (`prior_*`).
    pub(super) fn layout_prior(
        &self,
        reg: &Registrar,
        anchors: &AnchorDistances,
        kept_rows: std::ops::Range<usize>,
        filter: &GeodesicFilterConfig,
        lp: &LayoutPriorConfig,
        timings: &mut BTreeMap<String, f64>,
    ) -> anyhow::Result<Option<Prior>> {
        let t = Instant::now();
        let mut keep = consistent_anchors(anchors, filter, lp.check_near, lp.check_share);
        for i in kept_rows {
            if !keep.contains(&i) {
                keep.push(i);
            }
        }
        let clean = select_anchors(anchors, &keep);
        let placements = trilaterate(&clean, filter, lp.near, lp.max_candidates);
        let matches = prior_matches(&placements, lp.max_residual);
        timings.insert("prior_anchors".to_string(), keep.len() as f64);
        timings.insert("prior_matches".to_string(), matches.len() as f64);
        let tv = reg.target_vertices();
        if let Some(truth) = &self.diagnostics.match_truth {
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
                matches,
                loss: Box::new(loss),
                weight: lp.weight,
                fade: lp.fade,
            })
        };
        timings.insert("prior_s".to_string(), t.elapsed().as_secs_f64());
        Ok(prior)
    }
}

/// Appends the landmarks the check did not find wrong to `anchors` (each at the nearest
/// vertex of the registration's source and target, with its geodesic distances) and
/// returns their rows.
fn landmark_anchors(
    reg: &Registrar,
    l: &LandmarkPoints,
    agreed: Option<&[bool]>,
    anchors: &mut AnchorDistances,
) -> anyhow::Result<std::ops::Range<usize>> {
    use stablescore_mesh::geodesic::EdgeGraph;
    use stablescore_mesh::knn::PointKnn;
    let (sv, tv) = (reg.source_vertices(), reg.target_vertices());
    let (sf, tf) = (reg.source_faces(), reg.target_faces());
    let (sk, tk) = (PointKnn::new(sv)?, PointKnn::new(tv)?);
    let (gs, gt) = rayon::join(|| EdgeGraph::new(sv, sf), || EdgeGraph::new(tv, tf));
    let (gs, gt) = (gs?, gt?);
    let (sfr, tfr) = (reg.source_frame(), reg.target_frame());
    let start = anchors.pairs.len();
    let pairs: Vec<(usize, usize)> = l
        .source
        .iter()
        .zip(&l.target)
        .zip(&l.weights)
        .enumerate()
        .filter(|(k, (_, w))| **w >= 1.0 && agreed.is_none_or(|a| a[*k]))
        .map(|(_, ((p, q), _))| (sk.nearest(sfr.to_unit(*p)).0, tk.nearest(tfr.to_unit(*q)).0))
        .collect();
    let rows: Vec<(Vec<f64>, Vec<f64>)> = pairs
        .par_iter()
        .map(|&(s, t)| (gs.dijkstra(s), gt.dijkstra(t)))
        .collect();
    for ((s, t), (ds, dt)) in pairs.into_iter().zip(rows) {
        anchors.pairs.push((s as u32, t as u32));
        anchors.ds.push(ds);
        anchors.dt.push(dt);
    }
    Ok(start..anchors.pairs.len())
}

/// Per landmark of `l`, whether at least `share` of the `near` inlier anchors nearest it on
/// the source agree with it (graph geodesics on the stage's meshes, the filter's
/// tolerances): a hand placed on the other hand keeps its distances to far anchors, not to
/// those on its own arm. True where no anchor reaches both.
fn proposal_agreement(
    reg: &Registrar,
    l: &LandmarkPoints,
    anchors: &AnchorDistances,
    filter: &GeodesicFilterConfig,
    near: usize,
    share: f64,
) -> anyhow::Result<Vec<bool>> {
    use stablescore_mesh::knn::PointKnn;
    let (sv, tv) = (reg.source_vertices(), reg.target_vertices());
    let (sk, tk) = (PointKnn::new(sv)?, PointKnn::new(tv)?);
    let (sfr, tfr) = (reg.source_frame(), reg.target_frame());
    let cfg = GeodesicFilterConfig {
        near_anchors: near.max(1),
        near_agreement: share,
        ..*filter
    };
    Ok(l.source
        .iter()
        .zip(&l.target)
        .map(|(p, q)| {
            let (s, t) = (sk.nearest(sfr.to_unit(*p)).0, tk.nearest(tfr.to_unit(*q)).0);
            anchors.agrees(s, t, &cfg, 0.0)
        })
        .collect())
}

/// Invalidates the flow pixels that `keep` (per view, per pixel) does not keep.
pub(crate) fn keep_only(flows: &mut [SemanticFlow], keep: &[Vec<bool>]) {
    for (fl, k) in flows.iter_mut().zip(keep) {
        for (valid, &ok) in fl.valid.iter_mut().zip(k) {
            *valid &= ok;
        }
    }
}

/// The working source and target meshes with their renders, as the flows are read against
/// them.
fn viewed_meshes<'a>(reg: &'a Registrar, r: &'a Renders) -> (ViewedMesh<'a>, ViewedMesh<'a>) {
    (
        ViewedMesh::new(&r.source_rasters, reg.source_vertices(), reg.source_faces()),
        ViewedMesh::new(&r.target_rasters, reg.target_vertices(), reg.target_faces()),
    )
}

/// A flow match farther than this from the true point (unit frame of the target, area 1) is
/// counted as wrong by [`super::Diagnostics::match_truth`] (about a hand's length).
pub const WRONG_MATCH_DISTANCE: f64 = 0.15;

/// `(matches, wrong matches, mean distance to the true point, share of the source's vertices
/// with a match)` of the flows' 3D votes against the ground truth (unit frame of the target).
pub(crate) fn wrong_matches(
    truth: &OracleMap,
    reg: &Registrar,
    r: &Renders,
    flows: &[SemanticFlow],
) -> (usize, usize, f64, f64) {
    let sv = reg.source_vertices();
    let (src, tgt) = viewed_meshes(reg, r);
    let votes = flow_votes(src, tgt, flows);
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
