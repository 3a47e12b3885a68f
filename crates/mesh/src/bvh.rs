//! Bounding volume hierarchy over triangles: exact closest-point queries and ray casts.
//!
//! Built top-down with a binned surface area heuristic (16 bins on the centroid
//! bounds), stored as a flat node array (children of an inner node are adjacent),
//! leaves of at most [`MAX_LEAF`] triangles whose corners are stored contiguously in
//! leaf order for cache locality.

use glam::DVec3;
use rayon::prelude::*;

use crate::error::{MeshError, MeshErrorKind, Result};
use crate::ops;

/// Maximum number of triangles in a leaf.
pub const MAX_LEAF: usize = 4;
const BINS: usize = 16;

/// Result of a closest-point query.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ClosestHit {
    /// Face index into the `f` the BVH was built from.
    pub face: u32,
    /// Barycentric coordinates of `point` w.r.t. the face corners (sum to 1, each >= 0).
    pub bary: [f64; 3],
    /// The closest point on the surface.
    pub point: DVec3,
    /// Euclidean distance from the query to `point`.
    pub distance: f64,
}

/// Result of a ray cast: hit at `origin + t * dir`.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct RayHit {
    pub face: u32,
    pub t: f64,
    /// Barycentric coordinates `[1 - u - v, u, v]` of the hit point.
    pub bary: [f64; 3],
}

#[derive(Copy, Clone, Debug)]
struct Node {
    lo: DVec3,
    hi: DVec3,
    /// Leaf: first triangle (in leaf order). Inner: index of the left child (right = +1).
    start: u32,
    /// Number of triangles for a leaf, 0 for an inner node.
    count: u32,
}

/// Triangle BVH. Holds a copy of the triangle corners, so it does not borrow the mesh.
#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Triangle corners in leaf order.
    tris: Vec<[DVec3; 3]>,
    /// Original face index of each triangle in leaf order.
    face_ids: Vec<u32>,
}

#[derive(Copy, Clone)]
struct Aabb {
    lo: DVec3,
    hi: DVec3,
}

impl Aabb {
    const EMPTY: Aabb = Aabb {
        lo: DVec3::splat(f64::INFINITY),
        hi: DVec3::splat(f64::NEG_INFINITY),
    };
    #[inline]
    fn grow(&mut self, p: DVec3) {
        self.lo = self.lo.min(p);
        self.hi = self.hi.max(p);
    }
    #[inline]
    fn merge(&mut self, o: &Aabb) {
        self.lo = self.lo.min(o.lo);
        self.hi = self.hi.max(o.hi);
    }
    #[inline]
    fn half_area(&self) -> f64 {
        let d = (self.hi - self.lo).max(DVec3::ZERO);
        d.x * d.y + d.y * d.z + d.z * d.x
    }
}

/// Squared distance from `p` to the box `[lo, hi]` (0 inside).
#[inline]
fn box_dist2(lo: DVec3, hi: DVec3, p: DVec3) -> f64 {
    let d = (lo - p).max(p - hi).max(DVec3::ZERO);
    d.length_squared()
}

