//! Neural-Jacobian-Field registration (paper Sec. 3.3, "Semantic Flow Guided Registration").
//!
//! A source mesh is deformed onto a target by optimising one 3x3 matrix per source face;
//! vertex positions follow from the NJF Poisson solve ([`poisson`], differentiable through
//! [`op::poisson_solve`]). Geometry losses (Chamfer, rendered normals) and regularizers
//! (identity, shear) drive the optimisation; further losses (the 2D semantic flow) plug in
//! through the [`loss::Loss`] trait.

pub mod config;
pub mod correspond;
pub mod error;
pub mod eval;
pub mod frame;
pub mod loss;
pub mod op;
pub mod poisson;
pub mod preview;
pub mod register;
pub mod shapes;

pub use config::RegisterConfig;
pub use error::{RegisterError, Result};
pub use loss::Loss;
pub use op::{PoissonBackend, poisson_solve};
pub use poisson::PoissonSolver;
pub use register::{Registrar, RegistrationResult, RunControl, register};
