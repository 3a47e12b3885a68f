//! Mesh cleaning and topology checks: vertex welding, degenerate / duplicate face
//! removal, unreferenced-vertex removal, connected components, boundary loops and
//! non-manifold detection.

use std::hash::{BuildHasherDefault, Hasher};

/// Multiply-rotate hasher (FxHash style) for integer keys: much faster than SipHash,
/// and the keys here are not attacker-chosen.
#[derive(Default, Clone, Copy)]
struct FastHasher(u64);

impl Hasher for FastHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u32(&mut self, x: u32) {
        self.write_u64(u64::from(x));
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    fn write_i64(&mut self, x: i64) {
        self.write_u64(x as u64);
    }
    fn write_usize(&mut self, x: usize) {
        self.write_u64(x as u64);
    }
}

type HashMap<K, V> = std::collections::HashMap<K, V, BuildHasherDefault<FastHasher>>;
type HashSet<K> = std::collections::HashSet<K, BuildHasherDefault<FastHasher>>;

use glam::{DVec3, Vec3};

use crate::mesh::{Mesh, Skin};

/// Twice the area of triangle `(a, b, c)`: `|(b - a) x (c - a)|`.
#[inline]
fn double_area(a: DVec3, b: DVec3, c: DVec3) -> f64 {
    (b - a).cross(c - a).length()
}

/// Bounding-box diagonal `|max - min|` of a point set (0 when empty).
fn bbox_diagonal(v: &[DVec3]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let (lo, hi) = v.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    (hi - lo).length()
}

/// Relative area below which a face counts as degenerate: `|f| <= 1e-14 diag^2`.
pub const DEGENERATE_AREA_RELATIVE: f64 = 1e-14;

/// Whether face `tri` is degenerate: a repeated index, or area `<= 1e-14 diag^2`
/// (`area_eps` = that threshold). Out-of-range indices count as degenerate.
fn is_degenerate(v: &[DVec3], tri: [u32; 3], area_eps: f64) -> bool {
    let [a, b, c] = tri;
    if a == b || b == c || a == c {
        return true;
    }
    match (v.get(a as usize), v.get(b as usize), v.get(c as usize)) {
        (Some(&pa), Some(&pb), Some(&pc)) => 0.5 * double_area(pa, pb, pc) <= area_eps,
        _ => true,
    }
}

/// Union-find with path halving and union by size.
struct UnionFind {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
        }
    }
    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let p = self.parent[x as usize];
            self.parent[x as usize] = self.parent[p as usize];
            x = p;
        }
        x
    }
    fn union(&mut self, a: u32, b: u32) {
        let (mut a, mut b) = (self.find(a), self.find(b));
        if a == b {
            return;
        }
        if self.size[a as usize] < self.size[b as usize] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b as usize] = a;
        self.size[a as usize] += self.size[b as usize];
    }
}

/// Connected components of the vertex graph (vertices joined when they share a face),
/// by union-find. Returns `(count, label per vertex)`, labels `0..count` numbered in
/// order of each component's lowest vertex. Unreferenced vertices are components of
/// their own; out-of-range indices are ignored.
pub fn connected_components(n_vertices: usize, f: &[[u32; 3]]) -> (usize, Vec<u32>) {
    let mut uf = UnionFind::new(n_vertices);
    for tri in f {
        if tri.iter().all(|&k| (k as usize) < n_vertices) {
            uf.union(tri[0], tri[1]);
            uf.union(tri[1], tri[2]);
        }
    }
    let mut label_of_root = vec![u32::MAX; n_vertices];
    let mut labels = vec![0u32; n_vertices];
    let mut count = 0u32;
    for i in 0..n_vertices as u32 {
        let r = uf.find(i) as usize;
        if label_of_root[r] == u32::MAX {
            label_of_root[r] = count;
            count += 1;
        }
        labels[i as usize] = label_of_root[r];
    }
    (count as usize, labels)
}

