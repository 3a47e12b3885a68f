//! Patch fit: a local rigid refinement of the registration (beyond the paper).
//!
//! Why. Body parts move nearly rigidly between two characters (they ride on bones), while
//! the registration is imprecise at the scale of a hand: the 2D model sees a hand as a few
//! cells of its 64x64 embedding, so a hand may end turned about the forearm (palm for back,
//! thumb for little finger) with its surface still on the target's hand, and the flow's
//! imprecision lets every part slide a little along the target. On dev pairs whose limbs
//! land right, the hands carry about 60% of the error (docs/benchmarks.md).
//!
//! How. The source is covered by geodesic balls (patches). Each patch of the *source's own
//! shape* is fitted to the part of the target that the registration assigned to it (the
//! target vertices whose nearest registered vertex lies in the patch) by a symmetric
//! similarity ICP with normal compatibility, started from the similarity that best maps the
//! patch onto its registered position; so the fit keeps the registration's layout (which
//! limb is which) and replaces its local shape by the source's, aligned. At the
//! extremities (geodesic farthest points from the body's centre: hands, feet, head) the ICP
//! also starts from turns about the part's long axis, and a turn is taken where the unturned
//! fit is poor (`turn_min_score`) and a turned one clearly better (`turn_margin`). The new
//! vertex positions blend the patches' fits, `x_i = sum_p w_p(i) T_p(s_i) / sum_p w_p(i)`
//! with `w_p(i) = (1 - d_p(i) / r_p)^2` (`d_p` the geodesic distance to the patch's centre).

use std::time::Instant;

use glam::{DMat3, DQuat, DVec3};
use rayon::prelude::*;
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::{CleanOptions, clean};
use stablescore_mesh::geodesic::{EdgeGraph, SurfacePoint};
use stablescore_mesh::knn::PointKnn;
use stablescore_mesh::linalg::{SimilarityFit, fit_similarity};
use stablescore_mesh::ops::{face_areas, vertex_normals};

/// Settings of the patch fit. Lengths are fractions of `sqrt(area)` of the source, the
/// ICP's score of the target's.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PatchFitConfig {
    /// Extremity patches (geodesic farthest points from the vertex nearest the centroid).
    pub extremities: usize,
    /// Geodesic radius of an extremity patch (about a hand, wrist to fingertip).
    pub extremity_radius: f64,
    /// Geodesic radius of the patches covering the body.
    pub cover_radius: f64,
    /// Spacing of their centres (farthest-point cover: every vertex within this of one).
    pub cover_spacing: f64,
    /// At most this many cover patches.
    pub max_patches: usize,
    /// Starts of an extremity's ICP: turns by `k / turns` of a full turn about its long axis.
    pub turns: usize,
    /// A turn is considered only when the unturned fit scores above this.
    pub turn_min_score: f64,
    /// ... and taken when the best turn scores below `turn_margin` times the unturned.
    pub turn_margin: f64,
    /// ICP iterations per start, at most.
    pub iterations: usize,
    /// ... stopping once the points move less than this per iteration on average.
    pub tolerance: f64,
    /// Points per side an ICP uses at most (strided subsample of the patch).
    pub max_points: usize,
    /// Closest-point pairs whose normals have a smaller dot product count as incompatible
    /// (weight 0.05, and in the score).
    pub normal_min_dot: f64,
    /// Patches with fewer source or target vertices are skipped.
    pub min_patch_vertices: usize,
    /// Passes: each later pass starts from the previous one's positions (the target part
    /// of each patch is assigned again).
    pub rounds: usize,
}

impl Default for PatchFitConfig {
    fn default() -> Self {
        Self {
            extremities: 5,
            extremity_radius: 0.16,
            cover_radius: 0.15,
            cover_spacing: 0.09,
            max_patches: 400,
            turns: 8,
            turn_min_score: 0.01,
            turn_margin: 0.9,
            iterations: 60,
            tolerance: 3e-5,
            max_points: 400,
            normal_min_dot: 0.3,
            min_patch_vertices: 20,
            rounds: 2,
        }
    }
}

/// What the patch fit did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PatchFitReport {
    /// Patches fitted (extremities and cover).
    pub patches: usize,
    /// Extremity fits that took a turn (summed over the passes).
    pub turned: usize,
    /// Mean ICP score of the fitted patches.
    pub mean_score: f64,
    /// Mean displacement of the vertices, as a fraction of `sqrt(area)` of the target.
    pub mean_shift: f64,
    /// Patches not fitted because they would move a landmark away from its target
    /// (summed over the passes).
    pub landmark_vetoes: usize,
    pub seconds: f64,
}

