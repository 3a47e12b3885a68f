//! Orientation proposals from the meshes' intrinsic geometry, blind to pose: for a scan
//! bent over, crouched or lying, the 2D model's matches are poor in every turn, but
//! geodesic distances do not change with the pose.
//!
//! 1. **Extremities**: the first `extremities` samples of each mesh's
//!    [`GeodesicSketch`] (geodesic farthest points: a body's head, hands and feet).
//! 2. **Their assignment**: every permutation `p` of the target's extremities, ranked by
//!    `sum_{i,j} |d_S(e_i, e_j) - d_T(e'_{p(i)}, e'_{p(j)})|`; the best `permutations` go on.
//!    A body's left-right mirror ties with the right assignment: both go on.
//! 3. **A map per assignment**: each source vertex goes to the target vertex nearest in
//!    geodesic coordinates (its distances to the matched extremities), then again with
//!    `landmarks` source samples and their images as the coordinates (a finer picture).
//! 4. **ZoomOut** (`zoomout_k`) smooths each map into a near-isometric one.
//! 5. **The proposal**: the rigid fit (Kabsch) of the source vertices onto their images,
//!    with the map's [`cell_map_distortion`] (lower is a more nearly isometric map) and
//!    [`cell_map_orientation`]: the mirrored twin of a right map is as isometric, but
//!    reverses the surface's orientation, and its fit faces the body the other way. Maps
//!    that keep the orientation come first, then by [`curvature_agreement`] (the
//!    correlation of the smoothed mean curvature across the map), or by distortion with
//!    `curvature_radius = 0`.
//!
//! Why curvature: a body turned about its own long axes, torso, limbs and head each by a
//! half turn with left and right swapped, keeps geodesic distances nearly as well as the
//! right map (a torso is nearly a cylinder, a hand nearly flat) and keeps the orientation,
//! but it sends the face to the back of the head, the chest to the back, the sole to the
//! instep: the surface's bends, which a change of pose leaves in place away from the
//! joints.
//!
//! Vertex subsets of at most `max_vertices` per mesh keep the nearest-neighbour searches
//! brute force and cheap.

use glam::{DMat3, DVec3};
use rayon::prelude::*;

use crate::articulated_start::rigid_fit;
use stablescore_mesh::Mesh;
use stablescore_mesh::zoomout::ZoomOutOptions;

use crate::geodesic_sketch::{
    GeodesicSketch, cell_map, cell_map_orientation, image_distortion, outward_normals,
};

