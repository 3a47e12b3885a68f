//! `stablescore.geodesic_error`: the `eval` metric.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use stablescore_register::correspond::{SurfacePoint, read_ground_truth, vertex_points};
use stablescore_register::eval::{geodesic_errors, summarize};

use crate::convert::{
    as_path, float_rows, indices_u32, int_array, json_to_py, mesh_arg, py_err, readable_file,
};
use crate::registration::PyRegistration;

/// The predicted map: a `Registration`, a `(faces, bary)` pair, or target vertex indices.
fn prediction(
    obj: &Bound<'_, PyAny>,
    target: &stablescore_mesh::Mesh,
) -> PyResult<Vec<SurfacePoint>> {
    if let Ok(r) = obj.cast::<PyRegistration>() {
        return Ok(r.get().result.maps.forward.clone());
    }
    if let Ok(t) = obj.cast::<PyTuple>()
        && t.len() == 2
    {
        let (faces, _) = int_array(&t.get_item(0)?, &[None], "pred faces")?;
        let faces = indices_u32(&faces, target.f.len(), "pred faces", "entry")?;
        let bary = float_rows(&t.get_item(1)?, 3, "pred barycentrics")?;
        if bary.len() / 3 != faces.len() {
            return Err(PyValueError::new_err(format!(
                "pred: {} faces but {} barycentric rows",
                faces.len(),
                bary.len() / 3
            )));
        }
        if let Some(i) = bary.iter().position(|b| !b.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "pred barycentrics: row {} is not finite",
                i / 3
            )));
        }
        return Ok(faces
            .into_iter()
            .zip(bary.chunks_exact(3))
            .map(|(f, b)| (f, [b[0], b[1], b[2]]))
            .collect());
    }
    let (v, _) = int_array(obj, &[None], "pred")?;
    let v = indices_u32(&v, target.v.len(), "pred", "entry")?;
    vertex_points(&target.f, target.v.len(), &v)
        .map_err(|e| PyValueError::new_err(format!("pred: {e}")))
}

/// The paper's metric, as ``stablescore eval`` prints it: for every source vertex the
/// geodesic distance on ``target`` between its predicted point and its true vertex,
/// divided by sqrt(target area), x100. Returns ``{"n", "mean", "median", "max", "pck5",
/// "pck10"}`` (PCK: the fraction of vertices below 5 and 10).
///
/// - ``target``: a path, ``Mesh``, ``(vertices, faces)`` or an object with them;
/// - ``pred``: a ``Registration``, a ``(faces, bary)`` pair (as ``correspondence``), or an
///   int array of target vertices (n_source, as ``point_map()[0]``);
/// - ``gt``: per source vertex its true target vertex, an int array or a ``gt.txt`` path.
#[pyfunction]
pub fn geodesic_error<'py>(
    py: Python<'py>,
    target: &Bound<'py, PyAny>,
    pred: &Bound<'py, PyAny>,
    gt: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let (target, _) = mesh_arg(target, "target", false)?;
    let pred = prediction(pred, &target)?;
    let gt = match as_path(gt)? {
        Some(p) => {
            let p = readable_file(p, "ground truth")?;
            read_ground_truth(&p, target.v.len()).map_err(|e| py_err(e.into()))?
        }
        None => {
            let (v, _) = int_array(gt, &[None], "gt")?;
            indices_u32(&v, target.v.len(), "gt", "entry")?
        }
    };
    if gt.len() != pred.len() {
        return Err(PyValueError::new_err(format!(
            "{} predicted points but {} ground-truth vertices",
            pred.len(),
            gt.len()
        )));
    }
    let summary = py
        .detach(|| geodesic_errors(&target.v, &target.f, &pred, &gt).map(|e| summarize(&e)))
        .map_err(|e| py_err(e.into()))?;
    let value = serde_json::to_value(summary).map_err(|e| py_err(e.into()))?;
    json_to_py(py, &value)
}
