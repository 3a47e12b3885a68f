//! Cameras, view rigs and a parallel CPU rasterizer for Stable-SCore.
//!
//! Source and target meshes are rendered under one fixed set of cameras
//! ([`ViewRig`], azimuths every 60 degrees, elevations within the paper's
//! -30..50 range) to normal or RGB images (512x512 in the paper). The
//! registration reuses the fixed rasterizations: per pixel, [`Raster`] stores the
//! visible face id and the perspective-correct barycentrics of the visible point,
//! from which flow and normal renders of a deforming mesh are differentiable
//! functions of the vertices (with [`Camera::project_jacobian`] for the flow).
//!
//! Modules:
//! - [`camera`]: [`Camera`], [`Projection`], projection and its Jacobian;
//! - [`rig`]: [`ViewRig`], view lists ([`default_views`], [`paper_views`], [`parse_views`]);
//! - [`raster`]: [`rasterize`] (z-buffer, top-left fill rule, near/far clipping,
//!   both sides, banded and parallel);
//! - [`shade`]: camera-space [`normal_map`], [`mask`], depth, Lambert [`rgb`];
//! - [`png`]: 8-bit images and atomic PNG writes;
//! - [`visibility`]: depth tests of 3D points.

pub mod camera;
pub mod error;
pub mod label;
pub mod png;
pub mod raster;
pub mod rig;
pub mod shade;
pub mod visibility;

pub use camera::{Camera, ProjectedPoint, Projection};
pub use error::{RenderError, Result};
pub use label::{draw_label, label_height, label_scale, view_label};
pub use png::{
    Background, depth_image_u8, mask_image, normal_image, rgb_image, save_depth_png, save_mask_png,
    save_normal_png, save_rgb_png, write_png_atomic,
};
pub use raster::{BACKGROUND, Hit, Raster, rasterize, rasterize_mesh, rasterize_views};
pub use rig::{
    RigConfig, RigProjection, ViewRig, bounding_sphere, default_views, paper_views, parse_views,
    view_direction,
};
pub use shade::{Light, depth_image, face_camera, mask, normal_map, normalized_depth, rgb};
pub use visibility::{is_visible, visible_faces, visible_vertices};
