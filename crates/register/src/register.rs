//! The registration loop (paper Sec. 3.3): Adam on per-face Jacobians (and per-component
//! translations), the NJF Poisson solve, and the objective
//!
//! ```text
//! L = lambda_cd L_cd + lambda_normal L_normal + lambda_flow L_flow          (losses on phi)
//!   + lambda_id(t) L_id + lambda_shear L_shear + lambda_arap L_arap        (regularizers)
//! ```
//!
//! Read top-down: the set-up ([`Registrar::new`]: cleaning, unit frames, factorisation,
//! geometry losses), the terms (the losses and `Registrar::regularizers`), the loop ([`Registrar::run`]) and
//! the result (mapped back to the input topology and the target's frame).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Int, Tensor};
use glam::DVec3;
use serde::Serialize;
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::{CleanOptions, clean};
use stablescore_render::{Camera, RigConfig, ViewRig, default_views, parse_views};

use crate::config::{DeformKind, RegisterConfig, SourceMatchKind};
use crate::error::{RegisterError, Result};
use crate::frame::Similarity;
use crate::host_term::host_term;
use crate::loss::{ChamferLoss, Loss, NormalLoss};
pub use crate::monitor::Timings;
use crate::monitor::{Monitor, Stopwatch, TermValues};
use crate::op::poisson_solve;
use crate::poisson::PoissonSolver;
use crate::regularizer::{
    DeformedState, HostState, IdentityTerm, RealizedArap, Regularizer, ShearTerm, UniformLaplacian,
    area_weights, enter_host_value,
};
use crate::tensor;
use rayon::prelude::*;

/// `f()` and how long it took, when it gave something.
fn timed<T>(f: impl FnOnce() -> Option<T>) -> Option<(T, std::time::Duration)> {
    let t = Instant::now();
    f().map(|v| (v, t.elapsed()))
}

/// The optimised deformation: one 3x3 matrix per face and one translation per component
/// (NJF), or one displacement per vertex (the baseline); the unused fields are `None`.
#[derive(Module, Debug)]
pub struct Deformation {
    /// `J~_f`, `[F, 3, 3]` (`J[f, c, k]` = d phi_c / d x_k).
    pub jacobians: Option<Param<Tensor<3>>>,
    /// `[C, 3]`, added to every vertex of its component after the Poisson solve.
    pub translations: Option<Param<Tensor<2>>>,
    /// `[N, 3]`, `phi = V_src + D` (`deform = "vertex"`).
    pub displacements: Option<Param<Tensor<2>>>,
}

/// The optimised variables on the host, to start a run from (multi-resolution) or read
/// back after one: `J~` as `F x 3 x 3` row-major (cleaned source faces) and one translation
/// per connected component.
#[derive(Clone, Debug, Default)]
pub struct JacobianField {
    pub jacobians: Vec<f64>,
    pub translations: Vec<DVec3>,
}

/// How a term's weight evolves over the `n_iter` iterations.
#[derive(Clone, Copy, Debug)]
enum Weight {
    Constant(f64),
    /// A geometry term (Chamfer, normals): ramped in over `geometry_warmup`.
    Geometry(f64),
    /// The identity term: `lambda_identity_start` decaying to `lambda_identity_end`.
    IdentityDecay,
    /// `(w, fade)`: `w` falling linearly to 0 at `fade` of the run (a prior that should
    /// only steer the start).
    Fading(f64, f64),
}

impl Weight {
    fn at(self, cfg: &RegisterConfig, it: usize, n_iter: usize) -> f64 {
        match self {
            Weight::Constant(w) => w,
            Weight::Geometry(w) => w * cfg.geometry_ramp(it, n_iter),
            Weight::IdentityDecay => cfg.lambda_identity(it, n_iter),
            Weight::Fading(w, fade) => {
                let end = fade * n_iter as f64;
                if end <= 0.0 {
                    0.0
                } else {
                    w * (1.0 - it as f64 / end).max(0.0)
                }
            }
        }
    }
}

