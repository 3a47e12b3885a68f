//! Registration settings (paper Sec. 3.3 and "Implementation Details"), loadable from TOML.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{RegisterError, Result};

/// How point-to-point distances enter the Chamfer term.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ChamferMetric {
    /// `sqrt(d^2 + eps^2) - eps`: an (eps-smoothed) distance. Its gradient does not vanish
    /// near the optimum, so the unsquared regularizers cannot bias the fit by much.
    L2,
    /// `d^2` (PyTorch3D's default Chamfer distance).
    Squared,
}

/// How the per-face regularizer residuals `J~_f - I` and `J~_f - R_f` are measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RegularizerNorm {
    /// `||.||_F`, as written in the paper.
    Frobenius,
    /// `||.||_F^2`: penalises concentrated distortion more than spread-out distortion.
    Squared,
}

/// What a target sample is matched to in the target -> source direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceMatchKind {
    /// The nearest deformed source vertex (vertex-to-vertex Chamfer, as in the paper).
    Vertex,
    /// The closest point on the deformed source surface (around the nearest vertex).
    Surface,
}

/// What the registration optimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum DeformKind {
    /// Per-face Jacobians `J~_f` and the NJF Poisson solve (the paper's method).
    Jacobian,
    /// Per-vertex displacements with Laplacian smoothing (the paper's ablation baseline,
    /// Table 2): `phi = V_src + D`. The Jacobian regularizers (identity, shear) and ARAP do not
    /// apply; `lambda_laplacian` smooths `D` instead.
    Vertex,
}

/// Chamfer term settings.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChamferConfig {
    pub metric: ChamferMetric,
    /// Smoothing length of the `l2` metric, in normalised units (sqrt(area) = 1).
    pub eps: f64,
    /// Area-uniform samples on the target for the target -> source direction
    /// (0: use the target's vertices).
    pub target_samples: usize,
    /// Seed of the target sampling.
    pub seed: u64,
    /// Recompute closest points / nearest neighbours every this many iterations.
    pub refresh_every: usize,
    /// Target -> source matching: "vertex" or "surface".
    pub target_to_source: SourceMatchKind,
}

impl Default for ChamferConfig {
    fn default() -> Self {
        Self {
            metric: ChamferMetric::L2,
            eps: 1e-3,
            target_samples: 20_000,
            seed: 7,
            refresh_every: 4,
            target_to_source: SourceMatchKind::Vertex,
        }
    }
}

/// Stopping when the objective has converged.
///
/// Every `window` iterations (after `min_fraction` of the schedule) the mean total loss of
/// the last window `m_k` is compared with that of the window before, `m_{k-1}`; the run stops
/// when `(m_{k-1} - m_k) / |m_{k-1}| < tolerance`. `tolerance = 0` disables it (the paper
/// runs the whole schedule).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConvergenceConfig {
    pub tolerance: f64,
    pub window: usize,
    pub min_fraction: f64,
}

impl Default for ConvergenceConfig {
    fn default() -> Self {
        Self {
            tolerance: 0.0,
            window: 100,
            min_fraction: 0.3,
        }
    }
}

/// Multi-resolution registration (run by the pipeline): most of the schedule on a decimated
/// proxy of the source, the result carried to the full source
/// ([`crate::multires::carry_over`]) for a short full-resolution stage.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultiresConfig {
    /// Faces of the proxy (0 = off; also off when the source has fewer than
    /// `1.5 * proxy_faces` faces).
    pub proxy_faces: usize,
    /// Iterations of the full-resolution stage (taken from the schedule's total).
    pub fine_iterations: usize,
    /// Learning rate of the full-resolution stage, as a fraction of `learning_rate`.
    pub fine_lr_scale: f64,
    /// Chamfer target samples during the proxy stage (0 = `chamfer.target_samples`). The
    /// proxy has a few thousand vertices: a target sample much denser than that costs time
    /// (a large share of an iteration at proxy size) without constraining more.
    pub proxy_target_samples: usize,
    /// Semantic-flow pixels per view during the proxy stage (0 = the pipeline's
    /// `max_pixels_per_view`), for the same reason.
    pub proxy_flow_pixels: usize,
    /// Largest source the fine stage optimises at full resolution (faces; 0 = no limit).
    /// A larger source runs the fine stage on a decimation to this size, and its
    /// deformation is carried to the full source by one Poisson solve (no optimisation at
    /// full resolution), so that a 400k-face source costs about what a template does.
    pub fine_max_faces: usize,
    /// The Chamfer matches' refresh interval in the fine stage (iterations; 0 = the
    /// plan's `chamfer.refresh_every`). At the fine stage's lower learning rate the
    /// matches move less per iteration, and a refresh at full resolution is most of an
    /// iteration's Chamfer cost.
    pub fine_chamfer_refresh_every: usize,
}

