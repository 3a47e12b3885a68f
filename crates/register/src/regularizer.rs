//! Regularizers of the deformation (paper Sec. 3.3, and two terms beyond it), each a
//! [`Regularizer`]: a term that sees the optimised variables (Jacobians or displacements)
//! as well as the solved vertices `phi`, and returns its *unweighted* value. Their weights
//! and schedules are the registration loop's business ([`crate::register`]).
//!
//! All Jacobian terms are area-weighted means over the source faces,
//! `sum_f |t_f| / A rho(J~_f - X_f)`, so the paper's weights mean the same at any face
//! count; `rho` is the squared or plain Frobenius norm ([`RegularizerNorm`]).

use burn::tensor::{Device, Int, Tensor};
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use stablescore_mesh::linalg::closest_rotation;
use stablescore_mesh::ops;

use crate::config::RegularizerNorm;
use crate::host_term::{HostValue, host_term};
use crate::poisson::PoissonSolver;
use crate::tensor;
use std::sync::Arc;

/// What a regularizer sees of the current deformation.
pub struct DeformedState<'a> {
    /// Solved vertices `[N, 3]` (unit frame).
    pub phi: &'a Tensor<2>,
    /// Host copy of `phi`.
    pub phi_host: &'a [DVec3],
    /// `J~`, `[F, 3, 3]` (NJF deformation).
    pub jacobians: Option<&'a Tensor<3>>,
    /// Host copy of `J~`, row-major `9 F` (NJF deformation).
    pub jacobians_host: Option<&'a [f64]>,
    /// `D`, `[N, 3]` (per-vertex deformation).
    pub displacements: Option<&'a Tensor<2>>,
}

/// The host copies a host regularizer reads (no tensors: they are evaluated in parallel).
#[derive(Clone, Copy)]
pub struct HostState<'a> {
    /// `phi`, unit frame.
    pub phi: &'a [DVec3],
    /// `J~` row-major, `9 F` (NJF deformation).
    pub jacobians: Option<&'a [f64]>,
}

impl<'a> DeformedState<'a> {
    /// The host part of the state.
    pub fn host(&self) -> HostState<'a> {
        HostState {
            phi: self.phi_host,
            jacobians: self.jacobians_host,
        }
    }
}

/// The variable a host regularizer's gradient is taken in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HostInput {
    /// The solved vertices `phi` (`[N, 3]`).
    Phi,
    /// The Jacobians `J~` (`[F, 3, 3]`).
    Jacobians,
}

/// A regularizer term, unweighted; terms whose variables are absent from the state (e.g. a
/// Jacobian term in vertex mode) are never built. As with [`crate::Loss`], a term is a host
/// term (it implements [`Regularizer::host_value`], whose gradient is in the variable it
/// names) or a graph term (it overrides [`Regularizer::loss`]).
pub trait Regularizer: Send {
    fn name(&self) -> &str;

    /// The value and its gradient at the host state; `None` for a graph term.
    fn host_value(&mut self, _state: HostState, _iter: usize) -> Option<(HostInput, HostValue)> {
        None
    }

    /// The one-element term. The default enters [`Regularizer::host_value`] as one node on
    /// the variable it names.
    ///
    /// # Panics
    /// If a term implements neither, or names a variable the state lacks (programming
    /// errors: the registration builds only the terms of its deformation).
    fn loss(&mut self, state: &DeformedState, iter: usize) -> Tensor<1> {
        let name = self.name().to_string();
        match self.host_value(state.host(), iter) {
            Some((input, value)) => enter_host_value(state, input, value, &name),
            None => panic!("the regularizer {name:?} implements neither host_value nor loss"),
        }
    }
}

/// `value` as one graph node on the variable `input` of `state`.
///
/// # Panics
/// If `state` lacks that variable (a Jacobian term in vertex mode).
pub fn enter_host_value(
    state: &DeformedState,
    input: HostInput,
    value: HostValue,
    name: &str,
) -> Tensor<1> {
    match input {
        HostInput::Phi => host_term(state.phi, value),
        HostInput::Jacobians => match state.jacobians {
            Some(jac) => host_term(jac, value),
            None => panic!("the {name} term is built for the NJF deformation only"),
        },
    }
}