/// A loss term on `phi` with its weight.
struct WeightedLoss {
    weight: Weight,
    loss: Box<dyn Loss>,
}

/// A regularizer with its weight; skipped at iterations where the weight is 0.
struct WeightedRegularizer {
    weight: Weight,
    term: Box<dyn Regularizer>,
}

/// The early-stopping test of [`ConvergenceConfig`](crate::config::ConvergenceConfig): the
/// relative decrease of the window means of the total loss.
struct Convergence {
    tolerance: f64,
    window: usize,
    start: usize,
    sum: f64,
    previous_mean: Option<f64>,
}

impl Convergence {
    fn new(cfg: &crate::config::ConvergenceConfig, n_iter: usize) -> Self {
        Self {
            tolerance: cfg.tolerance,
            window: cfg.window.max(1),
            start: (cfg.min_fraction * n_iter as f64).ceil() as usize,
            sum: 0.0,
            previous_mean: None,
        }
    }

    /// Adds the total at iteration `it`; true when the run should stop.
    fn update(&mut self, it: usize, total: f64) -> bool {
        if self.tolerance <= 0.0 {
            return false;
        }
        self.sum += total;
        if !(it + 1).is_multiple_of(self.window) {
            return false;
        }
        let mean = self.sum / self.window as f64;
        self.sum = 0.0;
        let done = match self.previous_mean {
            Some(prev) if it + 1 >= self.start && prev.abs() > 0.0 => {
                (prev - mean) / prev.abs() < self.tolerance
            }
            _ => false,
        };
        self.previous_mean = Some(mean);
        done
    }
}

/// How a run is controlled from outside.
#[derive(Clone, Default)]
pub struct RunControl {
    /// Set to stop early; the current state is still returned.
    pub stop: Option<Arc<AtomicBool>>,
    /// Show an indicatif progress bar with the losses.
    pub progress: bool,
    /// Override the configured iteration count.
    pub iterations: Option<usize>,
}

impl RunControl {
    /// Whether the stop flag is set.
    pub fn stopped(&self) -> bool {
        self.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst))
    }
}

/// What a registration returns.
#[derive(Clone, Debug, Serialize)]
pub struct RegistrationResult {
    /// Deformed position of every *input* source vertex, in the target's frame.
    #[serde(skip)]
    pub vertices: Vec<DVec3>,
    pub iterations_run: usize,
    /// Stopped from outside ([`RunControl::stop`]).
    pub stopped_early: bool,
    /// The iteration at which the objective was found converged
    /// ([`ConvergenceConfig`](crate::config::ConvergenceConfig)), if it stopped there.
    pub converged_at: Option<usize>,
    /// Unweighted values of every term at the last iteration.
    pub final_losses: TermValues,
    /// Unweighted values every `n_iter / 50` iterations (and the last).
    pub history: Vec<(usize, TermValues)>,
    pub timings: Timings,
    pub source_frame: Similarity,
    pub target_frame: Similarity,
    /// The final Jacobians and translations (NJF deformation only).
    #[serde(skip)]
    pub field: Option<JacobianField>,
    /// The input source face of each face of the cleaned source, in the order of
    /// `field`'s Jacobians (cleaning drops degenerate and duplicate faces).
    #[serde(skip)]
    pub kept_faces: Vec<u32>,
}

/// A prepared registration of one source onto one target.
pub struct Registrar {
    cfg: RegisterConfig,
    device: Device,
    /// Input source vertex -> vertex of the cleaned source (`u32::MAX` if dropped).
    vertex_map: Vec<u32>,
    /// Cleaned source face -> input source face.
    face_map: Vec<u32>,
    /// Input source vertices (for the ones cleaning dropped).
    input_source_v: Vec<DVec3>,
    source_frame: Similarity,
    target_frame: Similarity,
    /// Cleaned source, unit frame.
    source_v: Vec<DVec3>,
    source_f: Vec<[u32; 3]>,
    /// Target, unit frame.
    target_v: Vec<DVec3>,
    target_f: Vec<[u32; 3]>,
    solver: Arc<PoissonSolver>,
    losses: Vec<WeightedLoss>,
    cameras: Vec<Camera>,
    /// Seconds spent in [`Registrar::new`].
    setup_s: f64,
    /// Where the NJF deformation starts (identity Jacobians, zero translations if `None`).
    initial: Option<JacobianField>,
    /// What the identity term holds the Jacobians to (row-major `9 F`); `None`: `I`.
    identity_reference: Option<Arc<Vec<f64>>>,
}

