//! Loss terms on the deformed source vertices, and the [`Loss`] hook further terms (the 2D
//! semantic flow) plug into.
//!
//! Every term is computed in the *unit frame* (see [`crate::frame::Similarity`]): both
//! meshes are centred and scaled to total area 1, so weights do not depend on the input
//! units. Matches (nearest neighbours, closest points, rasterization) are constants between
//! refreshes; each term's value and its gradient in the vertex positions are computed on the
//! host in one pass and enter the graph as one node ([`crate::host_term`]).

use std::sync::Mutex;

use burn::tensor::Tensor;
use glam::DVec3;
use rayon::prelude::*;
use stablescore_mesh::bvh::{Bvh, closest_point_triangle};
use stablescore_mesh::knn::PointKnn;
use stablescore_render::{BACKGROUND, Camera, rasterize};

use crate::config::ChamferMetric;
use crate::host_term::{HostValue, host_term};
use crate::tensor;

/// A loss term on the current deformed source vertices `phi` (`[n, 3]`, unit frame of the
/// target), *unweighted*; the registration multiplies it by the term's weight. `iter` is
/// the current iteration (for schedules and refresh rates).
///
/// A term is either a **host term** (it implements [`Loss::host_value`]: value and gradient
/// from the host copy of `phi`, no graph, so the registration evaluates the host terms of
/// an iteration in parallel and then enters each as one node) or a **graph term** (it
/// overrides [`Loss::loss`] with Burn expressions and leaves `host_value` at `None`).
pub trait Loss: Send + Sync {
    /// Short name for logs and the report (e.g. "chamfer").
    fn name(&self) -> &str;

    /// The value and its gradient in `phi` (row-major `[n, 3]`) at the host positions
    /// `phi`; `None` for a graph term.
    fn host_value(&self, _phi: &[DVec3], _iter: usize) -> Option<HostValue> {
        None
    }

    /// The one-element term on `phi`. The default enters [`Loss::host_value`] as one node;
    /// graph terms override it.
    ///
    /// # Panics
    /// If a term implements neither (a programming error, not an input one).
    fn loss(&self, phi: &Tensor<2>, iter: usize) -> Tensor<1> {
        match self.host_value(&tensor::to_points(phi), iter) {
            Some(value) => host_term(phi, value),
            None => panic!(
                "the loss term {:?} implements neither host_value nor loss",
                self.name()
            ),
        }
    }
}

/// `rho(|d|)` of one difference under `metric`, and its gradient in `d`.
fn rho(d: DVec3, metric: ChamferMetric, eps: f64) -> (f64, DVec3) {
    match metric {
        ChamferMetric::Squared => (d.length_squared(), 2.0 * d),
        ChamferMetric::L2 => {
            let r = (d.length_squared() + eps * eps).sqrt();
            (r - eps, if r > 0.0 { d / r } else { DVec3::ZERO })
        }
    }
}

/// `1/m sum_j rho(|d_j|)` of `m` differences and its gradient in each `d_j`.
fn mean_rho(diffs: &[DVec3], metric: ChamferMetric, eps: f64) -> (f64, Vec<DVec3>) {
    let inv = 1.0 / diffs.len().max(1) as f64;
    let per: Vec<(f64, DVec3)> = diffs.par_iter().map(|&d| rho(d, metric, eps)).collect();
    let value = per.iter().map(|p| p.0).sum::<f64>() * inv;
    (value, per.into_iter().map(|p| p.1 * inv).collect())
}

/// A cached value that remembers the iteration it was built at.
trait BuiltAt {
    fn built_at(&self) -> usize;
}

impl BuiltAt for ChamferMatches {
    fn built_at(&self) -> usize {
        self.built_at
    }
}

impl BuiltAt for NormalPixels {
    fn built_at(&self) -> usize {
        self.built_at
    }
}

/// The cached value of `slot`, rebuilt by `build` first when there is none or it is stale:
/// built after iteration `iter`, or `refresh_every` or more iterations before it.
fn refreshed<T: BuiltAt>(
    slot: &mut Option<T>,
    iter: usize,
    refresh_every: usize,
    build: impl FnOnce() -> T,
) -> &T {
    let stale = match slot.as_ref() {
        None => true,
        Some(c) => iter < c.built_at() || iter - c.built_at() >= refresh_every,
    };
    if stale {
        *slot = Some(build());
    }
    slot.as_ref().expect("just refreshed")
}

