//! Fixed sets of cameras orbiting a bounding sphere (the paper's camera poses `C_i`).
//!
//! Convention: `+Y` is up; azimuth 0 puts the camera on the `+Z` axis, looking at
//! the front of a character that faces `+Z`; azimuth grows counter-clockwise seen
//! from above (azimuth 90 puts the camera on `+X`); positive elevation puts the
//! camera above the centre, looking down. The camera direction for `(az, el)` is
//! `(sin az cos el, sin el, cos az cos el)`.

use glam::DVec3;
use stablescore_mesh::Mesh;

use crate::camera::{Camera, Projection};
use crate::error::{RenderError, Result};

/// Projection family used by a rig (the rig chooses distances and planes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RigProjection {
    /// Pinhole cameras with this vertical field of view (degrees).
    Perspective { fov_y_deg: f64 },
    /// Parallel projection.
    Orthographic,
}

/// How a rig frames its cameras.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigConfig {
    pub projection: RigProjection,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The bounding sphere, scaled by `margin`, exactly fits the smaller field of view.
    pub margin: f64,
}

impl Default for RigConfig {
    /// 512x512 perspective cameras with a 40 degree field of view and a 10% margin.
    fn default() -> Self {
        Self {
            projection: RigProjection::Perspective { fov_y_deg: 40.0 },
            width: 512,
            height: 512,
            margin: 1.1,
        }
    }
}

/// One camera per view `(azimuth, elevation)`, all looking at the same centre.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewRig {
    /// The `(azimuth, elevation)` in degrees each camera was built from.
    pub views: Vec<(f64, f64)>,
    pub cameras: Vec<Camera>,
}

/// Eight views: six azimuths 60 degrees apart at elevation 0, plus the front and
/// the back seen from 40 degrees above (inside the paper's -30..50 range).
pub fn default_views() -> Vec<(f64, f64)> {
    let mut views: Vec<(f64, f64)> = (0..6).map(|i| (60.0 * i as f64, 0.0)).collect();
    views.push((0.0, 40.0));
    views.push((180.0, 40.0));
    views
}

/// The paper's 30-view grid: azimuths every 60 degrees times elevations
/// -30, -10, 10, 30, 50 (grouped by elevation).
pub fn paper_views() -> Vec<(f64, f64)> {
    let mut views = Vec::with_capacity(30);
    for el in [-30.0, -10.0, 10.0, 30.0, 50.0] {
        for i in 0..6 {
            views.push((60.0 * i as f64, el));
        }
    }
    views
}

/// Parse a view list `"az:el,az:el,..."` (degrees; whitespace allowed), or one of
/// the presets `"default"` ([`default_views`]) and `"paper"` ([`paper_views`]).
///
/// Errors name the offending item: an empty list, an item without exactly one
/// `:`, a number that does not parse or is not finite, or an elevation outside
/// the open range (-90, 90) (straight up/down views have no defined "up").
pub fn parse_views(s: &str) -> Result<Vec<(f64, f64)>> {
    let err = |message: String| RenderError::ParseViews {
        input: s.to_string(),
        message,
    };
    let trimmed = s.trim();
    match trimmed {
        "default" => return Ok(default_views()),
        "paper" => return Ok(paper_views()),
        "" => return Err(err("no views given (expected e.g. \"0:0,60:10\")".into())),
        _ => {}
    }
    let mut views = Vec::new();
    for (k, item) in trimmed.split(',').enumerate() {
        let item = item.trim();
        let parts: Vec<&str> = item.split(':').collect();
        if parts.len() != 2 {
            return Err(err(format!(
                "item {} ('{item}') must be 'azimuth:elevation' in degrees",
                k + 1
            )));
        }
        let num = |t: &str, what: &str| -> Result<f64> {
            let x: f64 = t.trim().parse().map_err(|_| {
                err(format!(
                    "item {} ('{item}'): {what} '{}' is not a number",
                    k + 1,
                    t.trim()
                ))
            })?;
            if !x.is_finite() {
                return Err(err(format!(
                    "item {} ('{item}'): {what} is not finite",
                    k + 1
                )));
            }
            Ok(x)
        };
        let az = num(parts[0], "azimuth")?;
        let el = num(parts[1], "elevation")?;
        if el <= -90.0 || el >= 90.0 {
            return Err(err(format!(
                "item {} ('{item}'): elevation {el} must be strictly between -90 and 90",
                k + 1
            )));
        }
        views.push((az, el));
    }
    Ok(views)
}

/// Unit direction from the centre towards the camera for `(azimuth, elevation)` in
/// degrees: `(sin az cos el, sin el, cos az cos el)`.
pub fn view_direction(azimuth_deg: f64, elevation_deg: f64) -> DVec3 {
    let (sa, ca) = azimuth_deg.to_radians().sin_cos();
    let (se, ce) = elevation_deg.to_radians().sin_cos();
    DVec3::new(sa * ce, se, ca * ce)
}

