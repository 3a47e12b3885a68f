//! Dense correspondences from a registration: projection onto the nearest face, and the
//! text files they are stored in.
//!
//! File format (`correspondence.txt`, `target_to_source.txt`): any number of header lines
//! starting with `#`, then one line per query vertex, `face b0 b1 b2` (0-based face index
//! into the other mesh, barycentric coordinates w.r.t. its corners in order).

use std::fmt::Write as _;
use std::path::Path;

use glam::DVec3;
use stablescore_mesh::bvh::Bvh;

use crate::error::{RegisterError, Result};

/// A point on a triangle mesh: face index and barycentric coordinates.
pub type SurfacePoint = (u32, [f64; 3]);

/// Closest point on the mesh `(v, f)` of every query point (BVH, exact point-triangle
/// distance), as face + barycentrics. This is the paper's final step: each registered
/// vertex is projected onto its nearest target face.
pub fn project_onto(
    v: &[DVec3],
    f: &[[u32; 3]],
    points: &[DVec3],
    what: &str,
) -> Result<Vec<SurfacePoint>> {
    let bvh = Bvh::new(v, f).map_err(|e| RegisterError::bad_mesh(what, e.kind.to_string()))?;
    Ok(bvh
        .closest_points(points)
        .into_iter()
        .map(|h| (h.face, h.bary))
        .collect())
}

/// Position of a surface point: `b0 v_f0 + b1 v_f1 + b2 v_f2`.
pub fn eval_point(v: &[DVec3], f: &[[u32; 3]], p: &SurfacePoint) -> DVec3 {
    let t = f[p.0 as usize];
    v[t[0] as usize] * p.1[0] + v[t[1] as usize] * p.1[1] + v[t[2] as usize] * p.1[2]
}

/// The vertex of face `p.0` nearest the surface point `p` (Euclidean, on `v`): a dense map
/// as vertex indices, the form pyFM and `gt.txt` use.
pub fn nearest_corner(v: &[DVec3], f: &[[u32; 3]], p: &SurfacePoint) -> u32 {
    let at = eval_point(v, f, p);
    let t = f[p.0 as usize];
    let d = |i: usize| v[t[i] as usize].distance_squared(at);
    let best = (0..3).min_by(|&a, &b| d(a).total_cmp(&d(b))).unwrap_or(0);
    t[best]
}

/// Per vertex of a mesh with `n` vertices and faces `f`, the first face that uses it and
/// the corner it is there (`None`: no face uses it).
pub fn vertex_corners(f: &[[u32; 3]], n: usize) -> Vec<Option<(u32, usize)>> {
    let mut out = vec![None; n];
    for (fi, t) in f.iter().enumerate() {
        for (c, &v) in t.iter().enumerate() {
            if let Some(slot @ None) = out.get_mut(v as usize) {
                *slot = Some((fi as u32, c));
            }
        }
    }
    out
}

/// Vertex indices as surface points (each at a corner of a face that uses it, weight 1), so
/// that a vertex map scores like a projected one; the error names the first bad index.
pub fn vertex_points(
    f: &[[u32; 3]],
    n: usize,
    vertices: &[u32],
) -> std::result::Result<Vec<SurfacePoint>, String> {
    let corners = vertex_corners(f, n);
    vertices
        .iter()
        .enumerate()
        .map(|(i, &k)| match corners.get(k as usize) {
            None => Err(format!(
                "entry {i}: vertex {k} is out of range (the mesh has {n} vertices)"
            )),
            Some(None) => Err(format!("entry {i}: vertex {k} is used by no face")),
            Some(Some((face, corner))) => {
                let mut b = [0.0; 3];
                b[*corner] = 1.0;
                Ok((*face, b))
            }
        })
        .collect()
}

