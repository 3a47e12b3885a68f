//! Geometry loss terms: closed-form values, gradients against finite differences.

use burn::tensor::{Device, Tensor, TensorData};
use glam::{DMat3, DVec3};
use stablescore_register::config::ChamferMetric;
use stablescore_register::loss::{ChamferLoss, Loss, NormalLoss};
use stablescore_register::shapes::{grid, icosphere};
use stablescore_render::{RigConfig, ViewRig};

fn phi_tensor(p: &[DVec3], device: &Device) -> Tensor<2> {
    let d: Vec<f32> = p
        .iter()
        .flat_map(|q| [q.x as f32, q.y as f32, q.z as f32])
        .collect();
    Tensor::<2>::from_data(TensorData::new(d, [p.len(), 3]), device)
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_scalar::<f64>()
}

#[test]
fn chamfer_is_zero_on_the_target_and_matches_a_shift() {
    let (v, f) = icosphere(2);
    let c = ChamferLoss::new(&v, &f, v.clone(), ChamferMetric::Squared, 0.0, 1).unwrap();
    let dev = Device::flex();
    assert!(scalar(c.loss(&phi_tensor(&v, &dev), 0)) < 1e-10);
    // Scaling the unit sphere by 1.1 moves every vertex 0.1 off the surface: both
    // directions see squared distance 0.01 (nearest vertex of the scaled copy is the
    // scaled twin).
    let c = ChamferLoss::new(&v, &f, v.clone(), ChamferMetric::Squared, 0.0, 1).unwrap();
    let scaled: Vec<DVec3> = v.iter().map(|p| *p * 1.1).collect();
    let (a, b) = c.directions(&phi_tensor(&scaled, &dev), 0);
    // Point-to-surface is slightly below 0.1 away from vertices (flat faces are inside).
    let a = scalar(a);
    let b = scalar(b);
    assert!(a > 0.0095 && a <= 0.0100 + 1e-6, "{a}");
    assert!((b - 0.01).abs() < 1e-6, "{b}");
}

#[test]
fn chamfer_l2_metric_is_smoothed_distance() {
    let (v, f) = icosphere(2);
    let c = ChamferLoss::new(&v, &f, v.clone(), ChamferMetric::L2, 1e-3, 1).unwrap();
    let scaled: Vec<DVec3> = v.iter().map(|p| *p * 1.2).collect();
    let (_, b) = c.directions(&phi_tensor(&scaled, &Device::flex()), 0);
    let want = (0.2f64 * 0.2 + 1e-6).sqrt() - 1e-3;
    assert!((scalar(b) - want).abs() < 1e-5);
}

/// Central differences of `loss` at `p` along a fixed pseudo-random direction, compared with
/// the autodiff directional derivative.
fn directional_check(loss: &dyn Loss, p: &[DVec3], iter: usize, what: &str) {
    let dev = Device::flex().autodiff();
    let x = phi_tensor(p, &dev).require_grad();
    let l = loss.loss(&x, iter);
    let g: Vec<f64> = x
        .grad(&l.backward())
        .unwrap()
        .into_data()
        .iter::<f64>()
        .collect();
    let dir: Vec<DVec3> = (0..p.len())
        .map(|i| {
            let s = i as f64;
            DVec3::new((s * 0.7).sin(), (s * 1.3).cos(), (s * 2.1).sin())
        })
        .collect();
    let analytic: f64 = dir
        .iter()
        .enumerate()
        .map(|(i, d)| d.x * g[3 * i] + d.y * g[3 * i + 1] + d.z * g[3 * i + 2])
        .sum();
    let h = 1e-3;
    let at = |s: f64| {
        let q: Vec<DVec3> = p.iter().zip(&dir).map(|(a, d)| *a + *d * s).collect();
        scalar(loss.loss(&phi_tensor(&q, &Device::flex()), iter))
    };
    let fd = (at(h) - at(-h)) / (2.0 * h);
    let rel = (fd - analytic).abs() / fd.abs().max(1e-9);
    assert!(fd.abs() > 1e-4, "{what}: vacuous (fd = {fd})");
    assert!(
        rel < 2e-2,
        "{what}: fd {fd} vs autodiff {analytic} (rel {rel})"
    );
}

