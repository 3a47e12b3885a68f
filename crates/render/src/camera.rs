//! Pinhole and orthographic cameras.
//!
//! Conventions (used by the whole pipeline):
//! - world and camera space are right-handed; the camera looks down its `-Z` axis,
//!   `+Y` is up and `+X` is right (OpenGL `lookAt`);
//! - pixel coordinates have their origin at the top-left image corner, `x` to the
//!   right and `y` down; pixel `(i, j)` (column `i`, row `j`) has its centre at
//!   `(i + 0.5, j + 0.5)`; pixels are square;
//! - `depth` is the positive distance along the viewing axis, `d = -z_cam`.
//!
//! Projection with focal length `s` (pixels) and image centre `(c_x, c_y) = (W/2, H/2)`:
//! - perspective, `s = (H/2) / tan(fov_y/2)`: `x = c_x + s X/d`, `y = c_y - s Y/d`;
//! - orthographic, `s = (H/2) / half_height`: `x = c_x + s X`, `y = c_y - s Y`;
//!
//! where `(X, Y, Z) = view * p` is the camera-space point and `d = -Z`.

use glam::{DMat3, DMat4, DVec3};

use crate::error::{RenderError, Result};

/// How camera space maps to the image plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    /// Pinhole camera with vertical field of view `fov_y_deg` (degrees); points with
    /// depth outside `[near, far]` are clipped.
    Perspective { fov_y_deg: f64, near: f64, far: f64 },
    /// Parallel projection showing `[-half_height, half_height]` vertically (world units);
    /// points with depth outside `[near, far]` are clipped.
    Orthographic {
        half_height: f64,
        near: f64,
        far: f64,
    },
}

impl Projection {
    /// Near clipping depth.
    pub fn near(&self) -> f64 {
        match *self {
            Projection::Perspective { near, .. } | Projection::Orthographic { near, .. } => near,
        }
    }

    /// Far clipping depth.
    pub fn far(&self) -> f64 {
        match *self {
            Projection::Perspective { far, .. } | Projection::Orthographic { far, .. } => far,
        }
    }

    pub fn is_perspective(&self) -> bool {
        matches!(self, Projection::Perspective { .. })
    }

    fn validate(&self) -> Result<()> {
        let (near, far) = (self.near(), self.far());
        match *self {
            Projection::Perspective { fov_y_deg, .. } => {
                if !(fov_y_deg > 0.0 && fov_y_deg < 180.0) {
                    return Err(RenderError::InvalidCamera(format!(
                        "perspective fov_y_deg must be in (0, 180), got {fov_y_deg}"
                    )));
                }
                if near.is_nan() || near <= 0.0 {
                    return Err(RenderError::InvalidCamera(format!(
                        "perspective near plane must be > 0, got {near}"
                    )));
                }
            }
            Projection::Orthographic { half_height, .. } => {
                if !(half_height > 0.0 && half_height.is_finite()) {
                    return Err(RenderError::InvalidCamera(format!(
                        "orthographic half_height must be a positive number, got {half_height}"
                    )));
                }
                if !near.is_finite() {
                    return Err(RenderError::InvalidCamera(format!(
                        "orthographic near plane must be finite, got {near}"
                    )));
                }
            }
        }
        if far.is_nan() || far <= near {
            return Err(RenderError::InvalidCamera(format!(
                "far plane ({far}) must be beyond the near plane ({near})"
            )));
        }
        Ok(())
    }
}

/// A point mapped to the image: pixel coordinates and view depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProjectedPoint {
    /// Column coordinate in pixels (pixel `i` spans `[i, i+1)`).
    pub x: f64,
    /// Row coordinate in pixels, downwards (pixel `j` spans `[j, j+1)`).
    pub y: f64,
    /// Positive distance along the viewing axis, `-z_cam`.
    pub depth: f64,
}