/// A landmark the patch fit respects: a point of the source (input topology) and where it
/// should be (the target's frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchAnchor {
    pub point: SurfacePoint,
    pub goal: DVec3,
}

/// The refined registered positions (per input source vertex, target frame).
pub struct PatchFit {
    pub vertices: Vec<DVec3>,
    pub report: PatchFitReport,
}

/// One patch's fit: its vertices (welded source) with their geodesic distance to the
/// centre as a fraction of the radius, and the similarity fitted to them.
struct FittedPatch {
    vertices: Vec<(usize, f64)>,
    fit: SimilarityFit,
    score: f64,
    turned: bool,
}

/// The ICP inputs of one patch.
struct PatchData<'a> {
    /// Source points (the source's own shape) and normals.
    sp: Vec<DVec3>,
    spn: Vec<DVec3>,
    /// Target points and normals.
    tp: Vec<DVec3>,
    tpn: Vec<DVec3>,
    tknn: PointKnn,
    /// Landmarks of the patch: a source point (the source's own shape) and its target,
    /// pairs of the fit that every iteration keeps ([`PIN_SHARE`] of the weight together).
    pins: Vec<(DVec3, DVec3)>,
    cfg: &'a PatchFitConfig,
    /// `sqrt(area)` of the target (the score's unit).
    scale: f64,
}

impl PatchData<'_> {
    /// Symmetric ICP from `start`: each iteration pairs every source point with its nearest
    /// target point and every target point with its nearest source point, weights a pair
    /// 1 (0.05 when the normals disagree) and refits the similarity. Returns the fit and
    /// its score, `mean distance / scale + 0.05 x share of incompatible pairs`.
    fn icp(&self, start: SimilarityFit) -> anyhow::Result<(SimilarityFit, f64)> {
        let mut fit = start;
        let m = (self.sp.len() + self.tp.len()) as f64;
        let (mut p, mut q, mut w) = (Vec::new(), Vec::new(), Vec::new());
        let mut converged = false;
        for it in 0..=self.cfg.iterations {
            let y: Vec<DVec3> = self.sp.iter().map(|x| fit.apply(*x)).collect();
            let yn: Vec<DVec3> = self.spn.iter().map(|n| fit.rotation * *n).collect();
            let yknn = PointKnn::new(&y)?;
            p.clear();
            q.clear();
            w.clear();
            let (mut dist, mut bad) = (0.0, 0usize);
            let mut pair = |i: usize, j: usize, d: f64| {
                let ok = yn[i].dot(self.tpn[j]) >= self.cfg.normal_min_dot;
                dist += d;
                bad += usize::from(!ok);
                p.push(self.sp[i]);
                q.push(self.tp[j]);
                w.push(if ok { 1.0 } else { 0.05 });
            };
            for (i, yi) in y.iter().enumerate() {
                let (j, d) = self.tknn.nearest(*yi);
                pair(i, j, d);
            }
            for (j, tj) in self.tp.iter().enumerate() {
                let (i, d) = yknn.nearest(*tj);
                pair(i, j, d);
            }
            let score = dist / m / self.scale + 0.05 * bad as f64 / m;
            let pin_weight = PIN_SHARE * m / self.pins.len().max(1) as f64;
            for &(a, b) in &self.pins {
                p.push(a);
                q.push(b);
                w.push(pin_weight);
            }
            if it == self.cfg.iterations || converged {
                return Ok((fit, score));
            }
            let next = fit_similarity(&p, &q, &w, None);
            // Converged when the points moved less than `tolerance` on average; one more
            // pass scores the final fit.
            let moved = self
                .sp
                .iter()
                .zip(&y)
                .map(|(x, yi)| next.apply(*x).distance(*yi))
                .sum::<f64>()
                / self.sp.len().max(1) as f64;
            converged = moved < self.cfg.tolerance * self.scale;
            fit = next;
        }
        unreachable!("the last iteration returns")
    }
}

/// The share of a patch's fit that its landmarks carry together (the closest-point pairs
/// weigh about 1 each): enough that a hand fitted rigidly keeps its landmark where the user
/// put it, while its shape still comes from the ICP.
const PIN_SHARE: f64 = 0.5;

