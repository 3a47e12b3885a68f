//! A coarse geodesic picture of a mesh, for judging many candidate maps cheaply (the
//! orientation search scores tens of them).
//!
//! The sketch: `k` farthest-point samples (geodesic), their `k x k` graph-geodesic distance
//! matrix `D`, and each vertex's nearest sample (its *cell*). A sparse vertex map
//! `s_i -> t_i` is read as a map of cells: source cell `a` goes to the target cell most of
//! its matches land in, `m(a)`. Its distortion, over the pairs of mapped source cells,
//!
//! `E = mean_{a < b} |D_S(a, b) - D_T(m(a), m(b))|`
//!
//! (both meshes in their unit frame of area 1), is near 0 for a near-isometric map whatever
//! the poses, and large for a map that sends the head to a foot or an arm to a leg, as the
//! 2D model's matches do when the target is seen turned the wrong way. It cannot see a
//! global left-right mirror (an isometry of a symmetric body).

use glam::DVec3;
use stablescore_mesh::geodesic::EdgeGraph;
use stablescore_mesh::ops::vertex_normals;

/// See the module docs.
#[derive(Clone, Debug)]
pub struct GeodesicSketch {
    /// Sample vertices.
    pub samples: Vec<usize>,
    /// `k x k` graph geodesics between the samples, row-major (infinite between
    /// components).
    pub dist: Vec<f32>,
    /// Per vertex, the index (into `samples`) of its nearest sample; `u32::MAX` where none
    /// is reachable.
    pub cell: Vec<u32>,
    /// The mesh's edge graph (the sketch's distances are its shortest paths).
    pub graph: EdgeGraph,
}

impl GeodesicSketch {
    /// The sketch of mesh `(v, f)` with `k` samples (fewer on a smaller mesh); the first
    /// sample is the vertex farthest from vertex 0 (an extremity, not wherever the file
    /// happens to start).
    pub fn new(v: &[DVec3], f: &[[u32; 3]], k: usize) -> anyhow::Result<Self> {
        let g = EdgeGraph::new(v, f)?;
        anyhow::ensure!(g.n_vertices() > 0, "a geodesic sketch needs vertices");
        let d0 = g.dijkstra(0);
        let start = d0
            .iter()
            .enumerate()
            .filter(|(_, d)| d.is_finite())
            .fold((0, 0.0), |b, (i, &d)| if d > b.1 { (i, d) } else { b })
            .0;
        let samples = g.farthest_point_sampling(k, start);
        let dist = g.distance_matrix(&samples);
        let (_, cell) = g.dijkstra_multi(&samples);
        Ok(Self {
            samples,
            dist,
            cell,
            graph: g,
        })
    }

    pub fn k(&self) -> usize {
        self.samples.len()
    }

    fn d(&self, a: usize, b: usize) -> f32 {
        self.dist[a * self.k() + b]
    }
}

/// The cell map of the vertex map given by `pairs` (`(source vertex, target vertex)`):
/// per source cell with a match, `(a, m(a))`, `m(a)` the target cell most of its matches
/// land in (ties to the lower cell). Pairs naming a vertex outside a sketch are skipped.
pub fn cell_map(
    src: &GeodesicSketch,
    tgt: &GeodesicSketch,
    pairs: impl IntoIterator<Item = (u32, u32)>,
) -> Vec<(usize, usize)> {
    let (ks, kt) = (src.k(), tgt.k());
    let mut counts = vec![0u32; ks * kt];
    for (s, t) in pairs {
        let (Some(&a), Some(&b)) = (src.cell.get(s as usize), tgt.cell.get(t as usize)) else {
            continue;
        };
        if (a as usize) < ks && (b as usize) < kt {
            counts[a as usize * kt + b as usize] += 1;
        }
    }
    (0..ks)
        .filter_map(|a| {
            let row = &counts[a * kt..(a + 1) * kt];
            let (b, &n) = row
                .iter()
                .enumerate()
                .max_by_key(|(b, n)| (**n, usize::MAX - b))?;
            (n > 0).then_some((a, b))
        })
        .collect()
}

/// The distortion `E` of the module docs for the vertex map given by `pairs` (see
/// [`cell_map`]), and the number of source cells it maps. `None` with fewer than two
/// mapped cells.
pub fn cell_map_distortion(
    src: &GeodesicSketch,
    tgt: &GeodesicSketch,
    pairs: impl IntoIterator<Item = (u32, u32)>,
) -> Option<(f64, usize)> {
    let image = cell_map(src, tgt, pairs);
    Some((image_distortion(src, tgt, &image)?, image.len()))
}

