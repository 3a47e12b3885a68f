//! Triangle meshes for Stable-SCore: the `V` (n x 3) / `F` (m x 3) representation,
//! file I/O (OBJ, OFF, PLY, glTF/GLB), cleaning, differential operators (NJF-style
//! gradient operator, cotangent Laplacian, mass matrix, tangent bases), geodesics,
//! and spatial queries (BVH closest point, k-nearest neighbours).
//!
//! Nothing here depends on Burn: every later stage (render, 2D correspondence,
//! registration) builds on this crate.

pub mod bvh;
pub mod clean;
pub mod decimate;
pub mod error;
pub mod geodesic;
pub mod io;
pub mod knn;
pub mod linalg;
pub mod mesh;
pub mod ops;
pub mod sample;
pub mod spectral;
pub mod subdivide;
pub mod zoomout;

pub use error::{MeshError, MeshErrorKind};
pub use mesh::{Mesh, Skin};
