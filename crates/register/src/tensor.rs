//! Host <-> tensor conversions used by the loss terms and the registration loop: one home
//! for the `[n, 3]` point, index and `[F, 3, 3]` matrix tensors built from host data.
//! Everything goes to the device as `f32` (the optimisation's precision); host copies
//! come back as `f64`.

use burn::tensor::{Device, Int, Tensor, TensorData};
use glam::DVec3;

/// `[n, 3]` tensor of the points `p`.
pub fn points(p: &[DVec3], device: &Device) -> Tensor<2> {
    let data: Vec<f32> = p
        .iter()
        .flat_map(|q| [q.x as f32, q.y as f32, q.z as f32])
        .collect();
    Tensor::<2>::from_data(TensorData::new(data, [p.len(), 3]), device)
}

/// Host copy of an `[n, 3]` tensor.
pub fn to_points(t: &Tensor<2>) -> Vec<DVec3> {
    let d: Vec<f64> = t.to_data().iter::<f64>().collect();
    d.chunks_exact(3)
        .map(|c| DVec3::new(c[0], c[1], c[2]))
        .collect()
}

/// `[n]` index tensor.
pub fn indices(idx: &[u32], device: &Device) -> Tensor<1, Int> {
    let data: Vec<i64> = idx.iter().map(|&i| i as i64).collect();
    Tensor::<1, Int>::from_data(TensorData::new(data, [idx.len()]), device)
}

/// A float tensor of the given shape from `f64` host values (`values.len()` must equal the
/// product of `shape`).
pub fn floats<const D: usize>(values: &[f64], shape: [usize; D], device: &Device) -> Tensor<D> {
    let data: Vec<f32> = values.iter().map(|&x| x as f32).collect();
    Tensor::<D>::from_data(TensorData::new(data, shape), device)
}

/// `[F, 3, 3]` tensor of `F` row-major 3x3 matrices (`m.len() == 9 F`).
pub fn mat3s(m: &[f64], device: &Device) -> Tensor<3> {
    floats(m, [m.len() / 9, 3, 3], device)
}

/// `[F, 3, 3]` identity matrices (the undeformed Jacobians).
pub fn identity_jacobians(n_faces: usize, device: &Device) -> Tensor<3> {
    let mut m = vec![0.0; 9 * n_faces];
    for f in 0..n_faces {
        m[9 * f] = 1.0;
        m[9 * f + 4] = 1.0;
        m[9 * f + 8] = 1.0;
    }
    mat3s(&m, device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_shapes() {
        let device = Device::flex();
        let p = vec![DVec3::new(1.0, -2.0, 0.5), DVec3::new(0.25, 3.0, -1.0)];
        let t = points(&p, &device);
        assert_eq!(t.dims(), [2, 3]);
        assert_eq!(to_points(&t), p);
        let i = indices(&[4, 0, 7], &device);
        let got: Vec<i64> = i.to_data().iter::<i64>().collect();
        assert_eq!(got, vec![4, 0, 7]);
        let eye = identity_jacobians(2, &device);
        assert_eq!(eye.dims(), [2, 3, 3]);
        let e: Vec<f64> = eye.to_data().iter::<f64>().collect();
        assert_eq!(&e[9..], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let m = mat3s(&(0..18).map(f64::from).collect::<Vec<_>>(), &device);
        // Row-major: element [1, 2, 0] is 9 + 6.
        let v: Vec<f64> = m
            .slice([1..2, 2..3, 0..1])
            .to_data()
            .iter::<f64>()
            .collect();
        assert_eq!(v, vec![15.0]);
    }
}
