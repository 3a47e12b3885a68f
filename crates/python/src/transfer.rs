//! The transfers (`stablescore transfer texture|rig|retopo`), on the files a registration
//! wrote (`Registration.save`).

use std::path::PathBuf;

use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use serde::Serialize;
use stablescore_apply::ApplyError;
use stablescore_apply::jobs::{Direction, RetopoJob, RigJob, TextureJob};
use stablescore_apply::preview::PreviewConfig;
use stablescore_apply::retopo::RetopoConfig;
use stablescore_apply::rig::RigTransferConfig;
use stablescore_apply::texture::BakeConfig;
use stablescore_mesh::io::LoadOptions;

use crate::convert::{json_to_py, readable_file};

fn apply_err(e: ApplyError) -> PyErr {
    match e {
        ApplyError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

fn files(f: &[PathBuf]) -> Vec<String> {
    f.iter().map(|p| p.display().to_string()).collect()
}

fn to_dict<'py>(py: Python<'py>, v: &impl Serialize) -> PyResult<Bound<'py, PyAny>> {
    let value = serde_json::to_value(v).map_err(|e| PyValueError::new_err(e.to_string()))?;
    json_to_py(py, &value)
}

/// Bakes one mesh's appearance into the other's UV layout through a registration's map:
/// ``direction="to_source"`` reads ``correspondence`` as ``correspondence.txt`` (the
/// target's texture into the source's layout), ``"to_target"`` as
/// ``target_to_source.txt``. Writes ``<receiver>_textured.obj`` (+ MTL + PNG) and
/// ``.glb`` (or with ``vertex_colors`` and no UVs, a coloured PLY) and
/// ``texture_preview.png`` into ``out``. Returns the files and coverage counts.
#[pyfunction]
#[pyo3(signature = (
    source, target, correspondence, out, *, direction = "to_source", size = 1024,
    vertex_colors = false, allow_external_refs = false
))]
#[allow(clippy::too_many_arguments)]
pub fn transfer_texture<'py>(
    py: Python<'py>,
    source: PathBuf,
    target: PathBuf,
    correspondence: PathBuf,
    out: PathBuf,
    direction: &str,
    size: u32,
    vertex_colors: bool,
    allow_external_refs: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let direction = match direction {
        "to_source" => Direction::ToSource,
        "to_target" => Direction::ToTarget,
        other => {
            return Err(PyValueError::new_err(format!(
                "direction: unknown {other:?} (use to_source or to_target)"
            )));
        }
    };
    let job = TextureJob {
        inputs: LoadOptions {
            allow_external_refs,
        },
        source: readable_file(source, "source")?,
        target: readable_file(target, "target")?,
        corr: readable_file(correspondence, "correspondence")?,
        direction,
        out,
        bake: BakeConfig {
            size,
            ..BakeConfig::default()
        },
        vertex_colors,
        preview: Some(PreviewConfig::default()),
    };
    let done = py.detach(|| job.run()).map_err(apply_err)?;
    to_dict(py, &done)
}

/// Carries the rigged source's skin (glTF / GLB) onto ``registered`` (the
/// ``registered.obj`` a registration wrote), and with ``target`` and its
/// ``target_to_source.txt`` onto the target too. Writes ``registered_rigged.glb``,
/// ``target_rigged.glb``, ``rig_report.json`` and ``rig_preview.png`` into ``out``.
#[pyfunction]
#[pyo3(signature = (source, registered, out, *, target = None, target_to_source = None, allow_external_refs = false))]
pub fn transfer_rig<'py>(
    py: Python<'py>,
    source: PathBuf,
    registered: PathBuf,
    out: PathBuf,
    target: Option<PathBuf>,
    target_to_source: Option<PathBuf>,
    allow_external_refs: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let job = RigJob {
        inputs: LoadOptions {
            allow_external_refs,
        },
        source: readable_file(source, "source")?,
        registered: readable_file(registered, "registered")?,
        target: target.map(|p| readable_file(p, "target")).transpose()?,
        corr_back: target_to_source
            .map(|p| readable_file(p, "target_to_source"))
            .transpose()?,
        out,
        config: RigTransferConfig::default(),
        preview: Some(PreviewConfig::default()),
    };
    let done = py.detach(|| job.run()).map_err(apply_err)?;
    to_dict(py, &done)
}

/// The registered mesh as a re-topology of the target: writes ``registered.glb`` (with the
/// source's UVs and texture), ``registered_textured.obj`` when the source is textured,
/// and ``retopo_report.json`` (deviation from the target, face distortion) into ``out``;
/// returns the report and the files.
#[pyfunction]
#[pyo3(signature = (registered, source, target, out, *, allow_external_refs = false))]
pub fn retopo<'py>(
    py: Python<'py>,
    registered: PathBuf,
    source: PathBuf,
    target: PathBuf,
    out: PathBuf,
    allow_external_refs: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let job = RetopoJob {
        inputs: LoadOptions {
            allow_external_refs,
        },
        registered: readable_file(registered, "registered")?,
        source: readable_file(source, "source")?,
        target: readable_file(target, "target")?,
        out,
        config: RetopoConfig::default(),
    };
    let done = py.detach(|| job.run()).map_err(apply_err)?;
    let d = to_dict(py, &done.report)?;
    d.set_item("files", files(&done.files))?;
    d.set_item("note", done.note)?;
    Ok(d)
}
