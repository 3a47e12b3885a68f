//! Parallel CPU triangle rasterizer: per pixel, the visible face, the
//! barycentrics of the visible surface point, and its view depth.
//!
//! Pipeline, per camera:
//! 1. every vertex is moved to camera space and projected once (so that shared
//!    edges snap to identical screen positions);
//! 2. triangle setup (in parallel): triangles completely outside one clip plane
//!    are rejected; triangles crossing the near plane, the far plane or the guard
//!    band (2^20 pixels around the image) are clipped in camera space
//!    (Sutherland-Hodgman, polygon then fanned) -- the clipped pieces keep the
//!    original face id and carry the original-face barycentrics of their corners,
//!    so the output is always expressed in the original face; the rest go through
//!    unchanged. Both sides are rasterized (characters are often not watertight);
//!    the side seen is recorded in [`Raster::front`];
//! 3. screen positions are snapped to 1/256 pixel and the triangles are binned
//!    into horizontal bands of [`BAND_HEIGHT`] rows;
//! 4. bands are rasterized in parallel, each into its own disjoint slice of the
//!    output buffers (no locks): exact integer edge functions, evaluated
//!    incrementally over the triangle's bounding box, with the top-left fill rule
//!    (a pixel centre exactly on an edge shared by two triangles belongs to exactly
//!    one of them), then a z-test on the interpolated depth. Ties in depth keep the
//!    lower face index, so the result does not depend on the thread count.
//!
//! Interpolation (`l_k` the screen-space barycentrics from the edge functions,
//! `d_k` the corner depths): perspective `depth = 1 / sum_k l_k/d_k` and the
//! perspective-correct barycentrics `b_k = (l_k/d_k) depth`, i.e. the
//! barycentrics of the 3D surface point seen through the pixel centre;
//! orthographic `depth = sum_k l_k d_k`, `b_k = l_k`.

use glam::DVec3;
use rayon::prelude::*;
use stablescore_mesh::Mesh;

use crate::camera::Camera;

/// Face id of pixels that no triangle covers.
pub const BACKGROUND: u32 = u32::MAX;

/// Rows per band (the unit of parallel work and of binning).
pub const BAND_HEIGHT: usize = 16;

/// Sub-pixel precision of snapped vertex positions (bits).
const SUB_BITS: u32 = 8;
const SUB: i64 = 1 << SUB_BITS;
const HALF: i64 = SUB / 2;
/// Guard band around the image, in pixels: triangles reaching beyond it are clipped
/// so that fixed-point coordinates stay below 2^29 and edge functions below 2^61.
const GUARD_PX: f64 = (1u64 << 20) as f64;

/// What a camera sees: per pixel (row-major, `index = y * width + x`), the visible
/// face, the barycentrics of the visible surface point in that face, its depth and
/// which side of the face is seen.
#[derive(Clone, Debug, PartialEq)]
pub struct Raster {
    pub width: u32,
    pub height: u32,
    /// Visible face per pixel; [`BACKGROUND`] where nothing is hit.
    pub face: Vec<u32>,
    /// Perspective-correct barycentrics of the surface point seen through the pixel
    /// centre, w.r.t. the corners `f[face]` in order; zero on background.
    pub bary: Vec<[f32; 3]>,
    /// View-space depth (`-z_cam`) of that point; `+inf` on background.
    pub depth: Vec<f32>,
    /// `true` where the front side (counter-clockwise corners as seen from the
    /// camera, i.e. the outward side of a consistently oriented mesh) is seen.
    pub front: Vec<bool>,
}

/// One covered pixel of a [`Raster`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub face: u32,
    pub bary: [f32; 3],
    pub depth: f32,
    pub front: bool,
}

impl Raster {
    /// An empty (all background) raster.
    pub fn new(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self {
            width,
            height,
            face: vec![BACKGROUND; n],
            bary: vec![[0.0; 3]; n],
            depth: vec![f32::INFINITY; n],
            front: vec![false; n],
        }
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.face.len()
    }

    pub fn is_empty(&self) -> bool {
        self.face.is_empty()
    }

    /// Row-major index of pixel `(x, y)`.
    #[inline]
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    /// Whether pixel `i` shows a face.
    #[inline]
    pub fn is_covered(&self, i: usize) -> bool {
        self.face[i] != BACKGROUND
    }

    /// Number of covered pixels.
    pub fn n_covered(&self) -> usize {
        self.face.iter().filter(|&&f| f != BACKGROUND).count()
    }