impl Default for MultiresConfig {
    fn default() -> Self {
        Self {
            proxy_faces: 3000,
            fine_iterations: 200,
            fine_lr_scale: 0.3,
            proxy_target_samples: 6000,
            proxy_flow_pixels: 1500,
            fine_max_faces: 40_000,
            fine_chamfer_refresh_every: 8,
        }
    }
}

/// Rendered-normal term settings.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct NormalConfig {
    /// Square render size in pixels (the paper renders 512; 128 keeps iterations fast).
    pub resolution: u32,
    /// Re-rasterize the deformed source every this many iterations (face ids and
    /// barycentrics are constants in between; the normals stay differentiable).
    pub refresh_every: usize,
    /// Views as "azimuth:elevation,..." in degrees; empty: the render crate's default rig.
    pub views: String,
}

impl Default for NormalConfig {
    fn default() -> Self {
        Self {
            resolution: 128,
            refresh_every: 10,
            views: String::new(),
        }
    }
}

/// All registration settings. Defaults are the paper's where it gives them.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegisterConfig {
    /// "jacobian" (NJF, the paper's method) or "vertex" (per-vertex displacement baseline).
    pub deform: DeformKind,
    /// Weight of the Laplacian smoothing of the displacements in `deform = "vertex"` mode:
    /// `mean_i ||D_i - mean_{j in N(i)} D_j||^2 / h^2`, `h` the mean source edge length.
    pub lambda_laplacian: f64,
    /// Adam iterations (paper: 5000; 2000 with the coarse-to-fine schedule matched or beat
    /// 5000 at full resolution on the benchmark pairs, docs/benchmarks.md).
    pub iterations: usize,
    /// Fraction of the iterations over which the geometry terms (Chamfer, normals) ramp
    /// linearly from 0 to their weights, so the guidance places the parts before the
    /// closest-point pull can trap them (0: full weight from the start, as in the paper).
    pub geometry_warmup: f64,
    /// Adam learning rate on the Jacobians (and translations).
    pub learning_rate: f64,
    /// The learning rate decays linearly to `learning_rate * lr_final_fraction`.
    pub lr_final_fraction: f64,
    /// Chamfer weight (paper: 1.0).
    pub lambda_cd: f64,
    /// Normal-render weight (paper: 0.1).
    pub lambda_normal: f64,
    /// Semantic-flow weight (paper: 10.0); used once a flow loss is attached.
    pub lambda_flow: f64,
    /// Identity weight at the first iteration (paper: 0.01) ...
    pub lambda_identity_start: f64,
    /// ... decaying linearly to this at the last (paper: 0.0001).
    pub lambda_identity_end: f64,
    /// Shear weight (paper: 0.1).
    pub lambda_shear: f64,
    /// Weight of an as-rigid-as-possible term on the *realised* per-face deformation
    /// gradient of `phi` (not in the paper; 0 disables it). Keeps long geometry-only runs from
    /// drifting tangentially (see `configs/register.toml`).
    pub lambda_arap: f64,
    /// Recompute the closest rotations of the shear and ARAP terms every this many
    /// iterations (constants in between; they change slowly).
    pub rotation_refresh_every: usize,
    /// Norm of the identity and shear residuals.
    pub regularizer_norm: RegularizerNorm,
    /// Also optimise one translation per connected component of the source (NJF leaves
    /// translations free; without this, disconnected parts cannot move relative to each
    /// other).
    pub optimize_translation: bool,
    /// Early stop on convergence (off by default).
    pub convergence: ConvergenceConfig,
    /// Coarse-to-fine schedule on a decimated proxy (run by the pipeline).
    pub multires: MultiresConfig,
    pub chamfer: ChamferConfig,
    pub normal: NormalConfig,
}

