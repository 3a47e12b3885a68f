//! `stablescore.Mesh` and `stablescore.load_mesh`.

use std::path::PathBuf;

use numpy::{PyArray2, PyArray3};
use pyo3::prelude::*;
use stablescore_mesh::Mesh;

use crate::convert::{
    image_array, load_mesh_file, mesh_from_arrays, points_array, py_err, rows_array, triples_array,
};

/// A triangle mesh: ``vertices`` (n x 3 float64), ``faces`` (m x 3 int64, 0-based), and
/// where the file has them ``uv`` (k x 2 float64) with ``uv_faces`` (m x 3 int64, the UV
/// of each face corner), ``texture`` (h x w x 4 uint8 RGBA) and ``colors`` (n x 3).
///
/// ``Mesh(vertices, faces)`` makes one from arrays (checked as a loaded file is:
/// shapes, NaN, indices in range, non-zero area); ``load_mesh(path)`` reads a file.
#[pyclass(name = "Mesh", module = "stablescore", frozen)]
pub struct PyMesh {
    pub mesh: Mesh,
    /// The file it came from, or what it was made from (names it in reports).
    pub name: String,
}

#[pymethods]
impl PyMesh {
    #[new]
    fn new(vertices: &Bound<'_, PyAny>, faces: &Bound<'_, PyAny>) -> PyResult<Self> {
        Ok(Self {
            mesh: mesh_from_arrays(vertices, faces, "mesh")?,
            name: "mesh".into(),
        })
    }

    /// Vertex positions, n x 3 float64 (a copy).
    #[getter]
    fn vertices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        points_array(py, &self.mesh.v)
    }

    /// Triangles, m x 3 int64 vertex indices (a copy).
    #[getter]
    fn faces<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        triples_array(py, &self.mesh.f)
    }

    /// Texture coordinates, k x 2 float64, or None.
    #[getter]
    fn uv<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        let uv = self.mesh.uv.as_ref()?;
        Some(rows_array(
            py,
            uv.iter().map(|t| [f64::from(t.x), f64::from(t.y)]),
        ))
    }

    /// Per face, the index into ``uv`` of each corner, m x 3 int64, or None.
    #[getter]
    fn uv_faces<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<i64>>> {
        Some(triples_array(py, self.mesh.f_uv.as_ref()?))
    }

    /// The base-colour texture, h x w x 4 uint8 RGBA (row 0 at the top), or None.
    #[getter]
    fn texture<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray3<u8>>> {
        Some(image_array(py, self.mesh.texture.as_ref()?))
    }

    /// Per-vertex colours, n x 3 float64 linear RGB in 0..1, or None.
    #[getter]
    fn colors<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        let c = self.mesh.color.as_ref()?;
        Some(rows_array(
            py,
            c.iter()
                .map(|c| [f64::from(c.x), f64::from(c.y), f64::from(c.z)]),
        ))
    }

    /// Where the mesh came from (its path, or how it was made).
    #[getter]
    fn name(&self) -> &str {
        &self.name
    }

    /// Total surface area.
    #[getter]
    fn area(&self) -> f64 {
        self.mesh.area()
    }

    /// Writes the mesh (OBJ, PLY or GLB by the ending; atomically).
    fn save(&self, path: PathBuf) -> PyResult<()> {
        stablescore_mesh::io::save(&path, &self.mesh).map_err(|e| py_err(e.into()))
    }

    fn __len__(&self) -> usize {
        self.mesh.v.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "Mesh({} vertices, {} faces{}{}, from {:?})",
            self.mesh.v.len(),
            self.mesh.f.len(),
            if self.mesh.uv.is_some() { ", uv" } else { "" },
            if self.mesh.texture.is_some() {
                ", texture"
            } else {
                ""
            },
            self.name
        )
    }
}

/// Reads a mesh file: OBJ (with its MTL and texture), OFF, PLY, glTF / GLB. Files the mesh
/// names (textures, buffers) must stay in its folder unless ``allow_external_refs`` (a
/// mesh from elsewhere could otherwise read any file you can read). A missing or
/// unreadable file raises ``OSError``; bad content ``ValueError`` naming the file and the
/// problem (line, vertex, face).
#[pyfunction]
#[pyo3(signature = (path, *, allow_external_refs = false))]
pub fn load_mesh(path: PathBuf, allow_external_refs: bool) -> PyResult<PyMesh> {
    let name = path.display().to_string();
    Ok(PyMesh {
        mesh: load_mesh_file(path, allow_external_refs)?,
        name,
    })
}
