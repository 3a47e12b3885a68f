//! `stablescore.register` and its result, `stablescore.Registration`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use burn::tensor::Device;
use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use stablescore_mesh::Mesh;
use stablescore_pipeline::landmarks::Landmarks;
use stablescore_pipeline::plan::{Guidance, Plan, PlanEdits};
use stablescore_pipeline::{PairInput, PairResult, PairRunner, RunContext};
use stablescore_register::RunControl;
use stablescore_register::correspond::{SurfacePoint, nearest_corner};

use crate::convert::{
    as_path, index_array, int_array, json_to_py, mesh_arg, points_array, py_err, readable_file,
    rows_array, value_err,
};
use crate::mesh::PyMesh;
use crate::plan::PyPlan;
use crate::run::run_interruptible;

/// A finished registration of a source onto a target.
///
/// - ``registered_vertices``: the source's vertices moved onto the target's shape
///   (n_source x 3; the source's faces and UVs still apply: ``registered``);
/// - ``correspondence``: per source vertex a point on the target, ``(faces, bary)``
///   (n_source int64 face indices, n_source x 3 barycentrics on that face's corners);
/// - ``target_to_source``: per target vertex a point on the source's faces, the same form;
/// - ``point_map()``: the same maps as nearest-vertex indices;
/// - ``report``: what ``report.json`` holds; ``save(dir)`` writes ``register``'s outputs.
#[pyclass(name = "Registration", module = "stablescore", frozen)]
pub struct PyRegistration {
    pub result: PairResult,
    names: (String, String),
    /// More fields of the report (backend, model), as `register` records them.
    extra: serde_json::Value,
}

fn surface_points<'py>(
    py: Python<'py>,
    points: &[SurfacePoint],
) -> (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray2<f64>>) {
    (
        index_array(py, points.iter().map(|p| p.0)),
        rows_array(py, points.iter().map(|p| p.1)),
    )
}

#[pymethods]
impl PyRegistration {
    /// The source's vertices on the target, n_source x 3 float64 (target's frame).
    #[getter]
    fn registered_vertices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        points_array(py, &self.result.maps.registered.v)
    }

    /// The registered mesh: the source's faces, UVs and texture at ``registered_vertices``.
    #[getter]
    fn registered(&self) -> PyMesh {
        PyMesh {
            mesh: self.result.maps.registered.clone(),
            name: format!("{} registered onto {}", self.names.0, self.names.1),
        }
    }

    /// Per source vertex its point on the target: ``(faces, bary)``, an int64 array of
    /// target face indices (n_source) and a float64 array of barycentric coordinates on
    /// those faces' corners (n_source x 3). What ``correspondence.txt`` holds.
    #[getter]
    fn correspondence<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray2<f64>>) {
        surface_points(py, &self.result.maps.forward)
    }

    /// Per target vertex its point on the source's faces (of the registered mesh), as
    /// ``(faces, bary)`` (n_target, n_target x 3). What ``target_to_source.txt`` holds.
    #[getter]
    fn target_to_source<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray2<f64>>) {
        surface_points(py, &self.result.maps.backward)
    }

    /// The maps as vertex indices (int64), each surface point replaced by the nearest
    /// corner of its face: ``source_to_target[i]`` is the target vertex of source vertex
    /// ``i`` (n_source; the form of ``gt.txt``), ``target_to_source[j]`` the source vertex
    /// of target vertex ``j`` (n_target). In pyFM's names, with mesh1 the source and mesh2
    /// the target, these are ``p2p_12`` and ``p2p_21``.
    fn point_map<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<i64>>) {
        let (t, maps) = (&self.result.target, &self.result.maps);
        let reg = &maps.registered;
        (
            index_array(
                py,
                maps.forward.iter().map(|p| nearest_corner(&t.v, &t.f, p)),
            ),
            index_array(
                py,
                maps.backward
                    .iter()
                    .map(|p| nearest_corner(&reg.v, &reg.f, p)),
            ),
        )
    }

    /// What ``report.json`` holds (a dict): the plan that ran, one report per stage, the
    /// frame and orientation chosen, losses, timings, the landmarks' residuals.
    #[getter]
    fn report<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let names = (self.names.0.as_str(), self.names.1.as_str());
        json_to_py(py, &self.result.report(names, self.extra.clone()))
    }

    /// Iterations the registration ran (all stages).
    #[getter]
    fn iterations(&self) -> usize {
        self.result.out.result.iterations_run
    }

    /// Seconds the registration took.
    #[getter]
    fn seconds(&self) -> f64 {
        self.result.seconds
    }

    /// Writes what ``stablescore register --out DIR`` writes: ``registered.obj``,
    /// ``correspondence.txt``, ``target_to_source.txt``, ``report.json``, ``preview.png``,
    /// ``flow/`` and the landmarks used. Files are written atomically, none outside
    /// ``dir``.
    fn save(&self, py: Python<'_>, dir: PathBuf) -> PyResult<()> {
        let names = (self.names.0.as_str(), self.names.1.as_str());
        py.detach(|| self.result.write(&dir, names, self.extra.clone()))
            .map(|_| ())
            .map_err(py_err)
    }

    fn __repr__(&self) -> String {
        format!(
            "Registration({} -> {}: {} source vertices, {} iterations, {:.1} s)",
            self.names.0,
            self.names.1,
            self.result.maps.registered.v.len(),
            self.result.out.result.iterations_run,
            self.result.seconds
        )
    }
}

