#![allow(deprecated)] // Device::ndarray(): burn-ndarray is deprecated upstream but supported here.
//! The differentiable Poisson solve: finite-difference gradients, reproduction of known
//! meshes, and agreement between the Flex and NdArray backends.

use std::sync::Arc;

use burn::tensor::{Device, Tensor, TensorData};
use glam::DVec3;
use stablescore_register::shapes::{bend_stretch, icosphere};
use stablescore_register::{PoissonSolver, poisson_solve};

fn jac_tensor(j: &[f64], nf: usize, device: &Device) -> Tensor<3> {
    let v: Vec<f32> = j.iter().map(|&x| x as f32).collect();
    Tensor::<3>::from_data(TensorData::new(v, [nf, 3, 3]), device)
}

fn host(t: Tensor<2>) -> Vec<f64> {
    t.into_data().iter::<f64>().collect()
}

/// Positions up to a global translation: subtract the mean.
fn centred(p: &[f64]) -> Vec<f64> {
    let n = p.len() / 3;
    let mut m = [0.0; 3];
    for i in 0..n {
        for c in 0..3 {
            m[c] += p[3 * i + c] / n as f64;
        }
    }
    p.iter().enumerate().map(|(i, x)| x - m[i % 3]).collect()
}

fn sphere(subdiv: u32) -> (Vec<DVec3>, Vec<[u32; 3]>, Arc<PoissonSolver>) {
    let (v, f) = icosphere(subdiv);
    // Squash it a little so faces differ in shape and size.
    let v: Vec<DVec3> = v.iter().map(|p| *p * DVec3::new(1.0, 0.7, 1.3)).collect();
    let s = Arc::new(PoissonSolver::new(&v, &f, "sphere").unwrap());
    (v, f, s)
}

/// A deterministic pseudo-random Jacobian field near the identity.
fn perturbed_jacobians(nf: usize) -> Vec<f64> {
    let mut state = 12345u64;
    let mut rnd = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 33) as f64 / (1u64 << 31) as f64) - 0.5
    };
    (0..nf * 9)
        .map(|i| if i % 9 % 4 == 0 { 1.0 } else { 0.0 } + 0.3 * rnd())
        .collect()
}

fn check_gradient(device: &Device, loss: impl Fn(Tensor<2>) -> Tensor<1>, name: &str) {
    let (_v, f, s) = sphere(1);
    let nf = f.len();
    let j0 = perturbed_jacobians(nf);
    let j = jac_tensor(&j0, nf, device).require_grad();
    let l = loss(poisson_solve(j.clone(), &s));
    let grads = l.backward();
    let g: Vec<f64> = j.grad(&grads).unwrap().into_data().iter::<f64>().collect();

    // Central differences through the same f32 forward. The losses are at most quadratic in
    // J, so central differences are exact for any h up to rounding; a large h keeps f32
    // rounding of the loss small relative to the difference.
    let h = 0.1;
    let eval = |jj: &[f64]| -> f64 {
        let t = jac_tensor(jj, nf, &device.clone().inner());
        loss(poisson_solve(t, &s)).into_scalar::<f64>()
    };
    let mut num = 0.0;
    let mut den = 0.0;
    let mut jj = j0.clone();
    // Every 7th entry (still ~100 entries across all faces and all 9 slots).
    for i in (0..j0.len()).step_by(7) {
        jj[i] = j0[i] + h;
        let lp = eval(&jj);
        jj[i] = j0[i] - h;
        let lm = eval(&jj);
        jj[i] = j0[i];
        let fd = (lp - lm) / (2.0 * h);
        num += (fd - g[i]).powi(2);
        den += fd * fd;
    }
    let rel = (num / den).sqrt();
    assert!(den > 1e-6, "{name}: gradient vanishes, test is vacuous");
    assert!(rel < 1e-3, "{name}: relative gradient error {rel}");
}

#[test]
fn gradient_of_linear_functional_matches_finite_differences() {
    let device = Device::flex().autodiff();
    let (v, _, _) = sphere(1);
    let w: Vec<f32> = (0..v.len() * 3)
        .map(|i| ((i * 31) % 13) as f32 / 13.0 - 0.5)
        .collect();
    let n = v.len();
    let loss = move |phi: Tensor<2>| {
        let wt = Tensor::<2>::from_data(TensorData::new(w.clone(), [n, 3]), &phi.device());
        (phi * wt).sum()
    };
    check_gradient(&device, loss, "sum(w*phi)");
}

#[test]
fn gradient_of_quadratic_matches_finite_differences() {
    let device = Device::flex().autodiff();
    check_gradient(&device, |phi| phi.powi_scalar(2).sum(), "sum(phi^2)");
    #[cfg(feature = "ndarray")]
    check_gradient(
        &Device::ndarray().autodiff(),
        |phi| phi.powi_scalar(2).sum(),
        "sum(phi^2) ndarray",
    );
}

#[test]
fn identity_jacobians_reproduce_source() {
    let (v, f, s) = sphere(2);
    let device = Device::flex();
    let phi = host(poisson_solve(
        jac_tensor(&s.identity_jacobians(), f.len(), &device),
        &s,
    ));
    let mut err: f64 = 0.0;
    for (i, p) in v.iter().enumerate() {
        for c in 0..3 {
            err = err.max((phi[3 * i + c] - p[c]).abs());
        }
    }
    assert!(err < 1e-5, "max error {err}");
}

#[test]
fn deformation_gradients_reproduce_deformed_mesh() {
    let (v, f, s) = sphere(2);
    let target: Vec<DVec3> = v
        .iter()
        .map(|p| bend_stretch(*p, 1.4, 0.6) + DVec3::new(3.0, -1.0, 0.5))
        .collect();
    let j = s.deformation_gradients(&target);
    let phi = centred(&host(poisson_solve(
        jac_tensor(&j, f.len(), &Device::flex()),
        &s,
    )));
    let want: Vec<f64> = target.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    let want = centred(&want);
    let err = phi
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(err < 1e-5, "max error {err}");
    // And the deformation is far from trivial (the test is not vacuous).
    let moved = centred(&v.iter().flat_map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>())
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(moved > 0.3, "deformation too small: {moved}");
}

#[test]
#[cfg(feature = "ndarray")]
fn flex_and_ndarray_agree() {
    let (_, f, s) = sphere(1);
    let j0 = perturbed_jacobians(f.len());
    let run = |device: Device| {
        let j = jac_tensor(&j0, f.len(), &device).require_grad();
        let phi = poisson_solve(j.clone(), &s);
        let out = host(phi.clone().inner());
        let grads = phi.powi_scalar(2).sum().backward();
        let g: Vec<f64> = j.grad(&grads).unwrap().into_data().iter::<f64>().collect();
        (out, g)
    };
    let (pa, ga) = run(Device::flex().autodiff());
    let (pb, gb) = run(Device::ndarray().autodiff());
    let d = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / (1.0 + y.abs()))
            .fold(0.0, f64::max)
    };
    assert!(d(&pa, &pb) < 1e-6, "forward differs {}", d(&pa, &pb));
    assert!(d(&ga, &gb) < 1e-5, "gradient differs {}", d(&ga, &gb));
    assert!(ga.iter().any(|x| x.abs() > 1e-3));
}
