//! Geodesic distances on the template, precomputed once over a farthest-point subset and cached.
//!
//! The template (default shape, rest pose) is sampled with geodesic farthest point sampling
//! (`k` vertices, starting at vertex 0); the table stores the edge-graph geodesic distance
//! between every pair of samples (`D[a][b]`, symmetric) and, for every template vertex, its
//! geodesically nearest sample `s(v)` and the distance to it. The distance between two template
//! vertices is approximated by `d(u, v) ~ D[s(u)][s(v)]` (0 when `u == v`), whose error is at
//! most `d(u, s(u)) + d(v, s(v))` by the triangle inequality (plus quantisation).
//!
//! Binary file (little-endian): magic `SSGEO001`, `u32` version, `u32` n (vertices), `u32` k,
//! `f32` scale (metres per quantum), `u64` template hash, `k x u32` subset, `n x u16` nearest
//! sample, `n x u16` distance to it, then the strict upper triangle of `D` row by row
//! (`k (k - 1) / 2 x u16`); a distance `d` is stored as `round(d / scale)`, with
//! `scale = max D / 65535`.

use std::path::{Path, PathBuf};

use glam::Vec3;
use stablescore_mesh::geodesic::EdgeGraph;

use crate::assets::{AssetError, Result};

const MAGIC: &[u8; 8] = b"SSGEO001";
const VERSION: u32 = 1;
/// Default number of samples.
pub const DEFAULT_SAMPLES: usize = 3000;

/// Quantised all-pairs geodesics over a vertex subset of the template.
#[derive(Clone, Debug, PartialEq)]
pub struct GeodesicTable {
    /// Template vertex of each sample.
    pub subset: Vec<u32>,
    /// Nearest sample (index into `subset`) of every template vertex.
    pub nearest: Vec<u16>,
    /// Quantised distance of every vertex to its nearest sample.
    pub nearest_q: Vec<u16>,
    /// Metres per quantum.
    pub scale: f32,
    /// Hash of the template geometry the table was built on.
    pub template_hash: u64,
    /// Strict upper triangle of the sample distance matrix, quantised.
    tri: Vec<u16>,
}

/// FNV-1a hash of vertex positions (as f32 bits) and faces: identifies the template.
pub fn template_hash(v: &[Vec3], f: &[[u32; 3]]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    let mut eat = |x: u32| {
        for b in x.to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x100000001b3);
        }
    };
    for p in v {
        eat(p.x.to_bits());
        eat(p.y.to_bits());
        eat(p.z.to_bits());
    }
    for t in f {
        for &i in t {
            eat(i);
        }
    }
    h
}

#[inline]
fn tri_index(k: usize, a: usize, b: usize) -> usize {
    // Row a (a < b) starts after sum_{r < a} (k - 1 - r) entries.
    a * (2 * k - a - 1) / 2 + (b - a - 1)
}

impl GeodesicTable {
    /// Build the table on `(v, f)` with `k` farthest-point samples.
    pub fn build(v: &[Vec3], f: &[[u32; 3]], k: usize) -> Result<Self> {
        let n = v.len();
        let k = k.min(n).min(u16::MAX as usize);
        let vd: Vec<glam::DVec3> = v.iter().map(|p| p.as_dvec3()).collect();
        let g = EdgeGraph::new(&vd, f)
            .map_err(|e| AssetError::parse(Path::new("<template>"), e.to_string()))?;
        let subset = g.farthest_point_sampling(k, 0);
        let d = g.distance_matrix(&subset);
        let (nd, near) = g.dijkstra_multi(&subset);
        let max_d = d
            .iter()
            .copied()
            .filter(|x| x.is_finite())
            .fold(0.0f32, f32::max);
        let scale = if max_d > 0.0 { max_d / 65535.0 } else { 1.0 };
        let q = |x: f32| -> u16 {
            if x.is_finite() {
                (x / scale).round().clamp(0.0, 65535.0) as u16
            } else {
                u16::MAX
            }
        };
        let mut tri = Vec::with_capacity(k * k.saturating_sub(1) / 2);
        for a in 0..k {
            for b in a + 1..k {
                tri.push(q(d[a * k + b]));
            }
        }
        Ok(Self {
            subset: subset.iter().map(|&s| s as u32).collect(),
            nearest: near
                .iter()
                .map(|&s| s.min(u16::MAX as u32) as u16)
                .collect(),
            nearest_q: nd.iter().map(|&x| q(x as f32)).collect(),
            scale,
            template_hash: template_hash(v, f),
            tri,
        })
    }