#[test]
fn chamfer_gradient_matches_finite_differences() {
    let (v, f) = icosphere(2);
    let target: Vec<DVec3> = v.iter().map(|p| *p * DVec3::new(1.2, 0.9, 1.0)).collect();
    // Matches are refreshed only every 1000 iterations, so the finite differences see the
    // same (constant) matches as the gradient.
    let c = ChamferLoss::new(&target, &f, target.clone(), ChamferMetric::L2, 1e-3, 1000).unwrap();
    c.loss(&phi_tensor(&v, &Device::flex()), 0);
    directional_check(&c, &v, 1, "chamfer l2");
    let c = ChamferLoss::new(&target, &f, target.clone(), ChamferMetric::L2, 1e-3, 1000)
        .unwrap()
        .with_source_surface(v.len(), &f);
    c.loss(&phi_tensor(&v, &Device::flex()), 0);
    directional_check(&c, &v, 1, "chamfer l2 surface");
}

fn rig(meshes: &[(&[DVec3], &[[u32; 3]])]) -> Vec<stablescore_render::Camera> {
    let ms: Vec<stablescore_mesh::Mesh> = meshes
        .iter()
        .map(|(v, f)| stablescore_mesh::Mesh::new(v.to_vec(), f.to_vec()))
        .collect();
    let refs: Vec<&stablescore_mesh::Mesh> = ms.iter().collect();
    let cfg = RigConfig {
        width: 48,
        height: 48,
        ..RigConfig::default()
    };
    ViewRig::for_meshes(&refs, &[(0.0, 0.0), (120.0, 20.0), (240.0, -20.0)], &cfg)
        .unwrap()
        .cameras
}

#[test]
fn normal_loss_of_tilted_plane_is_closed_form() {
    // Source: plane z = 0 (normal +z); target: the same plane tilted by 30 degrees about x,
    // seen from the front. |n_s - n_t|_1 = |0| + |sin 30| + |1 - cos 30|.
    let (v, f) = grid(8, 8);
    let v: Vec<DVec3> = v.iter().map(|p| *p - DVec3::new(0.5, 0.5, 0.0)).collect();
    let tilt = DMat3::from_rotation_x(30f64.to_radians());
    let t: Vec<DVec3> = v.iter().map(|p| tilt * *p).collect();
    let cfg = RigConfig {
        width: 64,
        height: 64,
        ..RigConfig::default()
    };
    let ms = [
        stablescore_mesh::Mesh::new(v.clone(), f.clone()),
        stablescore_mesh::Mesh::new(t.clone(), f.clone()),
    ];
    // Azimuth 0 looks along -z onto the plane (the rig's default front).
    let cams = ViewRig::for_meshes(&[&ms[0], &ms[1]], &[(0.0, 0.0)], &cfg)
        .unwrap()
        .cameras;
    let l = NormalLoss::new(&f, &t, &f, cams, 1);
    let got = scalar(l.loss(&phi_tensor(&v, &Device::flex()), 0));
    let a = 30f64.to_radians();
    let want = a.sin() + (1.0 - a.cos());
    assert!(l.n_pixels() > 100, "pixels {}", l.n_pixels());
    assert!((got - want).abs() < 1e-4, "{got} vs {want}");
}

#[test]
fn normal_loss_gradient_matches_finite_differences() {
    let (v, f) = icosphere(2);
    let target: Vec<DVec3> = v.iter().map(|p| *p * DVec3::new(1.2, 0.9, 1.0)).collect();
    let cams = rig(&[(&v, &f), (&target, &f)]);
    let l = NormalLoss::new(&f, &target, &f, cams, 1000);
    l.loss(&phi_tensor(&v, &Device::flex()), 0);
    directional_check(&l, &v, 1, "normal");
}