    /// The hit at pixel `(x, y)`, or `None` for background or outside the image.
    pub fn hit(&self, x: u32, y: u32) -> Option<Hit> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = self.index(x, y);
        (self.face[i] != BACKGROUND).then(|| Hit {
            face: self.face[i],
            bary: self.bary[i],
            depth: self.depth[i],
            front: self.front[i],
        })
    }

    /// The 3D point seen at pixel `i`, `sum_k bary_k v[f[face][k]]`, or `None` on
    /// background. `v`, `f` must be the geometry that was rasterized (or a deformed
    /// copy with the same faces, which is how fixed rasterizations are reused).
    pub fn surface_point(&self, i: usize, v: &[DVec3], f: &[[u32; 3]]) -> Option<DVec3> {
        let face = *self.face.get(i)?;
        if face == BACKGROUND {
            return None;
        }
        let [a, b, c] = f[face as usize];
        let w = self.bary[i];
        Some(
            v[a as usize] * w[0] as f64 + v[b as usize] * w[1] as f64 + v[c as usize] * w[2] as f64,
        )
    }
}

/// Per-vertex camera-space position, projection and clip outcode.
#[derive(Clone, Copy)]
struct ProjVert {
    pc: DVec3,
    /// Snapped fixed-point screen position (valid when `out == 0`).
    fx: i32,
    fy: i32,
    /// Interpolated attribute: `1/depth` (perspective) or `depth` (orthographic).
    z: f32,
    /// Bit `k` set when the vertex is outside clip plane `k` (see [`Frame::plane`]);
    /// `u8::MAX` for non-finite vertices.
    out: u8,
}

/// A triangle ready for scan conversion (positive orientation, snapped).
#[derive(Clone, Copy)]
struct ScreenTri {
    x: [i32; 3],
    y: [i32; 3],
    z: [f32; 3],
    /// Original-face barycentrics of each corner (a permutation of the identity
    /// unless the triangle is a clipped piece).
    b: [[f32; 3]; 3],
    face: u32,
    front: bool,
    /// Inclusive pixel bounding box (already clamped to the image).
    px0: u32,
    px1: u32,
    py0: u32,
    py1: u32,
}

/// Snapped corners of a triangle before orientation: screen position, interpolated
/// attribute and original-face barycentrics.
struct Corners {
    x: [i32; 3],
    y: [i32; 3],
    z: [f32; 3],
    b: [[f32; 3]; 3],
}

const N_PLANES: usize = 6;

/// Per-camera constants for projection and clipping.
struct Frame {
    perspective: bool,
    s: f64,
    cx: f64,
    cy: f64,
    w: f64,
    h: f64,
    near: f64,
    far: f64,
    width: u32,
    height: u32,
}

impl Frame {
    fn new(cam: &Camera) -> Self {
        let (cx, cy) = cam.principal_point();
        let perspective = cam.projection.is_perspective();
        let near = if perspective {
            cam.projection.near().max(1e-12)
        } else {
            cam.projection.near()
        };
        Self {
            perspective,
            s: cam.focal_px(),
            cx,
            cy,
            w: cam.width as f64,
            h: cam.height as f64,
            near,
            far: cam.projection.far(),
            width: cam.width,
            height: cam.height,
        }
    }

    /// Clip plane `k` as a linear function of the camera-space point (`>= 0` inside):
    /// near `d - near`, far `far - d`, then the guard band `x >= -G`, `x <= W + G`,
    /// `y >= -G`, `y <= H + G` written with homogeneous screen coordinates
    /// `(hx, hy, hw)` (perspective `hx = c_x d + s X`, `hy = c_y d - s Y`, `hw = d`;
    /// orthographic `hx = c_x + s X`, `hy = c_y - s Y`, `hw = 1`).
    #[inline]
    fn plane(&self, k: usize, p: DVec3) -> f64 {
        let d = -p.z;
        let (hx, hy, hw) = if self.perspective {
            (self.cx * d + self.s * p.x, self.cy * d - self.s * p.y, d)
        } else {
            (self.cx + self.s * p.x, self.cy - self.s * p.y, 1.0)
        };
        match k {
            0 => d - self.near,
            1 => self.far - d,
            2 => hx + GUARD_PX * hw,
            3 => (self.w + GUARD_PX) * hw - hx,
            4 => hy + GUARD_PX * hw,
            _ => (self.h + GUARD_PX) * hw - hy,
        }
    }

    fn outcode(&self, p: DVec3) -> u8 {
        if !p.is_finite() {
            return u8::MAX;
        }
        let mut code = 0u8;
        for k in 0..N_PLANES {
            let g = self.plane(k, p);
            if g.is_nan() || g < 0.0 {
                code |= 1 << k;
            }
        }
        code
    }