    pub fn n_samples(&self) -> usize {
        self.subset.len()
    }

    pub fn n_vertices(&self) -> usize {
        self.nearest.len()
    }

    /// Geodesic distance between samples `a` and `b` (indices into `subset`).
    #[inline]
    pub fn sample_distance(&self, a: usize, b: usize) -> f32 {
        if a == b {
            return 0.0;
        }
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        self.tri[tri_index(self.subset.len(), a, b)] as f32 * self.scale
    }

    /// Approximate geodesic distance between template vertices: `D[s(u)][s(v)]`.
    #[inline]
    pub fn distance(&self, u: usize, v: usize) -> f32 {
        if u == v {
            return 0.0;
        }
        self.sample_distance(self.nearest[u] as usize, self.nearest[v] as usize)
    }

    /// Distance from a vertex to its nearest sample (the per-vertex error bound).
    pub fn nearest_distance(&self, u: usize) -> f32 {
        self.nearest_q[u] as f32 * self.scale
    }

    /// Serialise to the binary format described in the module docs.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(
            40 + 4 * self.subset.len() + 4 * self.nearest.len() + 2 * self.tri.len(),
        );
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&(self.nearest.len() as u32).to_le_bytes());
        b.extend_from_slice(&(self.subset.len() as u32).to_le_bytes());
        b.extend_from_slice(&self.scale.to_le_bytes());
        b.extend_from_slice(&self.template_hash.to_le_bytes());
        for &s in &self.subset {
            b.extend_from_slice(&s.to_le_bytes());
        }
        for &s in &self.nearest {
            b.extend_from_slice(&s.to_le_bytes());
        }
        for &s in &self.nearest_q {
            b.extend_from_slice(&s.to_le_bytes());
        }
        for &s in &self.tri {
            b.extend_from_slice(&s.to_le_bytes());
        }
        b
    }

    /// Parse the binary format; `path` is only used in error messages.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let bad = |m: &str| AssetError::parse(path, format!("geodesic table: {m}"));
        if bytes.len() < 32 || &bytes[..8] != MAGIC {
            return Err(bad("bad magic (not a geodesic table)"));
        }
        let u32_at =
            |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
        let version = u32_at(8);
        if version != VERSION {
            return Err(bad(&format!("version {version}, expected {VERSION}")));
        }
        let n = u32_at(12) as usize;
        let k = u32_at(16) as usize;
        let scale = f32::from_le_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
        let mut h = [0u8; 8];
        h.copy_from_slice(&bytes[24..32]);
        let template_hash = u64::from_le_bytes(h);
        let n_tri = k * k.saturating_sub(1) / 2;
        let expected = 32 + 4 * k + 2 * n + 2 * n + 2 * n_tri;
        if bytes.len() != expected {
            return Err(bad(&format!(
                "size {} bytes, expected {expected} (truncated?)",
                bytes.len()
            )));
        }
        if !(scale.is_finite() && scale > 0.0) {
            return Err(bad("bad scale"));
        }
        let mut o = 32;
        let subset: Vec<u32> = (0..k).map(|i| u32_at(o + 4 * i)).collect();
        o += 4 * k;
        let u16s = |o: usize, m: usize| -> Vec<u16> {
            (0..m)
                .map(|i| u16::from_le_bytes([bytes[o + 2 * i], bytes[o + 2 * i + 1]]))
                .collect()
        };
        let nearest = u16s(o, n);
        o += 2 * n;
        let nearest_q = u16s(o, n);
        o += 2 * n;
        let tri = u16s(o, n_tri);
        if subset.iter().any(|&s| s as usize >= n)
            || nearest.iter().any(|&s| s as usize >= k.max(1))
        {
            return Err(bad("index out of range"));
        }
        Ok(Self {
            subset,
            nearest,
            nearest_q,
            scale,
            template_hash,
            tri,
        })
    }

    /// Default cache file for a table with `k` samples.
    pub fn cache_path(k: usize) -> PathBuf {
        crate::assets::cache_dir().join(format!("geodesic_template_k{k}_v{VERSION}.bin"))
    }

    /// Load the cached table for this template, or build and cache it (atomic write).
    pub fn load_or_build(v: &[Vec3], f: &[[u32; 3]], k: usize) -> Result<Self> {
        Self::load_or_build_at(&Self::cache_path(k), v, f, k)
    }

    /// [`GeodesicTable::load_or_build`] with an explicit file.
    pub fn load_or_build_at(path: &Path, v: &[Vec3], f: &[[u32; 3]], k: usize) -> Result<Self> {
        let hash = template_hash(v, f);
        if let Ok(bytes) = std::fs::read(path)
            && let Ok(t) = Self::from_bytes(&bytes, path)
            && t.template_hash == hash
            && t.n_vertices() == v.len()
            && t.n_samples() == k.min(v.len())
        {
            return Ok(t);
        }
        let t = Self::build(v, f, k)?;
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| AssetError::io(dir, e))?;
        }
        stablescore_mesh::io::atomic_write(path, &t.to_bytes())
            .map_err(|e| AssetError::io(path, e))?;
        Ok(t)
    }
}