/// Connected components of the faces (faces joined when they share a vertex).
/// Returns `(count, label per face)`, labels numbered in order of first face; faces with
/// out-of-range indices get `u32::MAX`. Unreferenced vertices do not count.
pub fn face_components(n_vertices: usize, f: &[[u32; 3]]) -> (usize, Vec<u32>) {
    let (_, vertex_label) = connected_components(n_vertices, f);
    let mut relabel: HashMap<u32, u32> = HashMap::default();
    let labels = f
        .iter()
        .map(|tri| match vertex_label.get(tri[0] as usize) {
            Some(&l) if tri.iter().all(|&k| (k as usize) < n_vertices) => {
                let next = relabel.len() as u32;
                *relabel.entry(l).or_insert(next)
            }
            _ => u32::MAX,
        })
        .collect();
    (relabel.len(), labels)
}

/// Topology summary of a mesh.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TopologyReport {
    pub n_vertices: usize,
    pub n_faces: usize,
    /// Number of distinct undirected edges.
    pub n_edges: usize,
    /// Face components (faces sharing a vertex are connected), see [`face_components`].
    pub n_components: usize,
    /// Component label per face.
    pub component_of_face: Vec<u32>,
    /// Closed chains of boundary edges (edges with one incident face), as vertex lists
    /// following the faces' orientation where it is consistent.
    pub boundary_loops: Vec<Vec<u32>>,
    /// Edges `[a, b]` (`a < b`) with more than two incident faces.
    pub non_manifold_edges: Vec<[u32; 2]>,
    /// Vertices whose incident faces form more than one edge-connected fan (bow ties).
    pub non_manifold_vertices: usize,
    /// Interior edges whose two faces traverse them in the same direction (the
    /// orientation flips across them).
    pub inconsistent_edges: usize,
    /// Faces with a repeated index or area `<= 1e-14 diag^2`.
    pub degenerate_faces: usize,
    /// Faces using the same vertex set as an earlier face (any order / orientation).
    pub duplicate_faces: usize,
    /// Vertices no face uses.
    pub unreferenced_vertices: usize,
}

impl TopologyReport {
    /// Every edge has exactly two faces (closed surface, no non-manifold edges).
    pub fn is_watertight(&self) -> bool {
        self.n_faces > 0 && self.boundary_loops.is_empty() && self.non_manifold_edges.is_empty()
    }

    /// No edge has more than two faces and every vertex has a single fan.
    pub fn is_manifold(&self) -> bool {
        self.non_manifold_edges.is_empty() && self.non_manifold_vertices == 0
    }

    /// Euler characteristic `chi = V - E + F` over referenced vertices.
    pub fn euler_characteristic(&self) -> i64 {
        (self.n_vertices - self.unreferenced_vertices) as i64 - self.n_edges as i64
            + self.n_faces as i64
    }
}

/// A directed half-edge `a -> b` of face `face`, keyed by its undirected edge.
#[derive(Clone, Copy)]
struct HalfEdge {
    lo: u32,
    hi: u32,
    from: u32,
    to: u32,
}