impl Bvh {
    /// Builds the BVH over the faces `f` of `v`. Errors if there are no faces, an index
    /// is out of range, or a used vertex is not finite.
    pub fn new(v: &[DVec3], f: &[[u32; 3]]) -> Result<Self> {
        if f.is_empty() {
            return Err(MeshError::new(MeshErrorKind::NoFaces));
        }
        ops::check_indices(v.len(), f)?;
        for t in f {
            for &i in t {
                if !v[i as usize].is_finite() {
                    return Err(MeshError::new(MeshErrorKind::NonFinite(i as usize)));
                }
            }
        }
        let tri_of = |t: &[u32; 3]| [v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]];
        let mut boxes = Vec::with_capacity(f.len());
        let mut centroids = Vec::with_capacity(f.len());
        for t in f {
            let c = tri_of(t);
            let mut b = Aabb::EMPTY;
            c.iter().for_each(|&p| b.grow(p));
            boxes.push(b);
            centroids.push((c[0] + c[1] + c[2]) / 3.0);
        }
        let mut order: Vec<u32> = (0..f.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * f.len() / MAX_LEAF + 1);
        nodes.push(Node {
            lo: DVec3::ZERO,
            hi: DVec3::ZERO,
            start: 0,
            count: 0,
        });
        // Explicit stack of (node index, range in `order`).
        let mut stack = vec![(0usize, 0usize, f.len())];
        while let Some((ni, s, e)) = stack.pop() {
            let mut bb = Aabb::EMPTY;
            let mut cb = Aabb::EMPTY;
            for &t in &order[s..e] {
                bb.merge(&boxes[t as usize]);
                cb.grow(centroids[t as usize]);
            }
            nodes[ni].lo = bb.lo;
            nodes[ni].hi = bb.hi;
            let count = e - s;
            let split = if count <= MAX_LEAF {
                None
            } else {
                Some(split_range(&mut order[s..e], &boxes, &centroids, &cb) + s)
            };
            match split {
                None => {
                    nodes[ni].start = s as u32;
                    nodes[ni].count = count as u32;
                }
                Some(m) => {
                    let left = nodes.len();
                    for _ in 0..2 {
                        nodes.push(Node {
                            lo: DVec3::ZERO,
                            hi: DVec3::ZERO,
                            start: 0,
                            count: 0,
                        });
                    }
                    nodes[ni].start = left as u32;
                    nodes[ni].count = 0;
                    stack.push((left, s, m));
                    stack.push((left + 1, m, e));
                }
            }
        }
        let tris = order.iter().map(|&t| tri_of(&f[t as usize])).collect();
        Ok(Self {
            nodes,
            tris,
            face_ids: order,
        })
    }

    /// Number of triangles.
    pub fn n_faces(&self) -> usize {
        self.tris.len()
    }

    /// Bounding box of the whole mesh `(min, max)`.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        (self.nodes[0].lo, self.nodes[0].hi)
    }

    /// Exact closest point on the surface to `p`: depth-first traversal visiting the
    /// nearer child first and pruning nodes whose box is farther than the best hit.
    /// Ties between faces go to whichever is found first.
    pub fn closest_point(&self, p: DVec3) -> ClosestHit {
        let mut best_d2 = f64::INFINITY;
        let mut best = (0usize, DVec3::ZERO, [1.0, 0.0, 0.0]);
        let mut stack: Vec<(u32, f64)> = Vec::with_capacity(64);
        stack.push((0, 0.0));
        while let Some((ni, d2)) = stack.pop() {
            if d2 > best_d2 {
                continue;
            }
            let node = &self.nodes[ni as usize];
            if node.count > 0 {
                let s = node.start as usize;
                for k in s..s + node.count as usize {
                    let [a, b, c] = self.tris[k];
                    let (q, bary) = closest_point_triangle(p, a, b, c);
                    let dd = (q - p).length_squared();
                    if dd < best_d2 {
                        best_d2 = dd;
                        best = (k, q, bary);
                    }
                }
            } else {
                let l = node.start;
                let (nl, nr) = (&self.nodes[l as usize], &self.nodes[l as usize + 1]);
                let dl = box_dist2(nl.lo, nl.hi, p);
                let dr = box_dist2(nr.lo, nr.hi, p);
                // Push the farther child first so the nearer one is popped next.
                if dl <= dr {
                    if dr <= best_d2 {
                        stack.push((l + 1, dr));
                    }
                    if dl <= best_d2 {
                        stack.push((l, dl));
                    }
                } else {
                    if dl <= best_d2 {
                        stack.push((l, dl));
                    }
                    if dr <= best_d2 {
                        stack.push((l + 1, dr));
                    }
                }
            }
        }
        ClosestHit {
            face: self.face_ids[best.0],
            bary: best.2,
            point: best.1,
            distance: best_d2.sqrt(),
        }
    }

    /// [`Bvh::closest_point`] for many queries, in parallel (rayon).
    pub fn closest_points(&self, ps: &[DVec3]) -> Vec<ClosestHit> {
        ps.par_iter().map(|&p| self.closest_point(p)).collect()
    }

    /// Nearest ray hit with `t > 0` (see [`Bvh::ray_intersect_range`]).
    pub fn ray_intersect(&self, origin: DVec3, dir: DVec3) -> Option<RayHit> {
        self.ray_intersect_range(origin, dir, 0.0, f64::INFINITY)
    }

    /// Nearest hit of the ray `origin + t dir` with `t_min < t < t_max` against both
    /// sides of every triangle (Möller–Trumbore). `dir` need not be normalized; `t` is
    /// in units of `|dir|`.
    pub fn ray_intersect_range(
        &self,
        origin: DVec3,
        dir: DVec3,
        t_min: f64,
        t_max: f64,
    ) -> Option<RayHit> {
        let inv = dir.recip();
        let mut best: Option<(usize, f64, [f64; 3])> = None;
        let mut t_best = t_max;
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(ni) = stack.pop() {
            let node = &self.nodes[ni as usize];
            if !ray_box(origin, inv, node.lo, node.hi, t_min, t_best) {
                continue;
            }
            if node.count > 0 {
                let s = node.start as usize;
                for k in s..s + node.count as usize {
                    let [a, b, c] = self.tris[k];
                    if let Some((t, u, w)) = ray_triangle(origin, dir, a, b, c)
                        && t > t_min
                        && t < t_best
                    {
                        t_best = t;
                        best = Some((k, t, [1.0 - u - w, u, w]));
                    }
                }
            } else {
                stack.push(node.start);
                stack.push(node.start + 1);
            }
        }
        best.map(|(k, t, bary)| RayHit {
            face: self.face_ids[k],
            t,
            bary,
        })
    }
}