/// A camera: pose (`view`, world -> camera), projection and image size.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Camera centre in world space (for orthographic cameras: the point the view
    /// axis starts from).
    pub eye: DVec3,
    /// Rigid world -> camera transform (right-handed, camera looks down `-Z`).
    pub view: DMat4,
    pub projection: Projection,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// Camera at `eye` looking at `target` with `up` roughly up on screen.
    ///
    /// Errors if the image is empty or larger than 65536 pixels a side, if the
    /// projection parameters are out of range, if `eye == target`, or if `up` is
    /// parallel to the viewing direction.
    pub fn look_at(
        eye: DVec3,
        target: DVec3,
        up: DVec3,
        projection: Projection,
        width: u32,
        height: u32,
    ) -> Result<Self> {
        if width == 0 || height == 0 || width > 65536 || height > 65536 {
            return Err(RenderError::InvalidCamera(format!(
                "image size must be in 1..=65536 on each side, got {width}x{height}"
            )));
        }
        projection.validate()?;
        if !(eye.is_finite() && target.is_finite() && up.is_finite()) {
            return Err(RenderError::InvalidCamera(
                "eye, target and up must be finite".into(),
            ));
        }
        let forward = target - eye;
        if forward.length() <= 1e-12 * (1.0 + eye.length()) {
            return Err(RenderError::InvalidCamera("eye and target coincide".into()));
        }
        if forward.normalize().cross(up.normalize_or_zero()).length() < 1e-9 {
            return Err(RenderError::InvalidCamera(
                "up vector is parallel to the viewing direction".into(),
            ));
        }
        // Camera axes in world space: right s, up u, back -f (rows of the rotation).
        let f = forward.normalize();
        let s = f.cross(up).normalize();
        let u = s.cross(f);
        let rot = DMat3::from_cols(s, u, -f).transpose();
        let view = DMat4::from_cols(
            rot.x_axis.extend(0.0),
            rot.y_axis.extend(0.0),
            rot.z_axis.extend(0.0),
            (-(rot * eye)).extend(1.0),
        );
        Ok(Self {
            eye,
            view,
            projection,
            width,
            height,
        })
    }

    /// Focal length in pixels, `s` (see the module docs): pixels per unit of
    /// `X/d` (perspective) or per world unit (orthographic).
    pub fn focal_px(&self) -> f64 {
        let half_h = 0.5 * self.height as f64;
        match self.projection {
            Projection::Perspective { fov_y_deg, .. } => {
                half_h / (0.5 * fov_y_deg.to_radians()).tan()
            }
            Projection::Orthographic { half_height, .. } => half_h / half_height,
        }
    }

    /// Image centre `(W/2, H/2)` in pixel coordinates.
    pub fn principal_point(&self) -> (f64, f64) {
        (0.5 * self.width as f64, 0.5 * self.height as f64)
    }

    /// Rotation part of `view` (world -> camera directions).
    pub fn rotation(&self) -> DMat3 {
        DMat3::from_mat4(self.view)
    }

    /// Camera-space position `view * p`.
    #[inline]
    pub fn world_to_camera(&self, p: DVec3) -> DVec3 {
        self.view.transform_point3(p)
    }

    /// World direction -> camera direction (rotation only).
    #[inline]
    pub fn world_dir_to_camera(&self, d: DVec3) -> DVec3 {
        self.view.transform_vector3(d)
    }

    /// Viewing direction (unit, world space): where the camera looks.
    pub fn forward(&self) -> DVec3 {
        // Row 2 of the rotation is the camera +Z axis in world space; we look down -Z.
        let r = self.rotation();
        -DVec3::new(r.x_axis.z, r.y_axis.z, r.z_axis.z)
    }

    /// Project a camera-space point (see the module docs for the formula).
    #[inline]
    pub fn project_camera(&self, pc: DVec3) -> ProjectedPoint {
        let (cx, cy) = self.principal_point();
        let s = self.focal_px();
        let depth = -pc.z;
        match self.projection {
            Projection::Perspective { .. } => ProjectedPoint {
                x: cx + s * pc.x / depth,
                y: cy - s * pc.y / depth,
                depth,
            },
            Projection::Orthographic { .. } => ProjectedPoint {
                x: cx + s * pc.x,
                y: cy - s * pc.y,
                depth,
            },
        }
    }

    /// Project a world point to pixel coordinates and depth. For a perspective
    /// camera the result is meaningless for points with `depth <= 0`.
    #[inline]
    pub fn project(&self, p: DVec3) -> ProjectedPoint {
        self.project_camera(self.world_to_camera(p))
    }

    /// Jacobian `d(x, y)/dp` of [`Camera::project`] w.r.t. the world point `p`
    /// (rows: pixel x, pixel y; columns: world x, y, z).
    ///
    /// `J = A R`, with `R` the view rotation and `A = d(x,y)/d(X,Y,Z)`:
    /// perspective `A = [[s/d, 0, s X/d^2], [0, -s/d, -s Y/d^2]]` (using `d = -Z`),
    /// orthographic `A = [[s, 0, 0], [0, -s, 0]]`.
    pub fn project_jacobian(&self, p: DVec3) -> [[f64; 3]; 2] {
        let pc = self.world_to_camera(p);
        let s = self.focal_px();
        let a: [DVec3; 2] = match self.projection {
            Projection::Perspective { .. } => {
                let d = -pc.z;
                [
                    DVec3::new(s / d, 0.0, s * pc.x / (d * d)),
                    DVec3::new(0.0, -s / d, -s * pc.y / (d * d)),
                ]
            }
            Projection::Orthographic { .. } => [DVec3::new(s, 0.0, 0.0), DVec3::new(0.0, -s, 0.0)],
        };
        let r = self.rotation();
        let mut j = [[0.0; 3]; 2];
        for (row, ar) in a.iter().enumerate() {
            // J[row][col] = sum_k A[row][k] R[k][col] = A_row . R.col(col)
            j[row] = [ar.dot(r.x_axis), ar.dot(r.y_axis), ar.dot(r.z_axis)];
        }
        j
    }

    /// World-space ray `(origin, unit direction)` through pixel coordinates `(x, y)`.
    /// Perspective rays start at the eye; orthographic rays start on the plane
    /// through the eye orthogonal to the view axis.
    pub fn ray(&self, x: f64, y: f64) -> (DVec3, DVec3) {
        let (cx, cy) = self.principal_point();
        let s = self.focal_px();
        let inv = self.view.inverse();
        match self.projection {
            Projection::Perspective { .. } => {
                let dc = DVec3::new((x - cx) / s, -(y - cy) / s, -1.0);
                (self.eye, inv.transform_vector3(dc).normalize())
            }
            Projection::Orthographic { .. } => {
                let oc = DVec3::new((x - cx) / s, -(y - cy) / s, 0.0);
                (
                    inv.transform_point3(oc),
                    inv.transform_vector3(DVec3::NEG_Z).normalize(),
                )
            }
        }
    }

    /// Whether pixel coordinates `(x, y)` fall inside the image.
    #[inline]
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= 0.0 && y >= 0.0 && x < self.width as f64 && y < self.height as f64
    }

    /// Number of pixels, `W * H`.
    pub fn n_pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}
