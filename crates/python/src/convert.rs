//! Python values to the library's types and back: NumPy arrays, paths, meshes given in any
//! of the accepted forms, and errors as the Python exceptions users expect.

use std::path::PathBuf;

use glam::DVec3;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString, PyTuple};
use stablescore_mesh::io::LoadOptions;
use stablescore_mesh::{Mesh, MeshError, MeshErrorKind};

use crate::mesh::PyMesh;

/// A library error as a Python exception: a file that cannot be read is an `OSError`, a
/// mesh or file with bad content a `ValueError`, anything else a `RuntimeError`; the
/// message is the CLI's.
pub fn py_err(e: anyhow::Error) -> PyErr {
    let text = format!("{e:#}");
    for cause in e.chain() {
        if let Some(m) = cause.downcast_ref::<MeshError>() {
            return match m.kind {
                MeshErrorKind::Io(_) => PyOSError::new_err(text),
                _ => PyValueError::new_err(text),
            };
        }
        if cause.downcast_ref::<std::io::Error>().is_some() {
            return PyOSError::new_err(text);
        }
    }
    PyRuntimeError::new_err(text)
}

/// A library error from bad input as a `ValueError` (the message is the CLI's).
pub fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A path argument (`str` or `os.PathLike`), or `None` when `obj` is neither.
pub fn as_path(obj: &Bound<'_, PyAny>) -> PyResult<Option<PathBuf>> {
    let os = obj.py().import("os")?;
    if obj.is_instance_of::<PyString>() || obj.is_instance(&os.getattr("PathLike")?)? {
        return Ok(Some(obj.extract::<PathBuf>()?));
    }
    Ok(None)
}

/// A path the caller names as a file to read: an `OSError` (`FileNotFoundError` when it is
/// missing) naming it when it is not a readable regular file.
pub fn readable_file(path: PathBuf, what: &str) -> PyResult<PathBuf> {
    match std::fs::metadata(&path) {
        Ok(m) if m.is_file() => Ok(path),
        Ok(_) => Err(PyOSError::new_err(format!(
            "{what} {}: not a regular file",
            path.display()
        ))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            Err(pyo3::exceptions::PyFileNotFoundError::new_err(format!(
                "{what} {}: no such file",
                path.display()
            )))
        }
        Err(e) => Err(PyOSError::new_err(format!(
            "{what} {}: {e}",
            path.display()
        ))),
    }
}

/// Loads a mesh file under the loader's rules for the files it names.
pub fn load_mesh_file(path: PathBuf, allow_external_refs: bool) -> PyResult<Mesh> {
    let path = readable_file(path, "mesh")?;
    let opts = LoadOptions {
        allow_external_refs,
    };
    stablescore_mesh::io::load_with(&path, &opts).map_err(|e| py_err(e.into()))
}

/// `np.asarray(obj)` with its dtype kind (`f`, `i`, `u`, `b`, ...) and shape.
fn as_array<'py>(
    obj: &Bound<'py, PyAny>,
    what: &str,
) -> PyResult<(Bound<'py, PyAny>, String, Vec<usize>)> {
    let np = obj.py().import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj,))
        .map_err(|e| PyValueError::new_err(format!("{what}: not an array: {e}")))?;
    let dtype = arr.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    let shape: Vec<usize> = arr.getattr("shape")?.extract()?;
    Ok((arr, kind, shape))
}

/// `np.ascontiguousarray(arr, dtype)`.
fn contiguous<'py>(arr: &Bound<'py, PyAny>, dtype: &str) -> PyResult<Bound<'py, PyAny>> {
    let np = arr.py().import("numpy")?;
    let kw = PyDict::new(arr.py());
    kw.set_item("dtype", dtype)?;
    np.call_method("ascontiguousarray", (arr,), Some(&kw))
}

fn dtype_name(arr: &Bound<'_, PyAny>) -> String {
    arr.getattr("dtype")
        .and_then(|d| d.str())
        .map(|s| s.to_string())
        .unwrap_or_else(|_| "?".into())
}

fn shape_text(shape: &[usize]) -> String {
    let cells: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    if cells.len() == 1 {
        format!("({},)", cells[0])
    } else {
        format!("({})", cells.join(", "))
    }
}

