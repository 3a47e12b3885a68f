//! The registration loop: Adam on per-face Jacobians (and per-component translations),
//! NJF Poisson solve, loss terms, and the map back to the target's frame.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Int, Tensor, TensorData};
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use serde::Serialize;
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::{CleanOptions, clean};
use stablescore_render::{RigConfig, ViewRig, default_views, parse_views};

use crate::config::{DeformKind, RegisterConfig, RegularizerNorm, SourceMatchKind};
use crate::error::{RegisterError, Result};
use crate::frame::{Similarity, closest_rotation};
use crate::loss::{ChamferLoss, Loss, NormalLoss, to_points};
use crate::op::poisson_solve;
use crate::poisson::PoissonSolver;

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

/// A loss term with its weight.
pub struct WeightedLoss {
    pub weight: f64,
    pub loss: Box<dyn Loss>,
    /// A geometry term (Chamfer, normals): ramped in over `geometry_warmup`.
    pub geometry: bool,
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

/// Wall-clock time per stage, seconds (per-iteration averages in milliseconds).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Timings {
    pub setup_s: f64,
    pub optimize_s: f64,
    /// Mean time of one iteration, and its parts (ms).
    pub iteration_ms: f64,
    pub solve_ms: f64,
    pub losses_ms: BTreeMap<String, f64>,
    pub regularizers_ms: f64,
    pub backward_ms: f64,
    pub optimizer_ms: f64,
}

/// What a registration returns.
#[derive(Clone, Debug, Serialize)]
pub struct RegistrationResult {
    /// Deformed position of every *input* source vertex, in the target's frame.
    #[serde(skip)]
    pub vertices: Vec<DVec3>,
    pub iterations_run: usize,
    pub stopped_early: bool,
    /// Unweighted values of every term at the last iteration.
    pub final_losses: BTreeMap<String, f64>,
    /// Unweighted values every `history_every` iterations (and the last).
    pub history: Vec<(usize, BTreeMap<String, f64>)>,
    pub timings: Timings,
    pub source_frame: Similarity,
    pub target_frame: Similarity,
}

/// A prepared registration of one source onto one target.
pub struct Registrar {
    cfg: RegisterConfig,
    device: Device,
    /// Input source vertex -> vertex of the cleaned source (`u32::MAX` if dropped).
    vertex_map: Vec<u32>,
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
    cameras: Vec<stablescore_render::Camera>,
    setup_start: Instant,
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
        let setup_start = Instant::now();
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
        let source_v: Vec<DVec3> = cleaned
            .mesh
            .v
            .iter()
            .map(|&p| source_frame.to_unit(p))
            .collect();
        let source_f = cleaned.mesh.f.clone();
        let target_v: Vec<DVec3> = target.v.iter().map(|&p| target_frame.to_unit(p)).collect();
        let target_f = target.f.clone();
        let solver = Arc::new(PoissonSolver::new(&source_v, &source_f, names.0)?);