/// Centre and radius of a sphere containing every finite vertex of `meshes` that a face
/// uses (all vertices of a mesh without faces): the centre is the joint bounding-box centre,
/// the radius the largest distance to it. Vertices no face uses are ignored because they
/// are not rendered: one stray vertex far away would otherwise shrink the character to a few
/// pixels in every view.
pub fn bounding_sphere(meshes: &[&Mesh]) -> Option<(DVec3, f64)> {
    let used: Vec<Vec<DVec3>> = meshes.iter().map(|m| framed_points(m)).collect();
    let points = || used.iter().flatten().filter(|p| p.is_finite());
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut hi = DVec3::splat(f64::NEG_INFINITY);
    let mut any = false;
    for p in points() {
        lo = lo.min(*p);
        hi = hi.max(*p);
        any = true;
    }
    if !any {
        return None;
    }
    let c = 0.5 * (lo + hi);
    let r = points().map(|p| p.distance(c)).fold(0.0, f64::max);
    Some((c, r))
}

/// The vertices of `m` that its faces use (all of them when it has no faces).
fn framed_points(m: &Mesh) -> Vec<DVec3> {
    if m.f.is_empty() {
        return m.v.clone();
    }
    let mut seen = vec![false; m.v.len()];
    for &i in m.f.iter().flatten() {
        if let Some(s) = seen.get_mut(i as usize) {
            *s = true;
        }
    }
    m.v.iter()
        .zip(&seen)
        .filter(|(_, s)| **s)
        .map(|(p, _)| *p)
        .collect()
}

impl ViewRig {
    /// Cameras on a sphere around `center`, framing the ball of `radius`.
    ///
    /// Perspective: the camera distance is `d = m r / sin(phi)`, with `m` the margin
    /// and `phi` the smaller of the vertical and horizontal half fields of view, so
    /// the ball of radius `m r` is exactly tangent to the view frustum; near/far
    /// planes are `d -+ 1.5 r` (near at least `0.01 d`). Orthographic: the camera
    /// sits at `d = 3 r`, `half_height = m r max(1, H/W)`, planes `d -+ 1.5 r`.
    pub fn orbit(
        views: &[(f64, f64)],
        center: DVec3,
        radius: f64,
        config: &RigConfig,
    ) -> Result<Self> {
        if !(radius > 0.0 && radius.is_finite() && center.is_finite()) {
            return Err(RenderError::InvalidCamera(format!(
                "bounding sphere must have a finite centre and positive radius, got {center} / {radius}"
            )));
        }
        if !(config.margin >= 1.0 && config.margin.is_finite()) {
            return Err(RenderError::InvalidCamera(format!(
                "margin must be >= 1, got {}",
                config.margin
            )));
        }
        let (w, h) = (config.width, config.height);
        let aspect = w as f64 / h.max(1) as f64;
        let rm = radius * config.margin;
        let mut cameras = Vec::with_capacity(views.len());
        for &(az, el) in views {
            if !(el > -90.0 && el < 90.0 && az.is_finite()) {
                return Err(RenderError::InvalidCamera(format!(
                    "view ({az}, {el}): elevation must be strictly between -90 and 90"
                )));
            }
            let dir = view_direction(az, el);
            let (dist, projection) = match config.projection {
                RigProjection::Perspective { fov_y_deg } => {
                    if !(fov_y_deg > 0.0 && fov_y_deg < 180.0) {
                        return Err(RenderError::InvalidCamera(format!(
                            "fov_y_deg must be in (0, 180), got {fov_y_deg}"
                        )));
                    }
                    let half_v = 0.5 * fov_y_deg.to_radians();
                    let half_h = (half_v.tan() * aspect).atan();
                    let dist = rm / half_v.min(half_h).sin();
                    let near = (dist - 1.5 * radius).max(0.01 * dist);
                    (
                        dist,
                        Projection::Perspective {
                            fov_y_deg,
                            near,
                            far: dist + 1.5 * radius,
                        },
                    )
                }
                RigProjection::Orthographic => {
                    let dist = 3.0 * radius;
                    (
                        dist,
                        Projection::Orthographic {
                            half_height: rm * (1.0f64 / aspect).max(1.0),
                            near: dist - 1.5 * radius,
                            far: dist + 1.5 * radius,
                        },
                    )
                }
            };
            let eye = center + dir * dist;
            cameras.push(Camera::look_at(eye, center, DVec3::Y, projection, w, h)?);
        }
        Ok(Self {
            views: views.to_vec(),
            cameras,
        })
    }

    /// Cameras framing the joint bounding sphere of `meshes`, so that source and
    /// target share the same cameras (as registration requires).
    pub fn for_meshes(meshes: &[&Mesh], views: &[(f64, f64)], config: &RigConfig) -> Result<Self> {
        let (c, r) = bounding_sphere(meshes)
            .ok_or_else(|| RenderError::EmptyScene("the meshes have no finite vertices".into()))?;
        if r <= 0.0 {
            return Err(RenderError::EmptyScene(
                "all vertices coincide (zero-size bounding sphere)".into(),
            ));
        }
        Self::orbit(views, c, r, config)
    }

    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }
}
