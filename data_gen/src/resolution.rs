//! Pairs at other resolutions (`gen-pairs --subdivide K --faces N`): the posed source and
//! target are refined by midpoint subdivision and/or coarsened by QEM decimation, each mesh
//! on its own, and the ground truth is carried along.
//!
//! Every source vertex keeps its *true point*: the point of the posed target surface it
//! corresponds to (for a template vertex `i`, the target instance's vertex `i`). Then:
//!
//! - **subdivision** ([`stablescore_mesh::subdivide::subdivide_midpoint`], `K` rounds on both
//!   meshes): the new source vertex on edge `(a, b)` has the true point
//!   `(t_a + t_b) / 2`. Its `gt` is the nearest target vertex among the target vertices near
//!   `gt[a]` and `gt[b]` (those two, their target edge vertex when `(gt[a], gt[b])` is a target
//!   edge, and the edge vertices around them); old source vertices choose between their old
//!   `gt` and its new edge vertices. When source and target share the template topology (no
//!   `--remesh`), the true points are target vertices and `gt` stays exact: the identity.
//! - **decimation** ([`stablescore_mesh::decimate::decimate`] to at most `N` faces, meshes
//!   that already have at most `N` faces are left as they are): the decimated source keeps a
//!   subset of its vertices (with their true points); each maps to the nearest (Euclidean)
//!   decimated-target vertex to its true point among the candidates around its previous `gt`
//!   vertex (the kept target vertices closest along edges to it and its 1-ring, and their
//!   neighbours in the decimated target). Restricting to the neighbourhood, like
//!   [`crate::remesh`], keeps matches from jumping across touching limbs; away from contacts it
//!   is the Euclidean nearest decimated-target vertex to the true point.
//!
//! Subdivision comes first, so `--subdivide 1 --faces N` gives resolutions between the
//! template's and four times it. Subdivision keeps (and subdivides) UVs; decimation drops them.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use glam::{DVec3, Vec2};
use stablescore_mesh::Mesh;
use stablescore_mesh::decimate::{DecimateOptions, decimate};
use stablescore_mesh::ops::vertex_adjacency;
use stablescore_mesh::subdivide::{append_midpoints, subdivide_topology};

/// A pair with ground truth and the true target point of every source vertex.
#[derive(Clone, Debug)]
pub struct TruthPair {
    pub source: Mesh,
    pub target: Mesh,
    /// Target vertex per source vertex.
    pub gt: Vec<u32>,
    /// True corresponding point on the target surface per source vertex.
    pub truth: Vec<DVec3>,
}

/// Index of the candidate nearest to `p` (the first one on ties).
fn nearest(p: DVec3, v: &[DVec3], cands: impl IntoIterator<Item = u32>) -> u32 {
    let mut best = (f64::INFINITY, u32::MAX);
    for c in cands {
        let d = p.distance_squared(v[c as usize]);
        if d < best.0 {
            best = (d, c);
        }
    }
    assert!(best.1 != u32::MAX, "no candidate");
    best.1
}

/// Midpoint subdivision of a mesh with its UVs (positions and UVs on their own faces).
fn subdivide_mesh(m: &mut Mesh) -> Vec<[u32; 2]> {
    let (e, f) = subdivide_topology(m.v.len(), &m.f);
    append_midpoints(&mut m.v, &e);
    m.f = f;
    if let (Some(uv), Some(f_uv)) = (m.uv.as_mut(), m.f_uv.as_mut()) {
        let (e_uv, f2) = subdivide_topology(uv.len(), f_uv);
        uv.reserve(e_uv.len());
        for [a, b] in e_uv {
            let m: Vec2 = (uv[a as usize] + uv[b as usize]) * 0.5;
            uv.push(m);
        }
        *f_uv = f2;
    } else {
        m.uv = None;
        m.f_uv = None;
    }
    // Per-vertex extras are not carried.
    m.color = None;
    m.skin = None;
    e
}

impl TruthPair {
    /// Mean distance between each source vertex's true point and its `gt` vertex.
    pub fn mean_offset(&self) -> f64 {
        self.truth
            .iter()
            .zip(&self.gt)
            .map(|(p, &g)| p.distance(self.target.v[g as usize]))
            .sum::<f64>()
            / self.gt.len().max(1) as f64
    }

    /// One round of midpoint subdivision of both meshes (see the module documentation).
    pub fn subdivide(&mut self) {
        let ns = self.source.v.len();
        let nt = self.target.v.len();
        let es = subdivide_mesh(&mut self.source);
        append_midpoints(&mut self.truth, &es);
        let et = subdivide_mesh(&mut self.target);
        let mut incident: Vec<Vec<u32>> = vec![Vec::new(); nt];
        for (k, &[a, b]) in et.iter().enumerate() {
            let k = (nt + k) as u32;
            incident[a as usize].push(k);
            incident[b as usize].push(k);
        }
        let tv = &self.target.v;
        let mut gt = Vec::with_capacity(ns + es.len());
        for i in 0..ns {
            let g = self.gt[i];
            let c = std::iter::once(g).chain(incident[g as usize].iter().copied());
            gt.push(nearest(self.truth[i], tv, c));
        }
        for (k, &[a, b]) in es.iter().enumerate() {
            let (ga, gb) = (self.gt[a as usize], self.gt[b as usize]);
            // The target edge vertex of (ga, gb) first: exact when the topologies agree.
            let edge = if ga == gb {
                Some(ga)
            } else {
                et.binary_search(&[ga.min(gb), ga.max(gb)])
                    .ok()
                    .map(|j| (nt + j) as u32)
            };
            let c = edge
                .into_iter()
                .chain([ga, gb])
                .chain(incident[ga as usize].iter().copied())
                .chain(incident[gb as usize].iter().copied());
            gt.push(nearest(self.truth[ns + k], tv, c));
        }
        self.gt = gt;
    }

