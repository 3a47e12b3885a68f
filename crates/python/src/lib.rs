//! Python bindings of stablescore (`import stablescore`): NumPy arrays in and out, the GIL
//! released during the work, Ctrl-C honoured. Bindings only: the logic is in the library
//! crates, and each function does what the CLI command of the same name does.
//!
//! Built by maturin (`pip install ./crates/python`); tested by pytest (`tests/`).

mod convert;
mod eval;
mod mesh;
mod plan;
mod registration;
mod run;
mod transfer;

use pyo3::prelude::*;

#[pymodule]
fn _stablescore(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<mesh::PyMesh>()?;
    m.add_class::<plan::PyPlan>()?;
    m.add_class::<registration::PyRegistration>()?;
    m.add_function(wrap_pyfunction!(mesh::load_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(registration::register, m)?)?;
    m.add_function(wrap_pyfunction!(eval::geodesic_error, m)?)?;
    m.add_function(wrap_pyfunction!(transfer::transfer_texture, m)?)?;
    m.add_function(wrap_pyfunction!(transfer::transfer_rig, m)?)?;
    m.add_function(wrap_pyfunction!(transfer::retopo, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
