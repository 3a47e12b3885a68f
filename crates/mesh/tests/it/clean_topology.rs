//! Welding, face / vertex removal and topology reports on meshes with known answers.

use glam::{DVec3, Vec2, Vec3};
use stablescore_mesh::clean::{
    self, CleanOptions, clean, connected_components, face_components, keep_largest_component,
    topology_report,
};
use stablescore_mesh::{Mesh, Skin};

const QUADS: [[u32; 4]; 6] = [
    [0, 2, 3, 1],
    [4, 5, 7, 6],
    [0, 1, 5, 4],
    [2, 6, 7, 3],
    [0, 4, 6, 2],
    [1, 3, 7, 5],
];

fn corner(i: u32) -> DVec3 {
    DVec3::new((i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64)
}

/// Unit cube with 4 private vertices per face (24 vertices, 12 triangles), each face
/// with its own UV square and a colour per vertex; vertex positions get a tiny jitter
/// well below the weld tolerance.
fn split_cube() -> Mesh {
    let mut v = Vec::new();
    let mut f = Vec::new();
    let mut uv = Vec::new();
    let mut f_uv = Vec::new();
    let mut color = Vec::new();
    for (q, quad) in QUADS.iter().enumerate() {
        let b = v.len() as u32;
        for (k, &c) in quad.iter().enumerate() {
            v.push(corner(c) + DVec3::splat(1e-12 * (q as f64)));
            uv.push(Vec2::new(
                q as f32 + [0.0, 1.0, 1.0, 0.0][k],
                [0.0, 0.0, 1.0, 1.0][k],
            ));
            color.push(Vec3::splat(q as f32 / 5.0));
        }
        f.extend([[b, b + 1, b + 2], [b, b + 2, b + 3]]);
        f_uv.extend([[b, b + 1, b + 2], [b, b + 2, b + 3]]);
    }
    let mut m = Mesh::new(v, f);
    m.uv = Some(uv);
    m.f_uv = Some(f_uv);
    m.color = Some(color);
    m
}

#[test]
fn split_cube_welds_to_closed_eight_vertex_cube() {
    let m = split_cube();
    let before = topology_report(&m);
    assert_eq!(before.n_components, 6);
    assert_eq!(before.boundary_loops.len(), 6);
    assert!(!before.is_watertight());

    let r = clean(&m, &CleanOptions::default());
    assert_eq!(r.mesh.n_vertices(), 8);
    assert_eq!(r.mesh.n_faces(), 12);
    assert_eq!(r.report.n_components, 1);
    assert!(r.report.boundary_loops.is_empty());
    assert!(r.report.is_watertight());
    assert!(r.report.is_manifold());
    assert_eq!(r.report.inconsistent_edges, 0);
    assert_eq!(r.report.n_edges, 18);
    assert_eq!(r.report.euler_characteristic(), 2);
    // vertex_map sends each input vertex to the output vertex at its position.
    for (i, &o) in r.vertex_map.iter().enumerate() {
        assert!(r.mesh.v[o as usize].distance(m.v[i]) < 1e-9);
    }
    assert_eq!(r.face_map, (0..12).collect::<Vec<u32>>());
    // UVs per corner are untouched: seams survive.
    assert_eq!(r.mesh.uv, m.uv);
    assert_eq!(r.mesh.f_uv, m.f_uv);
    // Colours are averaged over the three faces meeting at each corner.
    let c0 = r.mesh.color.as_ref().unwrap()[r.vertex_map[0] as usize];
    // Corner 0 is in faces 0 (z=0), 2 (y=0), 4 (x=0): mean of 0, 0.4, 0.8.
    assert!((c0.x - 0.4).abs() < 1e-6, "{c0}");
}

#[test]
fn weld_epsilon_controls_merging() {
    let m = Mesh::new(
        vec![
            DVec3::ZERO,
            DVec3::X,
            DVec3::Y,
            DVec3::new(1e-3, 0.0, 0.0),
            DVec3::new(1.0, 1.0, 0.0),
        ],
        vec![[0, 1, 2], [3, 4, 2]],
    );
    // Diagonal sqrt(2): 1e-3 apart is merged at epsilon 1e-3 but not at 1e-7.
    let tight = clean(&m, &CleanOptions::default());
    assert_eq!(tight.mesh.n_vertices(), 5);
    let loose = clean(
        &m,
        &CleanOptions {
            weld_epsilon: 1e-3,
            ..Default::default()
        },
    );
    assert_eq!(loose.mesh.n_vertices(), 4);
    assert_eq!(loose.vertex_map[3], loose.vertex_map[0]);
    // Negative epsilon: no welding at all, not even exact duplicates.
    let dup = Mesh::new(
        vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::ZERO],
        vec![[0, 1, 2], [3, 1, 2]],
    );
    let none = clean(
        &dup,
        &CleanOptions {
            weld_epsilon: -1.0,
            ..Default::default()
        },
    );
    assert_eq!(none.mesh.n_vertices(), 4);
    let exact = clean(
        &dup,
        &CleanOptions {
            weld_epsilon: 0.0,
            ..Default::default()
        },
    );
    assert_eq!(exact.mesh.n_vertices(), 3);
    // ... and then the two faces are duplicates: one is dropped.
    assert_eq!(exact.mesh.n_faces(), 1);
    assert_eq!(exact.face_map, vec![0]);
}

