//! The semantic-flow loss of the paper (eq. 7-8):
//!
//! ```text
//! F_i     = Pi(Phi, C_i) - Pi(V_src, C_i)          per-vertex 2D displacement
//! S~^i    = R(M_src, F_i, C_i)                      flow rendered on the *undeformed* source
//! L_flow  = sum_i || S~^i - S^i ||_1                over confident pixels
//! ```
//!
//! The rasterization of the undeformed source never changes, so each foreground pixel `p`
//! of view `i` keeps its face `(a, b, c)` and barycentrics `w` for the whole optimisation:
//!
//! ```text
//! S~^i(p) = sum_k w_k (Pi(Phi_k) - Pi(V_k)),   k in {a, b, c}
//! ```
//!
//! a fixed sparse linear map of the projected vertices. With the constant
//! `g(p) = S^i(p) + sum_k w_k Pi(V_k)` (the matched target pixel, up to the perspective
//! interpolation error), the per-pixel residual is `sum_k w_k Pi(Phi_k) - g(p)`. Pixels are
//! measured in units of the image width so the weight does not depend on the resolution;
//! each view's term is the confidence-weighted mean over its pixels and views are averaged.

use burn::tensor::{Int, Tensor, TensorData};
use glam::DVec3;
use stablescore_register::Loss;
use stablescore_render::{BACKGROUND, Camera, Projection, Raster};

/// The 2D target of one view: per source pixel, the flow to its matched target pixel.
#[derive(Clone, Debug)]
pub struct FlowTarget {
    pub width: usize,
    pub height: usize,
    /// `target pixel - source pixel` (pixels, x right, y down).
    pub flow: Vec<[f32; 2]>,
    /// Weight of each pixel (0 = not used).
    pub weight: Vec<f32>,
}

impl FlowTarget {
    /// The target of a semantic flow: weight 1 where the flow is valid and its confidence
    /// is at least `min_confidence`, 0 elsewhere.
    pub fn from_flow(fl: &stablescore_infer::flow::SemanticFlow, min_confidence: f32) -> Self {
        Self {
            width: fl.width,
            height: fl.height,
            flow: fl.flow.clone(),
            weight: fl
                .valid
                .iter()
                .zip(&fl.confidence)
                .map(|(&ok, &c)| f32::from(u8::from(ok && c >= min_confidence)))
                .collect(),
        }
    }
}

/// All views' terms stacked, so one pass of tensor ops serves every view (per-view ops on
/// small tensors cost more in dispatch than in arithmetic on the CPU backends).
struct Batched {
    /// `[3, 3K]`: block `k` is the transposed rotation `R_k^T` (`pc = p R^T + t`).
    rot_t: Tensor<2>,
    /// `[1, 3K]` translations.
    trans: Tensor<2>,
    /// `[1, K, 1]` per view: `focal / width`, principal point / width, and 1 for
    /// perspective views (0 for orthographic, whose depth divisor is 1).
    scale: Tensor<3>,
    cx: Tensor<3>,
    cy: Tensor<3>,
    persp: Tensor<3>,
    /// Corner rows of every used pixel in the stacked projections `[N * K, 2]`
    /// (`vertex * K + view`), `[3P]`.
    idx: Tensor<1, Int>,
    /// Barycentrics `[P, 3, 1]`.
    bary: Tensor<3>,
    /// Goal `g(p)` in image-width units, `[P, 2]`.
    goal: Tensor<2>,
    /// Weights `[P, 1]`: each view's sum to 1, divided by the number of views.
    weight: Tensor<2>,
    n_vertices: usize,
    n_views: usize,
    n_pixels: usize,
}

/// Flow loss over a set of views (see the module docs).
pub struct FlowLoss {
    batched: Batched,
    pixels_per_view: Vec<usize>,
}