/// Settings of [`intrinsic_proposals`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IntrinsicConfig {
    /// Propose on every pair (the orientation search then chooses among turns near a
    /// proposal). Off in the shipped plan: on hard template poses the proposals are wrong or
    /// tens of degrees off, and it turned a pair that faced alike (9393 pair 2, 0.78 ->
    /// 66.06; docs/benchmarks.md).
    pub enabled: bool,
    /// Propose when the frame stage detected an up axis other than the files' +Y (on in the
    /// shipped plan, with landmarks or without): files that lie along another axis follow
    /// no convention, so the way they face says nothing either, and the identity prior has
    /// nothing to stand on. The SCAPE scans lie along X, turned by 3 to 177 degrees about it:
    /// all 16 pairs 11.84 without proposals, 3.27 with them (2.72 with 5 landmarks, 3.44
    /// with landmarks and no proposals); standing files (the template tiers) never reach it.
    pub when_up_detected: bool,
    pub extremities: usize,
    pub permutations: usize,
    pub landmarks: usize,
    pub max_vertices: usize,
    /// Refine each map by ZoomOut (fast, 800 samples, `k` by 4 from each of
    /// `zoomout_starts`) up to this many eigenfunctions (0: off). The geodesic coordinates'
    /// maps are too crude for the orientation test (within +-0.5, wrong-signed on some SCAPE
    /// pairs).
    pub zoomout_k: usize,
    /// The first ZoomOut size of each refinement of an assignment's map; each start gives
    /// its own proposal. From 8 alone, ZoomOut settles mesh070-mesh066's right assignment
    /// half on its mirror image (26 degrees off, orientation -0.52); from 20 it keeps it
    /// (0.3 degrees) but makes wrong assignments as little distorted elsewhere: both, ranked
    /// by curvature, put the best proposal within 12 degrees of the truth's turn on 15 of
    /// the 16 SCAPE pairs (the 16th 30), from 8 alone on 15 (the 16th 121).
    pub zoomout_starts: Vec<usize>,
    /// The search keeps the `keep` least distorted proposals of the first start, and
    /// before them the best by curvature when it is sure ([`settle_ranking`]) ...
    pub keep: usize,
    /// ... and chooses among candidates within this angle of one of them, degrees.
    pub radius_deg: f64,
    /// The proposals are set aside when even the best map moves the geodesic distances by
    /// more than this on average (`E` of [`crate::geodesic_sketch`], unit-area frame). Two
    /// scans of one person give 0.043-0.080 for their best (the 16 SCAPE pairs); a human's
    /// five extremities matched on a quadruped's six give maps that keep them far worse.
    pub max_distortion: f64,
    /// Keep a proposal's own rotation instead of the best-scored turn near it: the first in
    /// rank order within `radius_deg` of that turn whose map keeps the surface's
    /// orientation (the turn itself when none is). The 2D scores are nearly flat over tens
    /// of degrees of yaw: on the SCAPE pairs the best-scored turns were 14-22 degrees off the
    /// truth's where the best proposal was 2-8 (all 16 pairs 5.48 -> 5.02).
    pub turn_from_proposal: bool,
    /// Rank the proposals by [`curvature_agreement`] with the mean curvature smoothed
    /// over about this radius (unit-area frame; 0: by distortion). The 2D scores cannot
    /// tell such proposals apart on a scan bent over (mesh055-mesh059 scored the one 113
    /// degrees off above the one 11 off): a sure best holds against them (`trust_score`). On
    /// the 16 SCAPE pairs with both ZoomOut starts the best-ranked proposal is within 12
    /// degrees of the truth's turn on 15 by curvature (0.02-0.03 alike; 0.05 and up
    /// worse), on 10 by distortion (6 more than 60 off).
    pub curvature_radius: f64,
    /// The best-ranked proposal is sure when its map keeps the geodesics within
    /// `max_distortion` and its curvature agreement is at least this. The 16 SCAPE pairs'
    /// best are at 0.61-0.79; on the SMAL test pairs with the human model the best are
    /// 0.34-0.66 where right and 0.15-0.39 where wrong (a human's five extremities on a
    /// quadruped's six): those leave the search as it is without curvature.
    pub sure_curvature: f64,
    /// The search keeps the turn near a sure proposal unless the 2D full-rig score of the
    /// best turn near the other proposals reaches this: where the 2D model sees the bodies
    /// well it knows their front from their back (template bodies score 0.68-0.85, and
    /// their bends say less: template pairs laid along X had sure proposals 161-179 degrees
    /// off), where it does not (SCAPE 0.37-0.82; a scan bent double 0.37) the bends are
    /// the better judge.
    pub trust_score: f64,
}

impl Default for IntrinsicConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            when_up_detected: true,
            extremities: 5,
            permutations: 6,
            landmarks: 24,
            max_vertices: 1500,
            zoomout_k: 40,
            zoomout_starts: vec![8, 20],
            keep: 4,
            radius_deg: 25.0,
            max_distortion: 0.1,
            turn_from_proposal: true,
            curvature_radius: 0.025,
            sure_curvature: 0.5,
            trust_score: 0.6,
        }
    }
}

impl IntrinsicConfig {
    /// Errors on values a plan file may hold but the method cannot run with.
    pub fn check(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            (2..=7).contains(&self.extremities),
            "intrinsic orientation: extremities must be 2..7 (permutations are enumerated), got {}",
            self.extremities
        );
        anyhow::ensure!(
            (1..=64).contains(&self.permutations),
            "intrinsic orientation: permutations must be 1..64, got {}",
            self.permutations
        );
        anyhow::ensure!(
            (3..=256).contains(&self.landmarks),
            "intrinsic orientation: landmarks must be 3..256, got {}",
            self.landmarks
        );
        anyhow::ensure!(
            self.keep >= 1 && (0.0..=180.0).contains(&self.radius_deg),
            "intrinsic orientation: keep must be at least 1 and radius_deg 0..180, got {} and {}",
            self.keep,
            self.radius_deg
        );
        anyhow::ensure!(
            self.max_distortion.is_finite() && self.max_distortion > 0.0,
            "intrinsic orientation: max_distortion must be a positive number, got {}",
            self.max_distortion
        );
        anyhow::ensure!(
            (10..=100_000).contains(&self.max_vertices),
            "intrinsic orientation: max_vertices must be 10..100000, got {}",
            self.max_vertices
        );
        anyhow::ensure!(
            (1..=4).contains(&self.zoomout_starts.len())
                && self.zoomout_starts.iter().all(|&k| k >= 1),
            "intrinsic orientation: zoomout_starts must hold 1..4 sizes of at least 1, got {:?}",
            self.zoomout_starts
        );
        anyhow::ensure!(
            self.trust_score.is_finite(),
            "intrinsic orientation: trust_score must be a number, got {}",
            self.trust_score
        );
        anyhow::ensure!(
            (-1.0..=1.0).contains(&self.sure_curvature),
            "intrinsic orientation: sure_curvature must be -1..1 (a correlation), got {}",
            self.sure_curvature
        );
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.curvature_radius),
            "intrinsic orientation: curvature_radius must be 0..1 (unit-area frame), got {}",
            self.curvature_radius
        );
        Ok(())
    }
}