#[test]
fn weld_map_finds_pairs_across_cell_boundaries() {
    // Points straddling a grid cell boundary at 0 must merge.
    let eps = 0.1;
    let v = vec![
        DVec3::new(-0.01, 0.0, 0.0),
        DVec3::new(0.01, 0.0, 0.0),
        DVec3::new(0.2, 0.0, 0.0),
    ];
    let (map, reps) = clean::weld_map(&v, eps);
    assert_eq!(map, vec![0, 0, 1]);
    assert_eq!(reps, vec![0, 2]);
}

/// An `n x n` grid of quads (two triangles each) in the plane z = 0, unit spacing.
fn grid(n: u32) -> Mesh {
    let (v, f) = stablescore_mesh::ops::primitives::grid(n as usize + 1, n as usize + 1, 1.0, 1.0);
    Mesh::new(v, f)
}

#[test]
fn open_grid_has_one_boundary_loop() {
    let n = 5;
    let r = topology_report(&grid(n));
    assert_eq!(r.boundary_loops.len(), 1);
    let lp = &r.boundary_loops[0];
    assert_eq!(lp.len(), 4 * n as usize);
    // Every loop vertex is on the border of the grid, and all are distinct.
    let mut sorted = lp.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(sorted.len(), lp.len());
    for &k in lp {
        let (i, j) = (k % (n + 1), k / (n + 1));
        assert!(i == 0 || j == 0 || i == n || j == n);
    }
    // Consecutive loop vertices are grid neighbours (the loop is a closed chain).
    for w in 0..lp.len() {
        let (a, b) = (lp[w], lp[(w + 1) % lp.len()]);
        let (ai, aj, bi, bj) = (a % (n + 1), a / (n + 1), b % (n + 1), b / (n + 1));
        assert_eq!(ai.abs_diff(bi) + aj.abs_diff(bj), 1, "{a} -> {b}");
    }
    assert!(r.is_manifold());
    assert!(!r.is_watertight());
    assert_eq!(r.euler_characteristic(), 1);
    assert_eq!(r.n_components, 1);
}

#[test]
fn three_faces_on_one_edge_are_non_manifold() {
    let m = Mesh::new(
        vec![
            DVec3::ZERO,
            DVec3::X,
            DVec3::Y,
            DVec3::new(0.5, -1.0, 0.0),
            DVec3::new(0.5, 0.0, 1.0),
        ],
        vec![[0, 1, 2], [1, 0, 3], [0, 1, 4]],
    );
    let r = topology_report(&m);
    assert_eq!(r.non_manifold_edges, vec![[0, 1]]);
    assert!(!r.is_manifold());
    assert!(!r.is_watertight());
}

#[test]
fn bow_tie_vertex_is_non_manifold() {
    let m = Mesh::new(
        vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::NEG_X, DVec3::NEG_Y],
        vec![[0, 1, 2], [0, 3, 4]],
    );
    let r = topology_report(&m);
    assert_eq!(r.non_manifold_vertices, 1);
    assert!(r.non_manifold_edges.is_empty());
    // Faces sharing only a vertex are one component.
    assert_eq!(r.n_components, 1);
}

#[test]
fn two_separate_triangles_are_two_components() {
    let m = Mesh::new(
        vec![
            DVec3::ZERO,
            DVec3::X,
            DVec3::Y,
            DVec3::Z,
            DVec3::new(1.0, 0.0, 1.0),
            DVec3::new(0.0, 1.0, 1.0),
            DVec3::splat(9.0),
        ],
        vec![[0, 1, 2], [3, 4, 5]],
    );
    let r = topology_report(&m);
    assert_eq!(r.n_components, 2);
    assert_eq!(r.component_of_face, vec![0, 1]);
    assert_eq!(r.unreferenced_vertices, 1);
    assert_eq!(r.boundary_loops.len(), 2);
    // Vertex components count the isolated vertex too.
    let (nc, labels) = connected_components(m.n_vertices(), &m.f);
    assert_eq!(nc, 3);
    assert_eq!(labels, vec![0, 0, 0, 1, 1, 1, 2]);
    assert_eq!(face_components(m.n_vertices(), &m.f), (2, vec![0, 1]));
}