impl crate::model::TemplateModel {
    /// The geodesic table of this template (default shape, rest pose), cached in the cache
    /// directory.
    pub fn geodesic_table(&self, k: usize) -> Result<GeodesicTable> {
        let rest = self.body_of(&self.shaped_base(&crate::shape::ShapeParams::default()));
        GeodesicTable::load_or_build(&rest, &self.faces, k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::sphere;

    #[test]
    fn triangle_index_is_dense() {
        let k = 7;
        let mut seen = vec![false; k * (k - 1) / 2];
        for a in 0..k {
            for b in a + 1..k {
                let i = tri_index(k, a, b);
                assert!(!seen[i]);
                seen[i] = true;
            }
        }
        assert!(seen.iter().all(|&s| s));
    }

    #[test]
    fn matches_dijkstra_within_bounds() {
        let (v, f) = sphere();
        let t = GeodesicTable::build(&v, &f, 100).unwrap();
        let vd: Vec<glam::DVec3> = v.iter().map(|p| p.as_dvec3()).collect();
        let g = EdgeGraph::new(&vd, &f).unwrap();
        for &src in &[0usize, 17, 300, 641] {
            let d = g.dijkstra(src);
            for (dst, &exact) in d.iter().enumerate() {
                let approx = t.distance(src, dst);
                let bound =
                    t.nearest_distance(src) + t.nearest_distance(dst) + 2.0 * t.scale + 1e-5;
                assert!(
                    (approx - exact as f32).abs() <= bound,
                    "{src}->{dst}: {approx} vs {exact}"
                );
            }
        }
        // Samples themselves are exact up to quantisation.
        for a in 0..10 {
            let d = g.dijkstra(t.subset[a] as usize);
            for b in 0..t.n_samples() {
                let exact = d[t.subset[b] as usize] as f32;
                assert!((t.sample_distance(a, b) - exact).abs() <= t.scale + 1e-5);
            }
        }
        // On the unit sphere, antipodal vertices are about pi apart along edges.
        assert!(t.sample_distance(0, 1) > 3.0 && t.sample_distance(0, 1) < 3.6);
    }

    #[test]
    fn roundtrip_and_cache() {
        let (v, f) = sphere();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.bin");
        let a = GeodesicTable::load_or_build_at(&p, &v, &f, 50).unwrap();
        assert!(p.exists());
        let b = GeodesicTable::load_or_build_at(&p, &v, &f, 50).unwrap();
        assert_eq!(a, b);
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(GeodesicTable::from_bytes(&bytes, &p).unwrap(), a);
        // Truncated and foreign files are rejected with the path in the message.
        let e = GeodesicTable::from_bytes(&bytes[..bytes.len() - 3], &p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("g.bin") && e.contains("truncated"), "{e}");
        assert!(GeodesicTable::from_bytes(b"hello world, not a table at all!", &p).is_err());
        // A different template rebuilds instead of reusing the cache.
        let w: Vec<Vec3> = v.iter().map(|p| *p * 2.0).collect();
        let c = GeodesicTable::load_or_build_at(&p, &w, &f, 50).unwrap();
        assert_ne!(c.template_hash, a.template_hash);
        assert!((c.sample_distance(0, 1) - 2.0 * a.sample_distance(0, 1)).abs() < 1e-3);
    }
}
