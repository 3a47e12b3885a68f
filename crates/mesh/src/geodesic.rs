//! Graph geodesics on the mesh edge graph: Dijkstra (single, multi-source and seeded),
//! pairwise distance matrices and geodesic farthest point sampling.
//!
//! Distances are shortest paths along mesh edges (edge length `|v_a - v_b|`), an upper
//! bound of the true surface geodesic that converges to it under refinement up to a
//! mesh-dependent metric distortion (on a regular grid the paths are 8-neighbour
//! taxicab-like paths). Unreachable vertices get `f64::INFINITY`.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use glam::DVec3;
use rayon::prelude::*;

use crate::error::Result;
use crate::ops;

/// A point on the surface: face index and barycentric coordinates of its corners.
pub type SurfacePoint = (u32, [f64; 3]);

/// Undirected edge graph in CSR form: the neighbours of vertex `i` are
/// `neighbors[offsets[i]..offsets[i + 1]]` with matching `lengths`.
#[derive(Clone, Debug)]
pub struct EdgeGraph {
    pub offsets: Vec<usize>,
    pub neighbors: Vec<u32>,
    pub lengths: Vec<f64>,
}

/// Min-heap entry (BinaryHeap is a max-heap, so the ordering is reversed).
#[derive(Copy, Clone, PartialEq)]
struct Entry {
    dist: f64,
    vertex: u32,
}
impl Eq for Entry {}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .dist
            .total_cmp(&self.dist)
            .then_with(|| other.vertex.cmp(&self.vertex))
    }
}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl EdgeGraph {
    /// Builds the graph of the unique edges of `f` over `v.len()` vertices, weighted by
    /// Euclidean edge length. Errors if a face index is out of range.
    pub fn new(v: &[DVec3], f: &[[u32; 3]]) -> Result<Self> {
        ops::check_indices(v.len(), f)?;
        let n = v.len();
        let edges = ops::edges(f);
        let mut degree = vec![0usize; n + 1];
        for &[a, b] in &edges {
            degree[a as usize + 1] += 1;
            degree[b as usize + 1] += 1;
        }
        for i in 0..n {
            degree[i + 1] += degree[i];
        }
        let offsets = degree;
        let mut fill = offsets.clone();
        let mut neighbors = vec![0u32; 2 * edges.len()];
        let mut lengths = vec![0.0; 2 * edges.len()];
        for &[a, b] in &edges {
            let len = (v[a as usize] - v[b as usize]).length();
            for (s, t) in [(a, b), (b, a)] {
                let slot = fill[s as usize];
                neighbors[slot] = t;
                lengths[slot] = len;
                fill[s as usize] += 1;
            }
        }
        Ok(Self {
            offsets,
            neighbors,
            lengths,
        })
    }

    /// Number of vertices.
    pub fn n_vertices(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Neighbours of `i` with edge lengths.
    #[inline]
    pub fn neighbors_of(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let r = self.offsets[i]..self.offsets[i + 1];
        self.neighbors[r.clone()]
            .iter()
            .zip(&self.lengths[r])
            .map(|(&j, &l)| (j as usize, l))
    }

    /// Single-source shortest path lengths `d(source, ·)` (Dijkstra).
    /// Panics if `source >= n_vertices()`.
    pub fn dijkstra(&self, source: usize) -> Vec<f64> {
        self.dijkstra_seeded(&[(source, 0.0)])
    }

    /// Dijkstra from several seeds with initial offsets:
    /// `d(i) = min_s (offset_s + d_graph(seed_s, i))`.
    pub fn dijkstra_seeded(&self, seeds: &[(usize, f64)]) -> Vec<f64> {
        let mut dist = vec![f64::INFINITY; self.n_vertices()];
        let mut heap = seed_heap(&mut dist, seeds);
        self.run(&mut dist, &mut heap, |_, _| {}, None);
        dist
    }

    /// Multi-source Dijkstra: `dist[i] = min_s d(sources[s], i)` and
    /// `nearest[i]` = the slot `s` (index into `sources`) attaining it
    /// (`u32::MAX` where unreachable).
    pub fn dijkstra_multi(&self, sources: &[usize]) -> (Vec<f64>, Vec<u32>) {
        let n = self.n_vertices();
        let mut dist = vec![f64::INFINITY; n];
        let mut nearest = vec![u32::MAX; n];
        let mut heap = BinaryHeap::new();
        for (slot, &s) in sources.iter().enumerate() {
            if dist[s] > 0.0 {
                dist[s] = 0.0;
                nearest[s] = slot as u32;
                heap.push(Entry {
                    dist: 0.0,
                    vertex: s as u32,
                });
            }
        }
        // Relaxation callback propagates the label of the vertex it came from.
        self.run(
            &mut dist,
            &mut heap,
            |from, to| nearest[to] = nearest[from],
            None,
        );
        (dist, nearest)
    }

    /// Core Dijkstra loop over a prepared `dist`/`heap`. `on_relax(from, to)` is called
    /// whenever `dist[to]` decreases via `from`. With `targets`, stops once all of them
    /// are settled (their distances are then final; others may be upper bounds).
    fn run(
        &self,
        dist: &mut [f64],
        heap: &mut BinaryHeap<Entry>,
        mut on_relax: impl FnMut(usize, usize),
        targets: Option<(&[usize], &mut [bool])>,
    ) {
        let (targets, mut is_target) = match targets {
            Some((t, flags)) => (t, Some(flags)),
            None => (&[][..], None),
        };
        let mut remaining = targets.len();
        if let Some(flags) = is_target.as_deref_mut() {
            for &t in targets {
                flags[t] = true;
            }
            remaining = flags.iter().filter(|&&b| b).count();
        }
        while let Some(Entry { dist: d, vertex }) = heap.pop() {
            let u = vertex as usize;
            if d > dist[u] {
                continue;
            }
            if let Some(flags) = is_target.as_deref_mut()
                && flags[u]
            {
                flags[u] = false;
                remaining -= 1;
                if remaining == 0 {
                    break;
                }
            }
            for (w, len) in self.neighbors_of(u) {
                let nd = d + len;
                if nd < dist[w] {
                    dist[w] = nd;
                    on_relax(u, w);
                    heap.push(Entry {
                        dist: nd,
                        vertex: w as u32,
                    });
                }
            }
        }
        if let Some(flags) = is_target {
            for &t in targets {
                flags[t] = false;
            }
        }
    }

    /// Dijkstra from `source` that stops once every vertex in `targets` is settled;
    /// returns `d(source, targets[k])` in target order.
    pub fn distances_to(&self, source: usize, targets: &[usize]) -> Vec<f64> {
        let mut dist = vec![f64::INFINITY; self.n_vertices()];
        let mut flags = vec![false; self.n_vertices()];
        self.distances_to_with(&[(source, 0.0)], targets, &mut dist, &mut flags)
    }

    fn distances_to_with(
        &self,
        seeds: &[(usize, f64)],
        targets: &[usize],
        dist: &mut [f64],
        flags: &mut [bool],
    ) -> Vec<f64> {
        dist.fill(f64::INFINITY);
        let mut heap = seed_heap(dist, seeds);
        if !targets.is_empty() {
            self.run(dist, &mut heap, |_, _| {}, Some((targets, flags)));
        }
        targets.iter().map(|&t| dist[t]).collect()
    }

    /// Pairwise geodesic distances between the vertices of `subset` (k x k, row-major,
    /// f32): `D[a][b] = (d(s_a, s_b) + d(s_b, s_a)) / 2` (the two runs agree up to
    /// rounding; averaging makes `D` exactly symmetric), zero diagonal. Rows run in
    /// parallel, each an early-terminating Dijkstra. Panics on an out-of-range vertex.
    pub fn distance_matrix(&self, subset: &[usize]) -> Vec<f32> {
        let k = subset.len();
        let n = self.n_vertices();
        let rows: Vec<Vec<f64>> = subset
            .par_iter()
            .map_init(
                || (vec![f64::INFINITY; n], vec![false; n]),
                |(dist, flags), &s| self.distances_to_with(&[(s, 0.0)], subset, dist, flags),
            )
            .collect();
        let mut out = vec![0f32; k * k];
        for a in 0..k {
            for b in a + 1..k {
                let d = (0.5 * (rows[a][b] + rows[b][a])) as f32;
                out[a * k + b] = d;
                out[b * k + a] = d;
            }
        }
        out
    }

    /// Geodesic farthest point sampling: starts at `start`, then repeatedly adds the
    /// unselected vertex maximizing `min_{s ∈ S} d(s, ·)`. The distance field is kept up
    /// to date incrementally: each new sample runs a Dijkstra that only expands vertices
    /// whose distance it lowers. Returns `min(k, n)` distinct vertices; vertices in other
    /// connected components (infinite distance) are picked as soon as they are the
    /// farthest, so every component gets covered. Ties go to the lowest index.
    /// Panics if `k > 0` and `start >= n_vertices()`.
    pub fn farthest_point_sampling(&self, k: usize, start: usize) -> Vec<usize> {
        let n = self.n_vertices();
        let k = k.min(n);
        if k == 0 {
            return Vec::new();
        }
        let mut dist = vec![f64::INFINITY; n];
        let mut selected = vec![false; n];
        let mut out = Vec::with_capacity(k);
        let mut next = start;
        let mut heap = BinaryHeap::new();
        loop {
            out.push(next);
            selected[next] = true;
            dist[next] = 0.0;
            if out.len() == k {
                break;
            }
            self.grow(&mut dist, &mut heap, next);
            next = farthest(&dist, |i, _| !selected[i]).1;
        }
        out
    }

    /// One more sample of a farthest-point loop: `dist` (kept up to date incrementally,
    /// `min` over the samples so far) is lowered from `sample` by a Dijkstra that expands
    /// only the vertices it improves.
    fn grow(&self, dist: &mut [f64], heap: &mut BinaryHeap<Entry>, sample: usize) {
        dist[sample] = 0.0;
        heap.push(Entry {
            dist: 0.0,
            vertex: sample as u32,
        });
        self.run(dist, heap, |_, _| {}, None);
    }

    /// Geodesic ball: every vertex `i` with `d(center, i) < radius`, with its distance,
    /// in the order Dijkstra settles them (nearest first). Only the ball is expanded, so
    /// the cost follows its size, not the mesh's. Panics if `center >= n_vertices()`.
    pub fn ball(&self, center: usize, radius: f64) -> Vec<(usize, f64)> {
        let mut dist: std::collections::HashMap<usize, f64> = std::collections::HashMap::new();
        let mut heap = BinaryHeap::new();
        let mut out = Vec::new();
        dist.insert(center, 0.0);
        heap.push(Entry {
            dist: 0.0,
            vertex: center as u32,
        });
        while let Some(Entry { dist: d, vertex }) = heap.pop() {
            let u = vertex as usize;
            if d > dist.get(&u).copied().unwrap_or(f64::INFINITY) {
                continue;
            }
            out.push((u, d));
            for (w, len) in self.neighbors_of(u) {
                let nd = d + len;
                if nd < radius && nd < dist.get(&w).copied().unwrap_or(f64::INFINITY) {
                    dist.insert(w, nd);
                    heap.push(Entry {
                        dist: nd,
                        vertex: w as u32,
                    });
                }
            }
        }
        out
    }

    /// Geodesic farthest point sampling from `start` ([`farthest_point_sampling`](Self::farthest_point_sampling))
    /// until every vertex lies within `spacing` of a sample (or `max_k` samples): a cover
    /// of the surface by balls of radius `spacing`. Each connected component is covered
    /// before the next is entered (at its lowest-index vertex), so the first samples after
    /// `start` are the farthest points of `start`'s own component.
    pub fn farthest_point_cover(&self, start: usize, spacing: f64, max_k: usize) -> Vec<usize> {
        let n = self.n_vertices();
        let mut dist = vec![f64::INFINITY; n];
        let mut out = Vec::new();
        let mut next = start;
        let mut heap = BinaryHeap::new();
        while out.len() < max_k.min(n) {
            out.push(next);
            self.grow(&mut dist, &mut heap, next);
            let best = farthest(&dist, |_, d| d.is_finite());
            if best.0 < spacing || best.0 <= 0.0 {
                match dist.iter().position(|d| d.is_infinite()) {
                    Some(i) => next = i,
                    None => break,
                }
            } else {
                next = best.1;
            }
        }
        out
    }

    /// Approximate geodesic distance between two surface points `a`, `b` (face,
    /// barycentrics): seeds the corners `c` of `a`'s face with `|p_a - v_c|`, runs a
    /// Dijkstra until the corners of `b`'s face are settled, and returns
    /// `min_c' (d(c') + |v_c' - p_b|)`. Points on the same face also take the straight
    /// segment `|p_a - p_b|` (exact within a flat face). An upper bound of the edge-graph
    /// path through the corners; `f64::INFINITY` if unreachable. `v`, `f` must be the
    /// mesh the graph was built from (panics on an out-of-range face).
    pub fn surface_point_distance(
        &self,
        v: &[DVec3],
        f: &[[u32; 3]],
        a: SurfacePoint,
        b: SurfacePoint,
    ) -> f64 {
        let eval = |(fi, w): SurfacePoint| -> (DVec3, [usize; 3]) {
            let t = f[fi as usize];
            let c = [t[0] as usize, t[1] as usize, t[2] as usize];
            (v[c[0]] * w[0] + v[c[1]] * w[1] + v[c[2]] * w[2], c)
        };
        let (pa, ca) = eval(a);
        let (pb, cb) = eval(b);
        let seeds: Vec<(usize, f64)> = ca.iter().map(|&c| (c, (pa - v[c]).length())).collect();
        let n = self.n_vertices();
        let mut dist = vec![f64::INFINITY; n];
        let mut flags = vec![false; n];
        let d = self.distances_to_with(&seeds, &cb, &mut dist, &mut flags);
        let via_graph = cb
            .iter()
            .zip(d)
            .map(|(&c, dc)| dc + (v[c] - pb).length())
            .fold(f64::INFINITY, f64::min);
        if a.0 == b.0 {
            via_graph.min((pa - pb).length())
        } else {
            via_graph
        }
    }
}

/// Metric distortion of a vertex map `map: S -> T` (per source vertex a target vertex),
/// measured from the source vertices `samples`:
///
/// `D = mean_{a ∈ samples, i ∈ S} | d_S(a, i) / scale_s - d_T(map(a), map(i)) / scale_t |`
///
/// with graph geodesics on both edge graphs (`scale_*` puts both meshes in one unit, e.g.
/// `sqrt(area)`). An isometry has `D = 0`; a map that sends a limb to the wrong limb, or
/// tears the surface, pays for it against every sample. Pairs `(a, i)` that are unreachable
/// on either side are skipped; `f64::NAN` when none is reachable. Panics if a sample or a
/// map entry is out of range.
pub fn map_distortion(
    gs: &EdgeGraph,
    gt: &EdgeGraph,
    map: &[u32],
    samples: &[usize],
    scale_s: f64,
    scale_t: f64,
) -> f64 {
    let (sum, n) = samples
        .par_iter()
        .map(|&a| {
            let ds = gs.dijkstra(a);
            let dt = gt.dijkstra(map[a] as usize);
            let mut acc = (0.0, 0usize);
            for (i, &x) in ds.iter().enumerate() {
                let y = dt[map[i] as usize];
                if x.is_finite() && y.is_finite() {
                    acc.0 += (x / scale_s - y / scale_t).abs();
                    acc.1 += 1;
                }
            }
            acc
        })
        .reduce(|| (0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

/// `(d, i)` with the largest `dist[i]` among the vertices `eligible(i, d)` admits (ties to
/// the lowest index); `(-inf, usize::MAX)` when none is.
fn farthest(dist: &[f64], eligible: impl Fn(usize, f64) -> bool) -> (f64, usize) {
    let mut best = (f64::NEG_INFINITY, usize::MAX);
    for (i, &d) in dist.iter().enumerate() {
        if eligible(i, d) && d > best.0 {
            best = (d, i);
        }
    }
    best
}

/// The start of a seeded Dijkstra: lowers `dist[s]` to each seed's offset `d0` where that
/// is lower, and queues the seeds it lowered.
fn seed_heap(dist: &mut [f64], seeds: &[(usize, f64)]) -> BinaryHeap<Entry> {
    let mut heap = BinaryHeap::new();
    for &(s, d0) in seeds {
        if d0 < dist[s] {
            dist[s] = d0;
            heap.push(Entry {
                dist: d0,
                vertex: s as u32,
            });
        }
    }
    heap
}