/// `E = sum_f w_f rho(d_f)` for per-face 3x3 residuals `d_f = J_f - X_f` (row-major `9 F`,
/// `X` constant) and area weights `w`, with its gradient in `J`: `2 w_f d_f` (squared) or
/// `w_f d_f / |d_f|` (Frobenius, `|d| = sqrt(|d|^2 + 1e-12)`).
pub fn area_weighted_norm(
    jac: &[f64],
    reference: impl Fn(usize) -> [f64; 9] + Sync,
    area_w: &[f64],
    norm: RegularizerNorm,
) -> HostValue {
    let per: Vec<(f64, [f64; 9])> = jac
        .par_chunks_exact(9)
        .zip(area_w.par_iter())
        .enumerate()
        .map(|(f, (j, &w))| {
            let x = reference(f);
            let d: [f64; 9] = std::array::from_fn(|k| j[k] - x[k]);
            let sq: f64 = d.iter().map(|v| v * v).sum();
            match norm {
                RegularizerNorm::Squared => (w * sq, d.map(|v| 2.0 * w * v)),
                RegularizerNorm::Frobenius => {
                    let r = (sq + 1e-12).sqrt();
                    (w * r, d.map(|v| w * v / r))
                }
            }
        })
        .collect();
    let value = per.iter().map(|p| p.0).sum();
    HostValue {
        value,
        gradient: Arc::new(per.into_iter().flat_map(|p| p.1).collect()),
    }
}

/// Area weights `|t_f| / A` of the solver's faces (sum 1).
pub fn area_weights(solver: &PoissonSolver) -> Vec<f64> {
    let total = solver.total_area();
    solver.face_areas().iter().map(|a| a / total).collect()
}

fn jacobians<'a>(state: HostState<'a>, what: &str) -> &'a [f64] {
    match state.jacobians {
        Some(h) => h,
        None => panic!("the {what} term is built for the NJF deformation only"),
    }
}

const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// Identity term `L_id = sum_f |t_f|/A rho(J~_f - X_f)` with `X_f = I`, or the Jacobians
/// of a posed start (its weight decays over the run).
pub struct IdentityTerm {
    area_w: Arc<Vec<f64>>,
    norm: RegularizerNorm,
    /// `X` row-major, `9 F`; `None`: `I`.
    reference: Option<Arc<Vec<f64>>>,
}

impl IdentityTerm {
    pub fn new(area_w: Arc<Vec<f64>>, norm: RegularizerNorm) -> Self {
        Self {
            area_w,
            norm,
            reference: None,
        }
    }

    /// Holds the Jacobians to `reference` (row-major `9 F`) instead of `I`.
    pub fn with_reference(mut self, reference: Option<Arc<Vec<f64>>>) -> Self {
        self.reference = reference;
        self
    }
}

impl Regularizer for IdentityTerm {
    fn name(&self) -> &str {
        "identity"
    }
    fn host_value(&mut self, state: HostState, _iter: usize) -> Option<(HostInput, HostValue)> {
        let host = jacobians(state, "identity");
        let reference = self.reference.as_deref();
        let at = |f: usize| -> [f64; 9] {
            reference.map_or(IDENTITY, |x| std::array::from_fn(|k| x[9 * f + k]))
        };
        let term = area_weighted_norm(host, at, &self.area_w, self.norm);
        Some((HostInput::Jacobians, term))
    }
}

/// Shear-resistant term `L_shear = sum_f |t_f|/A rho(J~_f - R_f)`, `R_f` the closest
/// rotation (polar factor) of `J~_f`.
///
/// `R_f` enters as a constant: by the envelope theorem the gradient of `min_R ||J - R||` is
/// that of `||J - R*||` with `R*` fixed. It moves slowly, so it is recomputed every
/// `refresh_every` iterations.
pub struct ShearTerm {
    area_w: Arc<Vec<f64>>,
    norm: RegularizerNorm,
    refresh_every: usize,
    /// `R_f` row-major, `9 F`.
    rotations: Option<Vec<f64>>,
}

impl ShearTerm {
    pub fn new(area_w: Arc<Vec<f64>>, norm: RegularizerNorm, refresh_every: usize) -> Self {
        Self {
            area_w,
            norm,
            refresh_every: refresh_every.max(1),
            rotations: None,
        }
    }