/// Compute the [`TopologyReport`] of a mesh. Faces with out-of-range indices are
/// ignored for edge topology.
pub fn topology_report(mesh: &Mesh) -> TopologyReport {
    let n = mesh.v.len();
    let f = &mesh.f;
    let valid = |tri: &[u32; 3]| tri.iter().all(|&k| (k as usize) < n);

    // Half-edges grouped by undirected edge (sorting is faster than hashing here).
    let mut half: Vec<HalfEdge> = Vec::with_capacity(f.len() * 3);
    for tri in f.iter().filter(|t| valid(t)) {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            if a != b {
                half.push(HalfEdge {
                    lo: a.min(b),
                    hi: a.max(b),
                    from: a,
                    to: b,
                });
            }
        }
    }
    half.sort_unstable_by_key(|h| (h.lo, h.hi));
    let mut n_edges = 0;
    let mut boundary: Vec<(u32, u32)> = Vec::new();
    let mut non_manifold_edges = Vec::new();
    let mut inconsistent_edges = 0;
    for group in half.chunk_by(|x, y| (x.lo, x.hi) == (y.lo, y.hi)) {
        n_edges += 1;
        match group {
            [h] => boundary.push((h.from, h.to)),
            [h1, h2] => inconsistent_edges += usize::from(h1.from == h2.from),
            _ => non_manifold_edges.push([group[0].lo, group[0].hi]),
        }
    }

    let (n_components, component_of_face) = face_components(n, f);
    let mut referenced = vec![false; n];
    for tri in f.iter().filter(|t| valid(t)) {
        for &k in tri {
            referenced[k as usize] = true;
        }
    }
    let diag = bbox_diagonal(&mesh.v);
    let area_eps = DEGENERATE_AREA_RELATIVE * diag * diag;
    let degenerate_faces = f
        .iter()
        .filter(|&&t| is_degenerate(&mesh.v, t, area_eps))
        .count();
    let mut seen: HashSet<[u32; 3]> =
        HashSet::with_capacity_and_hasher(f.len(), Default::default());
    let duplicate_faces = f
        .iter()
        .filter(|tri| {
            let mut key = **tri;
            key.sort_unstable();
            !seen.insert(key)
        })
        .count();

    TopologyReport {
        n_vertices: n,
        n_faces: f.len(),
        n_edges,
        n_components,
        component_of_face,
        boundary_loops: boundary_loops(&boundary),
        non_manifold_edges,
        non_manifold_vertices: non_manifold_vertex_count(n, f),
        inconsistent_edges,
        degenerate_faces,
        duplicate_faces,
        unreferenced_vertices: referenced.iter().filter(|&&r| !r).count(),
    }
}

/// Chain boundary edges (oriented as in their face) into loops. At each vertex an
/// unused edge leaving it is preferred, then any unused edge touching it (so
/// inconsistently oriented boundaries still chain).
fn boundary_loops(edges: &[(u32, u32)]) -> Vec<Vec<u32>> {
    let mut at_vertex: HashMap<u32, Vec<usize>> = HashMap::default();
    for (i, &(a, b)) in edges.iter().enumerate() {
        at_vertex.entry(a).or_default().push(i);
        at_vertex.entry(b).or_default().push(i);
    }
    let mut used = vec![false; edges.len()];
    let mut loops = Vec::new();
    for start in 0..edges.len() {
        if used[start] {
            continue;
        }
        used[start] = true;
        let (first, mut cur) = edges[start];
        let mut chain = vec![first];
        while cur != first {
            let candidates = at_vertex.get(&cur).map(Vec::as_slice).unwrap_or(&[]);
            let next = candidates
                .iter()
                .copied()
                .find(|&e| !used[e] && edges[e].0 == cur)
                .or_else(|| candidates.iter().copied().find(|&e| !used[e]));
            let Some(e) = next else {
                break;
            };
            used[e] = true;
            chain.push(cur);
            let (a, b) = edges[e];
            cur = if a == cur { b } else { a };
        }
        loops.push(chain);
    }
    loops
}

