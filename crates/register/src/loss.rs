//! Loss terms on the deformed source vertices, and the [`Loss`] hook further terms (the 2D
//! semantic flow) plug into.
//!
//! Every term is computed in the *unit frame* (see [`crate::frame::Similarity`]): both
//! meshes are centred and scaled to total area 1, so weights do not depend on the input
//! units. Non-differentiable parts (nearest neighbours, closest points, rasterization) are
//! evaluated on the host and enter the graph as constants; distances and normals are Burn
//! expressions of the vertex positions, so gradients flow into them.

use std::sync::Mutex;

use burn::tensor::{Int, Tensor, TensorData};
use glam::DVec3;
use rayon::prelude::*;
use stablescore_mesh::bvh::{Bvh, closest_point_triangle};
use stablescore_mesh::knn::PointKnn;
use stablescore_render::{BACKGROUND, Camera, rasterize};

use crate::config::ChamferMetric;
use crate::tensor;

/// A loss term on the current deformed source vertices `phi` (`[n, 3]`, unit frame of the
/// target). Returns a one-element tensor, *unweighted*; the registration multiplies it by
/// the term's weight. `iter` is the current iteration (for schedules and refresh rates).
pub trait Loss: Send {
    /// Short name for logs and the report (e.g. "chamfer").
    fn name(&self) -> &str;
    fn loss(&self, phi: &Tensor<2>, iter: usize) -> Tensor<1>;
}

/// Per-row Euclidean length of `[m, 3]` differences under `metric`, averaged: `[1]`.
fn mean_distance(diff: Tensor<2>, metric: ChamferMetric, eps: f64) -> Tensor<1> {
    let d2 = diff.powi_scalar(2).sum_dim(1); // [m, 1]
    let per = match metric {
        ChamferMetric::Squared => d2,
        ChamferMetric::L2 => d2.add_scalar(eps * eps).sqrt().sub_scalar(eps),
    };
    per.mean()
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
    /// Cached constant tensor of the target points (device-specific, built lazily).
    target_tensor: Mutex<Option<Tensor<2>>>,
    /// Closest target points and nearest source vertices of the last refresh.
    matches: Mutex<Option<ChamferMatches>>,
}

/// Source faces and the faces around each source vertex.
type FacesAround = (Vec<[u32; 3]>, Vec<Vec<u32>>);

/// Host-side matches of one refresh (constants of the graph).
struct ChamferMatches {
    built_at: usize,
    /// Closest target surface point of each deformed source vertex, `[n, 3]`.
    closest: Tensor<2>,
    /// Nearest deformed source vertex of each target point, `[m]` (vertex variant), or the
    /// corners `[m]` x 3 and barycentrics `[m, 3]` of its closest point on the deformed
    /// source surface (surface variant).
    nearest: SourceMatch,
}

// Burn tensor handles are large (~256 bytes); one value exists per refresh, so size is moot.
#[allow(clippy::large_enum_variant)]
#[derive(Clone)]
enum SourceMatch {
    Vertex(Tensor<1, Int>),
    Surface(Box<([Tensor<1, Int>; 3], [Tensor<2>; 3])>),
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
            target_tensor: Mutex::new(None),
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

    fn compute_matches(&self, phi: &Tensor<2>, iter: usize) -> ChamferMatches {
        let host = tensor::to_points(phi);
        let closest: Vec<DVec3> = self
            .target_bvh
            .closest_points(&host)
            .iter()
            .map(|h| h.point)
            .collect();
        let knn = PointKnn::new(&host).expect("deformed vertices are finite and non-empty");
        let nn: Vec<u32> = knn
            .nearest_many(&self.target_points)
            .iter()
            .map(|&(i, _)| i as u32)
            .collect();
        let nearest = match &self.source_faces {
            None => SourceMatch::Vertex(tensor::indices(&nn, &phi.device())),
            Some((faces, around)) => {
                let hits: Vec<([u32; 3], [f64; 3])> = nn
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
                    .collect();
                let corner = |k: usize| -> Vec<u32> { hits.iter().map(|h| h.0[k]).collect() };
                let weight = |k: usize| -> Tensor<2> {
                    let w: Vec<f64> = hits.iter().map(|h| h.1[k]).collect();
                    tensor::floats(&w, [hits.len(), 1], &phi.device())
                };
                SourceMatch::Surface(Box::new((
                    [
                        tensor::indices(&corner(0), &phi.device()),
                        tensor::indices(&corner(1), &phi.device()),
                        tensor::indices(&corner(2), &phi.device()),
                    ],
                    [weight(0), weight(1), weight(2)],
                )))
            }
        };
        ChamferMatches {
            built_at: iter,
            closest: tensor::points(&closest, &phi.device()),
            nearest,
        }
    }

