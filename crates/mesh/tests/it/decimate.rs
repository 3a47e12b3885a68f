//! Decimation: closed surfaces stay closed manifolds of the same genus, vertices are input
//! vertices, borders keep their vertices, the face budget is met, bad input is an error.

use glam::DVec3;
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::{connected_components, topology_report};
use stablescore_mesh::decimate::{DecimateOptions, decimate};

use crate::common::decimate_to;
use stablescore_mesh::ops::primitives::{grid, icosphere};
use stablescore_mesh::ops::{edges, face_areas};

#[test]
fn sphere_stays_a_closed_sphere_within_budget() {
    let (v, f) = icosphere(4); // 5120 faces
    let d = decimate_to(&v, &f, 800);
    assert!(
        d.faces.len() <= 800 && d.faces.len() >= 700,
        "{}",
        d.faces.len()
    );
    let pv = d.vertices(&v);
    // Every proxy vertex is an input vertex: on the unit sphere.
    assert!(pv.iter().all(|p| (p.length() - 1.0).abs() < 1e-12));
    let m = Mesh::new(pv.clone(), d.faces.clone());
    let topo = topology_report(&m);
    assert!(topo.is_watertight() && topo.is_manifold(), "{topo:?}");
    let e = edges(&d.faces).len() as i64;
    assert_eq!(
        pv.len() as i64 - e + d.faces.len() as i64,
        2,
        "Euler characteristic"
    );
    assert!(face_areas(&pv, &d.faces).iter().all(|&a| a > 1e-6));
    // Outward orientation kept: the signed volume stays positive and close to the sphere's.
    let vol: f64 = d
        .faces
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| pv[i as usize]);
            a.dot(b.cross(c)) / 6.0
        })
        .sum();
    assert!(vol > 0.9 * 4.0 / 3.0 * std::f64::consts::PI * 0.95, "{vol}");
}

#[test]
fn open_grid_keeps_its_border_and_components_survive() {
    let (v, f) = grid(30, 30, 1.0 / 29.0, 1.0 / 29.0);
    // A second component: a small sphere beside the grid.
    let (sv, sf) = icosphere(1);
    let mut v2 = v.clone();
    let off = v2.len() as u32;
    v2.extend(sv.iter().map(|p| *p * 0.1 + DVec3::new(2.0, 0.0, 0.0)));
    let mut f2 = f.clone();
    f2.extend(sf.iter().map(|t| t.map(|i| i + off)));
    let d = decimate_to(&v2, &f2, 300);
    let border: Vec<u32> = (0..900u32)
        .filter(|&i| {
            let p = v[i as usize];
            p.x < 1e-9 || p.y < 1e-9 || p.x > 1.0 - 1e-9 || p.y > 1.0 - 1e-9
        })
        .collect();
    for b in &border {
        assert!(d.kept.contains(b), "border vertex {b} removed");
    }
    let (n_comp, _) = connected_components(d.kept.len(), &d.faces);
    assert_eq!(n_comp, 2);
    assert!(d.faces.len() < f2.len() / 2, "{}", d.faces.len());
}

#[test]
fn bad_input_is_an_error() {
    let v = vec![DVec3::ZERO, DVec3::X, DVec3::Y];
    assert!(decimate(&v, &[[0, 1, 5]], &DecimateOptions::default()).is_err());
    let nan = vec![DVec3::ZERO, DVec3::X, DVec3::new(f64::NAN, 0.0, 0.0)];
    assert!(decimate(&nan, &[[0, 1, 2]], &DecimateOptions::default()).is_err());
}