/// Every `stride`-th element, so that at most `max` remain.
fn strided<T: Copy>(v: &[T], max: usize) -> Vec<T> {
    let stride = v.len().div_ceil(max.max(1)).max(1);
    v.iter().step_by(stride).copied().collect()
}

/// Refines `registered` (per input vertex of `source`, the target's frame) by the patch fit
/// onto `target`. Vertices no fitted patch reaches keep their registered position.
pub fn fit_patches(
    source: &Mesh,
    target: &Mesh,
    registered: &[DVec3],
    cfg: &PatchFitConfig,
) -> anyhow::Result<PatchFit> {
    fit_patches_with(source, target, registered, cfg, &[], 0.0)
}

/// [`fit_patches`] that respects `anchors`: a patch is not fitted when it would move an
/// anchor whose face touches it more than `slack` (share of `sqrt(area)` of the target)
/// farther from its goal than `registered` has it.
pub fn fit_patches_with(
    source: &Mesh,
    target: &Mesh,
    registered: &[DVec3],
    cfg: &PatchFitConfig,
    anchors: &[PatchAnchor],
    slack: f64,
) -> anyhow::Result<PatchFit> {
    let t0 = Instant::now();
    for a in anchors {
        anyhow::ensure!(
            (a.point.0 as usize) < source.f.len(),
            "patch fit: a landmark's face {} is not a source face",
            a.point.0
        );
    }
    let job = PatchJob {
        source,
        target,
        cfg,
        anchors,
        slack,
    };
    let mut out = fit_patches_once(&job, registered)?;
    for _ in 1..cfg.rounds {
        let next = fit_patches_once(&job, &out.vertices)?;
        out.report.turned += next.report.turned;
        out.report.landmark_vetoes += next.report.landmark_vetoes;
        out.report.mean_score = next.report.mean_score;
        out.vertices = next.vertices;
    }
    out.report.mean_shift = out
        .vertices
        .iter()
        .zip(registered)
        .map(|(a, b)| a.distance(*b))
        .sum::<f64>()
        / registered.len().max(1) as f64
        / face_areas(&target.v, &target.f)
            .iter()
            .sum::<f64>()
            .sqrt()
            .max(1e-300);
    out.report.seconds = t0.elapsed().as_secs_f64();
    Ok(out)
}

/// Errs (naming `what`) unless `registered` has one position per vertex of `source`.
pub(crate) fn ensure_one_per_vertex(
    what: &str,
    registered: &[DVec3],
    source: &Mesh,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        registered.len() == source.v.len(),
        "{what}: {} registered positions for {} source vertices",
        registered.len(),
        source.v.len()
    );
    Ok(())
}

/// What every pass of [`fit_patches_with`] shares.
#[derive(Clone, Copy)]
struct PatchJob<'a> {
    source: &'a Mesh,
    target: &'a Mesh,
    cfg: &'a PatchFitConfig,
    anchors: &'a [PatchAnchor],
    slack: f64,
}