/// The plan argument: None (the shipped plan), a `Plan`, or a plan file's path.
fn plan_arg(plan: Option<&Bound<'_, PyAny>>) -> PyResult<Plan> {
    let Some(obj) = plan else {
        return Ok(Plan::shipped());
    };
    if let Ok(p) = obj.cast::<PyPlan>() {
        return Ok(p.get().plan.clone());
    }
    if let Some(path) = as_path(obj)? {
        let path = readable_file(path, "plan")?;
        return Plan::load(&path).map_err(value_err);
    }
    Err(PyTypeError::new_err(
        "plan: expected None, a stablescore.Plan or the path of a plan file",
    ))
}

/// The landmarks argument: None, a file of pairs, a (source file, target file) tuple, or
/// an (n, 2) integer array of `source_vertex, target_vertex` rows.
fn landmarks_arg(
    obj: Option<&Bound<'_, PyAny>>,
    source: &Mesh,
    target: &Mesh,
) -> PyResult<Option<Landmarks>> {
    let Some(obj) = obj else {
        return Ok(None);
    };
    if let Some(path) = as_path(obj)? {
        let path = readable_file(path, "landmarks")?;
        return Landmarks::load(&path, source, target)
            .map(Some)
            .map_err(value_err);
    }
    if let Ok(t) = obj.cast::<PyTuple>()
        && t.len() == 2
        && let (Some(s), Some(tg)) = (as_path(&t.get_item(0)?)?, as_path(&t.get_item(1)?)?)
    {
        let (s, tg) = (
            readable_file(s, "source landmarks")?,
            readable_file(tg, "target landmarks")?,
        );
        return Landmarks::load_sides(&s, &tg, source, target)
            .map(Some)
            .map_err(value_err);
    }
    // Rows of vertex pairs: the `source_vertex target_vertex` text format, so the checks
    // and messages are the file's.
    let (values, _) = int_array(obj, &[None, Some(2)], "landmarks")?;
    let text: String = values
        .chunks_exact(2)
        .map(|r| format!("{} {}\n", r[0], r[1]))
        .collect();
    Landmarks::parse_pairs(
        &text,
        "landmarks (array rows as lines)",
        false,
        source,
        target,
    )
    .map(Some)
    .map_err(value_err)
}

fn guidance_arg(g: Option<&str>) -> PyResult<Option<Guidance>> {
    g.map(|g| {
        serde_json::from_value(serde_json::Value::String(g.to_ascii_lowercase())).map_err(|_| {
            PyValueError::new_err(format!(
                "guidance: unknown {g:?} (use flow, corr3d, none or landmarks)"
            ))
        })
    })
    .transpose()
}

fn device_arg(backend: &str) -> PyResult<Device> {
    match backend.to_ascii_lowercase().as_str() {
        "flex" => Ok(Device::flex()),
        "ndarray" | "wgpu" => Err(PyValueError::new_err(format!(
            "backend: {backend:?} is not in the Python package (it is built with flex, the \
             fastest CPU backend); the CLI built with `--features {backend}` has it"
        ))),
        other => Err(PyValueError::new_err(format!(
            "backend: unknown {other:?} (use flex)"
        ))),
    }
}

