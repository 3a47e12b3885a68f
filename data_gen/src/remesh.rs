//! A random re-triangulation of the template whose vertices are known points of the template
//! surface, so that a remeshed target still has exact ground truth.
//!
//! Every new vertex is a [`SurfacePoint`]: a convex combination `p = sum_k w_k v_{i_k}` of
//! template vertices, so it can be placed on any shaped and posed instance. The remesh:
//!
//! 1. collapses edges `(a, b) -> a` (a keeps its position, so it stays an exact template
//!    vertex) in rounds of independent collapses, each checked for the link condition
//!    `|N(a) ∩ N(b)| = 2`, valences `>= 3`, no face normal turning by more than 60 degrees and
//!    no new triangle of shape quality below `min_quality`;
//! 2. splits a fraction of the remaining edges at `t` in `split_t`, on faces that no other
//!    split touched (new vertex `(1 - t) v_a + t v_b`);
//! 3. shuffles vertex and face order (and rotates each face's corners).
//!
//! Ground truth ([`Remesh::ground_truth`]): template vertex `i` lies at `P_i` on the posed
//! target; it maps to the nearest remeshed vertex among the candidates supported by `i`'s
//! template 1-ring (plus the vertex `i` was merged into), which keeps the match on the same
//! local patch of surface (no jumps across touching limbs).

use std::collections::HashMap;

use glam::Vec3;
use rand::seq::SliceRandom;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::quality::triangle_quality;

/// A point of the template surface: `sum_k w[k] * v[idx[k]]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SurfacePoint {
    pub idx: [u32; 3],
    pub w: [f32; 3],
}

impl SurfacePoint {
    /// The template vertex `i` itself.
    pub fn vertex(i: u32) -> Self {
        Self {
            idx: [i, i, i],
            w: [1.0, 0.0, 0.0],
        }
    }

    /// Position on an instance with template vertices `v`.
    #[inline]
    pub fn eval(&self, v: &[Vec3]) -> Vec3 {
        v[self.idx[0] as usize] * self.w[0]
            + v[self.idx[1] as usize] * self.w[1]
            + v[self.idx[2] as usize] * self.w[2]
    }
}

/// Remeshing parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RemeshConfig {
    /// Fraction of template vertices to remove by edge collapses (upper bound; the independence
    /// and quality checks may stop earlier).
    pub collapse: f32,
    /// Fraction of the remaining edges to split.
    pub split: f32,
    /// Split position range along an edge.
    pub split_t: (f32, f32),
    /// Smallest shape quality of a triangle a collapse may create.
    pub min_quality: f32,
    /// Shuffle vertex and face order.
    pub shuffle: bool,
}

impl Default for RemeshConfig {
    fn default() -> Self {
        Self {
            collapse: 0.35,
            split: 0.1,
            split_t: (0.3, 0.7),
            min_quality: 0.2,
            shuffle: true,
        }
    }
}

/// A re-triangulated template.
#[derive(Clone, Debug)]
pub struct Remesh {
    /// Remeshed vertices as template surface points.
    pub points: Vec<SurfacePoint>,
    pub faces: Vec<[u32; 3]>,
    /// Per template vertex: the remeshed vertices that may be its nearest (candidates).
    pub candidates: Vec<Vec<u32>>,
}

fn face_normal(v: &[Vec3], t: [u32; 3]) -> Vec3 {
    let [a, b, c] = t.map(|i| v[i as usize]);
    (b - a).cross(c - a)
}

/// Work state: faces with alive flags and per-vertex incident faces.
struct Work {
    faces: Vec<[u32; 3]>,
    alive: Vec<bool>,
    vf: Vec<Vec<u32>>,
}

impl Work {
    fn neighbours(&self, a: u32) -> Vec<u32> {
        let mut n: Vec<u32> = self.vf[a as usize]
            .iter()
            .flat_map(|&f| self.faces[f as usize])
            .filter(|&x| x != a)
            .collect();
        n.sort_unstable();
        n.dedup();
        n
    }
}