/// One proposal: the rotation taking the source to face like the target, and the
/// distortion of the map it was fitted to.
#[derive(Clone, Debug)]
pub struct IntrinsicProposal {
    pub rotation: DMat3,
    pub distortion: f64,
    /// [`cell_map_orientation`] of the map: negative for a mirrored one.
    pub orientation: Option<f64>,
    /// [`curvature_agreement`] of the map (when `curvature_radius > 0`).
    pub curvature: Option<f64>,
    /// The map the rotation was fitted to: (source vertex, target vertex) pairs.
    pub map: Vec<(u32, u32)>,
    /// The target extremity each source extremity was assigned to.
    pub assignment: Vec<usize>,
    /// Which of `zoomout_starts` refined the map (0 without ZoomOut).
    pub start: usize,
}

/// Every permutation of `0..k` (lexicographic).
fn permutations(k: usize) -> Vec<Vec<usize>> {
    if k == 0 {
        return vec![Vec::new()];
    }
    let mut out = Vec::new();
    for rest in permutations(k - 1) {
        for pos in 0..=rest.len() {
            let mut p = rest.clone();
            p.insert(pos, k - 1);
            out.push(p);
        }
    }
    out.sort();
    out
}

/// Every `ceil(n / max)`-th vertex of `0..n` that `keep` admits.
fn stride_subset(n: usize, max: usize, keep: impl Fn(usize) -> bool) -> Vec<usize> {
    let step = n.div_ceil(max.max(1)).max(1);
    (0..n).step_by(step).filter(|&i| keep(i)).collect()
}

/// For each row of `a` (source coordinates), the index of the nearest row of `b`
/// (squared Euclidean distance over the `k` columns; rows are `k` long).
fn nearest_rows(a: &[Vec<f64>], b: &[Vec<f64>]) -> Vec<usize> {
    a.par_iter()
        .map(|x| {
            let mut best = (f64::INFINITY, 0usize);
            for (j, y) in b.iter().enumerate() {
                let mut d = 0.0;
                for (p, q) in x.iter().zip(y) {
                    d += (p - q) * (p - q);
                    if d >= best.0 {
                        break;
                    }
                }
                if d < best.0 {
                    best = (d, j);
                }
            }
            best.1
        })
        .collect()
}

/// Geodesic coordinates: per vertex of `subset`, its distances from each of `rows`
/// (one Dijkstra field per row).
fn coordinates<F: AsRef<[f64]>>(fields: &[F], subset: &[usize]) -> Vec<Vec<f64>> {
    subset
        .iter()
        .map(|&i| fields.iter().map(|d| d.as_ref()[i]).collect())
        .collect()
}

/// Whether every field is finite at vertex `i` (reached from its source).
fn finite<F: AsRef<[f64]>>(fields: &[F], i: usize) -> bool {
    fields.iter().all(|d| d.as_ref()[i].is_finite())
}