/// Writes a correspondence file atomically; `header` lines get a `# ` prefix.
pub fn write_correspondence(path: &Path, header: &[String], points: &[SurfacePoint]) -> Result<()> {
    let mut s = String::with_capacity(points.len() * 40 + 256);
    for h in header {
        let _ = writeln!(s, "# {h}");
    }
    for (face, b) in points {
        let _ = writeln!(s, "{face} {:.9} {:.9} {:.9}", b[0], b[1], b[2]);
    }
    stablescore_mesh::io::atomic_write(path, s.as_bytes()).map_err(RegisterError::from)
}

fn read_text(path: &Path) -> Result<String> {
    use stablescore_mesh::io::untrusted::{MAX_MAP_FILE_BYTES, read_text_file};
    read_text_file(path, MAX_MAP_FILE_BYTES).map_err(|msg| RegisterError::Io {
        path: path.display().to_string(),
        msg,
    })
}

/// Data lines of a text file (skipping `#` comments and blank lines) with line numbers.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Reads a correspondence file; checks face indices against `n_faces` (the mesh the
/// points live on) and that barycentrics are finite.
pub fn read_correspondence(path: &Path, n_faces: usize) -> Result<Vec<SurfacePoint>> {
    let text = read_text(path)?;
    let bad = |line: usize, msg: String| RegisterError::BadFile {
        path: path.display().to_string(),
        msg: format!("line {line}: {msg}"),
    };
    let mut out = Vec::new();
    for (ln, l) in data_lines(&text) {
        let parts: Vec<&str> = l.split_whitespace().collect();
        if parts.len() != 4 {
            return Err(bad(
                ln,
                format!("expected 'face b0 b1 b2', got {} fields", parts.len()),
            ));
        }
        let face: u32 = parts[0].parse().map_err(|_| {
            bad(
                ln,
                format!("face index '{}' is not a non-negative integer", parts[0]),
            )
        })?;
        if face as usize >= n_faces {
            return Err(bad(
                ln,
                format!("face {face} out of range (the mesh has {n_faces} faces)"),
            ));
        }
        let mut b = [0.0; 3];
        for k in 0..3 {
            b[k] = parts[k + 1]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    bad(
                        ln,
                        format!("barycentric '{}' is not a number", parts[k + 1]),
                    )
                })?;
        }
        out.push((face, b));
    }
    Ok(out)
}

/// Reads a ground-truth file: one 0-based target vertex index per line, checked against
/// `n_vertices`.
pub fn read_ground_truth(path: &Path, n_vertices: usize) -> Result<Vec<u32>> {
    read_vertex_lines(path, |first| {
        let i: u32 = first
            .parse()
            .map_err(|_| format!("'{first}' is not a non-negative vertex index"))?;
        if i as usize >= n_vertices {
            return Err(format!(
                "vertex {i} out of range (the target has {n_vertices} vertices)"
            ));
        }
        Ok(i)
    })
}

/// Reads a `.vts` file (the public scan sets' convention): one 1-based mesh vertex per
/// template vertex, checked against `n_vertices`; returned 0-based. Two meshes' files give
/// the sparse ground truth `(a[k], b[k])`.
pub fn read_vts(path: &Path, n_vertices: usize) -> Result<Vec<u32>> {
    read_vertex_lines(path, |first| match first.parse::<usize>() {
        Err(_) => Err(format!("'{first}' is not a 1-based vertex number")),
        Ok(i) if i == 0 || i > n_vertices => Err(format!(
            "vertex {i} is not in 1..={n_vertices} (the mesh's vertices, 1-based)"
        )),
        Ok(i) => Ok((i - 1) as u32),
    })
}