/// Two-sided Chamfer term:
///
/// ```text
/// L_cd = 1/n sum_i rho(|phi_i - pi_T(phi_i)|) + 1/m sum_j rho(|q_j - phi_nn(j)|)
/// ```
///
/// where `pi_T` is the closest point on the target *surface* (BVH), `q_j` are area-uniform
/// target samples (or the target vertices), `nn(j)` the nearest deformed source vertex
/// (kd-tree rebuilt from the current `phi`), and `rho` the metric (`sqrt(d^2+eps^2)-eps`
/// or `d^2`). Closest points and neighbours are constants, recomputed every
/// `refresh_every` iterations (between refreshes the distances still use the current
/// `phi`, so only the matching lags, by a few small Adam steps).
pub struct ChamferLoss {
    target_bvh: Bvh,
    target_points: Vec<DVec3>,
    metric: ChamferMetric,
    eps: f64,
    refresh_every: usize,
    /// For the surface variant of the target -> source direction: the faces of the source
    /// and the faces around each source vertex.
    source_faces: Option<FacesAround>,
    /// Closest target points and nearest source vertices of the last refresh.
    matches: Mutex<Option<ChamferMatches>>,
}

/// Source faces and the faces around each source vertex.
type FacesAround = (Vec<[u32; 3]>, Vec<Vec<u32>>);

/// Host-side matches of one refresh (constants of the term).
struct ChamferMatches {
    built_at: usize,
    /// Closest target surface point of each deformed source vertex.
    closest: Vec<DVec3>,
    /// Per target point: the corners and barycentrics of its closest point on the deformed
    /// source (the nearest vertex `[i, i, i]`, `[1, 0, 0]` in the vertex variant).
    nearest: Vec<([u32; 3], [f64; 3])>,
}

impl ChamferLoss {
    /// `target_v`, `target_f`: the target in the unit frame; `target_points`: the samples
    /// for the target -> source direction; matches are recomputed every `refresh_every`
    /// iterations (1: every call).
    pub fn new(
        target_v: &[DVec3],
        target_f: &[[u32; 3]],
        target_points: Vec<DVec3>,
        metric: ChamferMetric,
        eps: f64,
        refresh_every: usize,
    ) -> crate::Result<Self> {
        Ok(Self {
            target_bvh: Bvh::new(target_v, target_f)?,
            target_points,
            metric,
            eps,
            refresh_every: refresh_every.max(1),
            source_faces: None,
            matches: Mutex::new(None),
        })
    }

    /// Measures the target -> source direction to the closest point on the deformed source
    /// *surface* instead of the nearest vertex: the nearest vertex (kd-tree) is refined to
    /// the closest point on the faces around it, and the distance is taken to
    /// `b0 phi_c0 + b1 phi_c1 + b2 phi_c2` (barycentrics constant). Unlike the vertex
    /// variant this exerts no tangential pull towards the target samples' Voronoi centroids.
    pub fn with_source_surface(mut self, n_vertices: usize, faces: &[[u32; 3]]) -> Self {
        let mut around = vec![Vec::new(); n_vertices];
        for (i, t) in faces.iter().enumerate() {
            for &c in t {
                around[c as usize].push(i as u32);
            }
        }
        self.source_faces = Some((faces.to_vec(), around));
        self
    }

    fn compute_matches(&self, host: &[DVec3], iter: usize) -> ChamferMatches {
        let closest: Vec<DVec3> = self
            .target_bvh
            .closest_points(host)
            .iter()
            .map(|h| h.point)
            .collect();
        let knn = PointKnn::new(host).expect("deformed vertices are finite and non-empty");
        let nn: Vec<u32> = knn
            .nearest_many(&self.target_points)
            .iter()
            .map(|&(i, _)| i as u32)
            .collect();
        let nearest = match &self.source_faces {
            None => nn.iter().map(|&i| ([i, i, i], [1.0, 0.0, 0.0])).collect(),
            Some((faces, around)) => nn
                .par_iter()
                .zip(self.target_points.par_iter())
                .map(|(&i, &q)| {
                    let mut best = ([i, i, i], [1.0, 0.0, 0.0]);
                    let mut best_d = (host[i as usize] - q).length_squared();
                    for &fi in &around[i as usize] {
                        let t = faces[fi as usize];
                        let [a, b, c] = t.map(|k| host[k as usize]);
                        let (p, bary) = closest_point_triangle(q, a, b, c);
                        let d = (p - q).length_squared();
                        if d < best_d {
                            best_d = d;
                            best = (t, bary);
                        }
                    }
                    best
                })
                .collect(),
        };
        ChamferMatches {
            built_at: iter,
            closest,
            nearest,
        }
    }

