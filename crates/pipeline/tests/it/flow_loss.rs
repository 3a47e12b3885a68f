//! The rendered-flow loss: zero at the deformation the flow describes, positive elsewhere,
//! gradients equal to finite differences, and the perspective projection matches the camera.

use burn::tensor::{Device, Tensor, TensorData};
use glam::DVec3;
use stablescore_mesh::ops::primitives::icosphere;
use stablescore_pipeline::{FlowLoss, FlowTarget};
use stablescore_register::Loss;
use stablescore_render::{BACKGROUND, Camera, Projection, RigConfig, ViewRig, rasterize};

fn tensor(p: &[DVec3], device: &Device) -> Tensor<2> {
    let d: Vec<f32> = p
        .iter()
        .flat_map(|q| [q.x as f32, q.y as f32, q.z as f32])
        .collect();
    Tensor::from_data(TensorData::new(d, [p.len(), 3]), device)
}

/// A smooth non-rigid deformation (stretch, bend, shift).
fn deform(p: DVec3) -> DVec3 {
    DVec3::new(
        1.2 * p.x + 0.1 * p.y * p.y,
        0.9 * p.y + 0.05,
        p.z + 0.15 * p.x * p.y,
    )
}

/// Mesh, cameras, rasters and flow targets of the test scene.
type Setup = (
    Vec<DVec3>,
    Vec<[u32; 3]>,
    Vec<Camera>,
    Vec<stablescore_render::Raster>,
    Vec<FlowTarget>,
);

/// Sphere, cameras, rasters and the exact flow targets of `deform` (per pixel: the
/// bary-interpolated displacement of the projected corners, i.e. what the loss renders).
fn setup() -> Setup {
    let (v, f) = icosphere(2);
    let m = stablescore_mesh::Mesh::new(v.clone(), f.clone());
    let cfg = RigConfig {
        width: 48,
        height: 48,
        ..Default::default()
    };
    let rig = ViewRig::for_meshes(&[&m], &[(0.0, 0.0), (90.0, 20.0)], &cfg).unwrap();
    // Plus an orthographic view: the loss handles both projections in one batch.
    let mut cameras = rig.cameras.clone();
    cameras.push(
        Camera::look_at(
            DVec3::new(1.0, 0.8, 4.0),
            DVec3::ZERO,
            DVec3::Y,
            Projection::Orthographic {
                half_height: 1.6,
                near: 0.1,
                far: 10.0,
            },
            48,
            40,
        )
        .unwrap(),
    );
    let moved: Vec<DVec3> = v.iter().map(|&p| deform(p)).collect();
    let mut rasters = Vec::new();
    let mut targets = Vec::new();
    for cam in &cameras {
        let r = rasterize(&v, &f, cam);
        let n = (r.width * r.height) as usize;
        let mut flow = vec![[0.0f32; 2]; n];
        let mut weight = vec![0.0f32; n];
        for p in 0..n {
            if r.face[p] == BACKGROUND {
                continue;
            }
            let face = f[r.face[p] as usize];
            let (mut dx, mut dy) = (0.0, 0.0);
            for k in 0..3 {
                let a = cam.project(v[face[k] as usize]);
                let b = cam.project(moved[face[k] as usize]);
                dx += r.bary[p][k] as f64 * (b.x - a.x);
                dy += r.bary[p][k] as f64 * (b.y - a.y);
            }
            flow[p] = [dx as f32, dy as f32];
            weight[p] = 1.0;
        }
        targets.push(FlowTarget {
            width: r.width as usize,
            height: r.height as usize,
            flow,
            weight,
        });
        rasters.push(r);
    }
    (v, f, cameras, rasters, targets)
}

#[test]
fn loss_vanishes_at_the_described_deformation_and_not_elsewhere() {
    let device = Device::flex();
    let (v, f, cams, rasters, targets) = setup();
    let loss = FlowLoss::new(&v, &f, &cams, &rasters, &targets, 100_000).unwrap();
    assert_eq!(loss.pixels_per_view().len(), 3);
    assert!(loss.pixels_per_view().iter().all(|&n| n > 200));
    let moved: Vec<DVec3> = v.iter().map(|&p| deform(p)).collect();
    let at_goal = loss.loss(&tensor(&moved, &device), 0).into_scalar::<f64>();
    let at_rest = loss.loss(&tensor(&v, &device), 0).into_scalar::<f64>();
    assert!(
        at_goal < 1e-5,
        "loss at the described deformation: {at_goal}"
    );
    assert!(
        at_rest > 1e-2,
        "loss at rest should be clearly positive: {at_rest}"
    );
    // Subsampling keeps the value (regular subsample of a smooth residual).
    let sub = FlowLoss::new(&v, &f, &cams, &rasters, &targets, 100).unwrap();
    assert!(sub.pixels_per_view().iter().all(|&n| n <= 100));
    let at_rest_sub = sub.loss(&tensor(&v, &device), 0).into_scalar::<f64>();
    assert!(
        (at_rest_sub - at_rest).abs() < 0.2 * at_rest,
        "{at_rest_sub} vs {at_rest}"
    );
}

#[test]
fn gradient_matches_finite_differences() {
    let plain = Device::flex();
    let device = Device::flex().autodiff();
    let (v, f, cams, rasters, targets) = setup();
    let loss = FlowLoss::new(&v, &f, &cams, &rasters, &targets, 100_000).unwrap();
    let loss_plain = FlowLoss::new(&v, &f, &cams, &rasters, &targets, 100_000).unwrap();
    // Evaluate half-way, where no residual is near the kink of |.|.
    let x0: Vec<DVec3> = v.iter().map(|&p| p.lerp(deform(p), 0.5)).collect();
    let x = tensor(&x0, &device).require_grad();
    let g = loss.loss(&x, 0).backward();
    let grad: Vec<f64> = x.grad(&g).unwrap().into_data().iter::<f64>().collect();
    let h = 1e-3;
    let (mut num, mut den) = (0.0, 0.0);
    for i in (0..x0.len() * 3).step_by(5) {
        let eval = |d: f64| {
            let mut xx = x0.clone();
            xx[i / 3][i % 3] += d;
            loss_plain
                .loss(&tensor(&xx, &plain), 0)
                .into_scalar::<f64>()
        };
        let fd = (eval(h) - eval(-h)) / (2.0 * h);
        num += (fd - grad[i]).powi(2);
        den += fd * fd;
    }
    assert!(den > 1e-8, "vacuous: gradient is zero");
    let rel = (num / den).sqrt();
    assert!(rel < 0.05, "relative gradient error {rel}");
}