/// Partitions `order` for one inner node and returns the split position (relative).
/// Binned SAH along the widest centroid axis; falls back to a median split when all
/// centroids coincide or SAH yields an empty side.
fn split_range(order: &mut [u32], boxes: &[Aabb], centroids: &[DVec3], cb: &Aabb) -> usize {
    let ext = cb.hi - cb.lo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let (lo, w) = (cb.lo[axis], ext[axis]);
    let mid = order.len() / 2;
    if w <= 0.0 || !w.is_finite() {
        return mid;
    }
    let scale = BINS as f64 / w;
    let bin_of = |t: u32| (((centroids[t as usize][axis] - lo) * scale) as usize).min(BINS - 1);
    let mut bin_box = [Aabb::EMPTY; BINS];
    let mut bin_n = [0usize; BINS];
    for &t in order.iter() {
        let b = bin_of(t);
        bin_n[b] += 1;
        bin_box[b].merge(&boxes[t as usize]);
    }
    // Sweep: cost(split after bin i) = nL * area(L) + nR * area(R).
    let mut right_area = [0.0; BINS];
    let mut acc = Aabb::EMPTY;
    let mut n = 0;
    let mut right_n = [0usize; BINS];
    for i in (1..BINS).rev() {
        acc.merge(&bin_box[i]);
        n += bin_n[i];
        right_area[i] = acc.half_area();
        right_n[i] = n;
    }
    let mut best = (f64::INFINITY, 0usize);
    let mut acc = Aabb::EMPTY;
    let mut n = 0;
    for i in 0..BINS - 1 {
        acc.merge(&bin_box[i]);
        n += bin_n[i];
        let nr = right_n[i + 1];
        if n == 0 || nr == 0 {
            continue;
        }
        let cost = n as f64 * acc.half_area() + nr as f64 * right_area[i + 1];
        if cost < best.0 {
            best = (cost, i);
        }
    }
    if !best.0.is_finite() {
        return mid;
    }
    let split_bin = best.1;
    let mut m = 0;
    for i in 0..order.len() {
        if bin_of(order[i]) <= split_bin {
            order.swap(i, m);
            m += 1;
        }
    }
    if m == 0 || m == order.len() { mid } else { m }
}