/// Re-triangulate the template `(rest, f)`; deterministic for a seeded `rng`.
pub fn remesh<R: Rng + ?Sized>(
    rest: &[Vec3],
    f: &[[u32; 3]],
    cfg: &RemeshConfig,
    rng: &mut R,
) -> Remesh {
    let n = rest.len();
    let mut vf = vec![Vec::new(); n];
    for (k, t) in f.iter().enumerate() {
        for &i in t {
            vf[i as usize].push(k as u32);
        }
    }
    let mut w = Work {
        faces: f.to_vec(),
        alive: vec![true; f.len()],
        vf,
    };
    let mut merged_into: Vec<u32> = (0..n as u32).collect();
    let mut dead = vec![false; n];
    let mut removed = 0usize;
    let target = (cfg.collapse.clamp(0.0, 0.9) * n as f32) as usize;
    let cos60 = 0.5f32;

    for _round in 0..8 {
        if removed >= target {
            break;
        }
        let mut edges: Vec<(u32, u32)> = Vec::new();
        for (k, t) in w.faces.iter().enumerate() {
            if !w.alive[k] {
                continue;
            }
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                if a < b {
                    edges.push((a, b));
                }
            }
        }
        edges.sort_unstable();
        edges.dedup();
        edges.shuffle(rng);
        let mut locked = vec![false; n];
        let before = removed;
        for (a0, b0) in edges {
            if removed >= target {
                break;
            }
            let (a, b) = if rng.random_bool(0.5) {
                (a0, b0)
            } else {
                (b0, a0)
            };
            if locked[a as usize] || locked[b as usize] || dead[a as usize] || dead[b as usize] {
                continue;
            }
            let na = w.neighbours(a);
            let nb = w.neighbours(b);
            if !na.contains(&b) {
                continue;
            }
            let common: Vec<u32> = na
                .iter()
                .copied()
                .filter(|x| nb.binary_search(x).is_ok())
                .collect();
            // New valence of a: |N(a) ∪ N(b) \ {a, b}| = |N(a)| + |N(b)| - 4 >= 3.
            if common.len() != 2 || na.len() + nb.len() < 7 {
                continue;
            }
            // Valence of the two opposite vertices drops by one.
            if common.iter().any(|&c| w.neighbours(c).len() <= 3) {
                continue;
            }
            // Faces around b that survive get b -> a: check normals and quality.
            let mut ok = true;
            for &fi in &w.vf[b as usize] {
                let t = w.faces[fi as usize];
                if t.contains(&a) {
                    continue;
                }
                let nt = t.map(|x| if x == b { a } else { x });
                let n0 = face_normal(rest, t);
                let n1 = face_normal(rest, nt);
                let q = triangle_quality(
                    rest[nt[0] as usize],
                    rest[nt[1] as usize],
                    rest[nt[2] as usize],
                );
                if n0.dot(n1) <= cos60 * n0.length() * n1.length() || q < cfg.min_quality {
                    ok = false;
                    break;
                }
            }
            if !ok {
                continue;
            }
            // Collapse.
            let fb = std::mem::take(&mut w.vf[b as usize]);
            for fi in fb {
                let t = w.faces[fi as usize];
                if t.contains(&a) {
                    w.alive[fi as usize] = false;
                    for &x in &t {
                        if x != b {
                            w.vf[x as usize].retain(|&g| g != fi);
                        }
                    }
                } else {
                    w.faces[fi as usize] = t.map(|x| if x == b { a } else { x });
                    w.vf[a as usize].push(fi);
                }
            }
            dead[b as usize] = true;
            merged_into[b as usize] = a;
            removed += 1;
            for x in na.iter().chain(nb.iter()) {
                locked[*x as usize] = true;
            }
            locked[a as usize] = true;
        }
        if removed == before {
            break;
        }
    }

    // Splits: surviving vertices are exact template vertices; new ones interpolate an edge.
    let mut points: Vec<SurfacePoint> = (0..n as u32).map(SurfacePoint::vertex).collect();
    let mut faces: Vec<[u32; 3]> = w
        .faces
        .iter()
        .zip(&w.alive)
        .filter(|(_, a)| **a)
        .map(|(t, _)| *t)
        .collect();
    let mut edge_faces: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (k, t) in faces.iter().enumerate() {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            edge_faces.entry((a.min(b), a.max(b))).or_default().push(k);
        }
    }
    let mut edges: Vec<(u32, u32)> = edge_faces.keys().copied().collect();
    edges.sort_unstable();
    edges.shuffle(rng);
    let n_split = (cfg.split.clamp(0.0, 1.0) * edges.len() as f32) as usize;
    let mut face_used = vec![false; faces.len()];
    let mut done = 0;
    let mut new_faces: Vec<[u32; 3]> = Vec::new();
    for (a, b) in edges {
        if done >= n_split {
            break;
        }
        let fs = &edge_faces[&(a, b)];
        if fs.len() != 2 || fs.iter().any(|&k| face_used[k]) {
            continue;
        }
        let t = cfg.split_t.0 + (cfg.split_t.1 - cfg.split_t.0) * rng.random::<f32>();
        let m = points.len() as u32;
        points.push(SurfacePoint {
            idx: [a, b, b],
            w: [1.0 - t, t, 0.0],
        });
        for &k in fs {
            face_used[k] = true;
            let tri = faces[k];
            // Rotate so the split edge is (tri[0], tri[1]) in face order.
            let r = (0..3)
                .find(|&e| {
                    let (x, y) = (tri[e], tri[(e + 1) % 3]);
                    (x == a && y == b) || (x == b && y == a)
                })
                .unwrap_or(0);
            let (x, y, z) = (tri[r], tri[(r + 1) % 3], tri[(r + 2) % 3]);
            faces[k] = [x, m, z];
            new_faces.push([m, y, z]);
        }
        done += 1;
    }
    faces.extend(new_faces);

    // Compact: drop collapsed vertices, then shuffle.
    let alive_pts: Vec<u32> = (0..points.len() as u32)
        .filter(|&i| (i as usize) >= n || !dead[i as usize])
        .collect();
    let mut order = alive_pts.clone();
    if cfg.shuffle {
        order.shuffle(rng);
    }
    let mut new_index = vec![u32::MAX; points.len()];
    for (k, &i) in order.iter().enumerate() {
        new_index[i as usize] = k as u32;
    }
    let out_points: Vec<SurfacePoint> = order.iter().map(|&i| points[i as usize]).collect();
    let mut out_faces: Vec<[u32; 3]> = faces
        .iter()
        .map(|t| t.map(|i| new_index[i as usize]))
        .collect();
    if cfg.shuffle {
        out_faces.shuffle(rng);
        for t in out_faces.iter_mut() {
            let r = rng.random_range(0..3usize);
            t.rotate_left(r);
        }
    }

    // Candidates: remeshed vertices supported by each template vertex, gathered over 1-rings.
    let mut supported_by: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (k, p) in out_points.iter().enumerate() {
        for j in 0..3 {
            if p.w[j] > 0.0 {
                supported_by[p.idx[j] as usize].push(k as u32);
            }
        }
    }
    let resolve = |mut i: u32| {
        while merged_into[i as usize] != i {
            i = merged_into[i as usize];
        }
        i
    };
    let mut ring: Vec<Vec<u32>> = vec![Vec::new(); n];
    for t in f {
        for e in 0..3 {
            ring[t[e] as usize].push(t[(e + 1) % 3]);
        }
    }
    let candidates: Vec<Vec<u32>> = (0..n)
        .map(|i| {
            let mut c: Vec<u32> = Vec::new();
            for j in std::iter::once(i as u32).chain(ring[i].iter().copied()) {
                c.extend(&supported_by[j as usize]);
                c.push(new_index[resolve(j) as usize]);
            }
            c.sort_unstable();
            c.dedup();
            c
        })
        .collect();
    Remesh {
        points: out_points,
        faces: out_faces,
        candidates,
    }
}