#[test]
fn degenerate_duplicate_and_unreferenced_are_counted_and_dropped() {
    let m = Mesh::new(
        vec![
            DVec3::ZERO,
            DVec3::X,
            DVec3::Y,
            DVec3::new(2.0, 0.0, 0.0),
            DVec3::splat(7.0),
        ],
        vec![
            [0, 1, 2],
            [2, 1, 0], // duplicate (flipped)
            [0, 1, 1], // repeated index
            [0, 1, 3], // collinear: zero area
            [1, 2, 0], // duplicate (rotated)
        ],
    );
    let r = topology_report(&m);
    assert_eq!(r.degenerate_faces, 2);
    assert_eq!(r.duplicate_faces, 2);
    assert_eq!(r.unreferenced_vertices, 1);
    let c = clean(&m, &CleanOptions::default());
    assert_eq!(c.mesh.f, vec![[0, 1, 2]]);
    assert_eq!(c.face_map, vec![0]);
    assert_eq!(c.mesh.n_vertices(), 3);
    assert_eq!(c.vertex_map, vec![0, 1, 2, u32::MAX, u32::MAX]);
    // Keeping everything: only welding happens (nothing to weld here).
    let keep = clean(
        &m,
        &CleanOptions {
            drop_degenerate: false,
            drop_duplicate: false,
            drop_unreferenced: false,
            ..Default::default()
        },
    );
    assert_eq!(keep.mesh.f, m.f);
    assert_eq!(keep.vertex_map, vec![0, 1, 2, 3, 4]);
    assert_eq!(keep.report.duplicate_faces, 2);
}

#[test]
fn inconsistent_orientation_is_reported() {
    let m = Mesh::new(
        vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::ONE],
        vec![[0, 1, 2], [1, 2, 3]],
    );
    assert_eq!(topology_report(&m).inconsistent_edges, 1);
    let m = Mesh::new(
        vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::ONE],
        vec![[0, 1, 2], [2, 1, 3]],
    );
    assert_eq!(topology_report(&m).inconsistent_edges, 0);
}

#[test]
fn keep_largest_component_with_attributes() {
    // A 2x2 grid (8 faces) plus a far-away triangle, with colours and a skin.
    let mut m = grid(2);
    let off = m.n_vertices() as u32;
    m.v.extend([
        DVec3::splat(10.0),
        DVec3::new(11.0, 10.0, 10.0),
        DVec3::new(10.0, 11.0, 10.0),
    ]);
    m.f.insert(0, [off, off + 1, off + 2]);
    let n = m.n_vertices();
    m.color = Some((0..n).map(|i| Vec3::splat(i as f32)).collect());
    m.skin = Some(Skin {
        joint_names: vec!["j".into()],
        parents: vec![None],
        inverse_bind: vec![glam::DMat4::IDENTITY],
        joints: vec![[0; 4]; n],
        weights: (0..n).map(|i| [i as f32, 0.0, 0.0, 0.0]).collect(),
    });
    let (big, map) = keep_largest_component(&m);
    assert_eq!(big.n_faces(), 8);
    assert_eq!(big.n_vertices(), 9);
    assert_eq!(&map[9..], &[u32::MAX; 3]);
    for (i, &mi) in map.iter().enumerate().take(9) {
        assert_eq!(mi, i as u32);
        assert_eq!(big.color.as_ref().unwrap()[i].x, i as f32);
        assert_eq!(big.skin.as_ref().unwrap().weights[i][0], i as f32);
    }
    assert_eq!(big.f, grid(2).f);
    assert!(stablescore_mesh::io::validate(&big).is_ok());
}

#[test]
fn remove_unreferenced_compacts_uvs() {
    let mut m = Mesh::new(
        vec![DVec3::splat(5.0), DVec3::ZERO, DVec3::X, DVec3::Y],
        vec![[1, 2, 3]],
    );
    m.uv = Some(vec![Vec2::splat(9.0), Vec2::ZERO, Vec2::X, Vec2::Y]);
    m.f_uv = Some(vec![[1, 2, 3]]);
    let (out, map) = clean::remove_unreferenced(&m);
    assert_eq!(map, vec![u32::MAX, 0, 1, 2]);
    assert_eq!(out.f, vec![[0, 1, 2]]);
    assert_eq!(out.uv.unwrap(), vec![Vec2::ZERO, Vec2::X, Vec2::Y]);
    assert_eq!(out.f_uv.unwrap(), vec![[0, 1, 2]]);
}

#[test]
fn weld_map_matches_brute_force_properties() {
    // Clustered random points: each point must be within eps of its representative,
    // and representatives must be pairwise farther apart than eps (the search is
    // complete, so no point became a representative while one was in reach).
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut rnd = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let eps = 0.05;
    let mut v = Vec::new();
    for _ in 0..150 {
        let c = DVec3::new(rnd(), rnd(), rnd()) * 2.0 - 1.0;
        for _ in 0..4 {
            v.push(c + (DVec3::new(rnd(), rnd(), rnd()) - 0.5) * 0.06);
        }
    }
    let (map, reps) = clean::weld_map(&v, eps);
    assert!(reps.len() < v.len());
    for (i, &r) in map.iter().enumerate() {
        assert!(v[reps[r as usize] as usize].distance(v[i]) <= eps);
    }
    for a in 0..reps.len() {
        for b in a + 1..reps.len() {
            let d = v[reps[a] as usize].distance(v[reps[b] as usize]);
            assert!(d > eps, "representatives {a}, {b} only {d} apart");
        }
    }
}