/// Number of vertices whose incident faces split into several fans (groups of faces
/// connected through edges at that vertex).
fn non_manifold_vertex_count(n: usize, f: &[[u32; 3]]) -> usize {
    // Vertex -> incident faces, CSR.
    let mut start = vec![0usize; n + 1];
    for tri in f.iter().filter(|t| t.iter().all(|&k| (k as usize) < n)) {
        for &k in tri {
            start[k as usize + 1] += 1;
        }
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut faces = vec![0u32; start[n]];
    for (fi, tri) in f.iter().enumerate() {
        if tri.iter().all(|&k| (k as usize) < n) {
            for &k in tri {
                faces[fill[k as usize]] = fi as u32;
                fill[k as usize] += 1;
            }
        }
    }
    let mut count = 0;
    let mut neighbour_face: Vec<(u32, usize)> = Vec::new();
    for vtx in 0..n {
        let incident = &faces[start[vtx]..start[vtx + 1]];
        if incident.len() < 2 {
            continue;
        }
        let mut uf = UnionFind::new(incident.len());
        neighbour_face.clear();
        for (local, &fi) in incident.iter().enumerate() {
            for &w in &f[fi as usize] {
                if w as usize == vtx {
                    continue;
                }
                match neighbour_face.iter().find(|(x, _)| *x == w) {
                    Some(&(_, other)) => uf.union(local as u32, other as u32),
                    None => neighbour_face.push((w, local)),
                }
            }
        }
        let roots = (0..incident.len() as u32)
            .filter(|&i| uf.find(i) == i)
            .count();
        if roots > 1 {
            count += 1;
        }
    }
    count
}

/// Options for [`clean`].
#[derive(Clone, Debug, PartialEq)]
pub struct CleanOptions {
    /// Vertices closer than `weld_epsilon * bbox_diagonal` are merged; `0` merges only
    /// exactly equal positions; negative disables welding.
    pub weld_epsilon: f64,
    /// Drop faces with a repeated index or area `<= 1e-14 diag^2` (after welding).
    pub drop_degenerate: bool,
    /// Drop faces with the same vertex set as an earlier face (after welding).
    pub drop_duplicate: bool,
    /// Drop vertices no face uses.
    pub drop_unreferenced: bool,
}

impl Default for CleanOptions {
    fn default() -> Self {
        Self {
            weld_epsilon: 1e-7,
            drop_degenerate: true,
            drop_duplicate: true,
            drop_unreferenced: true,
        }
    }
}

/// Output of [`clean`].
#[derive(Clone, Debug)]
pub struct CleanResult {
    pub mesh: Mesh,
    /// Input vertex -> output vertex (`u32::MAX` if dropped).
    pub vertex_map: Vec<u32>,
    /// Output face -> input face.
    pub face_map: Vec<u32>,
    /// Topology of the output mesh.
    pub report: TopologyReport,
}

/// Weld map: input vertex -> representative number, plus the first input vertex of
/// each representative. Points within `eps` (absolute) of an earlier representative
/// join it: spatial hash on a grid, searching the neighbouring cells, so
/// every pair closer than `eps` is found (no chaining: each point is compared with
/// representatives only). `eps <= 0` merges bit-identical positions (`-0 == +0`).
/// Cells are `2 eps` wide so that 8 cells (not 27) cover each search ball.
pub fn weld_map(v: &[DVec3], eps: f64) -> (Vec<u32>, Vec<u32>) {
    let mut map = Vec::with_capacity(v.len());
    let mut reps: Vec<u32> = Vec::new();
    if eps.is_nan() || eps <= 0.0 || !eps.is_finite() {
        let key = |p: &DVec3| {
            p.to_array()
                .map(|x| if x == 0.0 { 0u64 } else { x.to_bits() })
        };
        let mut table: HashMap<[u64; 3], u32> =
            HashMap::with_capacity_and_hasher(v.len(), Default::default());
        for (i, p) in v.iter().enumerate() {
            let id = *table.entry(key(p)).or_insert_with(|| {
                reps.push(i as u32);
                (reps.len() - 1) as u32
            });
            map.push(id);
        }
        return (map, reps);
    }
    // Cells of size h = 2 eps: the points within eps of p (p / h = c + frac) lie in
    // cell c or, per axis, in the neighbour on the side of frac (c - 1 when
    // frac < 1/2, else c + 1), so 2 x 2 x 2 cells cover the search ball.
    let h = 2.0 * eps;
    // Representatives per cell as linked lists: head per cell, `next` per representative.
    let mut head: HashMap<[i64; 3], u32> =
        HashMap::with_capacity_and_hasher(v.len(), Default::default());
    let mut next: Vec<u32> = Vec::new();
    let eps2 = eps * eps;
    for (i, p) in v.iter().enumerate() {
        let s = *p / h;
        let c = s.floor();
        let frac = s - c;
        let c = c.to_array().map(|x| x as i64);
        let side = frac.to_array().map(|x| if x < 0.5 { -1i64 } else { 1 });
        let mut found = None;
        'search: for dx in [0, side[0]] {
            for dy in [0, side[1]] {
                for dz in [0, side[2]] {
                    let key = [
                        c[0].saturating_add(dx),
                        c[1].saturating_add(dy),
                        c[2].saturating_add(dz),
                    ];
                    let mut r = head.get(&key).copied().unwrap_or(u32::MAX);
                    while r != u32::MAX {
                        if v[reps[r as usize] as usize].distance_squared(*p) <= eps2 {
                            found = Some(r);
                            break 'search;
                        }
                        r = next[r as usize];
                    }
                }
            }
        }
        let id = found.unwrap_or_else(|| {
            let r = reps.len() as u32;
            reps.push(i as u32);
            let slot = head.entry(c).or_insert(u32::MAX);
            next.push(*slot);
            *slot = r;
            r
        });
        map.push(id);
    }
    (map, reps)
}