/// Signed mean curvature ([`stablescore_mesh::ops::mean_curvature`], outward normals `n`)
/// clipped to its 1st and 99th percentiles (a scan's slivers give spikes), then
/// [`stablescore_mesh::ops::ring_average`]d over about `radius`: `(radius / mean edge)^2`
/// rounds, at most 400.
pub fn smoothed_curvature(m: &Mesh, n: &[DVec3], radius: f64) -> Vec<f64> {
    let mut h = stablescore_mesh::ops::mean_curvature(&m.v, &m.f, n);
    let mut sorted: Vec<f64> = h.iter().copied().filter(|x| x.is_finite()).collect();
    if sorted.is_empty() {
        return vec![0.0; h.len()];
    }
    sorted.sort_by(f64::total_cmp);
    let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
    let (lo, hi) = (at(0.01), at(0.99));
    for x in &mut h {
        *x = if x.is_finite() { x.clamp(lo, hi) } else { 0.0 };
    }
    let edges = stablescore_mesh::ops::edges(&m.f);
    let mean_edge = edges
        .iter()
        .map(|e| (m.v[e[0] as usize] - m.v[e[1] as usize]).length())
        .sum::<f64>()
        / edges.len().max(1) as f64;
    let rounds = if mean_edge > 0.0 {
        ((radius / mean_edge).powi(2).round() as usize).min(400)
    } else {
        0
    };
    let adj = stablescore_mesh::ops::vertex_adjacency(m.v.len(), &m.f);
    stablescore_mesh::ops::ring_average(&h, &adj, rounds)
}

/// How well a map keeps the surface's bends: the correlation, weighted by `weight` (the
/// source vertices' areas), of `hs[i]` and `ht[j]` over the map's pairs `(i, j)`; 1 when
/// the map carries one curvature field onto the other up to scale, about 0 for a random
/// map. Zero when either side is constant.
pub fn curvature_agreement(hs: &[f64], ht: &[f64], weight: &[f64], pairs: &[(u32, u32)]) -> f64 {
    let (mut w, mut ma, mut mb) = (0.0, 0.0, 0.0);
    for &(i, j) in pairs {
        let wi = weight[i as usize];
        w += wi;
        ma += wi * hs[i as usize];
        mb += wi * ht[j as usize];
    }
    if w <= 0.0 {
        return 0.0;
    }
    let (ma, mb) = (ma / w, mb / w);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for &(i, j) in pairs {
        let wi = weight[i as usize];
        let (x, y) = (hs[i as usize] - ma, ht[j as usize] - mb);
        sab += wi * x * y;
        saa += wi * x * x;
        sbb += wi * y * y;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        return 0.0;
    }
    sab / (saa * sbb).sqrt()
}