/// Slab test: does the ray hit the box within `(t0, t1)`?
#[inline]
fn ray_box(o: DVec3, inv: DVec3, lo: DVec3, hi: DVec3, t0: f64, t1: f64) -> bool {
    let a = (lo - o) * inv;
    let b = (hi - o) * inv;
    // NaN (0 * inf for axis-parallel rays on a slab plane) is dropped by min/max.
    let tmin = a.min(b).max_element().max(t0);
    let tmax = a.max(b).min_element().min(t1);
    tmin <= tmax
}

/// Möller–Trumbore ray/triangle intersection (two-sided). Returns `(t, u, v)` with the
/// hit at `o + t d = (1 - u - v) a + u b + v c`, or `None` when parallel or outside.
#[inline]
pub fn ray_triangle(o: DVec3, d: DVec3, a: DVec3, b: DVec3, c: DVec3) -> Option<(f64, f64, f64)> {
    let e1 = b - a;
    let e2 = c - a;
    let pv = d.cross(e2);
    let det = e1.dot(pv);
    let scale = e1.length_squared().max(e2.length_squared()) * d.length();
    if det.abs() <= 1e-14 * scale {
        return None;
    }
    let inv_det = 1.0 / det;
    let tv = o - a;
    let u = tv.dot(pv) * inv_det;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let qv = tv.cross(e1);
    let v = d.dot(qv) * inv_det;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    Some((e2.dot(qv) * inv_det, u, v))
}

/// Exact closest point on triangle `abc` to `p` (Ericson, *Real-Time Collision
/// Detection*, 5.1.5): classifies `p` into the Voronoi regions of the vertices, edges or
/// face. Returns the point and its barycentrics `[u, v, w]` (`q = u a + v b + w c`).
/// Degenerate (collinear) triangles fall back to the closest of the three edges.
pub fn closest_point_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> (DVec3, [f64; 3]) {
    let ab = b - a;
    let ac = c - a;
    let n2 = ab.cross(ac).length_squared();
    let scale = ab.length_squared().max(ac.length_squared());
    if n2 <= 1e-24 * scale * scale || scale == 0.0 {
        return closest_point_degenerate(p, a, b, c);
    }
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (a + ab * v, [1.0 - v, v, 0.0]);
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (a + ac * w, [1.0 - w, 0.0, w]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (b + (c - b) * w, [0.0, 1.0 - w, w]);
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    (a + ab * v + ac * w, [1.0 - v - w, v, w])
}

/// Closest point on segment `ab`: `(point, t)` with `point = a + t (b - a)`.
#[inline]
fn closest_on_segment(p: DVec3, a: DVec3, b: DVec3) -> (DVec3, f64) {
    let ab = b - a;
    let l2 = ab.length_squared();
    let t = if l2 > 0.0 {
        ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t, t)
}

fn closest_point_degenerate(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> (DVec3, [f64; 3]) {
    let (q0, t0) = closest_on_segment(p, a, b);
    let (q1, t1) = closest_on_segment(p, b, c);
    let (q2, t2) = closest_on_segment(p, c, a);
    let cands = [
        (q0, [1.0 - t0, t0, 0.0]),
        (q1, [0.0, 1.0 - t1, t1]),
        (q2, [t2, 0.0, 1.0 - t2]),
    ];
    let mut best = cands[0];
    for cand in &cands[1..] {
        if (cand.0 - p).length_squared() < (best.0 - p).length_squared() {
            best = *cand;
        }
    }
    best
}