    /// Both directions separately, `(source -> target, target -> source)`, at iteration
    /// `iter` (matches are refreshed when stale).
    pub fn directions(&self, phi: &Tensor<2>, iter: usize) -> (Tensor<1>, Tensor<1>) {
        let (closest, nearest) = {
            let mut m = self.matches.lock().expect("chamfer cache poisoned");
            let c = refreshed(&mut m, iter, self.refresh_every, || {
                self.compute_matches(phi, iter)
            });
            (c.closest.clone(), c.nearest.clone())
        };
        let to_target = mean_distance(phi.clone() - closest, self.metric, self.eps);
        let q = {
            let mut cache = self.target_tensor.lock().expect("chamfer cache poisoned");
            cache
                .get_or_insert_with(|| tensor::points(&self.target_points, &phi.device()))
                .clone()
        };
        let gathered = match nearest {
            SourceMatch::Vertex(idx) => phi.clone().select(0, idx),
            SourceMatch::Surface(m) => {
                let ([c0, c1, c2], [w0, w1, w2]) = *m;
                phi.clone().select(0, c0) * w0
                    + phi.clone().select(0, c1) * w1
                    + phi.clone().select(0, c2) * w2
            }
        };
        let to_source = mean_distance(gathered - q, self.metric, self.eps);
        (to_target, to_source)
    }
}

impl Loss for ChamferLoss {
    fn name(&self) -> &str {
        "chamfer"
    }

    fn loss(&self, phi: &Tensor<2>, iter: usize) -> Tensor<1> {
        let (a, b) = self.directions(phi, iter);
        a + b
    }
}

/// Pixels of one refresh: for every pixel covered in both the source and the target
/// render of a view, the visible source face (as an index into `faces`) and the target's
/// normal there.
struct NormalPixels {
    built_at: usize,
    /// Distinct visible source faces: corner index tensors `[u]`.
    corners: [Tensor<1, Int>; 3],
    /// Per pixel: index into the distinct faces `[p]`.
    pixel_face: Tensor<1, Int>,
    /// Per pixel target normal `[p, 3]`.
    target_normal: Tensor<2>,
    n_pixels: usize,
}

/// Rendered-normal term: under fixed cameras shared with the target,
///
/// ```text
/// L_normal = 1/P sum_p || n_src(f_p) - n_tgt(p) ||_1
/// ```
///
/// over the `P` pixels where both the deformed source and the target are visible, with
/// `f_p` the visible source face (rasterized without gradient every `refresh_every`
/// iterations), `n_src(f)` its unit normal `normalize((p1-p0) x (p2-p0))` computed in Burn
/// from `phi` (so the loss is differentiable in the vertices), and `n_tgt(p)` the target's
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

    fn refresh(&self, phi: &Tensor<2>, iter: usize) -> NormalPixels {
        let host = tensor::to_points(phi);
        let mut face_slot = vec![u32::MAX; self.faces.len()];
        let mut distinct: Vec<u32> = Vec::new();
        let mut pixel_face = Vec::new();
        let mut target_normal: Vec<f32> = Vec::new();
        for (cam, tgt) in self.cameras.iter().zip(&self.target) {
            let r = rasterize(&host, &self.faces, cam);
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
                target_normal.extend_from_slice(&n);
            }
        }
        let corner = |k: usize| -> Vec<u32> {
            distinct
                .iter()
                .map(|&f| self.faces[f as usize][k])
                .collect()
        };
        let n_pixels = pixel_face.len();
        NormalPixels {
            built_at: iter,
            corners: [
                tensor::indices(&corner(0), &phi.device()),
                tensor::indices(&corner(1), &phi.device()),
                tensor::indices(&corner(2), &phi.device()),
            ],
            pixel_face: tensor::indices(&pixel_face, &phi.device()),
            target_normal: Tensor::<2>::from_data(
                TensorData::new(target_normal, [n_pixels, 3]),
                &phi.device(),
            ),
            n_pixels,
        }
    }

    /// Number of pixels in the current refresh (0 before the first call).
    pub fn n_pixels(&self) -> usize {
        self.cache
            .lock()
            .map(|c| c.as_ref().map_or(0, |p| p.n_pixels))
            .unwrap_or(0)
    }
}

impl Loss for NormalLoss {
    fn name(&self) -> &str {
        "normal"
    }

    fn loss(&self, phi: &Tensor<2>, iter: usize) -> Tensor<1> {
        let mut cache = self.cache.lock().expect("normal cache poisoned");
        let px = refreshed(&mut cache, iter, self.refresh_every, || {
            self.refresh(phi, iter)
        });
        if px.n_pixels == 0 {
            return Tensor::<1>::zeros([1], &phi.device());
        }
        let p0 = phi.clone().select(0, px.corners[0].clone());
        let p1 = phi.clone().select(0, px.corners[1].clone());
        let p2 = phi.clone().select(0, px.corners[2].clone());
        let n = (p1 - p0.clone()).cross(p2 - p0, 1);
        let len = n.clone().powi_scalar(2).sum_dim(1).add_scalar(1e-20).sqrt();
        let n = n / len;
        let per_pixel = n.select(0, px.pixel_face.clone());
        (per_pixel - px.target_normal.clone())
            .abs()
            .sum_dim(1)
            .mean()
    }
}