    /// Both directions' values and gradients at the host positions `phi` (matches
    /// refreshed when stale): `(source -> target, target -> source)`.
    fn host_directions(&self, phi: &[DVec3], iter: usize) -> (HostValue, HostValue) {
        let mut m = self.matches.lock().expect("chamfer cache poisoned");
        let c = refreshed(&mut m, iter, self.refresh_every, || {
            self.compute_matches(phi, iter)
        });
        let to_closest: Vec<DVec3> = phi.iter().zip(&c.closest).map(|(p, q)| *p - *q).collect();
        let (a, grad_a) = mean_rho(&to_closest, self.metric, self.eps);
        let point = |(t, w): &([u32; 3], [f64; 3])| {
            phi[t[0] as usize] * w[0] + phi[t[1] as usize] * w[1] + phi[t[2] as usize] * w[2]
        };
        let to_target: Vec<DVec3> = c
            .nearest
            .iter()
            .zip(&self.target_points)
            .map(|(m, q)| point(m) - *q)
            .collect();
        let (b, per_point) = mean_rho(&to_target, self.metric, self.eps);
        // The barycentric gather's adjoint: each target point's gradient goes to its corners.
        let mut grad_b = vec![DVec3::ZERO; phi.len()];
        for ((t, w), g) in c.nearest.iter().zip(&per_point) {
            for k in 0..3 {
                grad_b[t[k] as usize] += *g * w[k];
            }
        }
        (
            HostValue::of_points(a, &grad_a),
            HostValue::of_points(b, &grad_b),
        )
    }

    /// Both directions separately, `(source -> target, target -> source)`, at iteration
    /// `iter` (matches are refreshed when stale).
    pub fn directions(&self, phi: &Tensor<2>, iter: usize) -> (Tensor<1>, Tensor<1>) {
        let (a, b) = self.host_directions(&tensor::to_points(phi), iter);
        (host_term(phi, a), host_term(phi, b))
    }
}

impl Loss for ChamferLoss {
    fn name(&self) -> &str {
        "chamfer"
    }

    fn host_value(&self, phi: &[DVec3], iter: usize) -> Option<HostValue> {
        let (a, b) = self.host_directions(phi, iter);
        // One node for both directions.
        let gradient = a.gradient.iter().zip(b.gradient.iter()).map(|(x, y)| x + y);
        Some(HostValue {
            value: a.value + b.value,
            gradient: std::sync::Arc::new(gradient.collect()),
        })
    }
}

/// Pixels of one refresh: for every pixel covered in both the source and the target
/// render of a view, the visible source face (as an index into `faces`) and the target's
/// normal there.
struct NormalPixels {
    built_at: usize,
    /// Distinct visible source faces (their corners).
    faces: Vec<[u32; 3]>,
    /// Per pixel: index into `faces`.
    pixel_face: Vec<u32>,
    /// Per pixel target normal.
    target_normal: Vec<DVec3>,
}

/// Rendered-normal term: under fixed cameras shared with the target,
///
/// ```text
/// L_normal = 1/P sum_p || n_src(f_p) - n_tgt(p) ||_1
/// ```
///
/// over the `P` pixels where both the deformed source and the target are visible, with
/// `f_p` the visible source face (rasterized without gradient every `refresh_every`
/// iterations), `n_src(f)` its unit normal `normalize((p1-p0) x (p2-p0))` of `phi` (the
/// gradient flows through it), and `n_tgt(p)` the target's
/// interpolated vertex normal (a constant).
pub struct NormalLoss {
    cameras: Vec<Camera>,
    faces: Vec<[u32; 3]>,
    /// Per view, per pixel: the target normal where the target is visible.
    target: Vec<Vec<Option<[f32; 3]>>>,
    refresh_every: usize,
    cache: Mutex<Option<NormalPixels>>,
}

impl NormalLoss {
    /// `source_f`: faces of the deformed source; `target_v`, `target_f`: the target (unit
    /// frame); `cameras`: the shared rig.
    pub fn new(
        source_f: &[[u32; 3]],
        target_v: &[DVec3],
        target_f: &[[u32; 3]],
        cameras: Vec<Camera>,
        refresh_every: usize,
    ) -> Self {
        let vn = stablescore_mesh::ops::vertex_normals(target_v, target_f);
        let target = cameras
            .iter()
            .map(|cam| {
                let r = rasterize(target_v, target_f, cam);
                (0..r.face.len())
                    .map(|i| {
                        let f = r.face[i];
                        if f == BACKGROUND {
                            return None;
                        }
                        let b = r.bary[i];
                        let t = target_f[f as usize];
                        let n = vn[t[0] as usize] * b[0] as f64
                            + vn[t[1] as usize] * b[1] as f64
                            + vn[t[2] as usize] * b[2] as f64;
                        let n = n.normalize_or_zero();
                        Some([n.x as f32, n.y as f32, n.z as f32])
                    })
                    .collect()
            })
            .collect();
        Self {
            cameras,
            faces: source_f.to_vec(),
            target,
            refresh_every: refresh_every.max(1),
            cache: Mutex::new(None),
        }
    }