/// The proposals of the module docs for unit-frame meshes `src` and `tgt` with their
/// sketches: those whose map keeps the orientation first, each group by distortion (empty
/// when a mesh has too few samples or the extremities do not reach each other).
pub fn intrinsic_proposals(
    src: &Mesh,
    tgt: &Mesh,
    ss: &GeodesicSketch,
    st: &GeodesicSketch,
    cfg: &IntrinsicConfig,
) -> Vec<IntrinsicProposal> {
    let (src_v, tgt_v) = (&src.v[..], &tgt.v[..]);
    let (src_n, tgt_n) = (
        outward_normals(&src.v, &src.f),
        outward_normals(&tgt.v, &tgt.f),
    );
    // The surfaces' bends, for ranking (the same for every assignment).
    let bends = (cfg.curvature_radius > 0.0).then(|| {
        let (hs, ht) = rayon::join(
            || smoothed_curvature(src, &src_n, cfg.curvature_radius),
            || smoothed_curvature(tgt, &tgt_n, cfg.curvature_radius),
        );
        (hs, ht, stablescore_mesh::ops::mass_matrix(src_v, &src.f))
    });
    let k = cfg.extremities;
    if ss.k() < k.max(cfg.landmarks) || st.k() < k || src_v.len() != ss.cell.len() {
        return Vec::new();
    }
    let (es, et) = (&ss.samples[..k], &st.samples[..k]);
    let (fs, ft): (Vec<Vec<f64>>, Vec<Vec<f64>>) = rayon::join(
        || es.par_iter().map(|&e| ss.graph.dijkstra(e)).collect(),
        || et.par_iter().map(|&e| st.graph.dijkstra(e)).collect(),
    );
    let ms: Vec<f64> = (0..k * k).map(|x| fs[x / k][es[x % k]]).collect();
    let mt: Vec<f64> = (0..k * k).map(|x| ft[x / k][et[x % k]]).collect();
    if ms.iter().chain(&mt).any(|d| !d.is_finite()) {
        return Vec::new();
    }
    let mut ranked: Vec<(f64, Vec<usize>)> = permutations(k)
        .into_iter()
        .map(|p| {
            let c: f64 = (0..k * k)
                .map(|x| (ms[x] - mt[p[x / k] * k + p[x % k]]).abs())
                .sum();
            (c, p)
        })
        .collect();
    ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
    ranked.truncate(cfg.permutations);

    let sub_s = stride_subset(src_v.len(), cfg.max_vertices, |i| finite(&fs, i));
    let sub_t = stride_subset(tgt_v.len(), cfg.max_vertices, |i| finite(&ft, i));
    if sub_s.len() < 3 || sub_t.len() < 3 {
        return Vec::new();
    }
    let cs = coordinates(&fs, &sub_s);
    let landmarks = &ss.samples[..cfg.landmarks];
    let fl: Vec<Vec<f64>> = landmarks
        .par_iter()
        .map(|&l| ss.graph.dijkstra(l))
        .collect();
    // The spectra for ZoomOut (skipped, with a crude map, when they fail).
    let spectra = (cfg.zoomout_k > 0)
        .then(|| {
            let o = stablescore_mesh::spectral::LbOptions::default();
            let (a, b) = rayon::join(
                || stablescore_mesh::spectral::lb_eigen(&src.v, &src.f, cfg.zoomout_k, &o),
                || stablescore_mesh::spectral::lb_eigen(&tgt.v, &tgt.f, cfg.zoomout_k, &o),
            );
            a.ok().zip(b.ok())
        })
        .flatten();
    // The source side of the final maps: the same for every assignment.
    let keep_s: Vec<usize> = sub_s.iter().copied().filter(|&i| finite(&fl, i)).collect();
    if keep_s.len() < 3 {
        return Vec::new();
    }
    let cl = coordinates(&fl, &keep_s);
    // Every source vertex starts ZoomOut from the image of its nearest subset vertex.
    let nearest_kept: Option<Vec<usize>> = spectra.as_ref().and_then(|_| {
        let points: Vec<DVec3> = keep_s.iter().map(|&i| src_v[i]).collect();
        let knn = stablescore_mesh::knn::PointKnn::new(&points).ok()?;
        Some(knn.nearest_many(src_v).into_iter().map(|x| x.0).collect())
    });
    // Each start's options and fast-ZoomOut samples (the same for every assignment).
    let starts: Vec<(ZoomOutOptions, Option<Vec<u32>>)> = match &spectra {
        Some((sa, _)) => cfg
            .zoomout_starts
            .iter()
            .map(|&k0| {
                let opts = ZoomOutOptions {
                    k0: k0.clamp(1, cfg.zoomout_k),
                    k_max: cfg.zoomout_k,
                    step: 4,
                    n_samples: Some(800),
                    ..Default::default()
                };
                let samples = stablescore_mesh::zoomout::fast_samples(sa, &opts);
                (opts, samples)
            })
            .collect(),
        None => Vec::new(),
    };
    // The subset vertex nearest each landmark in geodesic coordinates (the same for every
    // assignment).
    let landmark_rows: Vec<usize> = landmarks
        .iter()
        .map(|&l| {
            let c: Vec<f64> = fs.iter().map(|d| d[l]).collect();
            nearest_rows(&[c], &cs)[0]
        })
        .collect();
    // The landmarks' images per assignment: the first map's target of those subset
    // vertices.
    let images: Vec<Vec<usize>> = ranked
        .par_iter()
        .map(|(_, p)| {
            let permuted: Vec<Vec<f64>> = p.iter().map(|&i| ft[i].clone()).collect();
            let first = nearest_rows(&cs, &coordinates(&permuted, &sub_t));
            landmark_rows.iter().map(|&r| sub_t[first[r]]).collect()
        })
        .collect();
    // Their distance fields, once per target vertex (assignments share many images: 78 of
    // 144 distinct on a SCAPE pair).
    let mut distinct: Vec<usize> = images.iter().flatten().copied().collect();
    distinct.sort_unstable();
    distinct.dedup();
    let fields: Vec<Vec<f64>> = distinct.par_iter().map(|&i| st.graph.dijkstra(i)).collect();
    let field_of = |i: usize| -> &Vec<f64> {
        let k = distinct
            .binary_search(&i)
            .expect("every image is in `distinct`");
        &fields[k]
    };
    let mut out: Vec<IntrinsicProposal> = ranked
        .par_iter()
        .zip(&images)
        .filter_map(|((_, p), images)| {
            let assignment = p;
            let gl: Vec<&Vec<f64>> = images.iter().map(|&i| field_of(i)).collect();
            let keep_t: Vec<usize> = sub_t.iter().copied().filter(|&i| finite(&gl, i)).collect();
            if keep_t.len() < 3 {
                return None;
            }
            let map = nearest_rows(&cl, &coordinates(&gl, &keep_t));
            let pairs: Vec<(u32, u32)> = keep_s
                .iter()
                .zip(&map)
                .map(|(&i, &j)| (i as u32, keep_t[j] as u32))
                .collect();
            // ZoomOut smooths the map into a near-isometric one, once from each start.
            let maps: Vec<Vec<(u32, u32)>> = match (&spectra, &nearest_kept) {
                (Some((sa, sb)), Some(nearest)) => {
                    let full: Vec<u32> = nearest.iter().map(|&j| pairs[j].1).collect();
                    // One direction, at the kept vertices only (the proposals read no more).
                    let rows: Vec<u32> = keep_s.iter().map(|&i| i as u32).collect();
                    starts
                        .iter()
                        .map(|(opts, samples)| {
                            stablescore_mesh::zoomout::zoomout_forward_with_samples(
                                sa,
                                sb,
                                &full,
                                Some(&rows),
                                opts,
                                samples.as_deref(),
                            )
                            .map(|z| rows.iter().copied().zip(z).collect())
                            .unwrap_or_else(|_| pairs.clone())
                        })
                        .collect()
                }
                _ => vec![pairs],
            };
            let proposals: Vec<IntrinsicProposal> = maps
                .into_iter()
                .enumerate()
                .filter_map(|(start, pairs)| {
                    let p: Vec<DVec3> = pairs.iter().map(|x| src_v[x.0 as usize]).collect();
                    let q: Vec<DVec3> = pairs.iter().map(|x| tgt_v[x.1 as usize]).collect();
                    let (rotation, _) = rigid_fit(&p, &q, &vec![1.0; p.len()]);
                    let image = cell_map(ss, st, pairs.clone());
                    let distortion = image_distortion(ss, st, &image)?;
                    let orientation =
                        cell_map_orientation((ss, src_v, &src_n), (st, tgt_v, &tgt_n), &image);
                    let curvature = bends
                        .as_ref()
                        .map(|(hs, ht, w)| curvature_agreement(hs, ht, w, &pairs));
                    Some(IntrinsicProposal {
                        rotation,
                        distortion,
                        orientation,
                        curvature,
                        map: pairs,
                        assignment: assignment.clone(),
                        start,
                    })
                })
                .collect();
            Some(proposals)
        })
        .flatten()
        .collect();
    rank_proposals(&mut out, true);
    out
}

