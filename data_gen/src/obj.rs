//! A small reader for the MakeHuman base mesh (`3dobjs/base.obj`) and the `topology/*.obj`
//! files: positions, and faces (any polygon size) per `g` group, vertex indices only.
//!
//! The shared mesh crate reads general OBJ files; this one keeps the per-group polygons and the
//! full vertex list (targets and skin weights index every base-mesh vertex, helpers included).

use std::collections::BTreeMap;
use std::path::Path;

use glam::Vec3;

use crate::assets::{AssetError, Result};

/// Positions and per-group polygons of an OBJ file.
#[derive(Clone, Debug, Default)]
pub struct GroupedObj {
    /// All `v` lines, in file order.
    pub v: Vec<Vec3>,
    /// Group name -> polygons (0-based vertex indices). Faces before any `g` go to `"noname"`.
    pub groups: BTreeMap<String, Vec<Vec<u32>>>,
}

impl GroupedObj {
    /// Read an OBJ file, keeping groups.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| AssetError::io(path, e))?;
        Self::parse(&text)
            .map_err(|(line, msg)| AssetError::parse(path, format!("line {line}: {msg}")))
    }

    /// Parse OBJ text; errors carry the 1-based line number.
    pub fn parse(text: &str) -> std::result::Result<Self, (usize, String)> {
        let mut out = GroupedObj::default();
        let mut group = String::from("noname");
        let mut faces: Vec<(String, Vec<i64>, usize)> = Vec::new();
        for (ln, line) in text.lines().enumerate() {
            let line = line.trim();
            let mut it = line.split_ascii_whitespace();
            match it.next() {
                Some("v") => {
                    let mut c = [0f32; 3];
                    for x in c.iter_mut() {
                        let tok = it
                            .next()
                            .ok_or((ln + 1, "vertex with fewer than 3 coordinates".to_string()))?;
                        *x = tok
                            .parse()
                            .map_err(|_| (ln + 1, format!("bad coordinate '{tok}'")))?;
                        if !x.is_finite() {
                            return Err((ln + 1, "non-finite coordinate".into()));
                        }
                    }
                    out.v.push(Vec3::from_array(c));
                }
                Some("g") | Some("o") => {
                    group = it.next().unwrap_or("noname").to_string();
                }
                Some("f") => {
                    let mut poly = Vec::new();
                    for tok in it {
                        let idx = tok.split('/').next().unwrap_or("");
                        let i: i64 = idx
                            .parse()
                            .map_err(|_| (ln + 1, format!("bad face index '{tok}'")))?;
                        poly.push(i);
                    }
                    if poly.len() < 3 {
                        return Err((ln + 1, "face with fewer than 3 vertices".into()));
                    }
                    faces.push((group.clone(), poly, ln + 1));
                }
                _ => {}
            }
        }
        let n = out.v.len() as i64;
        for (g, poly, ln) in faces {
            let mut p = Vec::with_capacity(poly.len());
            for i in poly {
                // OBJ indices are 1-based; negative ones count from the end.
                let j = if i > 0 { i - 1 } else { n + i };
                if j < 0 || j >= n {
                    return Err((ln, format!("face index {i} out of range (1..={n})")));
                }
                p.push(j as u32);
            }
            out.groups.entry(g).or_default().push(p);
        }
        Ok(out)
    }

    /// Polygons of one group, or an error naming the group.
    pub fn group(&self, name: &str) -> Option<&[Vec<u32>]> {
        self.groups.get(name).map(|v| v.as_slice())
    }

    /// Sorted unique vertex indices used by a group (empty if absent).
    pub fn group_vertices(&self, name: &str) -> Vec<u32> {
        let mut vs: Vec<u32> = self
            .groups
            .get(name)
            .map(|fs| fs.iter().flatten().copied().collect())
            .unwrap_or_default();
        vs.sort_unstable();
        vs.dedup();
        vs
    }
}

/// Triangulate polygons as a fan; quads are split along their shorter diagonal (measured on
/// `v`), which gives better triangles than a fixed split and is still a fixed topology.
pub fn triangulate(polys: &[Vec<u32>], v: &[Vec3]) -> Vec<[u32; 3]> {
    let mut out = Vec::with_capacity(polys.len() * 2);
    for p in polys {
        match p.len() {
            3 => out.push([p[0], p[1], p[2]]),
            4 => {
                let d02 = v[p[0] as usize].distance_squared(v[p[2] as usize]);
                let d13 = v[p[1] as usize].distance_squared(v[p[3] as usize]);
                if d02 <= d13 {
                    out.push([p[0], p[1], p[2]]);
                    out.push([p[0], p[2], p[3]]);
                } else {
                    out.push([p[0], p[1], p[3]]);
                    out.push([p[1], p[2], p[3]]);
                }
            }
            _ => {
                for k in 1..p.len() - 1 {
                    out.push([p[0], p[k], p[k + 1]]);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_groups_and_triangulates() {
        let text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 5 5 5\ng body\nf 1/1 2/2 3/3 4/4\ng other\nf 1 2 5\n";
        let obj = GroupedObj::parse(text).unwrap();
        assert_eq!(obj.v.len(), 5);
        assert_eq!(obj.group("body").unwrap(), &[vec![0, 1, 2, 3]]);
        assert_eq!(obj.group_vertices("other"), vec![0, 1, 4]);
        let t = triangulate(obj.group("body").unwrap(), &obj.v);
        assert_eq!(t.len(), 2);
        // Both triangles keep the quad's orientation (+z normal).
        for [a, b, c] in t {
            let n = (obj.v[b as usize] - obj.v[a as usize])
                .cross(obj.v[c as usize] - obj.v[a as usize]);
            assert!(n.z > 0.0);
        }
    }

    #[test]
    fn quad_split_uses_shorter_diagonal() {
        // A kite: diagonal 1-3 is much shorter than 0-2.
        let v = vec![
            Vec3::new(-2.0, 0.0, 0.0),
            Vec3::new(0.0, -0.5, 0.0),
            Vec3::new(2.0, 0.0, 0.0),
            Vec3::new(0.0, 0.5, 0.0),
        ];
        let t = triangulate(&[vec![0, 1, 2, 3]], &v);
        assert_eq!(t, vec![[0, 1, 3], [1, 2, 3]]);
    }

    #[test]
    fn bad_index_names_line() {
        let err = GroupedObj::parse("v 0 0 0\nf 1 2 3\n").unwrap_err();
        assert_eq!(err.0, 2);
        assert!(err.1.contains("out of range"));
    }
}
