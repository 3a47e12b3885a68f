//! Small dense 3x3 helpers: the mesh crate's [`stablescore_mesh::linalg`] (one home for
//! the symmetric eigen-decomposition and the polar decomposition), re-exported under the
//! names the rig code uses.

pub use stablescore_mesh::linalg::{polar_rotation, sym_eigen3};