/// Settles the proposals the search reads, from [`rank_proposals`]' order: the first start's
/// proposals ranked by distortion alone, the `keep` least distorted, none when even the best
/// is distorted beyond `max_distortion` (the search as it was before the curvature ranking
/// and the second start, whose maps pass that bound where the first start's do not: a
/// human's extremities on a quadruped); and before them the best by curvature when it is
/// sure: it keeps the orientation, is within `max_distortion` and agrees in curvature by at
/// least `sure_curvature`. Returns whether the first is that sure proposal.
pub fn settle_ranking(proposals: &mut Vec<IntrinsicProposal>, cfg: &IntrinsicConfig) -> bool {
    let sure = proposals
        .first()
        .filter(|p| {
            p.orientation.is_none_or(|o| o >= 0.0)
                && p.distortion <= cfg.max_distortion
                && p.curvature.is_some_and(|c| c >= cfg.sure_curvature)
        })
        .cloned();
    // The first start's (the sure one may be among them too: the list stays as it was).
    proposals.retain(|p| p.start == 0);
    rank_proposals(proposals, false);
    let best = proposals.iter().map(|p| p.distortion).reduce(f64::min);
    if best.is_some_and(|d| d > cfg.max_distortion) {
        proposals.clear();
    }
    proposals.truncate(cfg.keep);
    match sure {
        Some(top) => {
            proposals.insert(0, top);
            true
        }
        None => false,
    }
}

