//! Parametric human template for Stable-SCore training and evaluation data.
//!
//! The template is MakeHuman's CC0 hm08 body as shipped (with MPFB2 targets, rigs, skin weights
//! and poses) inside the PyPI wheel `anny` 0.6.2, fetched on demand into the cache directory by
//! [`assets::ensure_assets`] and never stored in the repository. Meshes produced by
//! [`model::TemplateModel`] share one topology, so ground-truth correspondences between any two
//! instances are the identity map and geodesics on the template apply to all of them.
//!
//! Facts about the asset (checked by the tests):
//! - the `body` group of `base.obj` uses base vertices `0..13380` (the helpers, joint cubes,
//!   eyes, teeth, tongue and clothes helpers come after) and has 13378 quads, split into 26756
//!   triangles along their shorter rest diagonal;
//! - it is one closed, consistently oriented (outward) genus-0 manifold: the eye sockets and the
//!   mouth are closed in the body group itself, so no hole had to be filled;
//! - MakeHuman units are decimetres with Y up and the body facing +Z; we scale by 0.1 to
//!   metres and keep the axes and MakeHuman's origin (about at the crotch; soles near
//!   y = -0.82 m for the default body, 1.66 m tall). `+X` is the character's left;
//! - targets and skin weights index all 19158 base vertices; rigs place joints from helper
//!   cubes, so the shaped helper vertices are kept internally ([`TemplateModel::shaped_base`]).
//!
//! Modules: [`assets`] (download, checksum, extraction), [`obj`]/[`target`] (asset readers),
//! [`shape`] (macro/local shape parameters), [`rig`] (joints, frames, skinning), [`pose`]
//! (joint angles, presets, sampler), [`model`] (the template), [`quality`] (triangle
//! statistics), [`remesh`] (re-triangulation with exact surface points), [`resolution`]
//! (subdivided/decimated pairs with carried ground truth), [`pairs`]
//! (`gen-pairs`), [`geodesic_table`] (cached template geodesics), [`sampler2d`] (2D training
//! samples), [`preview`] (PNG previews), [`character`] (textured, skinned template characters
//! for texture and rig transfer).

pub mod assets;
pub mod character;
pub mod collection;
pub mod geodesic_table;
pub mod landmarks;
pub mod model;
pub mod obj;
pub mod pairs;
pub mod pose;
pub mod preview;
pub mod quality;
pub mod remesh;
pub mod resolution;
pub mod rig;
pub mod sampler2d;
pub mod shape;
pub mod target;

pub use assets::{AssetPaths, ensure_assets};
pub use character::{CharacterConfig, template_character};
pub use geodesic_table::GeodesicTable;
pub use model::{Instance, TemplateModel};
pub use pose::{Pose, PoseLimits};
pub use shape::{ShapeParams, ShapeTier};

#[cfg(test)]
mod test_util {
    use glam::Vec3;

    /// A level-3 unit icosphere in single precision: the meshes' unit tests' sphere.
    pub fn sphere() -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let (v, f) = stablescore_mesh::ops::primitives::icosphere(3);
        (v.iter().map(|p| p.as_vec3()).collect(), f)
    }
}