/// An `(n, cols)` array of numbers as `f64` rows (integers and float32 are converted; any
/// layout is made contiguous). `what` names the argument in errors.
pub fn float_rows(obj: &Bound<'_, PyAny>, cols: usize, what: &str) -> PyResult<Vec<f64>> {
    let (arr, kind, shape) = as_array(obj, what)?;
    if !matches!(kind.as_str(), "f" | "i" | "u") {
        return Err(PyValueError::new_err(format!(
            "{what}: expected numbers, got an array of dtype {}",
            dtype_name(&arr)
        )));
    }
    if shape.len() != 2 || shape[1] != cols {
        return Err(PyValueError::new_err(format!(
            "{what}: expected an (n, {cols}) array, got shape {}",
            shape_text(&shape)
        )));
    }
    let arr = contiguous(&arr, "float64")?;
    let arr = arr.cast::<PyArray2<f64>>()?.readonly();
    Ok(arr.as_slice().map_err(value_err)?.to_vec())
}

/// An array of whole numbers with `shape` (`None`: any length there) as `i64`; floats are
/// refused (no safe conversion to an index). `what` names the argument in errors.
pub fn int_array(
    obj: &Bound<'_, PyAny>,
    shape: &[Option<usize>],
    what: &str,
) -> PyResult<(Vec<i64>, Vec<usize>)> {
    let (arr, kind, got) = as_array(obj, what)?;
    if !matches!(kind.as_str(), "i" | "u") {
        return Err(PyValueError::new_err(format!(
            "{what}: expected integer indices, got an array of dtype {}",
            dtype_name(&arr)
        )));
    }
    let fits = got.len() == shape.len()
        && got
            .iter()
            .zip(shape)
            .all(|(g, s)| s.is_none_or(|s| s == *g));
    if !fits {
        let want: Vec<String> = shape
            .iter()
            .map(|s| s.map_or("n".to_string(), |s| s.to_string()))
            .collect();
        return Err(PyValueError::new_err(format!(
            "{what}: expected an array of shape ({}), got shape {}",
            want.join(", "),
            shape_text(&got)
        )));
    }
    if kind == "u" {
        // uint64 above i64::MAX would wrap: those are out of range for any mesh anyway.
        let np = arr.py().import("numpy")?;
        let big: bool = np
            .call_method1("any", (arr.call_method1("__gt__", (i64::MAX as u64,))?,))?
            .extract()?;
        if big {
            return Err(PyValueError::new_err(format!(
                "{what}: index above {} (out of range)",
                i64::MAX
            )));
        }
    }
    let arr = contiguous(&arr, "int64")?;
    let values = match got.len() {
        1 => arr
            .cast::<PyArray1<i64>>()?
            .readonly()
            .as_slice()
            .map_err(value_err)?
            .to_vec(),
        _ => arr
            .cast::<PyArray2<i64>>()?
            .readonly()
            .as_slice()
            .map_err(value_err)?
            .to_vec(),
    };
    Ok((values, got))
}

/// Indices as `u32`, each checked to be `>= 0` and below `limit`; `what` and `item` name
/// them in the error.
pub fn indices_u32(values: &[i64], limit: usize, what: &str, item: &str) -> PyResult<Vec<u32>> {
    values
        .iter()
        .enumerate()
        .map(|(i, &k)| {
            if k < 0 || k as u64 >= limit as u64 || k > u32::MAX as i64 {
                Err(PyValueError::new_err(format!(
                    "{what}: {item} {i} is {k}, out of range (0..{limit})"
                )))
            } else {
                Ok(k as u32)
            }
        })
        .collect()
}

/// A mesh from `(V, F)` arrays, checked as a loaded file is (`what`: `source`, `target`).
pub fn mesh_from_arrays(
    vertices: &Bound<'_, PyAny>,
    faces: &Bound<'_, PyAny>,
    what: &str,
) -> PyResult<Mesh> {
    let v = float_rows(vertices, 3, &format!("{what} vertices"))?;
    let (f, _) = int_array(faces, &[None, Some(3)], &format!("{what} faces"))?;
    let n = v.len() / 3;
    if let Some(i) = f.iter().position(|&k| k < 0 || k > u32::MAX as i64) {
        return Err(PyValueError::new_err(format!(
            "{what}: face {} refers to vertex {}, but there are only {n} vertices",
            i / 3,
            f[i]
        )));
    }
    let mesh = Mesh::new(
        v.chunks_exact(3)
            .map(|p| DVec3::new(p[0], p[1], p[2]))
            .collect(),
        f.chunks_exact(3)
            .map(|t| [t[0] as u32, t[1] as u32, t[2] as u32])
            .collect(),
    );
    stablescore_mesh::io::validate(&mesh)
        .map_err(|k| PyValueError::new_err(format!("{what}: {k}")))?;
    Ok(mesh)
}