    /// Snapped fixed-point screen position and interpolated attribute of a
    /// camera-space point inside all clip planes.
    #[inline]
    fn snap(&self, p: DVec3) -> (i32, i32, f32) {
        let d = -p.z;
        let (x, y, z) = if self.perspective {
            (
                self.cx + self.s * p.x / d,
                self.cy - self.s * p.y / d,
                (1.0 / d) as f32,
            )
        } else {
            (self.cx + self.s * p.x, self.cy - self.s * p.y, d as f32)
        };
        let sub = SUB as f64;
        ((x * sub).round() as i32, (y * sub).round() as i32, z)
    }

    fn project_vertex(&self, p: DVec3) -> ProjVert {
        let pc = p;
        let out = self.outcode(pc);
        let (fx, fy, z) = if out == 0 { self.snap(pc) } else { (0, 0, 0.0) };
        ProjVert { pc, fx, fy, z, out }
    }

    /// Emit the screen triangle with snapped corners `(x, y, z)` and corner
    /// barycentrics `b`, or nothing if it is degenerate or covers no pixel centre.
    fn emit(&self, corners: Corners, face: u32, front: bool, out: &mut Vec<ScreenTri>) {
        let Corners {
            mut x,
            mut y,
            mut z,
            mut b,
        } = corners;
        let e = |ax: i32, ay: i32, bx: i32, by: i32, cx: i32, cy: i32| -> i64 {
            (bx as i64 - ax as i64) * (cy as i64 - ay as i64)
                - (by as i64 - ay as i64) * (cx as i64 - ax as i64)
        };
        let area2 = e(x[0], y[0], x[1], y[1], x[2], y[2]);
        if area2 == 0 {
            return;
        }
        if area2 < 0 {
            x.swap(1, 2);
            y.swap(1, 2);
            z.swap(1, 2);
            b.swap(1, 2);
        }
        let (xmin, xmax) = (
            x[0].min(x[1]).min(x[2]) as i64,
            x[0].max(x[1]).max(x[2]) as i64,
        );
        let (ymin, ymax) = (
            y[0].min(y[1]).min(y[2]) as i64,
            y[0].max(y[1]).max(y[2]) as i64,
        );
        // Pixel i is a candidate when its centre i*SUB + HALF lies in [min, max].
        let px0 = (xmin - HALF).div_euclid(SUB) + i64::from((xmin - HALF).rem_euclid(SUB) != 0);
        let px1 = (xmax - HALF).div_euclid(SUB);
        let py0 = (ymin - HALF).div_euclid(SUB) + i64::from((ymin - HALF).rem_euclid(SUB) != 0);
        let py1 = (ymax - HALF).div_euclid(SUB);
        let px0 = px0.max(0);
        let py0 = py0.max(0);
        let px1 = px1.min(self.width as i64 - 1);
        let py1 = py1.min(self.height as i64 - 1);
        if px0 > px1 || py0 > py1 {
            return;
        }
        out.push(ScreenTri {
            x,
            y,
            z,
            b,
            face,
            front,
            px0: px0 as u32,
            px1: px1 as u32,
            py0: py0 as u32,
            py1: py1 as u32,
        });
    }