/// Registers ``source`` onto ``target`` (Stable-SCore: multi-view semantic flow of the 2D
/// model guiding a Neural-Jacobian-Field registration), as ``stablescore register`` does.
///
/// Arguments:
///
/// - ``source``, ``target``: each a path (OBJ, OFF, PLY, glTF / GLB), a ``Mesh``, a
///   ``(vertices, faces)`` pair of arrays (n x 3 numbers, m x 3 integers), or any object
///   with ``.vertices`` and ``.faces`` (a ``trimesh.Trimesh``). The source's topology and
///   UVs are kept.
/// - ``plan``: a ``Plan`` or a plan file's path; ``None`` runs the shipped plan.
/// - ``iters``: the number of registration iterations (the plan's otherwise).
/// - ``landmarks``: point pairs that steer the registration: a file of pairs (``source
///   target`` vertex lines, or JSON), a ``(source_file, target_file)`` tuple (Wrap JSON,
///   MeshLab ``.pp``, CSV points), or an (n, 2) integer array of vertex pairs.
/// - ``backend``: ``"flex"`` (Burn's CPU backend).
/// - ``progress``: show a progress bar on stderr.
/// - ``model``: a 2D model file (``.ssc``); ``None`` uses the model built in.
/// - ``guidance``: ``"flow"`` (default), ``"corr3d"``, ``"none"`` (geometry only, which
///   also drops the orientation stage unless ``orientation`` asks for it) or
///   ``"landmarks"`` (geometry and the landmarks, no 2D model; the orientation from the
///   landmarks).
/// - ``orientation``: ``"auto"`` (default), ``"full"`` or ``"off"``.
/// - ``up``: ``"auto"`` (default) or a forced axis, ``"+y"``, ``"-z"``, ...
/// - ``views``: the camera rig, ``"azimuth:elevation,..."`` in degrees.
/// - ``allow_external_refs``: let mesh files read files outside their folder.
///
/// The work runs with the GIL released; Ctrl-C stops it (``KeyboardInterrupt``). Bad
/// arrays raise ``ValueError`` with the CLI's message, unreadable files ``OSError``.
#[pyfunction]
#[pyo3(signature = (
    source, target, *, plan = None, iters = None, landmarks = None, backend = "flex",
    progress = true, model = None, guidance = None, orientation = None, up = None,
    views = None, allow_external_refs = false
))]
#[allow(clippy::too_many_arguments)]
pub fn register(
    py: Python<'_>,
    source: &Bound<'_, PyAny>,
    target: &Bound<'_, PyAny>,
    plan: Option<&Bound<'_, PyAny>>,
    iters: Option<usize>,
    landmarks: Option<&Bound<'_, PyAny>>,
    backend: &str,
    progress: bool,
    model: Option<PathBuf>,
    guidance: Option<&str>,
    orientation: Option<String>,
    up: Option<String>,
    views: Option<String>,
    allow_external_refs: bool,
) -> PyResult<PyRegistration> {
    let (source, source_name) = mesh_arg(source, "source", allow_external_refs)?;
    let (target, target_name) = mesh_arg(target, "target", allow_external_refs)?;
    let edits = PlanEdits {
        iterations: iters,
        guidance: guidance_arg(guidance)?,
        orientation,
        up,
        views,
        ..PlanEdits::default()
    };
    let plan = edits
        .apply(plan_arg(plan)?, "register()")
        .map_err(value_err)?;
    let landmarks = landmarks_arg(landmarks, &source, &target)?;
    let device = device_arg(backend)?;
    let model = model.map(|p| readable_file(p, "model")).transpose()?;
    let extra = serde_json::json!({
        "backend": backend.to_ascii_lowercase(),
        "model": model.as_ref().map(|m| m.display().to_string()),
        "backbone_weights": null,
    });
    let stop = Arc::new(AtomicBool::new(false));
    let control = RunControl {
        stop: Some(stop.clone()),
        progress,
        iterations: None,
    };
    let names = (source_name, target_name);
    let work = || -> anyhow::Result<PairResult> {
        let loaded = match (&model, plan.needs_model()) {
            (_, false) => None,
            (Some(p), true) => Some(stablescore_infer::load_any(p, None, &device)?),
            (None, true) => Some(stablescore_infer::model::load_default_model(&device)?),
        };
        let run = RunContext {
            landmarks: landmarks.map(Arc::new),
            ..RunContext::new(control)
        };
        let runner = PairRunner {
            plan: &plan,
            model: loaded.as_ref(),
            device: &device,
        };
        runner.run(
            PairInput {
                source: &source,
                target: &target,
                names: (&names.0, &names.1),
                out: None,
                gt: None,
                extra: serde_json::json!({}),
            },
            &run,
        )
    };
    let result = run_interruptible(py, &stop, work)?.map_err(py_err)?;
    Ok(PyRegistration {
        result,
        names,
        extra,
    })
}