fn check_mesh(m: &Mesh, what: &str) -> Result<()> {
    if m.f.is_empty() {
        return Err(RegisterError::bad_mesh(what, "mesh has no faces"));
    }
    stablescore_mesh::ops::check_indices(m.v.len(), &m.f)
        .map_err(|e| RegisterError::bad_mesh(what, e.kind.to_string()))?;
    if let Some(i) = m.v.iter().position(|p| !p.is_finite()) {
        return Err(RegisterError::bad_mesh(
            what,
            format!("vertex {i} has a non-finite coordinate"),
        ));
    }
    Ok(())
}

/// Two-sided Chamfer to the target (unit frame), with the configured sampling.
fn chamfer_loss(
    cfg: &RegisterConfig,
    source_f: &[[u32; 3]],
    n_source: usize,
    target_v: &[DVec3],
    target_f: &[[u32; 3]],
    target_name: &str,
) -> Result<ChamferLoss> {
    let c = &cfg.chamfer;
    let points = if c.target_samples == 0 {
        target_v.to_vec()
    } else {
        let s =
            stablescore_mesh::sample::sample_surface(target_v, target_f, c.target_samples, c.seed);
        stablescore_mesh::sample::eval_points(target_v, target_f, &s)
    };
    let chamfer = ChamferLoss::new(target_v, target_f, points, c.metric, c.eps, c.refresh_every)
        .map_err(|e| match e {
            RegisterError::Mesh(m) => RegisterError::bad_mesh(target_name, m.kind.to_string()),
            other => other,
        })?;
    Ok(match c.target_to_source {
        SourceMatchKind::Surface => chamfer.with_source_surface(n_source, source_f),
        SourceMatchKind::Vertex => chamfer,
    })
}

/// The fixed camera rig shared by the source and target (unit frames) for the normal term.
fn normal_cameras(
    cfg: &RegisterConfig,
    source: &Mesh,
    target: &Mesh,
    target_name: &str,
) -> Result<Vec<Camera>> {
    let views = if cfg.normal.views.trim().is_empty() {
        default_views()
    } else {
        parse_views(&cfg.normal.views).map_err(|e| RegisterError::Config {
            path: "normal.views".into(),
            msg: e.to_string(),
        })?
    };
    let rig_cfg = RigConfig {
        width: cfg.normal.resolution,
        height: cfg.normal.resolution,
        ..RigConfig::default()
    };
    Ok(ViewRig::for_meshes(&[source, target], &views, &rig_cfg)
        .map_err(|e| RegisterError::bad_mesh(target_name, e.to_string()))?
        .cameras)
}