/// The distortion `E` of a cell map `image` ([`cell_map`]); `None` when no pair of its
/// cells is reachable on both meshes.
pub fn image_distortion(
    src: &GeodesicSketch,
    tgt: &GeodesicSketch,
    image: &[(usize, usize)],
) -> Option<f64> {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for (i, &(a, ma)) in image.iter().enumerate() {
        for &(b, mb) in &image[i + 1..] {
            let (x, y) = (src.d(a, b), tgt.d(ma, mb));
            if x.is_finite() && y.is_finite() {
                sum += (x - y).abs() as f64;
                n += 1;
            }
        }
    }
    (n > 0).then(|| sum / n as f64)
}

/// A mesh's outward unit vertex normals: [`vertex_normals`] turned over when the signed
/// volume `sum_f a . (b x c) / 6` is negative (faces wound inwards).
pub fn outward_normals(v: &[DVec3], f: &[[u32; 3]]) -> Vec<DVec3> {
    let volume: f64 = f
        .iter()
        .filter(|t| t.iter().all(|&i| (i as usize) < v.len()))
        .map(|t| {
            let [a, b, c] = t.map(|i| v[i as usize]);
            a.dot(b.cross(c))
        })
        .sum();
    let sign = if volume < 0.0 { -1.0 } else { 1.0 };
    vertex_normals(v, f).into_iter().map(|n| n * sign).collect()
}

/// Geodesic distances (unit frame) from a sample to the other two corners of its
/// triangle in [`cell_map_orientation`]: triangles of torso size, not of limb width.
const RING: (f32, f32) = (0.15, 0.4);