/// Keep only the faces listed in `faces` (in that order), with their UV faces.
/// Vertices and UVs are untouched (see [`remove_unreferenced`]).
fn select_faces(mesh: &Mesh, faces: &[usize]) -> Mesh {
    Mesh {
        v: mesh.v.clone(),
        f: faces.iter().map(|&i| mesh.f[i]).collect(),
        uv: mesh.uv.clone(),
        f_uv: mesh
            .f_uv
            .as_ref()
            .map(|fu| faces.iter().map(|&i| fu[i]).collect()),
        color: mesh.color.clone(),
        texture: mesh.texture.clone(),
        skin: mesh.skin.clone(),
    }
}

/// Drop vertices that no face uses (and UVs no UV face uses), keeping the order of the
/// rest. Returns the mesh and the map input vertex -> output vertex (`u32::MAX` if
/// dropped). Faces with out-of-range indices must not be present.
pub fn remove_unreferenced(mesh: &Mesh) -> (Mesh, Vec<u32>) {
    let n = mesh.v.len();
    let mut map = vec![u32::MAX; n];
    let mut kept = Vec::new();
    for tri in &mesh.f {
        for &k in tri {
            if let Some(slot) = map.get_mut(k as usize)
                && *slot == u32::MAX
            {
                *slot = 0;
            }
        }
    }
    for (i, slot) in map.iter_mut().enumerate() {
        if *slot == 0 {
            *slot = kept.len() as u32;
            kept.push(i);
        }
    }
    let remap = |t: &[u32; 3], m: &[u32]| t.map(|k| m.get(k as usize).copied().unwrap_or(u32::MAX));
    let (uv, f_uv) = match (&mesh.uv, &mesh.f_uv) {
        (Some(uv), Some(f_uv)) => {
            let mut uv_map = vec![u32::MAX; uv.len()];
            let mut new_uv = Vec::new();
            for tri in f_uv {
                for &k in tri {
                    if let Some(slot) = uv_map.get_mut(k as usize)
                        && *slot == u32::MAX
                    {
                        *slot = new_uv.len() as u32;
                        new_uv.push(uv[k as usize]);
                    }
                }
            }
            (
                Some(new_uv),
                Some(f_uv.iter().map(|t| remap(t, &uv_map)).collect()),
            )
        }
        _ => (mesh.uv.clone(), mesh.f_uv.clone()),
    };
    let out = Mesh {
        v: kept.iter().map(|&i| mesh.v[i]).collect(),
        f: mesh.f.iter().map(|t| remap(t, &map)).collect(),
        uv,
        f_uv,
        color: mesh
            .color
            .as_ref()
            .map(|c| kept.iter().filter_map(|&i| c.get(i).copied()).collect()),
        texture: mesh.texture.clone(),
        skin: mesh.skin.as_ref().map(|s| Skin {
            joints: kept
                .iter()
                .filter_map(|&i| s.joints.get(i).copied())
                .collect(),
            weights: kept
                .iter()
                .filter_map(|&i| s.weights.get(i).copied())
                .collect(),
            ..s.clone()
        }),
    };
    (out, map)
}

