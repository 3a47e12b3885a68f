//! Decimation by half-edge collapses onto existing vertices, ordered by quadric error
//! (Garland-Heckbert), for working proxies of large meshes (multi-resolution
//! registration).
//!
//! Every proxy vertex *is* an input vertex (a collapse `a -> b` removes `a` and keeps `b` where
//! it is), so the proxy is a subset of the input's vertices on a coarser triangulation, and
//! quantities solved on the proxy can be carried back by closest points.
//!
//! The cost of collapsing `a` into `b` is `p_b^T (Q_a + Q_b) p_b`, with `Q_v` the sum of the
//! area-weighted plane quadrics of the faces around `v` (accumulated as collapses merge them).
//! A collapse is refused when it would break the surface: the edge must be interior (two
//! faces), the link condition `|N(a) ∩ N(b)| = 2` must hold, and no face around `a` may turn
//! by more than ~75 degrees or drop below the shape quality `min_quality`. Boundary vertices
//! are never removed, so open borders keep their outline.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use glam::DVec3;

use crate::error::{MeshError, MeshErrorKind, Result};

/// Settings of [`decimate`].
#[derive(Clone, Debug)]
pub struct DecimateOptions {
    /// Stop when at most this many faces are left.
    pub target_faces: usize,
    /// Smallest shape quality `4 sqrt(3) A / (a^2 + b^2 + c^2)` a collapse may create.
    pub min_quality: f64,
    /// Smallest cosine between a face's normal before and after a collapse.
    pub min_normal_cos: f64,
}

impl Default for DecimateOptions {
    fn default() -> Self {
        Self {
            target_faces: 5000,
            min_quality: 0.1,
            min_normal_cos: 0.25,
        }
    }
}

/// A decimated mesh: `kept[i]` is the input vertex that proxy vertex `i` is (same position).
#[derive(Clone, Debug)]
pub struct Decimation {
    pub kept: Vec<u32>,
    pub faces: Vec<[u32; 3]>,
}

impl Decimation {
    /// Proxy vertex positions, taken from the input vertices `v`.
    pub fn vertices(&self, v: &[DVec3]) -> Vec<DVec3> {
        self.kept.iter().map(|&i| v[i as usize]).collect()
    }
}

/// Symmetric 4x4 quadric, upper triangle `[a2, ab, ac, ad, b2, bc, bd, c2, cd, d2]`.
#[derive(Clone, Copy, Default)]
struct Quadric([f64; 10]);

impl Quadric {
    /// `w (n.p + d)^2` for the plane `n.x + d = 0`.
    fn plane(n: DVec3, d: f64, w: f64) -> Self {
        let (a, b, c) = (n.x, n.y, n.z);
        Self([
            w * a * a,
            w * a * b,
            w * a * c,
            w * a * d,
            w * b * b,
            w * b * c,
            w * b * d,
            w * c * c,
            w * c * d,
            w * d * d,
        ])
    }
    fn add(&mut self, o: &Quadric) {
        for (x, y) in self.0.iter_mut().zip(o.0) {
            *x += y;
        }
    }
    fn eval(&self, p: DVec3) -> f64 {
        let q = &self.0;
        let (x, y, z) = (p.x, p.y, p.z);
        q[0] * x * x
            + 2.0 * q[1] * x * y
            + 2.0 * q[2] * x * z
            + 2.0 * q[3] * x
            + q[4] * y * y
            + 2.0 * q[5] * y * z
            + 2.0 * q[6] * y
            + q[7] * z * z
            + 2.0 * q[8] * z
            + q[9]
    }
}

/// A candidate collapse in the queue (smallest cost first).
#[derive(PartialEq)]
struct Candidate {
    cost: f64,
    from: u32,
    to: u32,
    /// `stamp[from]` and `stamp[to]` when queued; stale entries are skipped.
    stamps: (u32, u32),
}