    /// `R_f` of every row-major 3x3 in `jac`.
    fn closest_rotations(jac: &[f64]) -> Vec<f64> {
        jac.par_chunks_exact(9)
            .flat_map_iter(|m| {
                // Row-major J[c][k] -> glam column-major, and back (transpose).
                let mm =
                    DMat3::from_cols_array(&[m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8]]);
                closest_rotation(mm).transpose().to_cols_array()
            })
            .collect()
    }
}

impl Regularizer for ShearTerm {
    fn name(&self) -> &str {
        "shear"
    }
    fn host_value(&mut self, state: HostState, iter: usize) -> Option<(HostInput, HostValue)> {
        let host = jacobians(state, "shear");
        if self.rotations.is_none() || iter.is_multiple_of(self.refresh_every) {
            self.rotations = Some(Self::closest_rotations(host));
        }
        let rot = self.rotations.as_deref().expect("just computed");
        let at = |f: usize| -> [f64; 9] { std::array::from_fn(|k| rot[9 * f + k]) };
        let term = area_weighted_norm(host, at, &self.area_w, self.norm);
        Some((HostInput::Jacobians, term))
    }
}

/// Laplacian smoothing of per-vertex displacements (the vertex baseline's regularizer):
///
/// ```text
/// L_lap = (1/N) sum_i || D_i - (1/|N(i)|) sum_{j in N(i)} D_j ||^2 / h^2
/// ```
///
/// with the uniform (graph) Laplacian and `h` the mean source edge length, so the value is
/// a squared fraction of an edge whatever the resolution. Neighbour lists are padded to the
/// largest degree (padding weight 0), so the operator is one gather and one weighted sum.
pub struct UniformLaplacian {
    /// `[N * K]` neighbour indices (padded with the vertex itself).
    neighbours: Tensor<1, Int>,
    /// `[N, K, 1]` weights `1/|N(i)|` (0 for padding).
    weights: Tensor<3>,
    n: usize,
    k: usize,
    inv_h2: f64,
}

impl UniformLaplacian {
    pub fn new(v: &[DVec3], f: &[[u32; 3]], device: &Device) -> Self {
        let n = v.len();
        let edges = ops::edges(f);
        let adj = ops::vertex_adjacency(n, f);
        let edge_len: f64 = edges
            .iter()
            .map(|[a, b]| (v[*a as usize] - v[*b as usize]).length())
            .sum();
        let k = adj.iter().map(Vec::len).max().unwrap_or(0).max(1);
        let mut idx = Vec::with_capacity(n * k);
        let mut w = Vec::with_capacity(n * k);
        for (i, nb) in adj.iter().enumerate() {
            for s in 0..k {
                match nb.get(s) {
                    Some(&j) => {
                        idx.push(j);
                        w.push(1.0 / nb.len() as f64);
                    }
                    None => {
                        idx.push(i as u32);
                        w.push(0.0);
                    }
                }
            }
        }
        let h = if edges.is_empty() {
            1.0
        } else {
            edge_len / edges.len() as f64
        };
        Self {
            neighbours: tensor::indices(&idx, device),
            weights: tensor::floats(&w, [n, k, 1], device),
            n,
            k,
            inv_h2: 1.0 / (h * h).max(1e-30),
        }
    }

    /// `L_lap(D)` for `d` of shape `[N, 3]`.
    pub fn value(&self, d: Tensor<2>) -> Tensor<1> {
        let mean_nb = (d.clone().select(0, self.neighbours.clone()).reshape([
            self.n as i64,
            self.k as i64,
            3,
        ]) * self.weights.clone())
        .sum_dim(1)
        .reshape([self.n, 3]);
        (d - mean_nb)
            .powi_scalar(2)
            .sum()
            .mul_scalar(self.inv_h2 / self.n as f64)
    }
}

impl Regularizer for UniformLaplacian {
    fn name(&self) -> &str {
        "laplacian"
    }
    fn loss(&mut self, state: &DeformedState, _iter: usize) -> Tensor<1> {
        let d = state
            .displacements
            .expect("the Laplacian term is built for the vertex deformation only");
        self.value(d.clone())
    }
}

