//! End to end: register a cylinder onto a bent, stretched copy of itself (same mesh and a
//! remeshed variant) and score the correspondence with the geodesic metric.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use burn::tensor::Device;
use glam::DVec3;
use stablescore_mesh::Mesh;
use stablescore_mesh::knn::PointKnn;
use stablescore_register::correspond::project_onto;
use stablescore_register::eval::{EvalSummary, geodesic_errors, summarize};
use stablescore_register::shapes::{bend_stretch, closed_cylinder};
use stablescore_register::{RegisterConfig, Registrar, RunControl, register};

const STRETCH: f64 = 1.2;
const BEND: f64 = 0.2;

/// Source cylinder, deformed target (optionally remeshed) and ground truth (the target
/// vertex nearest to each source vertex's known deformed position).
fn pair(remesh: bool) -> (Mesh, Mesh, Vec<u32>) {
    let (v, f) = closed_cylinder(32, 24, 4.0);
    let (tv, tf) = if remesh {
        closed_cylinder(41, 29, 4.0)
    } else {
        (v.clone(), f.clone())
    };
    let tv: Vec<DVec3> = tv.iter().map(|p| bend_stretch(*p, STRETCH, BEND)).collect();
    let knn = PointKnn::new(&tv).unwrap();
    let gt = v
        .iter()
        .map(|p| knn.nearest(bend_stretch(*p, STRETCH, BEND)).0 as u32)
        .collect();
    (Mesh::new(v, f), Mesh::new(tv, tf), gt)
}

fn score(target: &Mesh, vertices: &[DVec3], gt: &[u32]) -> EvalSummary {
    let pred = project_onto(&target.v, &target.f, vertices, "target").unwrap();
    summarize(&geodesic_errors(&target.v, &target.f, &pred, gt).unwrap())
}

fn run_pair(remesh: bool, iters: usize) -> (EvalSummary, EvalSummary) {
    let (source, target, gt) = pair(remesh);
    let cfg = RegisterConfig {
        iterations: iters,
        ..RegisterConfig::default()
    };
    let res = register(
        &source,
        &target,
        &cfg,
        Device::flex().autodiff(),
        &RunControl::default(),
    )
    .unwrap();
    assert_eq!(res.iterations_run, iters);
    assert_eq!(res.vertices.len(), source.v.len());
    // Rough alignment only (what the optimisation starts from).
    let init: Vec<DVec3> = source
        .v
        .iter()
        .map(|p| res.target_frame.from_unit(res.source_frame.to_unit(*p)))
        .collect();
    (
        score(&target, &init, &gt),
        score(&target, &res.vertices, &gt),
    )
}

/// Registers the pair (remeshed or not) for 1500 iterations: the mean geodesic error
/// ends below `max_mean` and below `max_gain` times the initial one, with PCK@5 above
/// `min_pck5`.
fn registers_well(remesh: bool, max_mean: f64, max_gain: f64, min_pck5: f64) {
    let (init, done) = run_pair(remesh, 1500);
    let what = if remesh { "remeshed" } else { "same mesh" };
    eprintln!("{what}: init {init:?}\n  registered {done:?}");
    assert!(
        done.mean < max_mean,
        "mean geodesic error x100 {}",
        done.mean
    );
    assert!(
        done.mean < max_gain * init.mean,
        "{} vs initial {}",
        done.mean,
        init.mean
    );
    assert!(done.pck5 > min_pck5, "PCK@5 {}", done.pck5);
}

#[test]
fn registers_bent_stretched_cylinder_same_mesh() {
    registers_well(false, 1.5, 0.5, 0.99);
}

#[test]
fn registers_bent_stretched_cylinder_remeshed() {
    registers_well(true, 2.5, 0.6, 0.95);
}

#[test]
#[cfg(feature = "ndarray")]
#[allow(deprecated)] // Device::ndarray(): burn-ndarray is deprecated upstream, still supported.
fn flex_and_ndarray_registrations_agree() {
    let (source, target, _) = pair(false);
    let cfg = RegisterConfig {
        iterations: 20,
        ..RegisterConfig::default()
    };
    let run = |d: Device| {
        register(&source, &target, &cfg, d, &RunControl::default())
            .unwrap()
            .vertices
    };
    let a = run(Device::flex().autodiff());
    let b = run(Device::ndarray().autodiff());
    let scale = target.area().sqrt();
    let diff = a
        .iter()
        .zip(&b)
        .map(|(p, q)| (*p - *q).length() / scale)
        .fold(0.0, f64::max);
    assert!(
        diff < 1e-3,
        "max difference {diff} (relative to sqrt(area))"
    );
}

/// A registrar with the default settings on the CPU; `names` name the meshes in errors.
fn registrar(
    source: &Mesh,
    target: &Mesh,
    names: (&str, &str),
) -> stablescore_register::Result<Registrar> {
    Registrar::new(
        source,
        target,
        RegisterConfig::default(),
        Device::flex().autodiff(),
        names,
    )
}

#[test]
fn stop_flag_returns_the_current_state() {
    let (source, target, _) = pair(false);
    let reg = registrar(&source, &target, ("s", "t")).unwrap();
    let res = reg
        .run(&RunControl {
            stop: Some(Arc::new(AtomicBool::new(true))),
            ..RunControl::default()
        })
        .unwrap();
    assert!(res.stopped_early);
    assert_eq!(res.iterations_run, 0);
    // Nothing optimised: the rough alignment (identity Jacobians).
    for (p, q) in source.v.iter().zip(&res.vertices) {
        let want = res.target_frame.from_unit(res.source_frame.to_unit(*p));
        assert!((want - *q).length() < 1e-4 * res.target_frame.scale);
    }
}

#[test]
fn rejects_meshes_without_faces() {
    let (source, target, _) = pair(false);
    let empty = Mesh::new(source.v.clone(), vec![]);
    let e = registrar(&empty, &target, ("empty.obj", "t"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("empty.obj") && e.contains("no faces"), "{e}");
}