impl Registrar {
    /// Cleans the source (weld coincident vertices, drop degenerate/duplicate faces; the
    /// result is mapped back to the input topology at the end), normalises both meshes to
    /// their unit frames, factors the Poisson system and sets up the geometry losses
    /// (Chamfer, and rendered normals when `lambda_normal > 0`).
    ///
    /// `device` must be an autodiff device (e.g. `Device::flex().autodiff()`).
    pub fn new(
        source: &Mesh,
        target: &Mesh,
        cfg: RegisterConfig,
        device: Device,
        names: (&str, &str),
    ) -> Result<Self> {
        let start = Instant::now();
        cfg.validate("config")?;
        check_mesh(source, names.0)?;
        check_mesh(target, names.1)?;
        let cleaned = clean(source, &CleanOptions::default());
        if cleaned.mesh.f.is_empty() {
            return Err(RegisterError::bad_mesh(
                names.0,
                "no faces left after removing degenerate faces",
            ));
        }
        let source_frame = Similarity::unit_frame(&cleaned.mesh.v, &cleaned.mesh.f);
        let target_frame = Similarity::unit_frame(&target.v, &target.f);
        let src_unit = Mesh::new(
            cleaned
                .mesh
                .v
                .iter()
                .map(|&p| source_frame.to_unit(p))
                .collect(),
            cleaned.mesh.f.clone(),
        );
        let tgt_unit = Mesh::new(
            target.v.iter().map(|&p| target_frame.to_unit(p)).collect(),
            target.f.clone(),
        );
        let solver = Arc::new(PoissonSolver::new(&src_unit.v, &src_unit.f, names.0)?);

        let mut losses = Vec::new();
        if cfg.lambda_cd > 0.0 {
            let chamfer = chamfer_loss(
                &cfg,
                &src_unit.f,
                src_unit.v.len(),
                &tgt_unit.v,
                &tgt_unit.f,
                names.1,
            )?;
            losses.push(WeightedLoss {
                weight: Weight::Geometry(cfg.lambda_cd),
                loss: Box::new(chamfer),
            });
        }
        let cameras = normal_cameras(&cfg, &src_unit, &tgt_unit, names.1)?;
        if cfg.lambda_normal > 0.0 {
            let normal = NormalLoss::new(
                &src_unit.f,
                &tgt_unit.v,
                &tgt_unit.f,
                cameras.clone(),
                cfg.normal.refresh_every,
            );
            losses.push(WeightedLoss {
                weight: Weight::Geometry(cfg.lambda_normal),
                loss: Box::new(normal),
            });
        }
        Ok(Self {
            cfg,
            device,
            vertex_map: cleaned.vertex_map,
            face_map: cleaned.face_map,
            input_source_v: source.v.clone(),
            source_frame,
            target_frame,
            source_v: src_unit.v,
            source_f: src_unit.f,
            target_v: tgt_unit.v,
            target_f: tgt_unit.f,
            solver,
            losses,
            cameras,
            setup_s: start.elapsed().as_secs_f64(),
            initial: None,
            identity_reference: None,
        })
    }

    /// Starts the NJF deformation from `field` instead of the identity (e.g. Jacobians
    /// carried over from a coarser proxy). Errors when the sizes do not match the cleaned
    /// source (`9 F` Jacobian entries, one translation per component) or a value is not
    /// finite.
    pub fn start_from(&mut self, field: JacobianField) -> Result<()> {
        let (nf, nc) = (self.source_f.len(), self.solver.n_components());
        if field.jacobians.len() != 9 * nf || field.translations.len() != nc {
            return Err(RegisterError::BadMesh {
                what: "initial deformation".into(),
                msg: format!(
                    "{} Jacobian entries and {} translations given, the source needs {} and {nc}",
                    field.jacobians.len(),
                    field.translations.len(),
                    9 * nf
                ),
            });
        }
        if field.jacobians.iter().any(|x| !x.is_finite())
            || field.translations.iter().any(|t| !t.is_finite())
        {
            return Err(RegisterError::BadMesh {
                what: "initial deformation".into(),
                msg: "a Jacobian or translation is not finite".into(),
            });
        }
        self.initial = Some(field);
        Ok(())
    }

    /// [`start_from`](Self::start_from) a posed start (e.g. the articulated start of the
    /// pipeline) that the identity term then holds the Jacobians to instead of `I`, so that
    /// it does not pull the posed limbs back to the rest pose.
    pub fn start_posed(&mut self, field: JacobianField) -> Result<()> {
        let reference = Arc::new(field.jacobians.clone());
        self.start_from(field)?;
        self.identity_reference = Some(reference);
        Ok(())
    }

