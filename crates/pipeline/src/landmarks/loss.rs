//! The landmark term: the distance from each deformed source landmark to its target point.
//!
//! ```text
//! x_m    = sum_k b_mk Phi_{c_mk}                       (the landmark on the deformed source)
//! L_lm   = sum_m w_m rho(|x_m - y_m|),   rho(d) = sqrt(d^2 + eps^2) - eps
//! ```
//!
//! `c_mk`, `b_mk` are the corners and barycentrics of landmark `m` on the registration's
//! (cleaned) source, `y_m` its target point, `w_m` its weight over the landmarks' count
//! (1, or `wrong_weight` for one the check found wrong). Distances are in the target's
//! unit frame, so the term is the mean landmark distance there.

use burn::tensor::{Int, Tensor, TensorData};
use glam::DVec3;
use stablescore_mesh::bvh::Bvh;
use stablescore_mesh::geodesic::SurfacePoint;
use stablescore_register::{Loss, Registrar};

pub struct LandmarkLoss {
    /// Per corner `k`, the `[M]` vertex indices.
    corners: [Tensor<1, Int>; 3],
    /// Per corner `k`, the `[M, 1]` barycentrics.
    bary: [Tensor<2>; 3],
    /// `[M, 3]` target points.
    goal: Tensor<2>,
    /// `[M]` weights.
    weight: Tensor<1>,
    eps: f64,
}

impl LandmarkLoss {
    /// `points` on the registration's source (unit frame), `goals` in the target's unit
    /// frame, one weight each (divided by the count here).
    pub fn new(
        points: &[SurfacePoint],
        faces: &[[u32; 3]],
        goals: &[DVec3],
        weights: &[f64],
        eps: f64,
        device: &burn::prelude::Device,
    ) -> anyhow::Result<Self> {
        let m = points.len();
        anyhow::ensure!(
            m > 0 && goals.len() == m && weights.len() == m,
            "landmark term: {m} points, {} goals, {} weights",
            goals.len(),
            weights.len()
        );
        let mut idx = [
            Vec::with_capacity(m),
            Vec::with_capacity(m),
            Vec::with_capacity(m),
        ];
        let mut bary = [
            Vec::with_capacity(m),
            Vec::with_capacity(m),
            Vec::with_capacity(m),
        ];
        for &(face, b) in points {
            let f = faces
                .get(face as usize)
                .ok_or_else(|| anyhow::anyhow!("landmark term: face {face} out of range"))?;
            for k in 0..3 {
                idx[k].push(f[k] as i64);
                bary[k].push(b[k] as f32);
            }
        }
        let goal: Vec<f32> = goals
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        let w: Vec<f32> = weights.iter().map(|w| (w / m as f64) as f32).collect();
        let ints = |v: Vec<i64>| Tensor::<1, Int>::from_data(TensorData::new(v, [m]), device);
        let col = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [m, 1]), device);
        let [i0, i1, i2] = idx;
        let [b0, b1, b2] = bary;
        Ok(Self {
            corners: [ints(i0), ints(i1), ints(i2)],
            bary: [col(b0), col(b1), col(b2)],
            goal: Tensor::<2>::from_data(TensorData::new(goal, [m, 3]), device),
            weight: Tensor::<1>::from_data(TensorData::new(w, [m]), device),
            eps,
        })
    }

    /// The term for `reg`: `source_points` in the frame of the mesh `reg` registers (the
    /// stage's source: the proxy, the mid-resolution mesh or the source itself; each point
    /// is put on its closest point of that surface, as the stages carry the other guidance),
    /// `target_points` in the target's frame.
    pub fn for_registrar(
        reg: &Registrar,
        source_points: &[DVec3],
        target_points: &[DVec3],
        weights: &[f64],
        eps: f64,
        device: &burn::prelude::Device,
    ) -> anyhow::Result<Self> {
        let (sv, sf) = (reg.source_vertices(), reg.source_faces());
        let bvh = Bvh::new(sv, sf)?;
        let (sfr, tfr) = (reg.source_frame(), reg.target_frame());
        let points: Vec<SurfacePoint> = source_points
            .iter()
            .map(|&p| {
                let hit = bvh.closest_point(sfr.to_unit(p));
                (hit.face, hit.bary)
            })
            .collect();
        let goals: Vec<DVec3> = target_points.iter().map(|&p| tfr.to_unit(p)).collect();
        Self::new(&points, sf, &goals, weights, eps, device)
    }
}

impl Loss for LandmarkLoss {
    fn name(&self) -> &str {
        "landmarks"
    }