    /// Decimate both meshes to at most `faces` faces each (see the module documentation).
    pub fn decimate(&mut self, faces: usize) -> anyhow::Result<()> {
        let opts = DecimateOptions {
            target_faces: faces,
            ..DecimateOptions::default()
        };
        if self.source.f.len() > faces {
            let d = decimate(&self.source.v, &self.source.f, &opts)
                .map_err(|e| anyhow::anyhow!("decimating the source: {e}"))?;
            self.source = Mesh::new(d.vertices(&self.source.v), d.faces.clone());
            self.truth = d.kept.iter().map(|&i| self.truth[i as usize]).collect();
            self.gt = d.kept.iter().map(|&i| self.gt[i as usize]).collect();
        }
        if self.target.f.len() > faces {
            let old = &self.target;
            let d = decimate(&old.v, &old.f, &opts)
                .map_err(|e| anyhow::anyhow!("decimating the target: {e}"))?;
            let owner = closest_kept(&old.v, &old.f, &d.kept);
            let adj_old = vertex_adjacency(old.v.len(), &old.f);
            let adj_new = vertex_adjacency(d.kept.len(), &d.faces);
            let new_v = d.vertices(&old.v);
            let gt = self
                .gt
                .iter()
                .zip(&self.truth)
                .map(|(&g, &p)| {
                    let mut near: Vec<u32> = std::iter::once(g)
                        .chain(adj_old[g as usize].iter().copied())
                        .map(|j| owner[j as usize])
                        .collect();
                    near.sort_unstable();
                    near.dedup();
                    let around = near
                        .iter()
                        .flat_map(|&s| adj_new[s as usize].iter().copied())
                        .collect::<Vec<_>>();
                    nearest(p, &new_v, near.iter().copied().chain(around))
                })
                .collect();
            self.gt = gt;
            self.target = Mesh::new(new_v, d.faces);
        }
        Ok(())
    }
}

/// For every vertex of `(v, f)`: the index into `kept` of the kept vertex closest to it along
/// mesh edges (multi-source Dijkstra; vertices unreachable from any kept vertex get the
/// Euclidean nearest one).
fn closest_kept(v: &[DVec3], f: &[[u32; 3]], kept: &[u32]) -> Vec<u32> {
    let adj = vertex_adjacency(v.len(), f);
    let mut dist = vec![f64::INFINITY; v.len()];
    let mut owner = vec![u32::MAX; v.len()];
    // Non-negative f64 order like their bit patterns.
    let mut heap = BinaryHeap::new();
    for (k, &i) in kept.iter().enumerate() {
        dist[i as usize] = 0.0;
        owner[i as usize] = k as u32;
        heap.push(Reverse((0f64.to_bits(), i)));
    }
    while let Some(Reverse((d, i))) = heap.pop() {
        let d = f64::from_bits(d);
        if d > dist[i as usize] {
            continue;
        }
        for &j in &adj[i as usize] {
            let nd = d + v[i as usize].distance(v[j as usize]);
            if nd < dist[j as usize] {
                dist[j as usize] = nd;
                owner[j as usize] = owner[i as usize];
                heap.push(Reverse((nd.to_bits(), j)));
            }
        }
    }
    for (i, o) in owner.iter_mut().enumerate() {
        if *o == u32::MAX {
            *o = nearest(v[i], v, kept.iter().copied());
            *o = kept.iter().position(|&k| k == *o).unwrap_or(0) as u32;
        }
    }
    owner
}

/// Subdivide `k` rounds, then decimate to at most `faces` faces (each optional).
pub fn resample(
    mut p: TruthPair,
    subdivide: u32,
    faces: Option<usize>,
) -> anyhow::Result<TruthPair> {
    for _ in 0..subdivide {
        p.subdivide();
    }
    if let Some(n) = faces {
        p.decimate(n)?;
    }
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablescore_mesh::ops::primitives::icosphere;

    fn sphere_pair() -> TruthPair {
        let (v, f) = icosphere(3);
        let t: Vec<DVec3> = v
            .iter()
            .map(|p| DVec3::new(p.x * 1.5, p.y, p.z * 0.8))
            .collect();
        TruthPair {
            source: Mesh::new(v.clone(), f.clone()),
            target: Mesh::new(t.clone(), f),
            gt: (0..v.len() as u32).collect(),
            truth: t,
        }
    }

    #[test]
    fn shared_topology_subdivision_is_exact() {
        let mut p = sphere_pair();
        p.subdivide();
        p.subdivide();
        assert_eq!(p.gt, (0..p.source.v.len() as u32).collect::<Vec<_>>());
        assert_eq!(p.mean_offset(), 0.0);
        assert_eq!(p.source.f, p.target.f);
    }

    #[test]
    fn decimation_keeps_close_ground_truth() {
        let mut p = sphere_pair();
        p.decimate(400).unwrap();
        assert!(p.source.f.len() <= 400 && p.source.f.len() >= 380);
        assert!(p.target.f.len() <= 400 && p.target.f.len() >= 380);
        assert_eq!(p.gt.len(), p.source.v.len());
        // The true points are exact target vertices before decimation; after it each maps
        // to the globally nearest kept target vertex (a convex, contact-free surface).
        for (&g, &t) in p.gt.iter().zip(&p.truth) {
            let best = nearest(t, &p.target.v, 0..p.target.v.len() as u32);
            assert_eq!(g, best);
        }
    }
}