/// As-rigid-as-possible energy of the *realised* deformation (an optional term beyond the
/// paper; off by default):
///
/// ```text
/// L_arap = sum_f |t_f|/A || D_f - R_f P_f ||_F^2,   D_f = sum_{i in f} phi_i (grad phi_i)^T
/// ```
///
/// `D_f` is the deformation gradient of `phi` on face `f` (linear in `phi`), `P_f = I -
/// n_f n_f^T` the source tangent projector and `R_f` the closest rotation of `D_f + n'_f
/// n_f^T` (`n'_f` the deformed unit normal), computed on the host without gradient every
/// `refresh_every` iterations. The paper's regularizers act on `J~`, which the Poisson
/// solve only approximates; this one penalises the distortion the mesh actually undergoes,
/// so tangential sliding costs energy.
pub struct RealizedArap {
    faces: Vec<[u32; 3]>,
    hat: Vec<[DVec3; 3]>,
    normals: Vec<DVec3>,
    area_w: Arc<Vec<f64>>,
    refresh_every: usize,
    /// `R_f P_f` of the last refresh.
    target: Option<Vec<DMat3>>,
}

impl RealizedArap {
    pub fn new(
        solver: &PoissonSolver,
        source_v: &[DVec3],
        area_w: Arc<Vec<f64>>,
        refresh_every: usize,
    ) -> Self {
        let faces = solver.faces().to_vec();
        Self {
            normals: ops::face_normals(source_v, &faces),
            hat: solver.face_gradients().to_vec(),
            faces,
            area_w,
            refresh_every: refresh_every.max(1),
            target: None,
        }
    }

    /// `D_f = sum_k p_k g_k^T` (column `j` is `d phi / d x_j = sum_k p_k g_k[j]`).
    fn deformation_gradient(&self, phi: &[DVec3], f: usize) -> DMat3 {
        let t = self.faces[f];
        let mut df = DMat3::ZERO;
        for k in 0..3 {
            let p = phi[t[k] as usize];
            let g = self.hat[f][k];
            df += DMat3::from_cols(p * g.x, p * g.y, p * g.z);
        }
        df
    }

    /// The energy at `phi` and its gradient; the rotations are recomputed when `refresh`
    /// (or on first use). With `G_f = 2 w_f (D_f - R_f P_f)`, `dE/dp_k = G_f g_k`.
    pub fn value(&mut self, phi_host: &[DVec3], refresh: bool) -> HostValue {
        if refresh || self.target.is_none() {
            self.target = Some(self.rotations(phi_host));
        }
        let target = self.target.as_deref().expect("just computed");
        let per: Vec<(f64, DMat3)> = (0..self.faces.len())
            .into_par_iter()
            .map(|f| {
                let d = self.deformation_gradient(phi_host, f) - target[f];
                let w = self.area_w[f];
                let sq = d.x_axis.length_squared()
                    + d.y_axis.length_squared()
                    + d.z_axis.length_squared();
                (w * sq, d * (2.0 * w))
            })
            .collect();
        let mut grad = vec![DVec3::ZERO; phi_host.len()];
        for (f, (_, g)) in per.iter().enumerate() {
            for k in 0..3 {
                grad[self.faces[f][k] as usize] += *g * self.hat[f][k];
            }
        }
        HostValue::of_points(per.iter().map(|p| p.0).sum(), &grad)
    }

    /// `R_f P_f` per face for the deformed positions `phi_host`.
    fn rotations(&self, phi_host: &[DVec3]) -> Vec<DMat3> {
        let deformed_normals = ops::face_normals(phi_host, &self.faces);
        (0..self.faces.len())
            .into_par_iter()
            .map(|f| {
                let df = self.deformation_gradient(phi_host, f);
                let n = self.normals[f];
                let n2 = deformed_normals[f];
                let full = df + DMat3::from_cols(n2 * n.x, n2 * n.y, n2 * n.z);
                let r = closest_rotation(full);
                let proj = DMat3::IDENTITY - DMat3::from_cols(n * n.x, n * n.y, n * n.z);
                r * proj
            })
            .collect()
    }
}