/// The proposals' order: maps that keep the surface's orientation first (a mirrored map's
/// fit is the body turned to face the other way), then, with `by_curvature`, by curvature
/// agreement (higher first) where both have one, else by distortion (lower first).
pub fn rank_proposals(proposals: &mut [IntrinsicProposal], by_curvature: bool) {
    let mirrored = |p: &IntrinsicProposal| p.orientation.is_some_and(|o| o < 0.0);
    proposals.sort_by(|a, b| {
        let by_fit = match (a.curvature, b.curvature) {
            (Some(x), Some(y)) if by_curvature => y.total_cmp(&x),
            _ => a.distortion.total_cmp(&b.distortion),
        };
        mirrored(a).cmp(&mirrored(b)).then(by_fit)
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permutations_of_four_are_the_24_distinct_orders() {
        let p = permutations(4);
        assert_eq!(p.len(), 24);
        let mut q = p.clone();
        q.dedup();
        assert_eq!(q.len(), 24);
        assert_eq!(p[0], vec![0, 1, 2, 3]);
        assert!(p.iter().all(|x| {
            let mut s = x.clone();
            s.sort();
            s == vec![0, 1, 2, 3]
        }));
    }

    /// A star of three arms of lengths 1.0, 1.4 and 1.9 (tubes would do; thin strips are
    /// enough for geodesics) in the XY plane: its extremities are told apart by their
    /// distances, so the intrinsic map of the star onto a turned copy is the turn.
    fn star() -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let mut v = vec![DVec3::ZERO];
        let mut f = Vec::new();
        for (arm, len) in [1.0f64, 1.4, 1.9].into_iter().enumerate() {
            let a = arm as f64 * 2.0 * std::f64::consts::PI / 3.0 + 0.3;
            let (d, n) = (
                DVec3::new(a.cos(), a.sin(), 0.0),
                DVec3::new(-a.sin(), a.cos(), 0.0),
            );
            let steps = (len / 0.05) as usize;
            let base = v.len() as u32;
            for s in 1..=steps {
                let t = s as f64 * 0.05;
                v.push(d * t + n * 0.03);
                v.push(d * t - n * 0.03);
            }
            // The first pair of each arm joins the centre.
            f.push([0, base, base + 1]);
            for s in 0..steps as u32 - 1 {
                let (a0, b0, a1, b1) = (
                    base + 2 * s,
                    base + 2 * s + 1,
                    base + 2 * s + 2,
                    base + 2 * s + 3,
                );
                f.push([a0, b0, b1]);
                f.push([a0, b1, a1]);
            }
        }
        (v, f)
    }

    #[test]
    fn the_best_proposal_undoes_a_turn() {
        let (v, f) = star();
        let turn = DMat3::from_axis_angle(DVec3::new(0.3, -0.5, 0.8).normalize(), 2.2);
        let tv: Vec<DVec3> = v.iter().map(|p| turn * *p).collect();
        let ss = GeodesicSketch::new(&v, &f, 32).unwrap();
        let st = GeodesicSketch::new(&tv, &f, 32).unwrap();
        let cfg = IntrinsicConfig {
            extremities: 3,
            landmarks: 8,
            ..Default::default()
        };
        let props = intrinsic_proposals(
            &Mesh::new(v.clone(), f.clone()),
            &Mesh::new(tv.clone(), f.clone()),
            &ss,
            &st,
            &cfg,
        );
        assert!(!props.is_empty());
        let best = &props[0];
        let err = crate::orientation::angle_deg(best.rotation.transpose() * turn);
        assert!(
            err < 5.0,
            "{err} degrees off, distortion {}",
            best.distortion
        );
        assert!(best.distortion < 0.05, "{}", best.distortion);
        // A wrong assignment of the arms maps them onto arms of other lengths.
        assert!(props.last().unwrap().distortion > best.distortion + 0.1);
    }

    #[test]
    fn curvature_agreement_is_one_for_the_identity_and_near_zero_for_a_shuffle() {
        // A bumpy sphere: radius 1 + 0.1 sin(3x) cos(2y), so the bends vary over it.
        let (v, f) = stablescore_mesh::ops::primitives::icosphere(3);
        let v: Vec<DVec3> = v
            .iter()
            .map(|p| *p * (1.0 + 0.1 * (3.0 * p.x).sin() * (2.0 * p.y).cos()))
            .collect();
        let m = Mesh::new(v.clone(), f.clone());
        let n = outward_normals(&v, &f);
        let h = smoothed_curvature(&m, &n, 0.1);
        let w = stablescore_mesh::ops::mass_matrix(&v, &f);
        let id: Vec<(u32, u32)> = (0..v.len() as u32).map(|i| (i, i)).collect();
        assert!((curvature_agreement(&h, &h, &w, &id) - 1.0).abs() < 1e-12);
        // Scaling a field keeps the agreement (a correlation).
        let h2: Vec<f64> = h.iter().map(|x| 3.0 * x - 1.0).collect();
        assert!((curvature_agreement(&h, &h2, &w, &id) - 1.0).abs() < 1e-12);
        // A shuffle (a fixed-stride permutation) loses it.
        let n_v = v.len() as u32;
        let shuffled: Vec<(u32, u32)> = (0..n_v).map(|i| (i, (i * 97 + 13) % n_v)).collect();
        let c = curvature_agreement(&h, &h, &w, &shuffled);
        assert!(c.abs() < 0.3, "{c}");
        // A constant side says nothing.
        assert_eq!(curvature_agreement(&h, &vec![2.0; h.len()], &w, &id), 0.0);
        // On the plain sphere the smoothed curvature is 1/r everywhere.
        let (sv, sf) = stablescore_mesh::ops::primitives::icosphere(3);
        let sn = outward_normals(&sv, &sf);
        let hs = smoothed_curvature(&Mesh::new(sv.clone(), sf.clone()), &sn, 0.2);
        assert!(hs.iter().all(|x| (x - 1.0).abs() < 0.1), "{:?}", &hs[..4]);
    }

    #[test]
    fn proposals_rank_kept_orientation_then_curvature_else_distortion() {
        let p = |distortion, orientation, curvature, tag: usize| IntrinsicProposal {
            rotation: DMat3::IDENTITY,
            distortion,
            orientation: Some(orientation),
            curvature,
            map: Vec::new(),
            assignment: vec![tag],
            start: 0,
        };
        let mut v = vec![
            p(0.05, -0.6, Some(0.95), 0), // mirrored: last despite the best fit
            p(0.09, 0.2, Some(0.80), 1),
            p(0.06, 0.7, Some(0.70), 2),
            p(0.07, 0.1, Some(0.85), 3),
        ];
        rank_proposals(&mut v, true);
        let order: Vec<usize> = v.iter().map(|x| x.assignment[0]).collect();
        assert_eq!(order, vec![3, 1, 2, 0]);
        // Without curvature, by distortion.
        for x in &mut v {
            x.curvature = None;
        }
        rank_proposals(&mut v, true);
        let order: Vec<usize> = v.iter().map(|x| x.assignment[0]).collect();
        assert_eq!(order, vec![2, 3, 1, 0]);

        // A sure best goes first, the first start's by distortion after it; an unsure
        // one (agreement below `sure_curvature`, or distorted beyond `max_distortion`)
        // leaves the distortion order alone.
        let cfg = IntrinsicConfig {
            keep: 2,
            ..Default::default()
        };
        let fresh = || {
            vec![
                p(0.05, -0.6, Some(0.95), 0),
                p(0.09, 0.2, Some(0.80), 1),
                p(0.06, 0.7, Some(0.70), 2),
                p(0.07, 0.1, Some(0.85), 3),
            ]
        };
        let tags = |v: &[IntrinsicProposal]| v.iter().map(|x| x.assignment[0]).collect::<Vec<_>>();
        let mut v = fresh();
        rank_proposals(&mut v, true);
        assert!(settle_ranking(&mut v, &cfg));
        assert_eq!(tags(&v), vec![3, 2, 3]);
        let mut v = fresh();
        for x in &mut v {
            x.curvature = x.curvature.map(|c| c - 0.5);
        }
        rank_proposals(&mut v, true);
        assert!(!settle_ranking(&mut v, &cfg));
        assert_eq!(tags(&v), vec![2, 3]);
        let mut v = fresh();
        v[3].distortion = cfg.max_distortion + 0.01;
        rank_proposals(&mut v, true);
        assert!(!settle_ranking(&mut v, &cfg));
        // Other starts' proposals only as the sure one; none when the first start's best is
        // beyond `max_distortion`.
        let mut v = fresh();
        v[3].start = 1;
        v[2].start = 1;
        rank_proposals(&mut v, true);
        assert!(settle_ranking(&mut v, &cfg));
        assert_eq!(tags(&v), vec![3, 1, 0]);
        assert_eq!(v[0].start, 1);
        let mut v = fresh();
        for x in &mut v {
            x.distortion += cfg.max_distortion;
        }
        v[3].start = 1;
        v[3].distortion = 0.01;
        rank_proposals(&mut v, true);
        assert!(settle_ranking(&mut v, &cfg));
        assert_eq!(tags(&v), vec![3]);
    }
}
