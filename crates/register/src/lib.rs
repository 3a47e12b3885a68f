//! Neural-Jacobian-Field registration (paper Sec. 3.3, "Semantic Flow Guided Registration").
//!
//! A source mesh is deformed onto a target by optimising one 3x3 matrix `J~_f` per source
//! face (Adam); vertex positions follow from the NJF Poisson solve
//! `Phi = L^-1 G^T M vec(J~)` ([`poisson`], differentiable through the Burn backend
//! extension [`op::poisson_solve`]). Geometry losses drive the optimisation ([`loss`]:
//! two-sided Chamfer, rendered normals), regularizers keep it smooth (identity, shear, and
//! an optional as-rigid-as-possible term on the realised deformation), and further losses
//! (the 2D semantic flow) plug in through the [`Loss`] trait via [`Registrar::add_loss`].
//! The result is projected onto the target for a dense correspondence ([`correspond`]) and
//! scored with the paper's geodesic metric ([`eval`]).
//!
//! Conventions and choices (details in each module):
//! - Jacobians are `[F, 3, 3]` with `J[f, c, k] = d phi_c / d x_k`; the paper's tangent
//!   restriction `J~ B B^T` is implicit because the hat-function gradients lie in the face
//!   plane ([`poisson`]).
//! - Translations are free in the Poisson solve: each connected component is re-centred to
//!   its source mean, and one learnable translation per component is added afterwards.
//! - Both meshes are optimised in their unit frame (area-weighted centroid at the origin,
//!   area 1; [`frame::Similarity`]); results are mapped back to the target's frame.
//! - Regularizers are area-weighted means over faces, so the paper's weights do not depend
//!   on the face count ([`config::RegisterConfig`]).
//! - The geometry terms and the Jacobian regularizers compute their value and hand-derived
//!   gradient on the host and enter the graph as one node each ([`host_term`]); Burn's
//!   autodiff chains them with the Poisson op's backward.
//!
//! Typical use:
//! ```no_run
//! # use stablescore_register::{RegisterConfig, Registrar, RunControl};
//! # fn f(source: &stablescore_mesh::Mesh, target: &stablescore_mesh::Mesh) -> stablescore_register::Result<()> {
//! let device = burn::tensor::Device::flex().autodiff();
//! let reg = Registrar::new(source, target, RegisterConfig::default(), device, ("src", "tgt"))?;
//! // reg.add_loss(cfg.lambda_flow, Box::new(flow_loss));   // later: semantic flow
//! let result = reg.run(&RunControl::default())?;             // result.vertices: target frame
//! # Ok(()) }
//! ```

pub mod config;
pub mod correspond;
pub mod error;
pub mod eval;
pub mod frame;
pub mod host_term;
pub mod loss;
pub mod monitor;
pub mod multires;
pub mod op;
pub mod poisson;
pub mod preview;
pub mod register;
pub mod regularizer;
pub mod shapes;
pub mod tensor;

pub use config::{DeformKind, RegisterConfig};
pub use error::{RegisterError, Result};
pub use host_term::{HostTermBackend, HostValue, host_term};
pub use loss::Loss;
pub use op::{PoissonBackend, poisson_solve};
pub use poisson::PoissonSolver;
pub use register::{JacobianField, Registrar, RegistrationResult, RunControl, register};
pub use regularizer::Regularizer;