/// Whether a cell map keeps the surface's orientation: per mapped source sample `a`, the
/// mapped sample `b` nearest it at a geodesic distance in [`RING`] and the one `c` in the
/// ring making the most upright triangle with them, the handedness
/// `n(a) . ((p_b - p_a) x (p_c - p_a)) / (|p_b - p_a| |p_c - p_a|)` on the source against
/// the same of the images on the target (outward normals `n`); the mean sign agreement
/// over the samples where both exceed 0.2 in magnitude. About +1 for a right map, -1 for a
/// mirrored one (a left-right mirror of a body is an isometry, but reverses the
/// orientation); `None` when no sample counts.
pub fn cell_map_orientation(
    (src, src_v, src_n): (&GeodesicSketch, &[DVec3], &[DVec3]),
    (tgt, tgt_v, tgt_n): (&GeodesicSketch, &[DVec3], &[DVec3]),
    image: &[(usize, usize)],
) -> Option<f64> {
    let handed = |p: DVec3, b: DVec3, c: DVec3, n: DVec3| {
        let (u, w) = (b - p, c - p);
        n.dot(u.cross(w)) / (u.length() * w.length()).max(1e-300)
    };
    let sv = |k: usize| src_v[src.samples[k]];
    let tv = |k: usize| tgt_v[tgt.samples[k]];
    let (mut sum, mut n) = (0.0, 0usize);
    for &(a, ma) in image {
        let ring: Vec<(usize, usize)> = image
            .iter()
            .filter(|x| x.0 != a && x.1 != ma)
            .filter(|x| (RING.0..=RING.1).contains(&src.d(a, x.0)))
            .copied()
            .collect();
        let Some(&(b, mb)) = ring
            .iter()
            .min_by(|x, y| src.d(a, x.0).total_cmp(&src.d(a, y.0)))
        else {
            continue;
        };
        let Some(&(c, mc)) = ring.iter().filter(|x| x.1 != mb).max_by(|x, y| {
            let h = |k: usize| handed(sv(a), sv(b), sv(k), src_n[src.samples[a]]).abs();
            h(x.0).total_cmp(&h(y.0))
        }) else {
            continue;
        };
        let hs = handed(sv(a), sv(b), sv(c), src_n[src.samples[a]]);
        let ht = handed(tv(ma), tv(mb), tv(mc), tgt_n[tgt.samples[ma]]);
        if hs.abs() > 0.2 && ht.abs() > 0.2 {
            sum += (hs * ht).signum();
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `w x h` grid strip of unit spacing `s` in the XY plane.
    fn strip(w: usize, h: usize, s: f64) -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let v = (0..h)
            .flat_map(|j| (0..w).map(move |i| DVec3::new(i as f64 * s, j as f64 * s, 0.0)))
            .collect();
        let mut f = Vec::new();
        for j in 0..h - 1 {
            for i in 0..w - 1 {
                let a = (j * w + i) as u32;
                let (b, c, d) = (a + 1, a + w as u32, a + w as u32 + 1);
                f.push([a, b, d]);
                f.push([a, d, c]);
            }
        }
        (v, f)
    }

    #[test]
    fn the_identity_has_no_distortion_and_a_reversal_of_a_strip_has_none_either() {
        let (v, f) = strip(40, 3, 0.1);
        let s = GeodesicSketch::new(&v, &f, 16).unwrap();
        assert_eq!(s.k(), 16);
        let n = v.len() as u32;
        let (e, cells) = cell_map_distortion(&s, &s, (0..n).map(|i| (i, i))).unwrap();
        assert!(e < 1e-6, "{e}");
        assert_eq!(cells, 16);
        // End-to-end reversal (i -> 39 - i in each row) is an isometry of the strip: small
        // (cells are not exactly symmetric), far below a fold.
        let rev = |i: u32| (i / 40) * 40 + 39 - i % 40;
        let (e_rev, _) = cell_map_distortion(&s, &s, (0..n).map(|i| (i, rev(i)))).unwrap();
        // Folding the strip onto its first half (i -> min(i, 39 - i)) is not.
        let fold = |i: u32| (i / 40) * 40 + (i % 40).min(39 - i % 40);
        let (e_fold, _) = cell_map_distortion(&s, &s, (0..n).map(|i| (i, fold(i)))).unwrap();
        assert!(e_rev < 0.15, "{e_rev}");
        assert!(e_fold > 0.5, "{e_fold}");
    }

    #[test]
    fn a_cell_goes_where_most_of_its_matches_land() {
        let (v, f) = strip(20, 2, 0.1);
        let s = GeodesicSketch::new(&v, &f, 2).unwrap();
        // Two cells, each end of the strip; vertex 0 is in cell of the sample nearest it.
        let c0 = s.cell[0] as usize;
        let c1 = 1 - c0;
        let far = s.samples[c1] as u32;
        let near = s.samples[c0] as u32;
        // Cell c0's matches: two land on the far end, one on its own end -> mapped to c1;
        // cell c1 maps to itself: distance d(c0, c1) against d(c1, c1) = 0.
        let pairs = [(0u32, far), (0, far), (0, near), (far, far)];
        let (e, cells) = cell_map_distortion(&s, &s, pairs).unwrap();
        assert_eq!(cells, 2);
        assert!((e - s.d(0, 1) as f64).abs() < 1e-6, "{e}");
        assert!(cell_map_distortion(&s, &s, [(0u32, 0u32)]).is_none());
        assert!(cell_map_distortion(&s, &s, [(10_000u32, 0u32)]).is_none());
    }

    #[test]
    fn a_mirror_map_reverses_the_orientation_and_the_identity_keeps_it() {
        let (v, f) = stablescore_mesh::ops::primitives::icosphere(3);
        let v: Vec<DVec3> = v.iter().map(|p| *p * DVec3::new(0.45, 0.3, 0.15)).collect();
        let s = GeodesicSketch::new(&v, &f, 64).unwrap();
        let n = outward_normals(&v, &f);
        // The outward normal of the +X tip points along +X, also with the faces flipped.
        let tip = (0..v.len())
            .max_by(|&a, &b| v[a].x.total_cmp(&v[b].x))
            .unwrap();
        assert!(n[tip].x > 0.9, "{:?}", n[tip]);
        let flipped: Vec<[u32; 3]> = f.iter().map(|t| [t[0], t[2], t[1]]).collect();
        assert!(outward_normals(&v, &flipped)[tip].x > 0.9);
        let nearest = |p: DVec3| {
            (0..v.len())
                .min_by(|&a, &b| v[a].distance(p).total_cmp(&v[b].distance(p)))
                .unwrap() as u32
        };
        let all = 0..v.len() as u32;
        let id = cell_map(&s, &s, all.clone().map(|i| (i, i)));
        let o = cell_map_orientation((&s, &v, &n), (&s, &v, &n), &id).unwrap();
        assert!(o > 0.95, "{o}");
        let mirror = |p: DVec3| DVec3::new(-p.x, p.y, p.z);
        let m = cell_map(&s, &s, all.map(|i| (i, nearest(mirror(v[i as usize])))));
        let o = cell_map_orientation((&s, &v, &n), (&s, &v, &n), &m).unwrap();
        assert!(o < -0.8, "{o}");
    }
}