    fn refresh(&self, host: &[DVec3], iter: usize) -> NormalPixels {
        // The views rasterize in parallel; their pixels are then gathered in view order.
        let rasters: Vec<_> = self
            .cameras
            .par_iter()
            .map(|cam| rasterize(host, &self.faces, cam))
            .collect();
        let mut face_slot = vec![u32::MAX; self.faces.len()];
        let mut distinct: Vec<u32> = Vec::new();
        let mut pixel_face = Vec::new();
        let mut target_normal: Vec<DVec3> = Vec::new();
        for (r, tgt) in rasters.iter().zip(&self.target) {
            for (i, &f) in r.face.iter().enumerate() {
                let (true, Some(n)) = (f != BACKGROUND, tgt[i]) else {
                    continue;
                };
                let slot = &mut face_slot[f as usize];
                if *slot == u32::MAX {
                    *slot = distinct.len() as u32;
                    distinct.push(f);
                }
                pixel_face.push(*slot);
                target_normal.push(DVec3::new(n[0] as f64, n[1] as f64, n[2] as f64));
            }
        }
        NormalPixels {
            built_at: iter,
            faces: distinct.iter().map(|&f| self.faces[f as usize]).collect(),
            pixel_face,
            target_normal,
        }
    }

    /// `L_normal` at the host positions `phi` and its gradient. With `e1 = p1 - p0`,
    /// `e2 = p2 - p0`, `n = e1 x e2`, `u = n / |n|` and `g = dL/du` (the signs of the
    /// pixels' residuals over `P`): `dL/dn = (g - u (u . g)) / |n|`, `dL/de1 = e2 x dL/dn`,
    /// `dL/de2 = dL/dn x e1`.
    fn value_and_gradient(px: &NormalPixels, phi: &[DVec3]) -> HostValue {
        let n_pixels = px.pixel_face.len();
        let geometry: Vec<(DVec3, DVec3, DVec3, f64)> = px
            .faces
            .par_iter()
            .map(|t| {
                let [p0, p1, p2] = t.map(|k| phi[k as usize]);
                let (e1, e2) = (p1 - p0, p2 - p0);
                let n = e1.cross(e2);
                let len = (n.length_squared() + 1e-20).sqrt();
                (e1, e2, n / len, len)
            })
            .collect();
        let inv = 1.0 / n_pixels as f64;
        let mut value = 0.0;
        let mut g_unit = vec![DVec3::ZERO; px.faces.len()];
        for (&f, t) in px.pixel_face.iter().zip(&px.target_normal) {
            let r = geometry[f as usize].2 - *t;
            value += r.x.abs() + r.y.abs() + r.z.abs();
            // d|r|/dr = sign(r), 0 at the kink (as Burn's abs).
            let sign = |x: f64| if x == 0.0 { 0.0 } else { x.signum() };
            g_unit[f as usize] += DVec3::new(sign(r.x), sign(r.y), sign(r.z)) * inv;
        }
        let mut grad = vec![DVec3::ZERO; phi.len()];
        for ((t, &(e1, e2, u, len)), g) in px.faces.iter().zip(&geometry).zip(&g_unit) {
            let gn = (*g - u * u.dot(*g)) / len;
            let (g1, g2) = (e2.cross(gn), gn.cross(e1));
            grad[t[0] as usize] -= g1 + g2;
            grad[t[1] as usize] += g1;
            grad[t[2] as usize] += g2;
        }
        HostValue::of_points(value * inv, &grad)
    }

    /// Number of pixels in the current refresh (0 before the first call).
    pub fn n_pixels(&self) -> usize {
        self.cache
            .lock()
            .map(|c| c.as_ref().map_or(0, |p| p.pixel_face.len()))
            .unwrap_or(0)
    }
}

impl Loss for NormalLoss {
    fn name(&self) -> &str {
        "normal"
    }

    fn host_value(&self, phi: &[DVec3], iter: usize) -> Option<HostValue> {
        let mut cache = self.cache.lock().expect("normal cache poisoned");
        let px = refreshed(&mut cache, iter, self.refresh_every, || {
            self.refresh(phi, iter)
        });
        Some(if px.pixel_face.is_empty() {
            HostValue::of_points(0.0, &vec![DVec3::ZERO; phi.len()])
        } else {
            Self::value_and_gradient(px, phi)
        })
    }
}