    /// Attaches a further loss term (e.g. the semantic flow, with `cfg.lambda_flow`). It
    /// sees `phi` for the cleaned source ([`source_faces`](Self::source_faces)) in the
    /// target's unit frame.
    pub fn add_loss(&mut self, weight: f64, loss: Box<dyn Loss>) {
        self.losses.push(WeightedLoss {
            weight: Weight::Constant(weight),
            loss,
        });
    }

    /// Adds a term whose weight falls linearly from `weight` to 0 at `fade` (a share of
    /// the run's iterations); once faded it is no longer evaluated.
    pub fn add_fading_loss(&mut self, weight: f64, fade: f64, loss: Box<dyn Loss>) {
        self.losses.push(WeightedLoss {
            weight: Weight::Fading(weight, fade),
            loss,
        });
    }

    pub fn config(&self) -> &RegisterConfig {
        &self.cfg
    }
    /// Cleaned source vertices in the source's unit frame (the undeformed `phi`).
    pub fn source_vertices(&self) -> &[DVec3] {
        &self.source_v
    }
    pub fn source_faces(&self) -> &[[u32; 3]] {
        &self.source_f
    }
    /// Target vertices in the target's unit frame (where `phi` lives).
    pub fn target_vertices(&self) -> &[DVec3] {
        &self.target_v
    }
    pub fn target_faces(&self) -> &[[u32; 3]] {
        &self.target_f
    }
    /// The fixed cameras shared by the source and target renders (unit frame).
    pub fn cameras(&self) -> &[Camera] {
        &self.cameras
    }
    pub fn solver(&self) -> &Arc<PoissonSolver> {
        &self.solver
    }
    pub fn source_frame(&self) -> Similarity {
        self.source_frame
    }
    pub fn target_frame(&self) -> Similarity {
        self.target_frame
    }

    // ---- The terms -------------------------------------------------------------------

    /// The regularizers of the configured deformation, in the order they are summed:
    /// identity, shear and ARAP on the Jacobians (NJF), or the Laplacian on the
    /// displacements (vertex baseline). A term with weight 0 is not built.
    fn regularizers(&self) -> Vec<WeightedRegularizer> {
        let cfg = &self.cfg;
        let device = &self.device;
        let mut regs: Vec<WeightedRegularizer> = Vec::new();
        let mut push = |weight: Weight, term: Box<dyn Regularizer>| {
            regs.push(WeightedRegularizer { weight, term });
        };
        match cfg.deform {
            DeformKind::Vertex => {
                if cfg.lambda_laplacian > 0.0 {
                    let lap = UniformLaplacian::new(&self.source_v, &self.source_f, device);
                    push(Weight::Constant(cfg.lambda_laplacian), Box::new(lap));
                }
            }
            DeformKind::Jacobian => {
                let area_w = Arc::new(area_weights(&self.solver));
                let norm = cfg.regularizer_norm;
                push(
                    Weight::IdentityDecay,
                    Box::new(
                        IdentityTerm::new(area_w.clone(), norm)
                            .with_reference(self.identity_reference.clone()),
                    ),
                );
                if cfg.lambda_shear > 0.0 {
                    let shear = ShearTerm::new(area_w.clone(), norm, cfg.rotation_refresh_every);
                    push(Weight::Constant(cfg.lambda_shear), Box::new(shear));
                }
                if cfg.lambda_arap > 0.0 {
                    let arap = RealizedArap::new(
                        &self.solver,
                        &self.source_v,
                        area_w,
                        cfg.rotation_refresh_every,
                    );
                    push(Weight::Constant(cfg.lambda_arap), Box::new(arap));
                }
            }
        }
        regs
    }

    fn initial_deformation(&self) -> Deformation {
        if self.cfg.deform == DeformKind::Vertex {
            let d = Tensor::<2>::zeros([self.source_v.len(), 3], &self.device);
            return Deformation {
                jacobians: None,
                translations: None,
                displacements: Some(Param::from_tensor(d)),
            };
        }
        let (jac, t) = match &self.initial {
            None => (
                tensor::identity_jacobians(self.source_f.len(), &self.device),
                Tensor::<2>::zeros([self.solver.n_components(), 3], &self.device),
            ),
            Some(init) => (
                tensor::mat3s(&init.jacobians, &self.device),
                tensor::points(&init.translations, &self.device),
            ),
        };
        Deformation {
            jacobians: Some(Param::from_tensor(jac)),
            translations: Some(Param::from_tensor(t)),
            displacements: None,
        }
    }