impl Eq for Candidate {}
impl Ord for Candidate {
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .cost
            .total_cmp(&self.cost)
            .then_with(|| (other.from, other.to).cmp(&(self.from, self.to)))
    }
}
impl PartialOrd for Candidate {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

fn quality(a: DVec3, b: DVec3, c: DVec3) -> f64 {
    let s = (b - a).length_squared() + (c - b).length_squared() + (a - c).length_squared();
    if s <= 0.0 {
        return 0.0;
    }
    2.0 * 3f64.sqrt() * (b - a).cross(c - a).length() / s
}

/// A face's vertex set as a key.
fn sorted(mut t: [u32; 3]) -> [u32; 3] {
    t.sort_unstable();
    t
}

struct State<'a> {
    v: &'a [DVec3],
    faces: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    /// Faces around each vertex (may hold dead faces; filtered on use).
    vf: Vec<Vec<u32>>,
    vertex_alive: Vec<bool>,
    boundary: Vec<bool>,
    quadric: Vec<Quadric>,
    stamp: Vec<u32>,
}

impl State<'_> {
    fn live_faces(&self, a: u32) -> impl Iterator<Item = u32> + '_ {
        self.vf[a as usize]
            .iter()
            .copied()
            .filter(|&f| self.face_alive[f as usize])
    }

    fn neighbours(&self, a: u32) -> Vec<u32> {
        let mut n: Vec<u32> = self
            .live_faces(a)
            .flat_map(|f| self.faces[f as usize])
            .filter(|&x| x != a)
            .collect();
        n.sort_unstable();
        n.dedup();
        n
    }

    /// Whether collapsing `a` into `b` keeps a valid, unfolded surface.
    fn can_collapse(&self, a: u32, b: u32, opts: &DecimateOptions) -> bool {
        if self.boundary[a as usize] {
            return false;
        }
        let shared = self
            .live_faces(a)
            .filter(|&f| self.faces[f as usize].contains(&b));
        if shared.count() != 2 {
            return false;
        }
        let na = self.neighbours(a);
        let nb = self.neighbours(b);
        let common = na.iter().filter(|x| nb.binary_search(x).is_ok()).count();
        if common != 2 {
            return false;
        }
        // No face may take the vertex set of another (a tetrahedron, the last state of a
        // small closed part, would fold into a double-sided triangle that cleaning drops).
        let mut around_b: Vec<[u32; 3]> = self
            .live_faces(b)
            .map(|f| self.faces[f as usize])
            .filter(|t| !t.contains(&a))
            .map(sorted)
            .collect();
        around_b.sort_unstable();
        let pb = self.v[b as usize];
        for f in self.live_faces(a) {
            let t = self.faces[f as usize];
            if t.contains(&b) {
                continue;
            }
            let p = t.map(|i| self.v[i as usize]);
            let before = (p[1] - p[0]).cross(p[2] - p[0]);
            let q = t.map(|i| if i == a { pb } else { self.v[i as usize] });
            let after = (q[1] - q[0]).cross(q[2] - q[0]);
            let (lb, la) = (before.length(), after.length());
            if la <= 0.0 || lb <= 0.0 || before.dot(after) < opts.min_normal_cos * la * lb {
                return false;
            }
            if quality(q[0], q[1], q[2]) < opts.min_quality {
                return false;
            }
            if around_b
                .binary_search(&sorted(t.map(|i| if i == a { b } else { i })))
                .is_ok()
            {
                return false;
            }
        }
        true
    }

    fn cost(&self, a: u32, b: u32) -> f64 {
        let mut q = self.quadric[a as usize];
        q.add(&self.quadric[b as usize]);
        q.eval(self.v[b as usize]).max(0.0)
    }

    fn push_edges_of(&self, a: u32, heap: &mut BinaryHeap<Candidate>) {
        for b in self.neighbours(a) {
            self.push_edge(a, b, heap);
        }
    }

    /// Both collapses of edge `ab` (`a` onto `b`, then `b` onto `a`) that move no boundary
    /// vertex, stamped with the vertices' current stamps.
    fn push_edge(&self, a: u32, b: u32, heap: &mut BinaryHeap<Candidate>) {
        for (from, to) in [(a, b), (b, a)] {
            if !self.boundary[from as usize] {
                heap.push(Candidate {
                    cost: self.cost(from, to),
                    from,
                    to,
                    stamps: (self.stamp[from as usize], self.stamp[to as usize]),
                });
            }
        }
    }

    fn collapse(&mut self, a: u32, b: u32) -> usize {
        let mut removed = 0;
        let around: Vec<u32> = self.live_faces(a).collect();
        for f in around {
            let t = &mut self.faces[f as usize];
            if t.contains(&b) {
                self.face_alive[f as usize] = false;
                removed += 1;
            } else {
                for c in t.iter_mut() {
                    if *c == a {
                        *c = b;
                    }
                }
                self.vf[b as usize].push(f);
            }
        }
        self.vertex_alive[a as usize] = false;
        let qa = self.quadric[a as usize];
        self.quadric[b as usize].add(&qa);
        // Only costs involving `b` changed (its quadric grew); they are queued again.
        self.stamp[a as usize] += 1;
        self.stamp[b as usize] += 1;
        let live: Vec<u32> = self.live_faces(b).collect();
        self.vf[b as usize] = live;
        removed
    }
}