/// One pass of [`fit_patches_with`] from `registered`.
fn fit_patches_once(job: &PatchJob<'_>, registered: &[DVec3]) -> anyhow::Result<PatchFit> {
    let PatchJob {
        source,
        target,
        cfg,
        anchors,
        slack,
    } = *job;
    ensure_one_per_vertex("patch fit", registered, source)?;
    anyhow::ensure!(
        registered.iter().all(|p| p.is_finite()),
        "patch fit: the registered positions are not all finite"
    );
    stablescore_mesh::ops::check_indices(source.v.len(), &source.f)
        .map_err(|e| anyhow::anyhow!("patch fit: source: {e}"))?;
    stablescore_mesh::ops::check_indices(target.v.len(), &target.f)
        .map_err(|e| anyhow::anyhow!("patch fit: target: {e}"))?;
    // The welded source (UV seams and duplicates merged), its registered positions.
    let cs = clean(source, &CleanOptions::default());
    let sm = &cs.mesh;
    let n = sm.v.len();
    let mut x = vec![DVec3::ZERO; n];
    for (i, &k) in cs.vertex_map.iter().enumerate() {
        if k != u32::MAX {
            x[k as usize] = registered[i];
        }
    }
    let unchanged = || PatchFit {
        vertices: registered.to_vec(),
        report: PatchFitReport::default(),
    };
    let sa = face_areas(&sm.v, &sm.f).iter().sum::<f64>().sqrt();
    let ta = face_areas(&target.v, &target.f).iter().sum::<f64>().sqrt();
    let positive = |a: f64| a.is_finite() && a > 0.0;
    if n == 0 || target.f.is_empty() || !positive(sa) || !positive(ta) {
        return Ok(unchanged());
    }
    let graph = EdgeGraph::new(&sm.v, &sm.f)?;
    // The anchors on the welded source: corners and barycentrics.
    let welded_anchors: Vec<([usize; 3], [f64; 3], DVec3)> = anchors
        .iter()
        .filter_map(|a| {
            let f = source.f[a.point.0 as usize];
            let c = f.map(|i| cs.vertex_map[i as usize] as usize);
            c.iter().all(|&k| k < n).then_some((c, a.point.1, a.goal))
        })
        .collect();
    let vetoes = std::sync::atomic::AtomicUsize::new(0);
    let sn = vertex_normals(&sm.v, &sm.f);
    let tn = vertex_normals(&target.v, &target.f);
    // Target vertices (those faces use) grouped by their nearest registered vertex: the
    // part of the target the registration gave each source vertex.
    let mut used = vec![false; target.v.len()];
    for f in &target.f {
        for &k in f {
            used[k as usize] = true;
        }
    }
    let xknn = PointKnn::new(&x)?;
    let mut owner: Vec<(u32, u32)> = (0..target.v.len())
        .filter(|&j| used[j])
        .map(|j| (xknn.nearest(target.v[j]).0 as u32, j as u32))
        .collect();
    owner.sort_unstable();
    let mut start = vec![0usize; n + 1];
    for &(i, _) in &owner {
        start[i as usize + 1] += 1;
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let owned = |i: usize| {
        owner[start[i]..start[i + 1]]
            .iter()
            .map(|&(_, j)| j as usize)
    };

    // Patches: the extremities (with turns), then a cover of the surface.
    let centroid = sm.v.iter().sum::<DVec3>() / n as f64;
    let seed = (0..n)
        .filter(|&i| graph.neighbors_of(i).next().is_some())
        .min_by(|&a, &b| {
            sm.v[a]
                .distance_squared(centroid)
                .total_cmp(&sm.v[b].distance_squared(centroid))
        })
        .unwrap_or(0);
    let tips = graph.farthest_point_cover(seed, 0.0, cfg.extremities + 1);
    let extremities: Vec<(usize, f64, bool)> = tips
        .iter()
        .skip(1)
        .map(|&t| (t, cfg.extremity_radius * sa, cfg.turns > 1))
        .collect();
    let cover: Vec<(usize, f64, bool)> = graph
        .farthest_point_cover(seed, cfg.cover_spacing * sa, cfg.max_patches)
        .into_iter()
        .map(|c| (c, cfg.cover_radius * sa, false))
        .collect();

    let fit_one = |centre: usize,
                   radius: f64,
                   turns: bool,
                   x: &[DVec3]|
     -> anyhow::Result<Option<FittedPatch>> {
        let ball = graph.ball(centre, radius);
        let t_idx: Vec<usize> = ball.iter().flat_map(|&(i, _)| owned(i)).collect();
        if ball.len() < cfg.min_patch_vertices || t_idx.len() < cfg.min_patch_vertices {
            return Ok(None);
        }
        let s_idx: Vec<usize> = strided(&ball, cfg.max_points)
            .iter()
            .map(|&(i, _)| i)
            .collect();
        let t_idx = strided(&t_idx, cfg.max_points);
        let tp: Vec<DVec3> = t_idx.iter().map(|&j| target.v[j]).collect();
        // The landmarks whose face touches the patch: pinned to their targets in its fit.
        let inside: std::collections::HashSet<usize> = ball.iter().map(|&(i, _)| i).collect();
        let mine: Vec<&([usize; 3], [f64; 3], DVec3)> = welded_anchors
            .iter()
            .filter(|(c, _, _)| c.iter().any(|k| inside.contains(k)))
            .collect();
        let at = |c: &[usize; 3], b: &[f64; 3], p: &dyn Fn(usize) -> DVec3| {
            p(c[0]) * b[0] + p(c[1]) * b[1] + p(c[2]) * b[2]
        };
        let data = PatchData {
            sp: s_idx.iter().map(|&i| sm.v[i]).collect(),
            spn: s_idx.iter().map(|&i| sn[i]).collect(),
            tpn: t_idx.iter().map(|&j| tn[j]).collect(),
            tknn: PointKnn::new(&tp)?,
            tp,
            pins: mine
                .iter()
                .map(|(c, b, goal)| (at(c, b, &|k| sm.v[k]), *goal))
                .collect(),
            cfg,
            scale: ta,
        };
        // The registration's placement of the patch, as a similarity.
        let xp: Vec<DVec3> = s_idx.iter().map(|&i| x[i]).collect();
        let placed = fit_similarity(&data.sp, &xp, &vec![1.0; xp.len()], None);
        let (mut fit, mut score) = data.icp(placed)?;
        let mut turned = false;
        if turns && score > cfg.turn_min_score {
            // Long axis: from the patch's registered centroid to its tip.
            let yc = xp.iter().sum::<DVec3>() / xp.len() as f64;
            let axis = (x[centre] - yc).normalize_or_zero();
            let mut best = (f64::INFINITY, SimilarityFit::IDENTITY);
            for k in 1..cfg.turns {
                let angle = std::f64::consts::TAU * k as f64 / cfg.turns as f64;
                let turn = DMat3::from_quat(DQuat::from_axis_angle(axis, angle));
                let start = SimilarityFit {
                    rotation: turn * placed.rotation,
                    scale: placed.scale,
                    translation: turn * (placed.translation - yc) + yc,
                };
                let (f, s) = data.icp(start)?;
                if s < best.0 {
                    best = (s, f);
                }
            }
            if best.0 < cfg.turn_margin * score {
                (score, fit, turned) = (best.0, best.1, true);
            }
        }
        // Pinned, a fit can still move a landmark (a patch that cannot hold it): vetoed.
        let moves_away = mine.iter().any(|(c, b, goal)| {
            let before = at(c, b, &|k| x[k]).distance(*goal);
            let after = at(c, b, &|k| fit.apply(sm.v[k])).distance(*goal);
            after > before + slack * ta
        });
        {
            if moves_away {
                vetoes.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                return Ok(None);
            }
        }
        Ok(Some(FittedPatch {
            vertices: ball.iter().map(|&(i, d)| (i, d / radius)).collect(),
            fit,
            score,
            turned,
        }))
    };
    let fit_all = |list: &[(usize, f64, bool)], x: &[DVec3]| {
        list.par_iter()
            .map(|&(c, r, t)| fit_one(c, r, t, x))
            .collect::<anyhow::Result<Vec<_>>>()
    };
    // The extremities first: the cover patches then start from their fits, so that a hand
    // turned back is not pulled half-way round again by cover patches placed as it was.
    let mut fitted = fit_all(&extremities, &x)?;
    let mut x_start = x.clone();
    for p in fitted.iter().flatten() {
        for &(i, t) in &p.vertices {
            let w = (2.0 * (1.0 - t)).clamp(0.0, 1.0);
            x_start[i] = x_start[i] * (1.0 - w) + p.fit.apply(sm.v[i]) * w;
        }
    }
    fitted.extend(fit_all(&cover, &x_start)?);

    let mut acc = vec![DVec3::ZERO; n];
    let mut wsum = vec![0.0f64; n];
    let mut report = PatchFitReport {
        landmark_vetoes: vetoes.into_inner(),
        ..PatchFitReport::default()
    };
    for p in fitted.iter().flatten() {
        report.patches += 1;
        report.turned += usize::from(p.turned);
        report.mean_score += p.score;
        for &(i, t) in &p.vertices {
            let w = (1.0 - t).max(0.0).powi(2);
            acc[i] += p.fit.apply(sm.v[i]) * w;
            wsum[i] += w;
        }
    }
    if report.patches == 0 {
        let mut out = unchanged();
        out.report.landmark_vetoes = report.landmark_vetoes;
        return Ok(out);
    }
    report.mean_score /= report.patches as f64;
    // (`mean_shift` and `seconds` are filled in by `fit_patches`, over all passes.)
    let mut vertices = registered.to_vec();
    for (i, &k) in cs.vertex_map.iter().enumerate() {
        let k = k as usize;
        if k < n && wsum[k] > 0.0 {
            vertices[i] = acc[k] / wsum[k];
        }
    }
    Ok(PatchFit { vertices, report })
}