/// One vertex per data line of `path`: `vertex` reads the line's first field, or says
/// what is wrong with it (the error names the file and line).
fn read_vertex_lines(
    path: &Path,
    vertex: impl Fn(&str) -> std::result::Result<u32, String>,
) -> Result<Vec<u32>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (ln, l) in data_lines(&text) {
        let first = l.split_whitespace().next().unwrap_or("");
        out.push(vertex(first).map_err(|msg| RegisterError::BadFile {
            path: path.display().to_string(),
            msg: format!("line {ln}: {msg}"),
        })?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #[test]
    fn nearest_corner_and_vertex_points_invert_each_other() {
        let v = vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::new(1.0, 1.0, 0.0)];
        let f = vec![[0, 1, 2], [1, 3, 2]];
        // (0.2, 0.7, 0.1) on face 0 is at (0.7, 0.1): nearest vertex 1 (distance 0.316).
        assert_eq!(nearest_corner(&v, &f, &(0, [0.2, 0.7, 0.1])), 1);
        // (0.1, 0.5, 0.4) on face 1 = [1, 3, 2] is at (0.6, 0.9): vertex 3 at 0.41, vertex 2
        // at 0.61, vertex 1 at 0.98.
        assert_eq!(nearest_corner(&v, &f, &(1, [0.1, 0.5, 0.4])), 3);
        let pts = vertex_points(&f, 4, &[3, 0, 2]).unwrap();
        assert_eq!(
            pts,
            vec![
                (1, [0.0, 1.0, 0.0]),
                (0, [1.0, 0.0, 0.0]),
                (0, [0.0, 0.0, 1.0])
            ]
        );
        let back: Vec<u32> = pts.iter().map(|p| nearest_corner(&v, &f, p)).collect();
        assert_eq!(back, vec![3, 0, 2]);
        let e = vertex_points(&f, 5, &[0, 4]).unwrap_err();
        assert!(
            e.contains("entry 1") && e.contains("used by no face"),
            "{e}"
        );
        let e = vertex_points(&f, 4, &[9]).unwrap_err();
        assert!(e.contains("out of range"), "{e}");
    }

    use super::*;

    #[test]
    fn vts_files_are_one_based_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.vts");
        std::fs::write(&p, "3\n1\n\n2\n").unwrap();
        assert_eq!(read_vts(&p, 3).unwrap(), vec![2, 0, 1]);
        for (text, expect) in [
            ("0\n", "not in 1..=3"),
            ("4\n", "not in 1..=3"),
            ("x\n", "not a 1-based"),
        ] {
            std::fs::write(&p, text).unwrap();
            let e = read_vts(&p, 3).unwrap_err().to_string();
            assert!(
                e.contains("m.vts") && e.contains("line 1") && e.contains(expect),
                "{e}"
            );
        }
    }

    #[test]
    fn projection_recovers_points_on_the_surface() {
        let (v, f) = crate::shapes::icosphere(2);
        let pts: Vec<SurfacePoint> = (0..f.len())
            .step_by(7)
            .map(|i| (i as u32, [0.2, 0.3, 0.5]))
            .collect();
        let q: Vec<DVec3> = pts.iter().map(|p| eval_point(&v, &f, p)).collect();
        let back = project_onto(&v, &f, &q, "sphere").unwrap();
        for (a, b) in pts.iter().zip(&back) {
            assert_eq!(a.0, b.0);
            for k in 0..3 {
                assert!((a.1[k] - b.1[k]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn file_round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.txt");
        let pts = vec![(3u32, [0.25, 0.25, 0.5]), (0, [1.0, 0.0, 0.0])];
        write_correspondence(&p, &["hello".into()], &pts).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with("# hello\n"));
        assert_eq!(read_correspondence(&p, 4).unwrap(), pts);
        let e = read_correspondence(&p, 3).unwrap_err().to_string();
        assert!(e.contains("c.txt") && e.contains("out of range"), "{e}");
        std::fs::write(&p, "# x\n1 0.5 0.5\n").unwrap();
        let e = read_correspondence(&p, 4).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        let g = dir.path().join("gt.txt");
        std::fs::write(&g, "0\n5\n2\n").unwrap();
        assert_eq!(read_ground_truth(&g, 6).unwrap(), vec![0, 5, 2]);
        let e = read_ground_truth(&g, 5).unwrap_err().to_string();
        assert!(e.contains("vertex 5 out of range"), "{e}");
        std::fs::write(&g, "0\n-1\n").unwrap();
        assert!(read_ground_truth(&g, 5).is_err());
    }
}