    /// `phi` of the current deformation: `source + D`, or the Poisson solve of `J~` plus the
    /// per-component translations.
    fn realize(
        &self,
        model: &Deformation,
        source: &Tensor<2>,
        component: &Tensor<1, Int>,
    ) -> Tensor<2> {
        if let Some(d) = &model.displacements {
            return source.clone() + d.val();
        }
        let jac = model
            .jacobians
            .as_ref()
            .expect("NJF deformation has Jacobians")
            .val();
        let phi = poisson_solve(jac, &self.solver);
        match &model.translations {
            Some(t) if self.cfg.optimize_translation => phi + t.val().select(0, component.clone()),
            _ => phi,
        }
    }

    // ---- The loop --------------------------------------------------------------------

    /// Runs the optimisation and returns the deformed source in the target's frame:
    /// at every iteration `phi` is solved, every term evaluated and weighed, and one Adam
    /// step taken on the sum.
    pub fn run(&self, control: &RunControl) -> Result<RegistrationResult> {
        let cfg = &self.cfg;
        let n_iter = control.iterations.unwrap_or(cfg.iterations);
        let device = &self.device;
        let mut model = self.initial_deformation();
        let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
        let mut regularizers = self.regularizers();
        let component = tensor::indices(self.solver.components(), device);
        let source_t = tensor::points(&self.source_v, device);

        let t_opt = Instant::now();
        let mut clock = Stopwatch::default();
        let mut monitor = Monitor::new(n_iter, control.progress);
        let mut last = TermValues::new();
        let mut stopped_early = false;
        let mut converged = Convergence::new(&cfg.convergence, n_iter);
        let mut converged_at = None;
        let mut iters_run = 0usize;
        for it in 0..n_iter {
            if control.stopped() {
                stopped_early = true;
                break;
            }
            let t0 = Instant::now();
            let phi = self.realize(&model, &source_t, &component);
            clock.solve += t0.elapsed();
            let phi_host = tensor::to_points(&phi);
            if let Some(bad) = phi_host.iter().position(|p| !p.is_finite()) {
                return Err(RegisterError::BadMesh {
                    what: "registration".into(),
                    msg: format!(
                        "optimisation diverged at iteration {it} (vertex {bad} is not finite); \
                         lower the learning rate"
                    ),
                });
            }

            // L = sum_k w_k(it) L_k: the losses on phi, then the regularizers. The host
            // terms read only host copies, so they are evaluated side by side first (both
            // cores busy); then every term enters the graph, in order.
            let loss_weights: Vec<Option<f64>> = self
                .losses
                .iter()
                .map(|wl| {
                    let w = wl.weight.at(cfg, it, n_iter);
                    // A faded prior costs nothing.
                    (w != 0.0 || !matches!(wl.weight, Weight::Fading(..))).then_some(w)
                })
                .collect();
            let reg_weights: Vec<f64> = regularizers
                .iter()
                .map(|wr| wr.weight.at(cfg, it, n_iter))
                .collect();
            let jac = model.jacobians.as_ref().map(|j| j.val());
            let jac_host: Option<Vec<f64>> =
                jac.as_ref().map(|j| j.to_data().iter::<f64>().collect());
            let host = HostState {
                phi: &phi_host,
                jacobians: jac_host.as_deref(),
            };
            let t = Instant::now();
            let (loss_hosts, reg_hosts) = rayon::join(
                || {
                    self.losses
                        .par_iter()
                        .zip(&loss_weights)
                        .map(|(wl, w)| w.and_then(|_| timed(|| wl.loss.host_value(&phi_host, it))))
                        .collect::<Vec<_>>()
                },
                || {
                    regularizers
                        .par_iter_mut()
                        .zip(&reg_weights)
                        .map(|(wr, &w)| {
                            (w > 0.0)
                                .then(|| timed(|| wr.term.host_value(host, it)))
                                .flatten()
                        })
                        .collect::<Vec<_>>()
                },
            );
            clock.host_terms += t.elapsed();

            let mut values = TermValues::new();
            let mut total: Option<Tensor<1>> = None;
            let mut add = |name: &str, value: Tensor<1>, weight: f64| {
                values.insert(name.to_string(), value.clone().into_scalar::<f64>());
                let term = value.mul_scalar(weight);
                total = Some(match total.take() {
                    None => term,
                    Some(s) => s + term,
                });
            };
            for ((wl, w), host_value) in self.losses.iter().zip(&loss_weights).zip(loss_hosts) {
                let Some(w) = *w else { continue };
                let t = Instant::now();
                let (value, host_time) = match host_value {
                    Some((v, took)) => (host_term(&phi, v), took),
                    None => (wl.loss.loss(&phi, it), Default::default()),
                };
                add(wl.loss.name(), value, w);
                clock.add_loss(wl.loss.name(), t.elapsed() + host_time);
            }
            let disp = model.displacements.as_ref().map(|d| d.val());
            let state = DeformedState {
                phi: &phi,
                phi_host: &phi_host,
                jacobians: jac.as_ref(),
                jacobians_host: jac_host.as_deref(),
                displacements: disp.as_ref(),
            };
            for ((wr, &w), host_value) in regularizers.iter_mut().zip(&reg_weights).zip(reg_hosts) {
                if w <= 0.0 {
                    continue;
                }
                let t = Instant::now();
                let (value, host_time) = match host_value {
                    Some(((input, v), took)) => {
                        (enter_host_value(&state, input, v, wr.term.name()), took)
                    }
                    None => (wr.term.loss(&state, it), Default::default()),
                };
                add(wr.term.name(), value, w);
                clock.regularizers += t.elapsed() + host_time;
            }

            let Some(total) = total else {
                break; // nothing to optimise
            };
            let t = Instant::now();
            let total_value = total.clone().into_scalar::<f64>();
            values.insert("total".into(), total_value);
            let grads = GradientsParams::from_grads(total.backward(), &model);
            clock.backward += t.elapsed();
            let t = Instant::now();
            model = optim.step(cfg.lr(it, n_iter), model, grads);
            clock.optimizer += t.elapsed();

            monitor.record(it, &values);
            last = values;
            iters_run = it + 1;
            if converged.update(it, total_value) {
                converged_at = Some(it);
                break;
            }
        }
        monitor.finish();

        // ---- The result --------------------------------------------------------------
        let phi = tensor::to_points(&self.realize(&model, &source_t, &component));
        let timings = clock.timings(self.setup_s, t_opt.elapsed(), iters_run);
        let field = match (&model.jacobians, &model.translations) {
            (Some(j), Some(t)) => Some(JacobianField {
                jacobians: j.val().to_data().iter::<f64>().collect(),
                translations: if cfg.optimize_translation {
                    tensor::to_points(&t.val())
                } else {
                    vec![DVec3::ZERO; self.solver.n_components()]
                },
            }),
            _ => None,
        };
        Ok(RegistrationResult {
            vertices: self.to_input_topology(&phi),
            iterations_run: iters_run,
            stopped_early,
            converged_at,
            final_losses: last,
            history: monitor.history,
            timings,
            source_frame: self.source_frame,
            target_frame: self.target_frame,
            field,
            kept_faces: self.face_map.clone(),
        })
    }

