//! `stablescore.Plan`: the job as data, as `register --plan` reads it.

use std::path::PathBuf;

use pyo3::prelude::*;
use stablescore_pipeline::Plan;

use crate::convert::{readable_file, value_err};

/// The registration's plan: the stages that run and every setting they read.
///
/// ``Plan()`` is the shipped default (what ``stablescore register`` runs);
/// ``Plan.load(path)`` reads a TOML / JSON plan file (``configs/plan.toml`` is the shipped
/// one, ``stablescore register --print-plan`` writes one); ``Plan.from_toml(text)`` parses
/// one. Missing fields take the shipped values. ``register(..., plan=...)`` runs it.
#[pyclass(name = "Plan", module = "stablescore", frozen)]
#[derive(Clone)]
pub struct PyPlan {
    pub plan: Plan,
}

#[pymethods]
impl PyPlan {
    #[new]
    fn new() -> Self {
        Self {
            plan: Plan::shipped(),
        }
    }

    /// Reads and checks a plan file (TOML, or JSON by the ``.json`` ending).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let path = readable_file(path, "plan")?;
        Ok(Self {
            plan: Plan::load(&path).map_err(value_err)?,
        })
    }

    /// Parses and checks a TOML plan.
    #[staticmethod]
    fn from_toml(text: &str) -> PyResult<Self> {
        Ok(Self {
            plan: Plan::from_toml_str(text, "plan").map_err(value_err)?,
        })
    }

    /// The plan as TOML (what ``Plan.from_toml`` and ``register --plan`` read back).
    fn to_toml(&self) -> PyResult<String> {
        self.plan.to_toml().map_err(value_err)
    }

    /// The guidance and the stages, in order.
    #[getter]
    fn summary(&self) -> String {
        self.plan.summary()
    }

    /// Whether the plan uses the 2D model (flow or corr3d guidance).
    #[getter]
    fn needs_model(&self) -> bool {
        self.plan.needs_model()
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.plan == other.plan
    }

    fn __repr__(&self) -> String {
        format!("Plan({})", self.plan.summary())
    }
}
