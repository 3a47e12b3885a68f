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

struct ViewTerm {
    /// Transposed view rotation `R^T` (`[3, 3]`) and translation (`[1, 3]`): `pc = p R^T + t`.
    rot_t: Tensor<2>,
    trans: Tensor<2>,
    focal: f64,
    cx: f64,
    cy: f64,
    perspective: bool,
    /// Corner vertices of every used pixel, `[3P]`.
    idx: Tensor<1, Int>,
    /// Barycentrics `[P, 3, 1]`.
    bary: Tensor<3>,
    /// Goal `g(p)` in image-width units, `[P, 2]`.
    goal: Tensor<2>,
    /// Normalised weights (sum 1), `[P, 1]`.
    weight: Tensor<2>,
    inv_width: f64,
    n_pixels: usize,
}

/// Flow loss over a set of views (see the module docs).
pub struct FlowLoss {
    views: Vec<ViewTerm>,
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
        let mut views = Vec::new();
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
            let mut idx = Vec::with_capacity(used.len() * 3);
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
                    idx.push(face[k] as i64);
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
            let rt: Vec<f32> = (0..3)
                .flat_map(|j| (0..3).map(move |i| (j, i)))
                .map(|(j, i)| r.col(j)[i] as f32)
                .collect();
            let n = used.len();
            views.push(ViewTerm {
                rot_t: Tensor::from_data(TensorData::new(rt, [3, 3]), device),
                trans: Tensor::from_data(
                    TensorData::new(vec![t.x as f32, t.y as f32, t.z as f32], [1, 3]),
                    device,
                ),
                focal: cam.focal_px(),
                cx: cam.principal_point().0,
                cy: cam.principal_point().1,
                perspective: matches!(cam.projection, Projection::Perspective { .. }),
                idx: Tensor::from_data(TensorData::new(idx, [3 * n]), device),
                bary: Tensor::from_data(TensorData::new(bary, [n, 3, 1]), device),
                goal: Tensor::from_data(TensorData::new(goal, [n, 2]), device),
                weight: Tensor::from_data(TensorData::new(weight, [n, 1]), device),
                inv_width: inv_w,
                n_pixels: n,
            });
        }
        anyhow::ensure!(
            !views.is_empty(),
            "flow loss: no confident flow pixel in any view (the 2D model found no matches)"
        );
        Ok(Self { views })
    }

    /// Pixels used per view.
    pub fn pixels_per_view(&self) -> Vec<usize> {
        self.views.iter().map(|v| v.n_pixels).collect()
    }

    /// Projection of all vertices to image-width units, `[n, 2]`.
    fn project(view: &ViewTerm, phi: &Tensor<2>) -> Tensor<2> {
        let pc = phi.clone().matmul(view.rot_t.clone()) + view.trans.clone();
        let x = pc.clone().narrow(1, 0, 1);
        let y = pc.clone().narrow(1, 1, 1);
        let s = view.focal * view.inv_width;
        let (cx, cy) = (view.cx * view.inv_width, view.cy * view.inv_width);
        if view.perspective {
            let depth = pc.narrow(1, 2, 1).neg();
            let px = (x / depth.clone()).mul_scalar(s).add_scalar(cx);
            let py = (y / depth).mul_scalar(-s).add_scalar(cy);
            Tensor::cat(vec![px, py], 1)
        } else {
            let px = x.mul_scalar(s).add_scalar(cx);
            let py = y.mul_scalar(-s).add_scalar(cy);
            Tensor::cat(vec![px, py], 1)
        }
    }

    /// Rendered flow residuals of one view, `[P, 2]` (image-width units).
    fn residual(view: &ViewTerm, phi: &Tensor<2>) -> Tensor<2> {
        let proj = Self::project(view, phi);
        let n = view.n_pixels;
        let corners = proj.select(0, view.idx.clone()).reshape([n, 3, 2]);
        let interp: Tensor<2> = (corners * view.bary.clone()).sum_dim(1).reshape([n, 2]);
        interp - view.goal.clone()
    }
}

impl Loss for FlowLoss {
    fn name(&self) -> &str {
        "flow"
    }

    fn loss(&self, phi: &Tensor<2>, _iter: usize) -> Tensor<1> {
        let k = self.views.len() as f64;
        let mut total: Option<Tensor<1>> = None;
        for view in &self.views {
            let r = Self::residual(view, phi).abs().sum_dim(1); // [P, 1] L1 per pixel
            let term = (r * view.weight.clone()).sum(); // weighted mean
            total = Some(match total {
                None => term,
                Some(t) => t + term,
            });
        }
        total.map(|t| t.div_scalar(k)).unwrap_or_else(|| {
            Tensor::<1>::from_data(TensorData::new(vec![0.0f32], [1]), &phi.device())
        })
    }
}