impl Regularizer for RealizedArap {
    fn name(&self) -> &str {
        "arap"
    }
    fn host_value(&mut self, state: HostState, iter: usize) -> Option<(HostInput, HostValue)> {
        let refresh = iter.is_multiple_of(self.refresh_every);
        Some((HostInput::Phi, self.value(state.phi, refresh)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor;

    fn arap_value(phi_host: &[DVec3], arap: &mut RealizedArap) -> f64 {
        arap.value(phi_host, true).value
    }

    #[test]
    fn uniform_laplacian_zero_on_translation_and_hand_value_on_a_bump() {
        // A 2x2-cell grid (spacing 1/2): the centre vertex has 6 neighbours in grid()'s
        // triangulation; lifting it by 1 gives (L D)_4 = 1, each neighbour j gets
        // -1/|N(j)|, everyone else 0.
        let (v, f) = crate::shapes::grid(2, 2);
        let device = Device::flex();
        let lap = UniformLaplacian::new(&v, &f, &device);
        let n = v.len();
        let shift = Tensor::<2>::ones([n, 3], &device).mul_scalar(0.7);
        assert!(lap.value(shift).into_scalar::<f64>().abs() < 1e-10);

        let mut adj: Vec<std::collections::BTreeSet<u32>> = vec![Default::default(); n];
        for t in &f {
            for k in 0..3 {
                adj[t[k] as usize].insert(t[(k + 1) % 3]);
                adj[t[(k + 1) % 3] as usize].insert(t[k]);
            }
        }
        let centre = (0..n)
            .find(|&i| (v[i] - DVec3::new(0.5, 0.5, 0.0)).length() < 1e-9)
            .expect("grid has a centre vertex");
        let mut d = vec![0.0f64; n * 3];
        d[centre * 3 + 2] = 1.0;
        let mut expect = 1.0;
        for &j in &adj[centre] {
            expect += (1.0 / adj[j as usize].len() as f64).powi(2);
        }
        let mut h = 0.0;
        let mut ne = 0.0;
        for (i, nb) in adj.iter().enumerate() {
            for &j in nb {
                h += (v[i] - v[j as usize]).length();
                ne += 1.0;
            }
        }
        let h = h / ne;
        expect /= n as f64 * h * h;
        let got = lap
            .value(tensor::floats(&d, [n, 3], &device))
            .into_scalar::<f64>();
        assert!((got - expect).abs() < 1e-5 * expect, "{got} vs {expect}");
    }

    #[test]
    fn realized_arap_vanishes_on_rigid_motion_and_measures_stretch() {
        let (v, f) = crate::shapes::icosphere(2);
        let solver = PoissonSolver::new(&v, &f, "sphere").unwrap();
        let mut arap = RealizedArap::new(&solver, &v, Arc::new(area_weights(&solver)), 8);
        let r = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 1.1);
        let moved: Vec<DVec3> = v
            .iter()
            .map(|p| r * *p + DVec3::new(3.0, -1.0, 2.0))
            .collect();
        assert!(arap_value(&moved, &mut arap) < 1e-9);
        // Uniform scale s: D_f = s P_f, R_f = I, residual (s - 1)^2 ||P_f||^2 = 2 (s - 1)^2.
        let scaled: Vec<DVec3> = v.iter().map(|p| *p * 1.5).collect();
        let e = arap_value(&scaled, &mut arap);
        assert!((e - 2.0 * 0.25).abs() < 1e-4, "{e}");
    }

    #[test]
    fn identity_and_shear_hand_values() {
        // Two faces of equal area (weights 1/2): J_0 = 2 I, J_1 = R (a rotation).
        // Identity (squared): 1/2 ||I||^2 + 1/2 ||R - I||^2; shear: 1/2 ||2I - I||^2 + 0.
        let (v, f) = crate::shapes::grid(1, 1);
        let solver = PoissonSolver::new(&v, &f, "grid").unwrap();
        let device = Device::flex();
        let w = Arc::new(area_weights(&solver));
        let r = DMat3::from_rotation_z(0.3);
        let mut m: Vec<f64> = (DMat3::IDENTITY * 2.0).transpose().to_cols_array().to_vec();
        m.extend(r.transpose().to_cols_array());
        let jac = tensor::mat3s(&m, &device);
        let phi = tensor::points(&v, &device);
        let state = DeformedState {
            phi: &phi,
            phi_host: &v,
            jacobians: Some(&jac),
            jacobians_host: Some(&m),
            displacements: None,
        };
        let mut id = IdentityTerm::new(w.clone(), RegularizerNorm::Squared);
        let rd = r - DMat3::IDENTITY;
        let expect = 0.5 * 3.0 + 0.5 * stablescore_mesh::linalg::frobenius(&rd).powi(2);
        let got = id.loss(&state, 0).into_scalar::<f64>();
        assert!((got - expect).abs() < 1e-6, "{got} vs {expect}");
        let mut shear = ShearTerm::new(w.clone(), RegularizerNorm::Frobenius, 4);
        let got = shear.loss(&state, 0).into_scalar::<f64>();
        assert!((got - 0.5 * 3f64.sqrt()).abs() < 1e-5, "{got}");
        // Held to a posed start X = (I, R) instead: 1/2 ||2I - I||^2 + 0 = 3/2, and its
        // gradient 2 w_f (J_f - X_f) vanishes on the face at its reference.
        let mut x: Vec<f64> = DMat3::IDENTITY.transpose().to_cols_array().to_vec();
        x.extend(r.transpose().to_cols_array());
        let mut posed =
            IdentityTerm::new(w, RegularizerNorm::Squared).with_reference(Some(Arc::new(x)));
        let (input, value) = posed.host_value(state.host(), 0).expect("a host term");
        assert_eq!(input, HostInput::Jacobians);
        assert!((value.value - 1.5).abs() < 1e-12, "{}", value.value);
        assert!(value.gradient[9..].iter().all(|g| g.abs() < 1e-12));
        assert!(
            (value.gradient[0] - 1.0).abs() < 1e-12,
            "{}",
            value.gradient[0]
        );
    }

    /// Central differences of `f` along a fixed pseudo-random direction against the
    /// directional derivative of its gradient.
    fn check_gradient(f: impl Fn(&[f64]) -> HostValue, x: &[f64], what: &str) {
        let dir: Vec<f64> = (0..x.len()).map(|i| (i as f64 * 0.77).sin()).collect();
        let g = f(x).gradient;
        let analytic: f64 = g.iter().zip(&dir).map(|(a, b)| a * b).sum();
        let h = 1e-5;
        let at = |s: f64| {
            let y: Vec<f64> = x.iter().zip(&dir).map(|(a, d)| a + s * d).collect();
            f(&y).value
        };
        let fd = (at(h) - at(-h)) / (2.0 * h);
        assert!(fd.abs() > 1e-6, "{what}: vacuous (fd {fd})");
        assert!(
            (fd - analytic).abs() < 1e-5 * fd.abs().max(1.0),
            "{what}: fd {fd} vs analytic {analytic}"
        );
    }

    #[test]
    fn jacobian_terms_and_arap_gradients_match_finite_differences() {
        let (v, f) = crate::shapes::icosphere(1);
        let solver = PoissonSolver::new(&v, &f, "sphere").unwrap();
        let w = Arc::new(area_weights(&solver));
        let nf = f.len();
        let jac: Vec<f64> = (0..9 * nf)
            .map(|i| IDENTITY[i % 9] + 0.3 * (i as f64 * 1.7).sin())
            .collect();
        for norm in [RegularizerNorm::Squared, RegularizerNorm::Frobenius] {
            check_gradient(
                |j| area_weighted_norm(j, |_| IDENTITY, &w, norm),
                &jac,
                &format!("identity {norm:?}"),
            );
            // The shear term's rotations are constants between refreshes.
            let rot = ShearTerm::closest_rotations(&jac);
            let at = |f: usize| -> [f64; 9] { std::array::from_fn(|k| rot[9 * f + k]) };
            check_gradient(
                |j| area_weighted_norm(j, at, &w, norm),
                &jac,
                &format!("shear {norm:?}"),
            );
        }
        let moved: Vec<DVec3> = v
            .iter()
            .map(|p| DVec3::new(1.3 * p.x + 0.2 * p.y * p.y, 0.8 * p.y, p.z + 0.1 * p.x))
            .collect();
        let mut arap = RealizedArap::new(&solver, &v, w.clone(), 8);
        arap.value(&moved, true);
        let flat: Vec<f64> = moved.iter().flat_map(|p| p.to_array()).collect();
        let points = |x: &[f64]| -> Vec<DVec3> {
            x.chunks_exact(3)
                .map(|c| DVec3::new(c[0], c[1], c[2]))
                .collect()
        };
        let cell = std::sync::Mutex::new(arap);
        check_gradient(
            |x| cell.lock().unwrap().value(&points(x), false),
            &flat,
            "arap",
        );
    }
}