    /// Set up face `face` with corners `pv` (already projected) into `out`.
    fn setup(&self, face: u32, pv: [&ProjVert; 3], out: &mut Vec<ScreenTri>) {
        let (o0, o1, o2) = (pv[0].out, pv[1].out, pv[2].out);
        if o0 == u8::MAX || o1 == u8::MAX || o2 == u8::MAX || (o0 & o1 & o2) != 0 {
            return; // non-finite corner, or all corners outside one plane
        }
        let (p0, p1, p2) = (pv[0].pc, pv[1].pc, pv[2].pc);
        let n = (p1 - p0).cross(p2 - p0);
        let front = if self.perspective {
            n.dot(-p0) > 0.0
        } else {
            n.z > 0.0
        };
        const ID: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        if (o0 | o1 | o2) == 0 {
            let corners = Corners {
                x: [pv[0].fx, pv[1].fx, pv[2].fx],
                y: [pv[0].fy, pv[1].fy, pv[2].fy],
                z: [pv[0].z, pv[1].z, pv[2].z],
                b: ID,
            };
            self.emit(corners, face, front, out);
            return;
        }
        // Clip the polygon against every plane some corner is outside of.
        let mut poly: Vec<(DVec3, DVec3)> = vec![(p0, DVec3::X), (p1, DVec3::Y), (p2, DVec3::Z)];
        let mask = o0 | o1 | o2;
        for k in 0..N_PLANES {
            if mask & (1 << k) == 0 {
                continue;
            }
            let g: Vec<f64> = poly.iter().map(|(p, _)| self.plane(k, *p)).collect();
            let mut next = Vec::with_capacity(poly.len() + 1);
            for i in 0..poly.len() {
                let j = (i + 1) % poly.len();
                let (gi, gj) = (g[i], g[j]);
                if gi >= 0.0 {
                    next.push(poly[i]);
                }
                if (gi >= 0.0) != (gj >= 0.0) {
                    // Interpolate from the inside corner so that an edge shared by two
                    // triangles gets the same new corner in both.
                    let (a, ga, o, go) = if gi >= 0.0 {
                        (poly[i], gi, poly[j], gj)
                    } else {
                        (poly[j], gj, poly[i], gi)
                    };
                    let t = ga / (ga - go);
                    next.push((a.0 + (o.0 - a.0) * t, a.1 + (o.1 - a.1) * t));
                }
            }
            poly = next;
            if poly.len() < 3 {
                return;
            }
        }
        let corners: Vec<(i32, i32, f32, [f32; 3])> = poly
            .iter()
            .map(|(p, b)| {
                let (x, y, z) = self.snap(*p);
                (x, y, z, [b.x as f32, b.y as f32, b.z as f32])
            })
            .collect();
        for i in 1..corners.len() - 1 {
            let (a, b, c) = (corners[0], corners[i], corners[i + 1]);
            let corners = Corners {
                x: [a.0, b.0, c.0],
                y: [a.1, b.1, c.1],
                z: [a.2, b.2, c.2],
                b: [a.3, b.3, c.3],
            };
            self.emit(corners, face, front, out);
        }
    }
}

/// Rasterize triangles `f` over vertices `v` (world space) as seen by `cam`.
///
/// Faces with an out-of-range index or a non-finite corner are skipped. See the
/// module docs for clipping, fill rule and interpolation.
pub fn rasterize(v: &[DVec3], f: &[[u32; 3]], cam: &Camera) -> Raster {
    let frame = Frame::new(cam);
    let (width, height) = (cam.width, cam.height);
    let mut raster = Raster::new(width, height);
    if raster.is_empty() || f.is_empty() {
        return raster;
    }

    // 1. Project every vertex once.
    let proj: Vec<ProjVert> = v
        .par_iter()
        .with_min_len(4096)
        .map(|p| frame.project_vertex(cam.world_to_camera(*p)))
        .collect();

    // 2. Triangle setup, in chunks (order is kept, so face order is kept).
    let n = proj.len();
    let chunks: Vec<Vec<ScreenTri>> = f
        .par_chunks(2048)
        .enumerate()
        .map(|(c, chunk)| {
            let mut out = Vec::with_capacity(chunk.len());
            for (k, tri) in chunk.iter().enumerate() {
                if tri.iter().any(|&i| i as usize >= n) {
                    continue;
                }
                let face = (c * 2048 + k) as u32;
                frame.setup(
                    face,
                    [
                        &proj[tri[0] as usize],
                        &proj[tri[1] as usize],
                        &proj[tri[2] as usize],
                    ],
                    &mut out,
                );
            }
            out
        })
        .collect();
    let tris: Vec<ScreenTri> = chunks.concat();

    // 3. Bin into bands.
    let n_bands = (height as usize).div_ceil(BAND_HEIGHT);
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); n_bands];
    for (t, tri) in tris.iter().enumerate() {
        for band in bins
            .iter_mut()
            .take(tri.py1 as usize / BAND_HEIGHT + 1)
            .skip(tri.py0 as usize / BAND_HEIGHT)
        {
            band.push(t as u32);
        }
    }

    // 4. Scan-convert each band into its own slice of the output.
    let band_len = BAND_HEIGHT * width as usize;
    let perspective = frame.perspective;
    raster
        .face
        .par_chunks_mut(band_len)
        .zip(raster.bary.par_chunks_mut(band_len))
        .zip(raster.depth.par_chunks_mut(band_len))
        .zip(raster.front.par_chunks_mut(band_len))
        .enumerate()
        .for_each(|(band, (((face, bary), depth), front))| {
            let y0 = (band * BAND_HEIGHT) as u32;
            let y1 = (y0 + BAND_HEIGHT as u32).min(height) - 1;
            let mut out = BandOut {
                width: width as usize,
                y0,
                face,
                bary,
                depth,
                front,
            };
            for &t in &bins[band] {
                if perspective {
                    scan::<true>(&tris[t as usize], y0, y1, &mut out);
                } else {
                    scan::<false>(&tris[t as usize], y0, y1, &mut out);
                }
            }
        });
    raster
}