    /// The solved cleaned-source positions `phi` (unit frame) as positions of every *input*
    /// source vertex in the target's frame. Vertices the cleaning dropped (unreferenced)
    /// follow the rough alignment.
    fn to_input_topology(&self, phi: &[DVec3]) -> Vec<DVec3> {
        self.vertex_map
            .iter()
            .zip(&self.input_source_v)
            .map(|(&m, &p)| {
                let unit = if m == u32::MAX {
                    self.source_frame.to_unit(p)
                } else {
                    phi[m as usize]
                };
                self.target_frame.from_unit(unit)
            })
            .collect()
    }
}

/// Registers `source` onto `target` with the geometry terms only.
pub fn register(
    source: &Mesh,
    target: &Mesh,
    cfg: &RegisterConfig,
    device: Device,
    control: &RunControl,
) -> Result<RegistrationResult> {
    Registrar::new(source, target, cfg.clone(), device, ("source", "target"))?.run(control)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fading_weight_falls_linearly_to_zero() {
        let cfg = RegisterConfig::default();
        let w = Weight::Fading(2.0, 0.5);
        let at = |it| w.at(&cfg, it, 100);
        assert_eq!(at(0), 2.0);
        assert!((at(25) - 1.0).abs() < 1e-12);
        assert!((at(40) - 0.4).abs() < 1e-12);
        assert_eq!(at(50), 0.0);
        assert_eq!(at(99), 0.0);
        assert_eq!(Weight::Fading(2.0, 0.0).at(&cfg, 0, 100), 0.0);
    }

    #[test]
    fn convergence_stops_on_a_plateau_only_when_enabled() {
        let cfg = crate::config::ConvergenceConfig {
            tolerance: 1e-3,
            window: 10,
            min_fraction: 0.2,
        };
        // 1/(1 + it) falls fast, then flattens: window means fall by < 0.1% only late.
        let mut c = Convergence::new(&cfg, 10_000);
        let stop = (0..10_000).find(|&it| c.update(it, 1.0 / (1.0 + it as f64) + 1.0));
        let stop = stop.expect("a plateau converges");
        assert!(stop + 1 >= 2000, "not before min_fraction: {stop}");
        assert_eq!((stop + 1) % 10, 0, "checked at window ends");
        // A steadily falling objective never triggers.
        let mut c = Convergence::new(&cfg, 1000);
        assert!((0..1000).all(|it| !c.update(it, 1000.0 - it as f64)));
        // Disabled.
        let off = crate::config::ConvergenceConfig::default();
        let mut c = Convergence::new(&off, 1000);
        assert!((0..1000).all(|it| !c.update(it, 1.0)));
    }

    #[test]
    fn vertex_mode_registers_a_scaled_shifted_sphere() {
        let (v, f) = crate::shapes::icosphere(2);
        // Non-uniform scale: the unit frames do not absorb it.
        let tv: Vec<DVec3> = v.iter().map(|p| *p * DVec3::new(1.3, 0.8, 1.0)).collect();
        let cfg = RegisterConfig {
            deform: DeformKind::Vertex,
            iterations: 400,
            lambda_normal: 0.0,
            ..RegisterConfig::default()
        };
        let src = Mesh::new(v.clone(), f.clone());
        let tgt = Mesh::new(tv.clone(), f.clone());
        let dev = Device::flex().autodiff();
        let res = register(&src, &tgt, &cfg, dev.clone(), &RunControl::default()).unwrap();
        assert!(res.final_losses.contains_key("laplacian"));
        assert!(!res.final_losses.contains_key("shear"));
        let init = Registrar::new(&src, &tgt, cfg.clone(), dev, ("s", "t")).unwrap();
        let before: f64 = v
            .iter()
            .zip(&tv)
            .map(|(p, q)| {
                let u = init
                    .target_frame()
                    .from_unit(init.source_frame().to_unit(*p));
                (u - *q).length()
            })
            .sum::<f64>()
            / v.len() as f64;
        let after: f64 = res
            .vertices
            .iter()
            .zip(&tv)
            .map(|(p, q)| (*p - *q).length())
            .sum::<f64>()
            / v.len() as f64;
        assert!(
            after < 0.3 * before,
            "mean error {after} vs initial {before}"
        );
    }
}