impl Remesh {
    /// Remeshed vertex positions on an instance with template vertices `v`.
    pub fn positions(&self, v: &[Vec3]) -> Vec<Vec3> {
        self.points.iter().map(|p| p.eval(v)).collect()
    }

    /// For each template vertex `i`: the remeshed vertex nearest to `v[i]` among its
    /// candidates (`v` = the target instance's template vertices, `target` = its remeshed
    /// positions from [`Remesh::positions`]).
    pub fn ground_truth(&self, v: &[Vec3], target: &[Vec3]) -> Vec<u32> {
        self.candidates
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let p = v[i];
                *c.iter()
                    .min_by(|&&a, &&b| {
                        p.distance_squared(target[a as usize])
                            .total_cmp(&p.distance_squared(target[b as usize]))
                    })
                    .unwrap_or(&0)
            })
            .collect()
    }

    pub fn n_vertices(&self) -> usize {
        self.points.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::sphere;
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use stablescore_mesh::Mesh;
    use stablescore_mesh::clean::topology_report;

    #[test]
    fn remesh_keeps_a_closed_manifold_with_exact_points() {
        let (v, f) = sphere();
        let mut rng = StdRng::seed_from_u64(1);
        let r = remesh(&v, &f, &RemeshConfig::default(), &mut rng);
        let pos = r.positions(&v);
        let mesh = Mesh::new(pos.iter().map(|p| p.as_dvec3()).collect(), r.faces.clone());
        let rep = topology_report(&mesh);
        assert!(rep.is_watertight() && rep.is_manifold(), "{rep:?}");
        assert_eq!(rep.n_components, 1);
        assert_eq!(rep.euler_characteristic(), 2);
        assert_eq!(rep.inconsistent_edges, 0);
        assert_eq!(rep.degenerate_faces, 0);
        // Fewer template vertices survive, new ones were added; count differs.
        let survivors = r.points.iter().filter(|p| p.w[1] == 0.0).count();
        assert!(survivors < v.len() * 85 / 100, "{survivors}");
        assert!(r.points.len() > survivors);
        assert_ne!(r.points.len(), v.len());
        // Outward orientation kept: every face normal points away from the centre.
        for t in &r.faces {
            let [a, b, c] = t.map(|i| pos[i as usize]);
            assert!((b - a).cross(c - a).dot(a + b + c) > 0.0);
        }
        // Surface points: weights sum to 1, and edge points lie on template edges.
        for p in &r.points {
            assert!((p.w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn ground_truth_is_local_and_exact_for_survivors() {
        let (v, f) = sphere();
        let mut rng = StdRng::seed_from_u64(2);
        let r = remesh(&v, &f, &RemeshConfig::default(), &mut rng);
        // Deform the "target" (any map works; the surface points follow it).
        let tv: Vec<Vec3> = v
            .iter()
            .map(|p| Vec3::new(2.0 * p.x, p.y, 0.5 * p.z))
            .collect();
        let pos = r.positions(&tv);
        let gt = r.ground_truth(&tv, &pos);
        assert_eq!(gt.len(), v.len());
        let mean_edge = f
            .iter()
            .map(|t| tv[t[0] as usize].distance(tv[t[1] as usize]))
            .sum::<f32>()
            / f.len() as f32;
        for (i, &g) in gt.iter().enumerate() {
            let d = tv[i].distance(pos[g as usize]);
            let p = &r.points[g as usize];
            if p.w == [1.0, 0.0, 0.0] && p.idx[0] == i as u32 {
                assert_eq!(d, 0.0);
            }
            // Within about one template edge.
            assert!(d < 2.0 * mean_edge, "vertex {i}: {d} vs edge {mean_edge}");
        }
        // Every surviving template vertex maps to itself.
        for (k, p) in r.points.iter().enumerate() {
            if p.w == [1.0, 0.0, 0.0] {
                assert_eq!(gt[p.idx[0] as usize], k as u32);
            }
        }
    }

    #[test]
    fn deterministic() {
        let (v, f) = sphere();
        let a = remesh(
            &v,
            &f,
            &RemeshConfig::default(),
            &mut StdRng::seed_from_u64(9),
        );
        let b = remesh(
            &v,
            &f,
            &RemeshConfig::default(),
            &mut StdRng::seed_from_u64(9),
        );
        assert_eq!(a.points, b.points);
        assert_eq!(a.faces, b.faces);
    }
}
