//! MakeHuman morph targets (`*.target.gz`): gzip text, one line `index dx dy dz` per moved
//! base-mesh vertex (0-based index, offsets in decimetres, Y up).

use std::io::Read;
use std::path::Path;

use glam::Vec3;

use crate::assets::{AssetError, Result};

/// A sparse vertex displacement field on the base mesh, in metres.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Target {
    pub index: Vec<u32>,
    pub delta: Vec<Vec3>,
}

impl Target {
    /// Load a `.target.gz` file; indices must be `< n_vertices`. Offsets are scaled by `scale`
    /// (0.1: decimetres to metres).
    pub fn load(path: &Path, n_vertices: usize, scale: f32) -> Result<Self> {
        let f = std::fs::File::open(path).map_err(|e| AssetError::io(path, e))?;
        let mut text = String::new();
        flate2::read::GzDecoder::new(std::io::BufReader::new(f))
            .read_to_string(&mut text)
            .map_err(|e| AssetError::io(path, format!("gzip: {e}")))?;
        Self::parse(&text, n_vertices, scale)
            .map_err(|(line, msg)| AssetError::parse(path, format!("line {line}: {msg}")))
    }

    /// Parse the text form.
    pub fn parse(
        text: &str,
        n_vertices: usize,
        scale: f32,
    ) -> std::result::Result<Self, (usize, String)> {
        let mut t = Target::default();
        for (ln, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut it = line.split_ascii_whitespace();
            let idx: u32 = it
                .next()
                .and_then(|s| s.parse().ok())
                .ok_or((ln + 1, format!("bad vertex index in '{line}'")))?;
            if idx as usize >= n_vertices {
                return Err((ln + 1, format!("vertex index {idx} >= {n_vertices}")));
            }
            let mut d = [0f32; 3];
            for x in d.iter_mut() {
                *x = it
                    .next()
                    .and_then(|s| s.parse().ok())
                    .filter(|x: &f32| x.is_finite())
                    .ok_or((ln + 1, format!("bad offset in '{line}'")))?;
            }
            t.index.push(idx);
            t.delta.push(Vec3::from_array(d) * scale);
        }
        Ok(t)
    }

    /// `v[i] += w * delta_i` for every entry.
    #[inline]
    pub fn apply(&self, w: f32, v: &mut [Vec3]) {
        if w == 0.0 {
            return;
        }
        for (&i, d) in self.index.iter().zip(&self.delta) {
            v[i as usize] += w * *d;
        }
    }

    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Largest offset length (metres).
    pub fn max_offset(&self) -> f32 {
        self.delta.iter().map(|d| d.length()).fold(0.0, f32::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_apply() {
        let t = Target::parse("0 1 2 3\n2 -10 0 .5\n", 3, 0.1).unwrap();
        assert_eq!(t.index, vec![0, 2]);
        let mut v = vec![Vec3::ZERO; 3];
        t.apply(0.5, &mut v);
        assert!((v[0] - Vec3::new(0.05, 0.1, 0.15)).length() < 1e-6);
        assert_eq!(v[1], Vec3::ZERO);
        assert!((v[2] - Vec3::new(-0.5, 0.0, 0.025)).length() < 1e-6);
        assert!((t.max_offset() - (1.0f32 + 0.0025).sqrt()).abs() < 1e-5);
    }

    #[test]
    fn out_of_range_index_is_an_error() {
        let e = Target::parse("0 0 0 0\n7 0 0 0\n", 5, 1.0).unwrap_err();
        assert_eq!(e.0, 2);
        assert!(Target::parse("1 0 x 0\n", 5, 1.0).is_err());
    }
}
