//! Dense correspondence files: one surface point of the other mesh per vertex.
//!
//! Format (written by `stablescore register`): any number of `#` comment lines, then
//! one line per vertex `face b0 b1 b2`, the point `b0 v[f0] + b1 v[f1] + b2 v[f2]` on
//! face `face` of the other mesh. Blank lines are ignored; `#` lines may appear
//! anywhere.

use std::path::Path;

use glam::DVec3;
use stablescore_mesh::Mesh;
use stablescore_mesh::bvh::Bvh;

use crate::error::{ApplyError, Result, write_atomic};

/// Tolerance on barycentric coordinates read from a file: each must be `>= -TOL` and
/// they must sum to `1 +- TOL`.
pub const BARY_TOLERANCE: f64 = 1e-4;

/// Per vertex of one mesh, a point on the surface of another: `face[i]` and `bary[i]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Correspondence {
    pub face: Vec<u32>,
    pub bary: Vec<[f64; 3]>,
}

impl Correspondence {
    pub fn len(&self) -> usize {
        self.face.len()
    }

    pub fn is_empty(&self) -> bool {
        self.face.is_empty()
    }

    /// The identity correspondence of a mesh onto itself: vertex `i` maps to corner
    /// `k` of the first face that uses it (bary `e_k`). Unreferenced vertices map to
    /// face 0, corner 0.
    pub fn identity(mesh: &Mesh) -> Self {
        let n = mesh.v.len();
        let mut face = vec![0u32; n];
        let mut bary = vec![[1.0, 0.0, 0.0]; n];
        let mut seen = vec![false; n];
        for (fi, tri) in mesh.f.iter().enumerate() {
            for (k, &vi) in tri.iter().enumerate() {
                let vi = vi as usize;
                if vi < n && !seen[vi] {
                    seen[vi] = true;
                    face[vi] = fi as u32;
                    let mut b = [0.0; 3];
                    b[k] = 1.0;
                    bary[vi] = b;
                }
            }
        }
        Self { face, bary }
    }

    /// Closest points of `points` on `surface` (exact, via a BVH).
    pub fn from_closest_points(points: &[DVec3], surface: &Mesh) -> Result<Self> {
        let bvh = Bvh::new(&surface.v, &surface.f)?;
        let hits = bvh.closest_points(points);
        Ok(Self {
            face: hits.iter().map(|h| h.face).collect(),
            bary: hits.iter().map(|h| h.bary).collect(),
        })
    }

    /// Check that every face index is below `n_faces` (the other mesh's face count);
    /// `what` names the file for the error.
    pub fn check_faces(&self, n_faces: usize, what: &str) -> Result<()> {
        if let Some(i) = self.face.iter().position(|&f| f as usize >= n_faces) {
            return Err(ApplyError::Mismatch(format!(
                "{what}: vertex {i} maps to face {}, but the mesh it refers to has only {n_faces} faces (was the file written for another pair of meshes?)",
                self.face[i]
            )));
        }
        Ok(())
    }

    /// The mapped points `p_i = sum_k b_ik v[f_i][k]` on `surface` (face indices must be
    /// in range: see [`Correspondence::check_faces`]).
    pub fn points(&self, surface: &Mesh) -> Vec<DVec3> {
        self.face
            .iter()
            .zip(&self.bary)
            .map(|(&fi, b)| {
                let t = surface.f[fi as usize];
                surface.v[t[0] as usize] * b[0]
                    + surface.v[t[1] as usize] * b[1]
                    + surface.v[t[2] as usize] * b[2]
            })
            .collect()
    }
}

/// Parse correspondence text; `path` is only used in errors. With `n_expected`, the
/// number of data lines must equal it.
pub fn parse_correspondence(
    text: &str,
    path: &Path,
    n_expected: Option<usize>,
) -> Result<Correspondence> {
    let perr = |line: usize, message: String| ApplyError::Parse {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut out = Correspondence::default();
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 4 {
            return Err(perr(
                line_no,
                format!(
                    "expected 4 fields 'face b0 b1 b2', found {}: '{line}'",
                    fields.len()
                ),
            ));
        }
        let face: u32 = fields[0].parse().map_err(|_| {
            perr(
                line_no,
                format!("face index '{}' is not a non-negative integer", fields[0]),
            )
        })?;
        let mut b = [0.0; 3];
        for k in 0..3 {
            let x: f64 = fields[k + 1].parse().map_err(|_| {
                perr(
                    line_no,
                    format!("barycentric '{}' is not a number", fields[k + 1]),
                )
            })?;
            if !x.is_finite() {
                return Err(perr(line_no, format!("barycentric '{x}' is not finite")));
            }
            b[k] = x;
        }
        let sum = b[0] + b[1] + b[2];
        if b.iter().any(|&x| x < -BARY_TOLERANCE) || (sum - 1.0).abs() > BARY_TOLERANCE {
            return Err(perr(
                line_no,
                format!(
                    "barycentrics {} {} {} are not a point of the triangle (each >= 0, sum 1; sum is {sum})",
                    b[0], b[1], b[2]
                ),
            ));
        }
        out.face.push(face);
        out.bary.push(b);
    }
    if out.is_empty() {
        return Err(ApplyError::Parse {
            path: path.to_path_buf(),
            line: text.lines().count().max(1),
            message: "no correspondence lines (only comments or blank lines)".into(),
        });
    }
    if let Some(n) = n_expected
        && out.len() != n
    {
        return Err(ApplyError::Mismatch(format!(
            "{}: {} correspondence lines, but the mesh has {n} vertices (one line per vertex is needed; is it the file for the other direction?)",
            path.display(),
            out.len()
        )));
    }
    Ok(out)
}

/// Read a correspondence file (see [`parse_correspondence`]).
pub fn load_correspondence(path: &Path, n_expected: Option<usize>) -> Result<Correspondence> {
    use stablescore_mesh::io::untrusted::{MAX_MAP_FILE_BYTES, read_text_file};
    let text = read_text_file(path, MAX_MAP_FILE_BYTES).map_err(|e| ApplyError::Io {
        path: path.to_path_buf(),
        message: format!("cannot read correspondence file: {e}"),
    })?;
    parse_correspondence(&text, path, n_expected)
}

/// The text of a correspondence file: `header` lines (each prefixed with `# `), then
/// `face b0 b1 b2` per vertex with round-trip float formatting.
pub fn correspondence_to_string(corr: &Correspondence, header: &str) -> String {
    use std::fmt::Write;
    let mut s = String::with_capacity(corr.len() * 48 + header.len() + 64);
    for line in header.lines() {
        let _ = writeln!(s, "# {line}");
    }
    let _ = writeln!(s, "# one line per vertex: face b0 b1 b2");
    for (f, b) in corr.face.iter().zip(&corr.bary) {
        let _ = writeln!(s, "{f} {} {} {}", b[0], b[1], b[2]);
    }
    s
}

/// Write a correspondence file atomically (see [`correspondence_to_string`]).
pub fn write_correspondence(path: &Path, corr: &Correspondence, header: &str) -> Result<()> {
    write_atomic(path, correspondence_to_string(corr, header).as_bytes())
}