/// A mesh argument in any accepted form: a path, a [`PyMesh`], a `(V, F)` pair, or any
/// object with `.vertices` and `.faces` (a `trimesh.Trimesh`). Returns the mesh and its
/// name in reports (the path, or `what`).
pub fn mesh_arg(
    obj: &Bound<'_, PyAny>,
    what: &str,
    allow_external_refs: bool,
) -> PyResult<(Mesh, String)> {
    if let Ok(m) = obj.cast::<PyMesh>() {
        let m = m.get();
        return Ok((m.mesh.clone(), m.name.clone()));
    }
    if let Some(path) = as_path(obj)? {
        let name = path.display().to_string();
        return Ok((load_mesh_file(path, allow_external_refs)?, name));
    }
    if let Ok(t) = obj.cast::<PyTuple>() {
        if t.len() != 2 {
            return Err(PyValueError::new_err(format!(
                "{what}: a mesh as a tuple is (vertices, faces), got {} items",
                t.len()
            )));
        }
        return Ok((
            mesh_from_arrays(&t.get_item(0)?, &t.get_item(1)?, what)?,
            what.to_string(),
        ));
    }
    if obj.hasattr("vertices")? && obj.hasattr("faces")? {
        let mesh = mesh_from_arrays(&obj.getattr("vertices")?, &obj.getattr("faces")?, what)?;
        return Ok((mesh, what.to_string()));
    }
    Err(PyTypeError::new_err(format!(
        "{what}: expected a path, a stablescore.Mesh, a (vertices, faces) tuple or an object \
         with .vertices and .faces, got {}",
        obj.get_type().name()?
    )))
}

/// Points as an `(n, 3)` float64 array.
pub fn points_array<'py>(py: Python<'py>, p: &[DVec3]) -> Bound<'py, PyArray2<f64>> {
    let flat: Vec<f64> = p.iter().flat_map(|q| q.to_array()).collect();
    Array2::from_shape_vec((p.len(), 3), flat)
        .expect("n x 3 values")
        .into_pyarray(py)
}

/// Index triples as an `(m, 3)` int64 array.
pub fn triples_array<'py>(py: Python<'py>, t: &[[u32; 3]]) -> Bound<'py, PyArray2<i64>> {
    let flat: Vec<i64> = t.iter().flat_map(|f| f.map(i64::from)).collect();
    Array2::from_shape_vec((t.len(), 3), flat)
        .expect("m x 3 values")
        .into_pyarray(py)
}

/// An `(n, k)` float64 array from rows.
pub fn rows_array<'py, const K: usize>(
    py: Python<'py>,
    rows: impl ExactSizeIterator<Item = [f64; K]>,
) -> Bound<'py, PyArray2<f64>> {
    let n = rows.len();
    let flat: Vec<f64> = rows.flatten().collect();
    Array2::from_shape_vec((n, K), flat)
        .expect("n x k values")
        .into_pyarray(py)
}

/// An int64 vector.
pub fn index_array<'py>(
    py: Python<'py>,
    idx: impl Iterator<Item = u32>,
) -> Bound<'py, PyArray1<i64>> {
    Array1::from_iter(idx.map(i64::from)).into_pyarray(py)
}

/// An `(h, w, 4)` uint8 RGBA image array.
pub fn image_array<'py>(py: Python<'py>, img: &image::RgbaImage) -> Bound<'py, PyArray3<u8>> {
    let (w, h) = img.dimensions();
    Array3::from_shape_vec((h as usize, w as usize, 4), img.as_raw().clone())
        .expect("h x w x 4 bytes")
        .into_pyarray(py)
}

/// A JSON value as the Python object `json.loads` makes of it.
pub fn json_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}