/// [`rasterize`] for a mesh.
pub fn rasterize_mesh(mesh: &Mesh, cam: &Camera) -> Raster {
    rasterize(&mesh.v, &mesh.f, cam)
}

/// Rasterize the same geometry under several cameras. Views are done one after
/// the other (each is parallel inside): running views concurrently as well was
/// measured slower (larger working set) on the 2-core reference machine.
pub fn rasterize_views(v: &[DVec3], f: &[[u32; 3]], cameras: &[Camera]) -> Vec<Raster> {
    cameras.iter().map(|c| rasterize(v, f, c)).collect()
}

/// The output rows `[y0, y0 + BAND_HEIGHT)` of one band.
struct BandOut<'a> {
    width: usize,
    y0: u32,
    face: &'a mut [u32],
    bary: &'a mut [[f32; 3]],
    depth: &'a mut [f32],
    front: &'a mut [bool],
}

/// Top-left rule for an edge with direction `(dx, dy)` of a positively oriented
/// triangle in y-down pixel coordinates: left edges go up (`dy < 0`), top edges
/// are horizontal going right. Returns the bias added to the edge function before
/// the `>= 0` test (0 for top-left edges, -1 otherwise, so that `E == 0` counts
/// only on top-left edges).
#[inline]
fn edge_bias(dx: i64, dy: i64) -> i64 {
    if dy < 0 || (dy == 0 && dx > 0) { 0 } else { -1 }
}

/// Scan-convert one triangle over rows `[y0, y1]` of a band.
#[inline]
fn scan<const PERSPECTIVE: bool>(t: &ScreenTri, y0: u32, y1: u32, out: &mut BandOut) {
    let ry0 = t.py0.max(y0);
    let ry1 = t.py1.min(y1);
    if ry0 > ry1 {
        return;
    }
    let x = [t.x[0] as i64, t.x[1] as i64, t.x[2] as i64];
    let y = [t.y[0] as i64, t.y[1] as i64, t.y[2] as i64];
    // Edge k is opposite corner k: E_k(p) = (b - a) x (p - a) with (a, b) =
    // (v1, v2), (v2, v0), (v0, v1); E_k / area2 is the screen barycentric of corner k.
    let ab = [(1, 2), (2, 0), (0, 1)];
    let px = t.px0 as i64 * SUB + HALF;
    let py = ry0 as i64 * SUB + HALF;
    let mut row = [0i64; 3];
    let mut step_x = [0i64; 3];
    let mut step_y = [0i64; 3];
    let mut bias = [0i64; 3];
    for k in 0..3 {
        let (a, b) = ab[k];
        let (dx, dy) = (x[b] - x[a], y[b] - y[a]);
        row[k] = dx * (py - y[a]) - dy * (px - x[a]);
        step_x[k] = -dy * SUB;
        step_y[k] = dx * SUB;
        bias[k] = edge_bias(dx, dy);
    }
    let area2 = (row[0] + row[1] + row[2]) as f64; // E_0 + E_1 + E_2 = area2 everywhere
    let inv_area = (1.0 / area2) as f32;
    let z = t.z;
    for yy in ry0..=ry1 {
        let base = (yy - out.y0) as usize * out.width;
        let mut e = row;
        for xx in t.px0..=t.px1 {
            if (e[0] + bias[0]) | (e[1] + bias[1]) | (e[2] + bias[2]) >= 0 {
                let l = [
                    e[0] as f32 * inv_area,
                    e[1] as f32 * inv_area,
                    e[2] as f32 * inv_area,
                ];
                let i = base + xx as usize;
                let (d, s) = if PERSPECTIVE {
                    let q = [l[0] * z[0], l[1] * z[1], l[2] * z[2]];
                    let d = 1.0 / (q[0] + q[1] + q[2]);
                    (d, [q[0] * d, q[1] * d, q[2] * d])
                } else {
                    (l[0] * z[0] + l[1] * z[1] + l[2] * z[2], l)
                };
                if d < out.depth[i] {
                    out.depth[i] = d;
                    out.face[i] = t.face;
                    out.front[i] = t.front;
                    let b = &t.b;
                    out.bary[i] = [
                        s[0] * b[0][0] + s[1] * b[1][0] + s[2] * b[2][0],
                        s[0] * b[0][1] + s[1] * b[1][1] + s[2] * b[2][1],
                        s[0] * b[0][2] + s[1] * b[1][2] + s[2] * b[2][2],
                    ];
                }
            }
            e[0] += step_x[0];
            e[1] += step_x[1];
            e[2] += step_x[2];
        }
        row[0] += step_y[0];
        row[1] += step_y[1];
        row[2] += step_y[2];
    }
}
