//! `host_term`: a scalar term evaluated on the host, with its hand-derived gradient, as a
//! differentiable Burn operation.
//!
//! The registration's terms are small per-element formulas (a distance per vertex, a
//! normal per face, a projection per pixel, a 3x3 residual per face). Written as Burn
//! expressions each becomes a dozen graph nodes whose bookkeeping costs more than the
//! maths (the backward pass was 40% of an iteration). A host term computes its value `E`
//! and `dE/dx` in one pass over the host copy of `x` (f64), and enters the graph as one
//! node: the forward returns `[E]`, the backward scales the stored gradient by the
//! upstream one, `dL/dx = dL/dE * dE/dx`. Burn's autodiff still drives the loop: the
//! terms' gradients meet the Poisson op's backward like any other node's.
//!
//! Every term built on it has a finite-difference test of its gradient.

// burn-ndarray is deprecated upstream but still one of the two CPU backends we support.
#![allow(deprecated)]

use std::sync::Arc;

use burn::backend::autodiff::{
    Autodiff,
    checkpoint::{base::Checkpointer, strategy::CheckpointStrategy},
    grads::Gradients,
    ops::{Backward, Ops, OpsKind},
};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, TensorMetadata, backend_extension, read_sync};
use burn::tensor::Tensor;
use glam::DVec3;

use crate::op::from_host;

/// A host term's value and gradient (row-major over the input's shape), shared between the
/// forward call and its backward step.
#[derive(Clone)]
pub struct HostValue {
    pub value: f64,
    pub gradient: Arc<Vec<f64>>,
}

impl std::fmt::Debug for HostValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "HostValue({}, {} entries)",
            self.value,
            self.gradient.len()
        )
    }
}

impl HostValue {
    /// A value with the gradient of `[n, 3]` points (`x`, `y`, `z` of each in turn).
    pub fn of_points(value: f64, gradient: &[DVec3]) -> Self {
        Self {
            value,
            gradient: Arc::new(gradient.iter().flat_map(|g| g.to_array()).collect()),
        }
    }
}

/// Backend extension providing host terms. The default body is shared by every concrete
/// backend (the input only lends its device and dtype); `Autodiff` adds the backward step.
#[backend_extension(Flex, NdArray: cfg(feature = "ndarray"), Cube: cfg(feature = "wgpu"), Autodiff)]
pub trait HostTermBackend: Backend {
    /// `[E]` for the input `x` whose value and gradient the host computed.
    fn host_term(x: FloatTensor<Self>, term: HostValue) -> FloatTensor<Self> {
        from_host::<Self>(vec![term.value], vec![1], x.dtype(), &x.device())
    }
}

impl HostTermBackend for burn::backend::Flex {}
#[cfg(feature = "ndarray")]
impl HostTermBackend for burn::backend::NdArray {}
#[cfg(feature = "wgpu")]
impl HostTermBackend for burn::backend::Cube {}

/// The backward state: the gradient, and the input's shape, dtype and device.
#[derive(Clone, Debug)]
struct HostGrad {
    term: HostValue,
    shape: Vec<usize>,
}

#[derive(Debug)]
struct HostTermBackward;

impl<B: Backend> Backward<B, 1> for HostTermBackward {
    type State = HostGrad;

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [parent] = ops.parents;
        let upstream = grads.consume::<B>(&ops.node);
        let Some(node) = parent else {
            return;
        };
        let dtype = upstream.dtype();
        let device = upstream.device();
        let scale = read_sync(B::float_into_data(upstream))
            .unwrap_or_else(|e| panic!("host_term: reading the upstream gradient failed: {e:?}"))
            .iter::<f64>()
            .next()
            .unwrap_or(0.0);
        let g: Vec<f64> = ops.state.term.gradient.iter().map(|x| x * scale).collect();
        grads.register::<B>(node.id, from_host::<B>(g, ops.state.shape, dtype, &device));
    }
}

impl<B: Backend + HostTermBackend, C: CheckpointStrategy> HostTermBackend for Autodiff<B, C> {
    fn host_term(x: FloatTensor<Self>, term: HostValue) -> FloatTensor<Self> {
        let shape = x.shape().to_vec();
        let guard = x.node();
        match HostTermBackward
            .prepare::<C>([guard])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let out = B::host_term(x.into_primitive(), term.clone());
                prep.finish(HostGrad { term, shape }, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::host_term(x.into_primitive(), term)),
        }
    }
}

/// The term `[E]` of `x`, whose value and gradient (`term.gradient`, row-major over `x`'s
/// shape) the caller computed on the host from `x`'s current values.
///
/// # Panics
/// If the gradient's length is not the number of elements of `x`.
pub fn host_term<const D: usize>(x: &Tensor<D>, term: HostValue) -> Tensor<1> {
    let n: usize = x.dims().iter().product();
    assert_eq!(
        term.gradient.len(),
        n,
        "host_term: a gradient of {} entries for a tensor of {n}",
        term.gradient.len()
    );
    Tensor::<1>::from_dispatch(<Dispatch as HostTermBackend>::host_term(
        x.clone().into_dispatch(),
        term,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    /// `E = sum_i c_i x_i^2` through the op: value and gradient `2 c_i x_i` reach `x`, scaled
    /// by the weight the term is multiplied with downstream, and added to another path's.
    #[test]
    fn the_gradient_reaches_the_input_scaled_by_the_upstream_gradient() {
        let device = Device::flex().autodiff();
        let xs = [0.5f64, -1.0, 2.0, 0.25, 3.0, -0.5];
        let c = [1.0f64, 2.0, 0.5, 4.0, 1.0, 3.0];
        let x = Tensor::<2>::from_data(
            TensorData::new(xs.iter().map(|&v| v as f32).collect::<Vec<_>>(), [2, 3]),
            &device,
        )
        .require_grad();
        let value: f64 = xs.iter().zip(&c).map(|(x, c)| c * x * x).sum();
        let grad: Vec<f64> = xs.iter().zip(&c).map(|(x, c)| 2.0 * c * x).collect();
        let e = host_term(
            &x,
            HostValue {
                value,
                gradient: Arc::new(grad.clone()),
            },
        );
        assert!((e.clone().into_scalar::<f64>() - value).abs() < 1e-4);
        // L = 3 E + sum(x): dL/dx = 6 c x + 1.
        let l = e.mul_scalar(3.0) + x.clone().sum();
        let g: Vec<f64> = x
            .grad(&l.backward())
            .expect("x has a gradient")
            .into_data()
            .iter::<f64>()
            .collect();
        for (got, want) in g.iter().zip(grad.iter().map(|g| 3.0 * g + 1.0)) {
            assert!((got - want).abs() < 1e-4, "{got} vs {want}");
        }
    }

    #[test]
    fn on_a_plain_backend_it_is_the_value() {
        let device = Device::flex();
        let x = Tensor::<2>::zeros([4, 3], &device);
        let e = host_term(&x, HostValue::of_points(2.5, &[DVec3::ONE; 4]));
        assert_eq!(e.dims(), [1]);
        assert!((e.into_scalar::<f64>() - 2.5).abs() < 1e-6);
    }
}