        let mut losses = Vec::new();
        if cfg.lambda_cd > 0.0 {
            let points = if cfg.chamfer.target_samples == 0 {
                target_v.clone()
            } else {
                let s = stablescore_mesh::sample::sample_surface(
                    &target_v,
                    &target_f,
                    cfg.chamfer.target_samples,
                    cfg.chamfer.seed,
                );
                stablescore_mesh::sample::eval_points(&target_v, &target_f, &s)
            };
            let mut chamfer = ChamferLoss::new(
                &target_v,
                &target_f,
                points,
                cfg.chamfer.metric,
                cfg.chamfer.eps,
                cfg.chamfer.refresh_every,
            )
            .map_err(|e| match e {
                RegisterError::Mesh(m) => RegisterError::bad_mesh(names.1, m.kind.to_string()),
                other => other,
            })?;
            if cfg.chamfer.target_to_source == SourceMatchKind::Surface {
                chamfer = chamfer.with_source_surface(source_v.len(), &source_f);
            }
            losses.push(WeightedLoss {
                weight: cfg.lambda_cd,
                loss: Box::new(chamfer),
                geometry: true,
            });
        }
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
        let src_unit = Mesh::new(source_v.clone(), source_f.clone());
        let tgt_unit = Mesh::new(target_v.clone(), target_f.clone());
        let cameras = ViewRig::for_meshes(&[&src_unit, &tgt_unit], &views, &rig_cfg)
            .map_err(|e| RegisterError::bad_mesh(names.1, e.to_string()))?
            .cameras;
        if cfg.lambda_normal > 0.0 {
            losses.push(WeightedLoss {
                geometry: true,
                weight: cfg.lambda_normal,
                loss: Box::new(NormalLoss::new(
                    &source_f,
                    &target_v,
                    &target_f,
                    cameras.clone(),
                    cfg.normal.refresh_every,
                )),
            });
        }
        Ok(Self {
            cfg,
            device,
            vertex_map: cleaned.vertex_map,
            input_source_v: source.v.clone(),
            source_frame,
            target_frame,
            source_v,
            source_f,
            target_v,
            target_f,
            solver,
            losses,
            cameras,
            setup_start,
        })
    }

    /// Attaches a further loss term (e.g. the semantic flow, with `cfg.lambda_flow`). It
    /// sees `phi` for the cleaned source ([`source_faces`](Self::source_faces)) in the
    /// target's unit frame.
    pub fn add_loss(&mut self, weight: f64, loss: Box<dyn Loss>) {
        self.losses.push(WeightedLoss {
            weight,
            loss,
            geometry: false,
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
    pub fn cameras(&self) -> &[stablescore_render::Camera] {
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

    fn initial_deformation(&self) -> Deformation {
        if self.cfg.deform == DeformKind::Vertex {
            let d = Tensor::<2>::zeros([self.source_v.len(), 3], &self.device);
            return Deformation {
                jacobians: None,
                translations: None,
                displacements: Some(Param::from_tensor(d)),
            };
        }
        let nf = self.source_f.len();
        let j: Vec<f32> = self
            .solver
            .identity_jacobians()
            .iter()
            .map(|&x| x as f32)
            .collect();
        let jac = Tensor::<3>::from_data(TensorData::new(j, [nf, 3, 3]), &self.device);
        let t = Tensor::<2>::zeros([self.solver.n_components(), 3], &self.device);
        Deformation {
            jacobians: Some(Param::from_tensor(jac)),
            translations: Some(Param::from_tensor(t)),
            displacements: None,
        }
    }

    /// The source vertices as a `[N, 3]` tensor (the undeformed `phi`).
    fn source_tensor(&self) -> Tensor<2> {
        let d: Vec<f32> = self
            .source_v
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        Tensor::<2>::from_data(TensorData::new(d, [self.source_v.len(), 3]), &self.device)
    }

    /// `phi` of the current deformation, and the Jacobians it came from (NJF mode).
    fn realize(
        &self,
        model: &Deformation,
        source: &Tensor<2>,
        component: &Tensor<1, Int>,
    ) -> (Tensor<2>, Option<Tensor<3>>) {
        if let Some(d) = &model.displacements {
            return (source.clone() + d.val(), None);
        }
        let jac = model
            .jacobians
            .as_ref()
            .expect("NJF deformation has Jacobians")
            .val();
        let mut phi = poisson_solve(jac.clone(), &self.solver);
        if self.cfg.optimize_translation
            && let Some(t) = &model.translations
        {
            phi = phi + t.val().select(0, component.clone());
        }
        (phi, Some(jac))
    }

    /// Runs the optimisation and returns the deformed source in the target's frame.
    pub fn run(&self, control: &RunControl) -> Result<RegistrationResult> {
        let cfg = &self.cfg;
        let n_iter = control.iterations.unwrap_or(cfg.iterations);
        let nf = self.source_f.len();
        let device = &self.device;
        let mut model = self.initial_deformation();
        let mut optim = AdamConfig::new().with_epsilon(1e-8).init();

        // Area weights (sum 1): regularizers are area-weighted means over faces, so the
        // paper's weights mean the same at any face count or resolution.
        let total_area = self.solver.total_area();
        let w: Vec<f32> = self
            .solver
            .face_areas()
            .iter()
            .map(|a| (a / total_area) as f32)
            .collect();
        let area_w = Tensor::<1>::from_data(TensorData::new(w, [nf]), device);
        let eye = {
            let j: Vec<f32> = self
                .solver
                .identity_jacobians()
                .iter()
                .map(|&x| x as f32)
                .collect();
            Tensor::<3>::from_data(TensorData::new(j, [nf, 3, 3]), device)
        };
        let component: Vec<i64> = self.solver.components().iter().map(|&c| c as i64).collect();
        let n_vert = component.len();
        let component = Tensor::<1, Int>::from_data(TensorData::new(component, [n_vert]), device);

        let mut arap = RealizedArap::new(&self.solver, &self.source_v, device);
        let source_t = self.source_tensor();
        let laplacian = (cfg.deform == DeformKind::Vertex)
            .then(|| UniformLaplacian::new(&self.source_v, &self.source_f, device));
        let mut shear_rot: Option<Tensor<3>> = None;

        let bar = if control.progress {
            let b = indicatif::ProgressBar::new(n_iter as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            Some(b)
        } else {
            None
        };

        let setup_s = self.setup_start.elapsed().as_secs_f64();
        let t_opt = Instant::now();
        let mut timings = Timings {
            setup_s,
            ..Timings::default()
        };
        let mut loss_time: Vec<f64> = vec![0.0; self.losses.len()];
        let mut history = Vec::new();
        let mut last = BTreeMap::new();
        let mut stopped_early = false;
        let mut iters_run = 0usize;
        let history_every = (n_iter / 50).max(1);

        for it in 0..n_iter {
            if control
                .stop
                .as_ref()
                .is_some_and(|s| s.load(Ordering::SeqCst))
            {
                stopped_early = true;
                break;
            }
            let t0 = Instant::now();
            let (phi, jac) = self.realize(&model, &source_t, &component);
            let t1 = Instant::now();
            timings.solve_ms += (t1 - t0).as_secs_f64();

            let mut values: BTreeMap<String, f64> = BTreeMap::new();
            let phi_host = to_points(&phi);
            if let Some(bad) = phi_host.iter().position(|p| !p.is_finite()) {
                return Err(RegisterError::BadMesh {
                    what: "registration".into(),
                    msg: format!(
                        "optimisation diverged at iteration {it} (vertex {bad} is not finite); \
                         lower the learning rate"
                    ),
                });
            }
            let mut total: Option<Tensor<1>> = None;
            let mut add = |t: Tensor<1>| {
                total = Some(match total.take() {
                    None => t,
                    Some(s) => s + t,
                });
            };
            for (k, wl) in self.losses.iter().enumerate() {
                let ts = Instant::now();
                let l = wl.loss.loss(&phi, it);
                values.insert(wl.loss.name().to_string(), l.clone().into_scalar::<f64>());
                let w = if wl.geometry {
                    wl.weight * cfg.geometry_ramp(it, n_iter)
                } else {
                    wl.weight
                };
                add(l.mul_scalar(w));
                loss_time[k] += ts.elapsed().as_secs_f64();
            }

            let tr = Instant::now();
            let lam_id = cfg.lambda_identity(it, n_iter);
            let per_face_norm = |d: Tensor<3>| -> Tensor<1> {
                let sq = d.powi_scalar(2).sum_dim(2).sum_dim(1).reshape([nf]);
                match cfg.regularizer_norm {
                    RegularizerNorm::Frobenius => sq.add_scalar(1e-12).sqrt(),
                    RegularizerNorm::Squared => sq,
                }
            };
            if let (Some(lap), Some(d)) = (&laplacian, &model.displacements)
                && cfg.lambda_laplacian > 0.0
            {
                let l = lap.loss(d.val());
                values.insert("laplacian".into(), l.clone().into_scalar::<f64>());
                add(l.mul_scalar(cfg.lambda_laplacian));
            }
            let jac_regs = jac.is_some();
            let jac = jac.unwrap_or_else(|| eye.clone());
            if jac_regs && lam_id > 0.0 {
                let l = (per_face_norm(jac.clone() - eye.clone()) * area_w.clone()).sum();
                values.insert("identity".into(), l.clone().into_scalar::<f64>());
                add(l.mul_scalar(lam_id));
            }
            if jac_regs && cfg.lambda_shear > 0.0 {
                // R_f (closest rotation of J~_f) is a constant: by the envelope theorem the
                // gradient of min_R ||J - R|| is that of ||J - R*|| with R* fixed. It moves
                // slowly, so it is recomputed every `rotation_refresh_every` iterations.
                if shear_rot.is_none() || it % cfg.rotation_refresh_every == 0 {
                    let jh: Vec<f64> = jac.to_data().iter::<f64>().collect();
                    let rot: Vec<f32> = jh
                        .par_chunks_exact(9)
                        .flat_map_iter(|m| {
                            // Row-major J[c][k] -> glam column-major.
                            let mm = DMat3::from_cols_array(&[
                                m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8],
                            ]);
                            let r = closest_rotation(mm).transpose().to_cols_array();
                            r.map(|x| x as f32)
                        })
                        .collect();
                    shear_rot = Some(Tensor::<3>::from_data(
                        TensorData::new(rot, [nf, 3, 3]),
                        device,
                    ));
                }
                let rot = shear_rot.clone().expect("just computed");
                let l = (per_face_norm(jac.clone() - rot) * area_w.clone()).sum();
                values.insert("shear".into(), l.clone().into_scalar::<f64>());
                add(l.mul_scalar(cfg.lambda_shear));
            }
            if jac_regs && cfg.lambda_arap > 0.0 {
                let refresh = it % cfg.rotation_refresh_every == 0;
                let l = arap.loss(&phi, &phi_host, &area_w, refresh);
                values.insert("arap".into(), l.clone().into_scalar::<f64>());
                add(l.mul_scalar(cfg.lambda_arap));
            }
            let tb = Instant::now();
            timings.regularizers_ms += (tb - tr).as_secs_f64();

            let Some(total) = total else {
                break; // nothing to optimise
            };
            let total_value = total.clone().into_scalar::<f64>();
            values.insert("total".into(), total_value);
            let grads = total.backward();
            let grads = GradientsParams::from_grads(grads, &model);
            let ts = Instant::now();
            timings.backward_ms += (ts - tb).as_secs_f64();
            model = optim.step(cfg.lr(it, n_iter), model, grads);
            timings.optimizer_ms += ts.elapsed().as_secs_f64();

            if it % history_every == 0 || it + 1 == n_iter {
                history.push((it, values.clone()));
            }
            if let Some(b) = &bar {
                if it % 10 == 0 {
                    let msg: Vec<String> =
                        values.iter().map(|(k, v)| format!("{k} {v:.3e}")).collect();
                    b.set_message(msg.join("  "));
                }
                b.inc(1);
            }
            last = values;
            iters_run = it + 1;
        }
        if let Some(b) = &bar {
            b.finish();
        }

        // Final positions.
        let (phi, _) = self.realize(&model, &source_t, &component);
        let phi_unit = to_points(&phi);
        timings.optimize_s = t_opt.elapsed().as_secs_f64();
        let per = |s: f64| {
            if iters_run == 0 {
                0.0
            } else {
                1e3 * s / iters_run as f64
            }
        };
        timings.iteration_ms = per(timings.optimize_s);
        timings.solve_ms = per(timings.solve_ms);
        timings.regularizers_ms = per(timings.regularizers_ms);
        timings.backward_ms = per(timings.backward_ms);
        timings.optimizer_ms = per(timings.optimizer_ms);
        for (k, wl) in self.losses.iter().enumerate() {
            timings
                .losses_ms
                .insert(wl.loss.name().to_string(), per(loss_time[k]));
        }

        // Back to the input source topology, in the target's frame. Vertices the cleaning
        // dropped (unreferenced) follow the rough alignment.
        let vertices = (0..self.input_source_v.len())
            .map(|i| {
                let m = self.vertex_map[i];
                if m == u32::MAX {
                    let p = self.source_frame.to_unit(self.input_source_v[i]);
                    self.target_frame.from_unit(p)
                } else {
                    self.target_frame.from_unit(phi_unit[m as usize])
                }
            })
            .collect();
        Ok(RegistrationResult {
            vertices,
            iterations_run: iters_run,
            stopped_early,
            final_losses: last,
            history,
            timings,
            source_frame: self.source_frame,
            target_frame: self.target_frame,
        })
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
        let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
        let mut edge_len = 0.0;
        let mut n_edges = 0usize;
        for t in f {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if !adj[a as usize].contains(&b) {
                    adj[a as usize].push(b);
                    adj[b as usize].push(a);
                    edge_len += (v[a as usize] - v[b as usize]).length();
                    n_edges += 1;
                }
            }
        }
        let k = adj.iter().map(Vec::len).max().unwrap_or(0).max(1);
        let mut idx = Vec::with_capacity(n * k);
        let mut w = Vec::with_capacity(n * k);
        for (i, nb) in adj.iter().enumerate() {
            for s in 0..k {
                match nb.get(s) {
                    Some(&j) => {
                        idx.push(j as i64);
                        w.push(1.0 / nb.len() as f32);
                    }
                    None => {
                        idx.push(i as i64);
                        w.push(0.0);
                    }
                }
            }
        }
        let h = if n_edges == 0 {
            1.0
        } else {
            edge_len / n_edges as f64
        };
        Self {
            neighbours: Tensor::<1, Int>::from_data(TensorData::new(idx, [n * k]), device),
            weights: Tensor::<3>::from_data(TensorData::new(w, [n, k, 1]), device),
            n,
            k,
            inv_h2: 1.0 / (h * h).max(1e-30),
        }
    }

    /// `L_lap(D)` for `d` of shape `[N, 3]`.
    pub fn loss(&self, d: Tensor<2>) -> Tensor<1> {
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

/// As-rigid-as-possible energy of the *realised* deformation (an optional term beyond the
/// paper; off by default):
///
/// ```text
/// L_arap = sum_f |t_f|/A || D_f - R_f P_f ||_F^2,   D_f = sum_{i in f} phi_i (grad phi_i)^T
/// ```
///
/// `D_f` is the deformation gradient of `phi` on face `f` (a Burn expression), `P_f = I -
/// n_f n_f^T` the source tangent projector and `R_f` the closest rotation of `D_f + n'_f
/// n_f^T` (`n'_f` the deformed unit normal), computed on the host without gradient. The
/// paper's regularizers act on `J~`, which the Poisson solve only approximates; this one
/// penalises the distortion the mesh actually undergoes, so tangential sliding costs energy.
struct RealizedArap {
    corners: [Tensor<1, Int>; 3],
    grads: [Tensor<3>; 3],
    faces: Vec<[u32; 3]>,
    hat: Vec<[DVec3; 3]>,
    normals: Vec<DVec3>,
    /// `R_f P_f` of the last refresh, `[F, 3, 3]`.
    target: Option<Tensor<3>>,
}

impl RealizedArap {
    fn new(solver: &PoissonSolver, source_v: &[DVec3], device: &Device) -> Self {
        let faces = solver.faces().to_vec();
        let nf = faces.len();
        let hat = solver.face_gradients().to_vec();
        let corner = |k: usize| {
            let d: Vec<i64> = faces.iter().map(|t| t[k] as i64).collect();
            Tensor::<1, Int>::from_data(TensorData::new(d, [nf]), device)
        };
        let grad = |k: usize| {
            let d: Vec<f32> = hat
                .iter()
                .flat_map(|g| [g[k].x as f32, g[k].y as f32, g[k].z as f32])
                .collect();
            Tensor::<3>::from_data(TensorData::new(d, [nf, 1, 3]), device)
        };
        let normals = faces
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| source_v[i as usize]);
                (b - a).cross(c - a).normalize_or_zero()
            })
            .collect();
        Self {
            corners: [corner(0), corner(1), corner(2)],
            grads: [grad(0), grad(1), grad(2)],
            faces,
            hat,
            normals,
            target: None,
        }
    }

    /// The energy at `phi`; the rotations are recomputed when `refresh` (or on first use).
    fn loss(
        &mut self,
        phi: &Tensor<2>,
        phi_host: &[DVec3],
        area_w: &Tensor<1>,
        refresh: bool,
    ) -> Tensor<1> {
        let nf = self.faces.len();
        let mut d: Option<Tensor<3>> = None;
        for k in 0..3 {
            let pk: Tensor<3> = phi
                .clone()
                .select(0, self.corners[k].clone())
                .unsqueeze_dim(2);
            let term = pk * self.grads[k].clone();
            d = Some(match d {
                None => term,
                Some(acc) => acc + term,
            });
        }
        let d = d.expect("three corners");
        if refresh || self.target.is_none() {
            self.target = Some(self.rotations(phi_host, &phi.device()));
        }
        let target = self.target.clone().expect("just computed");
        let sq = (d - target)
            .powi_scalar(2)
            .sum_dim(2)
            .sum_dim(1)
            .reshape([nf]);
        (sq * area_w.clone()).sum()
    }

    /// `R_f P_f` per face for the deformed positions `phi_host` (host, no gradient).
    fn rotations(&self, phi_host: &[DVec3], device: &Device) -> Tensor<3> {
        let nf = self.faces.len();
        let targets: Vec<f32> = (0..nf)
            .into_par_iter()
            .flat_map_iter(|f| {
                let t = self.faces[f];
                let mut df = DMat3::ZERO;
                for k in 0..3 {
                    let p = phi_host[t[k] as usize];
                    let g = self.hat[f][k];
                    // Column j of D is d phi / d x_j = sum_k p_k g_k[j].
                    df += DMat3::from_cols(p * g.x, p * g.y, p * g.z);
                }
                let n = self.normals[f];
                let [a, b, c] = t.map(|i| phi_host[i as usize]);
                let n2 = (b - a).cross(c - a).normalize_or_zero();
                let full = df + DMat3::from_cols(n2 * n.x, n2 * n.y, n2 * n.z);
                let r = closest_rotation(full);
                let proj = DMat3::IDENTITY - DMat3::from_cols(n * n.x, n * n.y, n * n.z);
                // Row-major [c][k] for the tensor: transpose of glam's column-major.
                (r * proj).transpose().to_cols_array().map(|x| x as f32)
            })
            .collect();
        Tensor::<3>::from_data(TensorData::new(targets, [nf, 3, 3]), device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arap_value(phi_host: &[DVec3], arap: &mut RealizedArap, solver: &PoissonSolver) -> f64 {
        let device = Device::flex();
        let d: Vec<f32> = phi_host
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        let phi = Tensor::<2>::from_data(TensorData::new(d, [phi_host.len(), 3]), &device);
        let total = solver.total_area();
        let w: Vec<f32> = solver
            .face_areas()
            .iter()
            .map(|a| (a / total) as f32)
            .collect();
        let n = w.len();
        let w = Tensor::<1>::from_data(TensorData::new(w, [n]), &device);
        arap.loss(&phi, phi_host, &w, true).into_scalar::<f64>()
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
        assert!(lap.loss(shift).into_scalar::<f64>().abs() < 1e-10);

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
        let mut d = vec![0.0f32; n * 3];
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
            .loss(Tensor::<2>::from_data(TensorData::new(d, [n, 3]), &device))
            .into_scalar::<f64>();
        assert!((got - expect).abs() < 1e-5 * expect, "{got} vs {expect}");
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
        let res = register(
            &src,
            &tgt,
            &cfg,
            Device::flex().autodiff(),
            &RunControl::default(),
        )
        .unwrap();
        assert!(res.final_losses.contains_key("laplacian"));
        assert!(!res.final_losses.contains_key("shear"));
        let init = Registrar::new(
            &src,
            &tgt,
            cfg.clone(),
            Device::flex().autodiff(),
            ("s", "t"),
        )
        .unwrap();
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

    #[test]
    fn realized_arap_vanishes_on_rigid_motion_and_measures_stretch() {
        let (v, f) = crate::shapes::icosphere(2);
        let solver = PoissonSolver::new(&v, &f, "sphere").unwrap();
        let mut arap = RealizedArap::new(&solver, &v, &Device::flex());
        let r = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 1.1);
        let moved: Vec<DVec3> = v
            .iter()
            .map(|p| r * *p + DVec3::new(3.0, -1.0, 2.0))
            .collect();
        assert!(arap_value(&moved, &mut arap, &solver) < 1e-9);
        // Uniform scale s: D_f = s P_f, R_f = I, residual (s - 1)^2 ||P_f||^2 = 2 (s - 1)^2.
        let scaled: Vec<DVec3> = v.iter().map(|p| *p * 1.5).collect();
        let e = arap_value(&scaled, &mut arap, &solver);
        assert!((e - 2.0 * 0.25).abs() < 1e-4, "{e}");
    }
}
