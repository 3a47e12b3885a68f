//! `poisson_solve`: the NJF Poisson solve as a differentiable Burn operation.
//!
//! `Phi = C L_red^-1 (G^T M vec(J))_red + mu` (see [`crate::poisson`]) maps F x 3 x 3
//! Jacobians to n x 3 positions. It is implemented as a backend extension: the forward
//! pass (on any backend: Flex, NdArray and, with the `wgpu` feature, the CubeCL backend)
//! moves `J` to the host, forms the right-hand side and solves with the stored sparse
//! Cholesky factor in f64. The autodiff backend records a hand-written backward step,
//! `dE/dJ = M G L_red^-1 C dE/dPhi`, which reuses the same factor (L and C are symmetric).

// burn-ndarray is deprecated upstream but still one of the two CPU backends we support.
#![allow(deprecated)]

use std::sync::Arc;

use burn::backend::autodiff::{
    Autodiff,
    checkpoint::{base::Checkpointer, strategy::CheckpointStrategy},
    grads::Gradients,
    ops::{Backward, Ops, OpsKind},
};
use burn::backend::tensor::{Device as BackendDevice, FloatTensor};
use burn::backend::{Backend, Dispatch, TensorMetadata, backend_extension, read_sync};
use burn::tensor::{DType, Tensor, TensorData};

use crate::poisson::PoissonSolver;

/// A factored Poisson system shared between the forward call and its backward step.
#[derive(Clone)]
pub struct SharedSolver(pub Arc<PoissonSolver>);

impl std::fmt::Debug for SharedSolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

/// Reads a float primitive to the host as f64.
fn to_host<B: Backend>(t: FloatTensor<B>) -> Vec<f64> {
    let data = read_sync(B::float_into_data(t))
        .unwrap_or_else(|e| panic!("poisson_solve: reading tensor data failed: {e:?}"));
    data.iter::<f64>().collect()
}

/// Uploads host f64 values as a float primitive of the given dtype.
pub(crate) fn from_host<B: Backend>(
    values: Vec<f64>,
    shape: Vec<usize>,
    dtype: DType,
    device: &BackendDevice<B>,
) -> FloatTensor<B> {
    let data = match dtype {
        DType::F64 => TensorData::new(values, shape),
        DType::F32 => TensorData::new(values.into_iter().map(|x| x as f32).collect(), shape),
        other => TensorData::new(values.into_iter().map(|x| x as f32).collect(), shape)
            .convert_dtype(other),
    };
    B::float_from_data(data, device)
}

/// Host forward: F x 3 x 3 Jacobians -> n x 3 positions.
fn forward_host<B: Backend>(jacobians: FloatTensor<B>, solver: &PoissonSolver) -> FloatTensor<B> {
    let device = jacobians.device();
    let dtype = jacobians.dtype();
    let shape = jacobians.shape();
    assert!(
        shape.num_dims() == 3 && shape[0] == solver.n_faces() && shape[1] == 3 && shape[2] == 3,
        "poisson_solve: expected Jacobians of shape [{}, 3, 3], got {:?}",
        solver.n_faces(),
        shape
    );
    let j = to_host::<B>(jacobians);
    let phi = solver.solve_jacobians(&j);
    from_host::<B>(phi, vec![solver.n_vertices(), 3], dtype, &device)
}

/// Host backward: n x 3 gradient -> F x 3 x 3 gradient.
fn backward_host<B: Backend>(grad_phi: FloatTensor<B>, solver: &PoissonSolver) -> FloatTensor<B> {
    let device = grad_phi.device();
    let dtype = grad_phi.dtype();
    let g = to_host::<B>(grad_phi);
    let gj = solver.jacobians_adjoint(&g);
    from_host::<B>(gj, vec![solver.n_faces(), 3, 3], dtype, &device)
}

/// Backend extension providing the Poisson solve. The default body runs on the host and is
/// shared by every concrete backend; `Autodiff` adds the backward step.
#[backend_extension(Flex, NdArray: cfg(feature = "ndarray"), Cube: cfg(feature = "wgpu"), Autodiff)]
pub trait PoissonBackend: Backend {
    /// `Phi = L^-1 G^T M vec(J)`, re-centred per component (see [`crate::poisson`]).
    fn poisson_solve(jacobians: FloatTensor<Self>, solver: SharedSolver) -> FloatTensor<Self> {
        forward_host::<Self>(jacobians, &solver.0)
    }
}

impl PoissonBackend for burn::backend::Flex {}
#[cfg(feature = "ndarray")]
impl PoissonBackend for burn::backend::NdArray {}
#[cfg(feature = "wgpu")]
impl PoissonBackend for burn::backend::Cube {}

#[derive(Debug)]
struct PoissonBackward;

impl<B: Backend> Backward<B, 1> for PoissonBackward {
    type State = SharedSolver;

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [parent] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        if let Some(node) = parent {
            grads.register::<B>(node.id, backward_host::<B>(grad, &ops.state.0));
        }
    }
}

impl<B: Backend + PoissonBackend, C: CheckpointStrategy> PoissonBackend for Autodiff<B, C> {
    fn poisson_solve(jacobians: FloatTensor<Self>, solver: SharedSolver) -> FloatTensor<Self> {
        let guard = jacobians.node();
        match PoissonBackward
            .prepare::<C>([guard])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let out = B::poisson_solve(jacobians.into_primitive(), solver.clone());
                prep.finish(solver, out)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::poisson_solve(jacobians.into_primitive(), solver))
            }
        }
    }
}

/// Differentiable NJF Poisson solve: `jacobians` is `[F, 3, 3]` (`J[f, c, k]` =
/// d phi_c / d x_k), the result is `[n, 3]` vertex positions.
///
/// # Panics
/// If the shape does not match the solver's mesh.
pub fn poisson_solve(jacobians: Tensor<3>, solver: &Arc<PoissonSolver>) -> Tensor<2> {
    let dims = jacobians.dims();
    assert!(
        dims == [solver.n_faces(), 3, 3],
        "poisson_solve: expected Jacobians of shape [{}, 3, 3], got {dims:?}",
        solver.n_faces()
    );
    Tensor::<2>::from_dispatch(<Dispatch as PoissonBackend>::poisson_solve(
        jacobians.into_dispatch(),
        SharedSolver(solver.clone()),
    ))
}