impl Default for RegisterConfig {
    fn default() -> Self {
        Self {
            deform: DeformKind::Jacobian,
            lambda_laplacian: 1.0,
            iterations: 1500,
            geometry_warmup: 0.0,
            learning_rate: 2e-3,
            lr_final_fraction: 0.1,
            lambda_cd: 1.0,
            lambda_normal: 0.1,
            lambda_flow: 10.0,
            lambda_identity_start: 0.01,
            lambda_identity_end: 0.0001,
            lambda_shear: 0.1,
            lambda_arap: 0.1,
            rotation_refresh_every: 8,
            regularizer_norm: RegularizerNorm::Squared,
            optimize_translation: true,
            convergence: ConvergenceConfig::default(),
            multires: MultiresConfig::default(),
            chamfer: ChamferConfig::default(),
            normal: NormalConfig::default(),
        }
    }
}

impl RegisterConfig {
    /// Parses a TOML document; missing keys take their defaults, unknown keys are errors.
    pub fn from_toml_str(s: &str, what: &str) -> Result<Self> {
        let cfg: Self = toml::from_str(s).map_err(|e| RegisterError::Config {
            path: what.to_string(),
            msg: e.to_string(),
        })?;
        cfg.validate(what)?;
        Ok(cfg)
    }

    /// Loads a TOML file.
    pub fn load(path: &Path) -> Result<Self> {
        use stablescore_mesh::io::untrusted::{MAX_CONFIG_FILE_BYTES, read_text_file};
        let s =
            read_text_file(path, MAX_CONFIG_FILE_BYTES).map_err(|msg| RegisterError::Config {
                path: path.display().to_string(),
                msg,
            })?;
        Self::from_toml_str(&s, &path.display().to_string())
    }

    /// Rejects settings that cannot work (negative weights, zero resolution, ...).
    pub fn validate(&self, what: &str) -> Result<()> {
        let bad = |msg: String| {
            Err(RegisterError::Config {
                path: what.to_string(),
                msg,
            })
        };
        let weights = [
            ("lambda_cd", self.lambda_cd),
            ("lambda_normal", self.lambda_normal),
            ("lambda_flow", self.lambda_flow),
            ("lambda_identity_start", self.lambda_identity_start),
            ("lambda_identity_end", self.lambda_identity_end),
            ("lambda_shear", self.lambda_shear),
            ("lambda_arap", self.lambda_arap),
            ("lambda_laplacian", self.lambda_laplacian),
        ];
        let non_negative = |name: &str, x: f64| {
            if x >= 0.0 && x.is_finite() {
                Ok(())
            } else {
                bad(format!("{name} must be a finite number >= 0, got {x}"))
            }
        };
        let in_unit_interval = |name: &str, x: f64| {
            if (0.0..=1.0).contains(&x) {
                Ok(())
            } else {
                bad(format!("{name} must be in [0, 1], got {x}"))
            }
        };
        for (name, w) in weights {
            non_negative(name, w)?;
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad(format!(
                "learning_rate must be > 0, got {}",
                self.learning_rate
            ));
        }
        in_unit_interval("geometry_warmup", self.geometry_warmup)?;
        let c = &self.convergence;
        non_negative("convergence.tolerance", c.tolerance)?;
        if c.window == 0 || !(0.0..=1.0).contains(&c.min_fraction) {
            return bad(format!(
                "convergence.window must be >= 1 and convergence.min_fraction in [0, 1], got {} and {}",
                c.window, c.min_fraction
            ));
        }
        let m = &self.multires;
        if !(m.fine_lr_scale > 0.0 && m.fine_lr_scale <= 1.0) {
            return bad(format!(
                "multires.fine_lr_scale must be in (0, 1], got {}",
                m.fine_lr_scale
            ));
        }
        in_unit_interval("lr_final_fraction", self.lr_final_fraction)?;
        if self.lambda_normal > 0.0 && !(8..=4096).contains(&self.normal.resolution) {
            return bad(format!(
                "normal.resolution must be in 8..=4096, got {}",
                self.normal.resolution
            ));
        }
        if self.normal.refresh_every == 0
            || self.chamfer.refresh_every == 0
            || self.rotation_refresh_every == 0
        {
            return bad("the refresh_every settings must be >= 1".into());
        }
        if self.chamfer.eps.is_nan() || self.chamfer.eps < 0.0 {
            return bad(format!(
                "chamfer.eps must be >= 0, got {}",
                self.chamfer.eps
            ));
        }
        Ok(())
    }

