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
use stablescore_mesh::bvh::Bvh;
use stablescore_mesh::knn::PointKnn;
use stablescore_render::{BACKGROUND, Camera, rasterize};

use crate::config::ChamferMetric;

/// A loss term on the current deformed source vertices `phi` (`[n, 3]`, unit frame of the
/// target). Returns a one-element tensor, *unweighted*; the registration multiplies it by
/// the term's weight. `iter` is the current iteration (for schedules and refresh rates).
pub trait Loss: Send {
    /// Short name for logs and the report (e.g. "chamfer").
    fn name(&self) -> &str;
    fn loss(&self, phi: &Tensor<2>, iter: usize) -> Tensor<1>;
}

/// Host copy of an `[n, 3]` tensor.
pub fn to_points(t: &Tensor<2>) -> Vec<DVec3> {
    let d: Vec<f64> = t.to_data().iter::<f64>().collect();
    d.chunks_exact(3)
        .map(|c| DVec3::new(c[0], c[1], c[2]))
        .collect()
}

/// Constant `[n, 3]` tensor from host points, on the device of `like`.
pub fn points_tensor(p: &[DVec3], like: &Tensor<2>) -> Tensor<2> {
    let data: Vec<f32> = p
        .iter()
        .flat_map(|q| [q.x as f32, q.y as f32, q.z as f32])
        .collect();
    Tensor::<2>::from_data(TensorData::new(data, [p.len(), 3]), &like.device())
}

/// Constant index tensor on the device of `like`.
pub fn index_tensor(idx: &[u32], like: &Tensor<2>) -> Tensor<1, Int> {
    let data: Vec<i64> = idx.iter().map(|&i| i as i64).collect();
    Tensor::<1, Int>::from_data(TensorData::new(data, [idx.len()]), &like.device())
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

/// Two-sided Chamfer term:
///
/// ```text
/// L_cd = 1/n sum_i rho(|phi_i - pi_T(phi_i)|) + 1/m sum_j rho(|q_j - phi_nn(j)|)
/// ```
///
/// where `pi_T` is the closest point on the target *surface* (BVH), `q_j` are area-uniform
/// target samples (or the target vertices), `nn(j)` the nearest deformed source vertex
/// (kd-tree rebuilt from the current `phi` every call), and `rho` the metric
/// (`sqrt(d^2+eps^2)-eps` or `d^2`). Closest points and neighbours are constants.
pub struct ChamferLoss {
    target_bvh: Bvh,
    target_points: Vec<DVec3>,
    metric: ChamferMetric,
    eps: f64,
    /// Cached constant tensor of the target points (device-specific, built lazily).
    target_tensor: Mutex<Option<Tensor<2>>>,
}

impl ChamferLoss {
    /// `target_v`, `target_f`: the target in the unit frame; `target_points`: the samples
    /// for the target -> source direction.
    pub fn new(
        target_v: &[DVec3],
        target_f: &[[u32; 3]],
        target_points: Vec<DVec3>,
        metric: ChamferMetric,
        eps: f64,
    ) -> crate::Result<Self> {
        Ok(Self {
            target_bvh: Bvh::new(target_v, target_f)?,
            target_points,
            metric,
            eps,
            target_tensor: Mutex::new(None),
        })
    }

    /// Both directions separately (for tests and diagnostics).
    pub fn directions(&self, phi: &Tensor<2>) -> (Tensor<1>, Tensor<1>) {
        let host = to_points(phi);
        let closest: Vec<DVec3> = self
            .target_bvh
            .closest_points(&host)
            .iter()
            .map(|h| h.point)
            .collect();
        let to_target = mean_distance(
            phi.clone() - points_tensor(&closest, phi),
            self.metric,
            self.eps,
        );
        let knn = PointKnn::new(&host).expect("deformed vertices are finite and non-empty");
        let nn: Vec<u32> = knn
            .nearest_many(&self.target_points)
            .iter()
            .map(|&(i, _)| i as u32)
            .collect();
        let q = {
            let mut cache = self.target_tensor.lock().expect("chamfer cache poisoned");
            cache
                .get_or_insert_with(|| points_tensor(&self.target_points, phi))
                .clone()
        };
        let gathered = phi.clone().select(0, index_tensor(&nn, phi));
        let to_source = mean_distance(gathered - q, self.metric, self.eps);
        (to_target, to_source)
    }
}

impl Loss for ChamferLoss {
    fn name(&self) -> &str {
        "chamfer"
    }

    fn loss(&self, phi: &Tensor<2>, _iter: usize) -> Tensor<1> {
        let (a, b) = self.directions(phi);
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
        let host = to_points(phi);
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
                index_tensor(&corner(0), phi),
                index_tensor(&corner(1), phi),
                index_tensor(&corner(2), phi),
            ],
            pixel_face: index_tensor(&pixel_face, phi),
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
        let stale = match cache.as_ref() {
            None => true,
            Some(c) => iter < c.built_at || iter - c.built_at >= self.refresh_every,
        };
        if stale {
            *cache = Some(self.refresh(phi, iter));
        }
        let px = cache.as_ref().expect("just refreshed");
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