impl FlowLoss {
    /// Builds the loss from the undeformed source `v`/`f`, its rasterization per camera and
    /// the flow targets (same resolution as the rasters). At most `max_pixels` pixels per view
    /// are kept (a regular subsample, highest weight first is not needed: pixels are uniform).
    /// `device` is the (autodiff) device the registration runs on.
    pub fn new(
        v: &[DVec3],
        f: &[[u32; 3]],
        cameras: &[Camera],
        rasters: &[Raster],
        targets: &[FlowTarget],
        max_pixels: usize,
        device: &burn::prelude::Device,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(
            cameras.len() == rasters.len() && rasters.len() == targets.len(),
            "flow loss: {} cameras, {} rasters, {} flow targets",
            cameras.len(),
            rasters.len(),
            targets.len()
        );
        struct HostView {
            corners: Vec<u32>,
            bary: Vec<f32>,
            goal: Vec<f32>,
            weight: Vec<f32>,
            rot_t: [[f32; 3]; 3],
            trans: [f32; 3],
            scale: f32,
            cx: f32,
            cy: f32,
            persp: f32,
        }
        let mut hosts: Vec<HostView> = Vec::new();
        for ((cam, raster), tgt) in cameras.iter().zip(rasters).zip(targets) {
            anyhow::ensure!(
                raster.width as usize == tgt.width && raster.height as usize == tgt.height,
                "flow loss: raster {}x{} but flow {}x{}",
                raster.width,
                raster.height,
                tgt.width,
                tgt.height
            );
            let used: Vec<usize> = (0..tgt.flow.len())
                .filter(|&p| tgt.weight[p] > 0.0 && raster.face[p] != BACKGROUND)
                .collect();
            if used.is_empty() {
                continue;
            }
            let step = used.len().div_ceil(max_pixels.max(1));
            let used: Vec<usize> = used.into_iter().step_by(step).collect();
            let projected: Vec<(f64, f64)> = v
                .iter()
                .map(|&p| {
                    let q = cam.project(p);
                    (q.x, q.y)
                })
                .collect();
            let inv_w = 1.0 / raster.width as f64;
            let mut corners = Vec::with_capacity(used.len() * 3);
            let mut bary = Vec::with_capacity(used.len() * 3);
            let mut goal = Vec::with_capacity(used.len() * 2);
            let mut weight = Vec::with_capacity(used.len());
            for &p in &used {
                let face = f[raster.face[p] as usize];
                let w = raster.bary[p];
                let (mut gx, mut gy) = (tgt.flow[p][0] as f64, tgt.flow[p][1] as f64);
                for k in 0..3 {
                    let (x, y) = projected[face[k] as usize];
                    gx += w[k] as f64 * x;
                    gy += w[k] as f64 * y;
                    corners.push(face[k]);
                    bary.push(w[k]);
                }
                goal.push((gx * inv_w) as f32);
                goal.push((gy * inv_w) as f32);
                weight.push(tgt.weight[p]);
            }
            let wsum: f32 = weight.iter().sum();
            let weight: Vec<f32> = weight.iter().map(|w| w / wsum).collect();
            let r = cam.rotation();
            let t = cam.view.w_axis.truncate();
            // rot_t[j][i] = R[i][j]: row j of R^T is column j of R.
            let mut rot_t = [[0.0f32; 3]; 3];
            for (j, row) in rot_t.iter_mut().enumerate() {
                for (i, x) in row.iter_mut().enumerate() {
                    *x = r.col(j)[i] as f32;
                }
            }
            let (cx, cy) = cam.principal_point();
            hosts.push(HostView {
                corners,
                bary,
                goal,
                weight,
                rot_t,
                trans: [t.x as f32, t.y as f32, t.z as f32],
                scale: (cam.focal_px() * inv_w) as f32,
                cx: (cx * inv_w) as f32,
                cy: (cy * inv_w) as f32,
                persp: if matches!(cam.projection, Projection::Perspective { .. }) {
                    1.0
                } else {
                    0.0
                },
            });
        }
        anyhow::ensure!(
            !hosts.is_empty(),
            "flow loss: no confident flow pixel in any view (the 2D model found no matches)"
        );
        let k = hosts.len();
        let n = v.len();
        // [3, 3K]: entry (j, 3k + i) = R_k^T[j][i].
        let mut rot = vec![0.0f32; 9 * k];
        for (vk, h) in hosts.iter().enumerate() {
            for j in 0..3 {
                for i in 0..3 {
                    rot[j * 3 * k + 3 * vk + i] = h.rot_t[j][i];
                }
            }
        }
        let trans: Vec<f32> = hosts.iter().flat_map(|h| h.trans).collect();
        let per = |g: fn(&HostView) -> f32| -> Tensor<3> {
            let d: Vec<f32> = hosts.iter().map(g).collect();
            Tensor::from_data(TensorData::new(d, [1, k, 1]), device)
        };
        let mut idx = Vec::new();
        let mut bary = Vec::new();
        let mut goal = Vec::new();
        let mut weight = Vec::new();
        for (vk, h) in hosts.iter().enumerate() {
            idx.extend(h.corners.iter().map(|&c| (c as usize * k + vk) as i64));
            bary.extend_from_slice(&h.bary);
            goal.extend_from_slice(&h.goal);
            weight.extend(h.weight.iter().map(|w| w / k as f32));
        }
        let p = weight.len();
        let batched = Batched {
            rot_t: Tensor::from_data(TensorData::new(rot, [3, 3 * k]), device),
            trans: Tensor::from_data(TensorData::new(trans, [1, 3 * k]), device),
            scale: per(|h| h.scale),
            cx: per(|h| h.cx),
            cy: per(|h| h.cy),
            persp: per(|h| h.persp),
            idx: Tensor::from_data(TensorData::new(idx, [3 * p]), device),
            bary: Tensor::from_data(TensorData::new(bary, [p, 3, 1]), device),
            goal: Tensor::from_data(TensorData::new(goal, [p, 2]), device),
            weight: Tensor::from_data(TensorData::new(weight, [p, 1]), device),
            n_vertices: n,
            n_views: k,
            n_pixels: p,
        };
        Ok(Self {
            batched,
            pixels_per_view: hosts.iter().map(|h| h.weight.len()).collect(),
        })
    }