    fn loss(&self, phi: &Tensor<2>, _iter: usize) -> Tensor<1> {
        let at = |k: usize| phi.clone().select(0, self.corners[k].clone()) * self.bary[k].clone();
        crate::corr3d::weighted_rho(
            at(0) + at(1) + at(2) - self.goal.clone(),
            &self.weight,
            self.eps,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::prelude::Device;

    /// Two landmarks on a two-triangle mesh of four vertices.
    fn setup(dev: &Device) -> (LandmarkLoss, Vec<f32>) {
        let faces = [[0u32, 1, 2], [1, 3, 2]];
        let points = [(0u32, [0.2, 0.3, 0.5]), (1u32, [0.6, 0.1, 0.3])];
        let goals = [DVec3::new(0.4, -0.2, 0.3), DVec3::new(1.0, 1.5, -0.5)];
        let loss = LandmarkLoss::new(&points, &faces, &goals, &[1.0, 0.5], 0.05, dev).unwrap();
        let phi = vec![
            0.0f32, 0.0, 0.0, 1.0, 0.1, 0.0, 0.2, 1.0, 0.3, 1.1, 0.9, -0.4,
        ];
        (loss, phi)
    }

    fn value(loss: &LandmarkLoss, phi: &[f32], dev: &Device) -> f64 {
        let t = Tensor::<2>::from_data(TensorData::new(phi.to_vec(), [4, 3]), dev);
        loss.loss(&t, 0).into_scalar::<f64>()
    }

    #[test]
    fn value_is_the_weighted_mean_distance_of_the_barycentric_points() {
        let dev = Device::flex();
        let (loss, phi) = setup(&dev);
        // By hand: landmark 1 = 0.2 v0 + 0.3 v1 + 0.5 v2 = (0.4, 0.53, 0.15); landmark 2 =
        // 0.6 v1 + 0.1 v3 + 0.3 v2 = (0.77, 0.45, 0.05).
        let v = |i: usize| {
            DVec3::new(
                phi[3 * i] as f64,
                phi[3 * i + 1] as f64,
                phi[3 * i + 2] as f64,
            )
        };
        let x1 = v(0) * 0.2 + v(1) * 0.3 + v(2) * 0.5;
        let x2 = v(1) * 0.6 + v(3) * 0.1 + v(2) * 0.3;
        assert!(x1.distance(DVec3::new(0.4, 0.53, 0.15)) < 1e-6, "{x1}");
        assert!(x2.distance(DVec3::new(0.77, 0.45, 0.05)) < 1e-6, "{x2}");
        let rho = |d: f64| (d * d + 0.05 * 0.05).sqrt() - 0.05;
        let want = (rho(x1.distance(DVec3::new(0.4, -0.2, 0.3)))
            + 0.5 * rho(x2.distance(DVec3::new(1.0, 1.5, -0.5))))
            / 2.0;
        let got = value(&loss, &phi, &dev);
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let dev = Device::flex().autodiff();
        let (loss, phi) = setup(&dev);
        let t = Tensor::<2>::from_data(TensorData::new(phi.clone(), [4, 3]), &dev).require_grad();
        let g = loss.loss(&t, 0).backward();
        let grad: Vec<f32> = t.grad(&g).unwrap().to_data().iter::<f32>().collect();
        let plain = Device::flex();
        let (plain_loss, _) = setup(&plain);
        let h = 1e-2f32;
        for i in 0..phi.len() {
            let (mut up, mut down) = (phi.clone(), phi.clone());
            up[i] += h;
            down[i] -= h;
            let fd = (value(&plain_loss, &up, &plain) - value(&plain_loss, &down, &plain))
                / (2.0 * h as f64);
            assert!(
                (fd - grad[i] as f64).abs() < 2e-3,
                "coordinate {i}: finite difference {fd}, autodiff {}",
                grad[i]
            );
        }
        // Vertex 3 carries only landmark 2's barycentric 0.1: its gradient is nonzero.
        assert!(grad[9..12].iter().any(|g| g.abs() > 1e-4), "{grad:?}");
    }

    #[test]
    fn sizes_must_agree() {
        let dev = Device::flex();
        let e = LandmarkLoss::new(
            &[(0, [1.0, 0.0, 0.0])],
            &[[0, 1, 2]],
            &[],
            &[1.0],
            0.0,
            &dev,
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("1 points, 0 goals"), "{e}");
        let e = LandmarkLoss::new(
            &[(3, [1.0, 0.0, 0.0])],
            &[[0, 1, 2]],
            &[DVec3::ZERO],
            &[1.0],
            0.0,
            &dev,
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("out of range"), "{e}");
    }
}
