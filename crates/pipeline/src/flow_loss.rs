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

/// One view's camera as the loss projects with it: `pc = R p + t`, then
/// `x = s pc.x / d + cx`, `y = -s pc.y / d + cy` (image-width units) with the depth divisor
/// `d = -pc.z` (perspective) or 1 (orthographic).
#[derive(Clone, Copy, Debug)]
struct ViewProjection {
    rotation: glam::DMat3,
    /// `R^T`, which takes the gradient back from camera coordinates.
    rotation_t: glam::DMat3,
    translation: DVec3,
    scale: f64,
    cx: f64,
    cy: f64,
    perspective: bool,
}

impl ViewProjection {
    /// The projection of `p` and its 2x3 Jacobian (rows `dx/dp`, `dy/dp`).
    fn project(&self, p: DVec3) -> ([f64; 2], [DVec3; 2]) {
        let pc = self.rotation * p + self.translation;
        let (d, dd_dz) = if self.perspective {
            (-pc.z, -1.0)
        } else {
            (1.0, 0.0)
        };
        let inv = 1.0 / d;
        let s = self.scale;
        let x = s * pc.x * inv + self.cx;
        let y = -s * pc.y * inv + self.cy;
        // In camera coordinates: dx/dpc = s (1/d, 0, -pc.x dd/dz / d^2), likewise y.
        let gx = DVec3::new(s * inv, 0.0, -s * pc.x * dd_dz * inv * inv);
        let gy = DVec3::new(0.0, -s * inv, s * pc.y * dd_dz * inv * inv);
        ([x, y], [self.rotation_t * gx, self.rotation_t * gy])
    }
}

/// One used pixel: its source face's corners and barycentrics, its view, the goal `g(p)`
/// (image-width units) and its weight (each view's sum to 1, divided by the number of
/// views).
#[derive(Clone, Copy, Debug)]
struct FlowPixel {
    corners: [u32; 3],
    bary: [f64; 3],
    view: u32,
    goal: [f64; 2],
    weight: f64,
    /// The corners' entries in [`FlowLoss::projected`] (one per vertex and view).
    projected: [u32; 3],
}

/// Flow loss over a set of views (see the module docs). Evaluated on the host with its
/// gradient ([`stablescore_register::host_term`]).
pub struct FlowLoss {
    views: Vec<ViewProjection>,
    pixels: Vec<FlowPixel>,
    /// The `(vertex, view)` pairs the pixels' corners use, each projected once per call.
    projected: Vec<(u32, u32)>,
    pixels_per_view: Vec<usize>,
}