    /// Pixels used per view.
    pub fn pixels_per_view(&self) -> Vec<usize> {
        self.pixels_per_view.clone()
    }

    /// Projections of all vertices under every view, image-width units, `[N * K, 2]`
    /// (row `vertex * K + view`).
    fn project(b: &Batched, phi: &Tensor<2>) -> Tensor<2> {
        let (n, k) = (b.n_vertices, b.n_views);
        let pc = (phi.clone().matmul(b.rot_t.clone()) + b.trans.clone()).reshape([n, k, 3]);
        let x = pc.clone().narrow(2, 0, 1);
        let y = pc.clone().narrow(2, 1, 1);
        // Perspective: divide by the depth -z; orthographic: by 1.
        let depth = pc.narrow(2, 2, 1).neg() * b.persp.clone() - b.persp.clone().sub_scalar(1.0);
        let px = (x / depth.clone()) * b.scale.clone() + b.cx.clone();
        let py = (y / depth) * b.scale.clone().neg() + b.cy.clone();
        Tensor::cat(vec![px, py], 2).reshape([n * k, 2])
    }

    /// Rendered flow residuals of all used pixels, `[P, 2]` (image-width units).
    fn residual(b: &Batched, phi: &Tensor<2>) -> Tensor<2> {
        let proj = Self::project(b, phi);
        let p = b.n_pixels;
        let corners = proj.select(0, b.idx.clone()).reshape([p, 3, 2]);
        let interp: Tensor<2> = (corners * b.bary.clone()).sum_dim(1).reshape([p, 2]);
        interp - b.goal.clone()
    }
}

impl Loss for FlowLoss {
    fn name(&self) -> &str {
        "flow"
    }

    fn loss(&self, phi: &Tensor<2>, _iter: usize) -> Tensor<1> {
        // L1 per pixel, weighted: per-view weighted means averaged over the views.
        let r = Self::residual(&self.batched, phi).abs().sum_dim(1); // [P, 1]
        (r * self.batched.weight.clone()).sum()
    }
}