/// Decimates `(v, f)` to at most `opts.target_faces` faces (fewer collapses happen when the
/// checks refuse them; the result then has more faces). Faces must index `v`; degenerate
/// faces are kept as they are.
pub fn decimate(v: &[DVec3], f: &[[u32; 3]], opts: &DecimateOptions) -> Result<Decimation> {
    crate::ops::check_indices(v.len(), f)?;
    if let Some(i) = v.iter().position(|p| !p.is_finite()) {
        return Err(MeshError::new(MeshErrorKind::NonFinite(i)));
    }
    let n = v.len();
    let mut vf = vec![Vec::new(); n];
    let mut quadric = vec![Quadric::default(); n];
    for (k, t) in f.iter().enumerate() {
        let p = t.map(|i| v[i as usize]);
        let cross = (p[1] - p[0]).cross(p[2] - p[0]);
        let area = 0.5 * cross.length();
        if area > 0.0 {
            let nrm = cross / (2.0 * area);
            let q = Quadric::plane(nrm, -nrm.dot(p[0]), area);
            for &i in t {
                quadric[i as usize].add(&q);
            }
        }
        for &i in t {
            vf[i as usize].push(k as u32);
        }
    }
    // Boundary (and non-manifold) vertices: on an edge with a face count other than 2.
    let mut edge_faces: std::collections::HashMap<(u32, u32), u32> =
        std::collections::HashMap::with_capacity(3 * f.len());
    for t in f {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *edge_faces.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let mut boundary = vec![false; n];
    for (&(a, b), &c) in &edge_faces {
        if c != 2 {
            boundary[a as usize] = true;
            boundary[b as usize] = true;
        }
    }
    let mut st = State {
        v,
        faces: f.to_vec(),
        face_alive: vec![true; f.len()],
        vf,
        vertex_alive: vec![true; n],
        boundary,
        quadric,
        stamp: vec![0; n],
    };
    let mut heap = BinaryHeap::new();
    for a in 0..n as u32 {
        for b in st.neighbours(a) {
            if a < b {
                st.push_edge(a, b, &mut heap);
            }
        }
    }
    let mut alive_faces = f.len();
    while alive_faces > opts.target_faces {
        let Some(c) = heap.pop() else { break };
        let (a, b) = (c.from, c.to);
        if !st.vertex_alive[a as usize]
            || !st.vertex_alive[b as usize]
            || c.stamps != (st.stamp[a as usize], st.stamp[b as usize])
        {
            continue;
        }
        if !st.can_collapse(a, b, opts) {
            continue;
        }
        alive_faces -= st.collapse(a, b);
        st.push_edges_of(b, &mut heap);
    }
    // Compact: used vertices in input order.
    let mut new_index = vec![u32::MAX; n];
    let mut kept = Vec::new();
    let mut faces = Vec::with_capacity(alive_faces);
    for (k, t) in st.faces.iter().enumerate() {
        if !st.face_alive[k] {
            continue;
        }
        faces.push(t.map(|i| {
            if new_index[i as usize] == u32::MAX {
                new_index[i as usize] = kept.len() as u32;
                kept.push(i);
            }
            new_index[i as usize]
        }));
    }
    Ok(Decimation { kept, faces })
}