/// The faces `faces` of a mesh as a mesh of their own, unused vertices dropped.
/// Returns the map input vertex -> output vertex (`u32::MAX` if dropped).
pub fn submesh(mesh: &Mesh, faces: &[usize]) -> (Mesh, Vec<u32>) {
    let faces: Vec<usize> = faces
        .iter()
        .copied()
        .filter(|&i| i < mesh.f.len())
        .collect();
    remove_unreferenced(&select_faces(mesh, &faces))
}

/// Clean a mesh: weld (near-)coincident vertices, then optionally drop degenerate and
/// duplicate faces and unreferenced vertices.
///
/// Welding merges vertices closer than `weld_epsilon * diag` (see [`weld_map`]); the
/// merged vertex takes the position and skin of its first member and the mean colour of
/// all members; `uv` / `f_uv` are kept as they are, so UV seams survive. Faces with
/// out-of-range indices are dropped.
pub fn clean(mesh: &Mesh, opts: &CleanOptions) -> CleanResult {
    let n = mesh.v.len();
    let (weld, reps) = if opts.weld_epsilon < 0.0 {
        ((0..n as u32).collect(), (0..n as u32).collect())
    } else {
        weld_map(&mesh.v, opts.weld_epsilon * bbox_diagonal(&mesh.v))
    };
    let v: Vec<DVec3> = reps.iter().map(|&r| mesh.v[r as usize]).collect();
    let color = mesh.color.as_ref().filter(|c| c.len() == n).map(|c| {
        let mut sum = vec![Vec3::ZERO; reps.len()];
        let mut count = vec![0u32; reps.len()];
        for (i, &w) in weld.iter().enumerate() {
            sum[w as usize] += c[i];
            count[w as usize] += 1;
        }
        sum.iter()
            .zip(&count)
            .map(|(s, &k)| *s / k.max(1) as f32)
            .collect()
    });
    let skin = mesh.skin.as_ref().map(|s| Skin {
        joints: reps
            .iter()
            .map(|&r| s.joints.get(r as usize).copied().unwrap_or_default())
            .collect(),
        weights: reps
            .iter()
            .map(|&r| s.weights.get(r as usize).copied().unwrap_or_default())
            .collect(),
        ..s.clone()
    });

    let diag = bbox_diagonal(&v);
    let area_eps = DEGENERATE_AREA_RELATIVE * diag * diag;
    let mut seen: HashSet<[u32; 3]> =
        HashSet::with_capacity_and_hasher(mesh.f.len(), Default::default());
    let mut face_map = Vec::with_capacity(mesh.f.len());
    let mut f = Vec::with_capacity(mesh.f.len());
    for (fi, tri) in mesh.f.iter().enumerate() {
        if tri.iter().any(|&k| k as usize >= n) {
            continue;
        }
        let t = tri.map(|k| weld[k as usize]);
        if opts.drop_degenerate && is_degenerate(&v, t, area_eps) {
            continue;
        }
        if opts.drop_duplicate {
            let mut key = t;
            key.sort_unstable();
            if !seen.insert(key) {
                continue;
            }
        }
        f.push(t);
        face_map.push(fi as u32);
    }
    let welded = Mesh {
        v,
        f,
        uv: mesh.uv.clone(),
        f_uv: mesh.f_uv.as_ref().map(|fu| {
            face_map
                .iter()
                .map(|&i| fu.get(i as usize).copied().unwrap_or_default())
                .collect()
        }),
        color,
        texture: mesh.texture.clone(),
        skin,
    };
    let (out, vertex_map) = if opts.drop_unreferenced {
        let (out, compact) = remove_unreferenced(&welded);
        let map = weld.iter().map(|&w| compact[w as usize]).collect();
        (out, map)
    } else {
        (welded, weld)
    };
    let report = topology_report(&out);
    CleanResult {
        mesh: out,
        vertex_map,
        face_map,
        report,
    }
}