    /// Identity weight at iteration `iter` of `n_iter`: linear from start to end.
    pub fn lambda_identity(&self, iter: usize, n_iter: usize) -> f64 {
        let t = if n_iter <= 1 {
            0.0
        } else {
            iter as f64 / (n_iter - 1) as f64
        };
        self.lambda_identity_start + (self.lambda_identity_end - self.lambda_identity_start) * t
    }

    /// Factor of the geometry weights at iteration `iter` of `n_iter`:
    /// `min(1, iter / (geometry_warmup * n_iter))` (1 without warm-up).
    pub fn geometry_ramp(&self, iter: usize, n_iter: usize) -> f64 {
        let len = self.geometry_warmup * n_iter as f64;
        if len <= 0.0 {
            1.0
        } else {
            (iter as f64 / len).min(1.0)
        }
    }

    /// Learning rate at iteration `iter` of `n_iter`: linear decay to the final fraction.
    pub fn lr(&self, iter: usize, n_iter: usize) -> f64 {
        let t = if n_iter <= 1 {
            0.0
        } else {
            iter as f64 / (n_iter - 1) as f64
        };
        self.learning_rate * (1.0 + (self.lr_final_fraction - 1.0) * t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_path_that_is_not_a_regular_file_is_refused() {
        let load_error = |p: &Path| RegisterConfig::load(p).unwrap_err().to_string();
        let err = load_error(&std::env::temp_dir());
        assert!(err.contains("not a regular file"), "{err}");
        if cfg!(unix) {
            let err = load_error(Path::new("/dev/zero"));
            assert!(
                err.contains("not a regular file") && err.contains("/dev/zero"),
                "{err}"
            );
        }
    }

    #[test]
    fn defaults_are_the_papers() {
        let c = RegisterConfig::default();
        // 1500, not the paper's 5000: coarse-to-fine reaches its accuracy sooner
        // (docs/benchmarks.md).
        assert_eq!(c.iterations, 1500);

        assert_eq!(
            (c.lambda_cd, c.lambda_normal, c.lambda_flow, c.lambda_shear),
            (1.0, 0.1, 10.0, 0.1)
        );
        assert!((c.lambda_identity(0, 5000) - 0.01).abs() < 1e-15);
        assert!((c.lambda_identity(4999, 5000) - 0.0001).abs() < 1e-15);
        assert!((c.lambda_identity(2500, 5001) - 0.00505).abs() < 1e-12);
        assert_eq!(c.geometry_ramp(0, 5000), 1.0);
        let w = RegisterConfig {
            geometry_warmup: 0.2,
            ..c
        };
        assert_eq!(w.geometry_ramp(0, 5000), 0.0);
        assert!((w.geometry_ramp(500, 5000) - 0.5).abs() < 1e-12);
        assert_eq!(w.geometry_ramp(1000, 5000), 1.0);
        assert_eq!(w.geometry_ramp(4000, 5000), 1.0);
    }

    #[test]
    fn toml_partial_override_and_unknown_key() {
        let c = RegisterConfig::from_toml_str(
            "iterations = 10\n[chamfer]\nmetric = \"squared\"\n",
            "t.toml",
        )
        .unwrap();
        assert_eq!(c.iterations, 10);
        assert_eq!(c.chamfer.metric, ChamferMetric::Squared);
        assert_eq!(c.lambda_shear, 0.1);
        let e = RegisterConfig::from_toml_str("iteratons = 10\n", "t.toml").unwrap_err();
        assert!(e.to_string().contains("t.toml"), "{e}");
        let e = RegisterConfig::from_toml_str("lambda_cd = -1.0\n", "w.toml").unwrap_err();
        assert!(e.to_string().contains("lambda_cd"), "{e}");
    }

    #[test]
    fn shipped_config_file_matches_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/register.toml");
        let c = RegisterConfig::load(&path).unwrap();
        assert_eq!(c, RegisterConfig::default());
    }
}