impl FlowLoss {
    /// Builds the loss from the undeformed source `v`/`f`, its rasterization per camera and
    /// the flow targets (same resolution as the rasters). At most `max_pixels` pixels per view
    /// are kept (a regular subsample, highest weight first is not needed: pixels are uniform).
    pub fn new(
        v: &[DVec3],
        f: &[[u32; 3]],
        cameras: &[Camera],
        rasters: &[Raster],
        targets: &[FlowTarget],
        max_pixels: usize,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(
            cameras.len() == rasters.len() && rasters.len() == targets.len(),
            "flow loss: {} cameras, {} rasters, {} flow targets",
            cameras.len(),
            rasters.len(),
            targets.len()
        );
        let mut views = Vec::new();
        let mut pixels = Vec::new();
        let mut pixels_per_view = Vec::new();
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
            let inv_w = 1.0 / raster.width as f64;
            let (cx, cy) = cam.principal_point();
            let view = ViewProjection {
                rotation: cam.rotation(),
                rotation_t: cam.rotation().transpose(),
                translation: cam.view.w_axis.truncate(),
                scale: cam.focal_px() * inv_w,
                cx: cx * inv_w,
                cy: cy * inv_w,
                perspective: matches!(cam.projection, Projection::Perspective { .. }),
            };
            let wsum: f64 = used.iter().map(|&p| tgt.weight[p] as f64).sum();
            let k = views.len() as u32;
            for &p in &used {
                let corners = f[raster.face[p] as usize];
                let b = raster.bary[p];
                let bary = [b[0] as f64, b[1] as f64, b[2] as f64];
                let mut goal = [tgt.flow[p][0] as f64 * inv_w, tgt.flow[p][1] as f64 * inv_w];
                for c in 0..3 {
                    let q = cam.project(v[corners[c] as usize]);
                    goal[0] += bary[c] * q.x * inv_w;
                    goal[1] += bary[c] * q.y * inv_w;
                }
                pixels.push(FlowPixel {
                    corners,
                    bary,
                    view: k,
                    goal,
                    weight: tgt.weight[p] as f64 / wsum,
                    projected: [0; 3],
                });
            }
            views.push(view);
            pixels_per_view.push(used.len());
        }
        anyhow::ensure!(
            !views.is_empty(),
            "flow loss: no confident flow pixel in any view (the 2D model found no matches)"
        );
        let per_view = 1.0 / views.len() as f64;
        let mut slot: std::collections::HashMap<(u32, u32), u32> = Default::default();
        let mut projected = Vec::new();
        for px in &mut pixels {
            px.weight *= per_view;
            for c in 0..3 {
                let key = (px.corners[c], px.view);
                px.projected[c] = *slot.entry(key).or_insert_with(|| {
                    projected.push(key);
                    projected.len() as u32 - 1
                });
            }
        }
        Ok(Self {
            views,
            pixels,
            projected,
            pixels_per_view,
        })
    }

    /// `L_flow = sum_p w_p |sum_k b_k Pi(phi_k) - g(p)|_1` at the host positions `phi`, and
    /// its gradient `dL/dphi_k = sum_p w_p b_k J_k^T sign(r_p)` (`J_k` the projection's
    /// Jacobian at `phi_k`).
    fn value_and_gradient(&self, phi: &[DVec3]) -> stablescore_register::HostValue {
        use rayon::prelude::*;
        let sign = |x: f64| if x == 0.0 { 0.0 } else { x.signum() };
        // Each used (vertex, view) projected once, with its Jacobian.
        let proj: Vec<([f64; 2], [DVec3; 2])> = self
            .projected
            .par_iter()
            .map(|&(v, k)| self.views[k as usize].project(phi[v as usize]))
            .collect();
        // Per pixel: its value and d/d(projection) of each corner, w b_k sign(r).
        let per: Vec<(f64, [f64; 2])> = self
            .pixels
            .par_iter()
            .map(|px| {
                let mut r = [-px.goal[0], -px.goal[1]];
                for c in 0..3 {
                    let q = proj[px.projected[c] as usize].0;
                    r[0] += px.bary[c] * q[0];
                    r[1] += px.bary[c] * q[1];
                }
                let value = px.weight * (r[0].abs() + r[1].abs());
                (value, [sign(r[0]) * px.weight, sign(r[1]) * px.weight])
            })
            .collect();
        let mut g_proj = vec![[0.0f64; 2]; proj.len()];
        for (px, (_, g)) in self.pixels.iter().zip(&per) {
            for c in 0..3 {
                let e = &mut g_proj[px.projected[c] as usize];
                e[0] += g[0] * px.bary[c];
                e[1] += g[1] * px.bary[c];
            }
        }
        let mut grad = vec![DVec3::ZERO; phi.len()];
        for ((&(v, _), (_, j)), g) in self.projected.iter().zip(&proj).zip(&g_proj) {
            grad[v as usize] += j[0] * g[0] + j[1] * g[1];
        }
        let value = per.iter().map(|p| p.0).sum();
        stablescore_register::HostValue::of_points(value, &grad)
    }

    /// Pixels used per view.
    pub fn pixels_per_view(&self) -> Vec<usize> {
        self.pixels_per_view.clone()
    }
}

impl Loss for FlowLoss {
    fn name(&self) -> &str {
        "flow"
    }

    fn host_value(&self, phi: &[DVec3], _iter: usize) -> Option<stablescore_register::HostValue> {
        Some(self.value_and_gradient(phi))
    }
}