/// Keep the face component with the most faces (ties: the first), unused vertices
/// dropped. Returns the mesh and the map input vertex -> output vertex (`u32::MAX` if
/// dropped).
pub fn keep_largest_component(mesh: &Mesh) -> (Mesh, Vec<u32>) {
    let (count, labels) = face_components(mesh.v.len(), &mesh.f);
    let mut sizes = vec![0usize; count];
    for &l in &labels {
        if let Some(s) = sizes.get_mut(l as usize) {
            *s += 1;
        }
    }
    let best = sizes
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
        .map_or(u32::MAX, |(i, _)| i as u32);
    let faces: Vec<usize> = (0..mesh.f.len()).filter(|&i| labels[i] == best).collect();
    submesh(mesh, &faces)
}

/// Moves every vertex that no face uses onto the first vertex of the first face that
/// has in-range indices, keeping the numbering (so face indices, per-vertex files and
/// ground truths stay valid). Returns the mesh and the numbers of the moved vertices.
///
/// For code that frames or bounds a mesh by all of its vertices (camera rigs, bounding
/// spheres, vertex-sampled Chamfer points): a stray vertex far from the surface, which
/// exporters sometimes leave, would otherwise shrink the surface to a few pixels of every
/// view. Unchanged (nothing moved) when every vertex is used or no face is valid.
pub fn park_unreferenced(mesh: &Mesh) -> (Mesh, Vec<u32>) {
    let n = mesh.v.len();
    let valid = |t: &&[u32; 3]| t.iter().all(|&k| (k as usize) < n);
    let Some(anchor) = mesh.f.iter().find(valid).map(|t| mesh.v[t[0] as usize]) else {
        return (mesh.clone(), Vec::new());
    };
    let mut used = vec![false; n];
    for t in mesh.f.iter().filter(valid) {
        for &k in t {
            used[k as usize] = true;
        }
    }
    let moved: Vec<u32> = (0..n as u32).filter(|&i| !used[i as usize]).collect();
    let mut out = mesh.clone();
    for &i in &moved {
        out.v[i as usize] = anchor;
    }
    (out, moved)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn park_unreferenced_moves_strays_onto_the_surface_and_keeps_numbering() {
        let v = vec![
            DVec3::new(1e6, 0.0, 0.0), // stray, before the surface
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
            DVec3::new(0.5, 0.5, 0.1), // stray near the surface
        ];
        let m = Mesh::new(v.clone(), vec![[1, 2, 3]]);
        let (p, moved) = park_unreferenced(&m);
        assert_eq!(moved, vec![0, 4]);
        assert_eq!(p.v.len(), 5);
        assert_eq!(p.f, m.f);
        assert_eq!(p.v[0], v[1]);
        assert_eq!(p.v[4], v[1]);
        assert_eq!(&p.v[1..4], &v[1..4]);
        let (lo, hi) = p.bounding_box();
        assert!((hi - lo).length() < 2.0);
        // Nothing to move; no valid face: unchanged.
        let tri = Mesh::new(v[1..4].to_vec(), vec![[0, 1, 2]]);
        let (q, moved) = park_unreferenced(&tri);
        assert!(moved.is_empty());
        assert_eq!(q.v, tri.v);
        let bad = Mesh::new(v.clone(), vec![[0, 1, 9]]);
        let (b, moved) = park_unreferenced(&bad);
        assert!(moved.is_empty());
        assert_eq!(b.v, v);
    }
}
