//! 2D training samples for the correspondence network (the paper's training on parametric
//! models): two random characters from the template, cameras from a prior (the same camera
//! with probability 0.5), normal and RGB renders, masks, and matched pixel pairs.
//!
//! Matches come from template vertices visible in both renders: vertex `v` projects to
//! `x_a = Pi_a(P_a[v])` and `x_b = Pi_b(P_b[v])`; it counts as visible in a view when it lies in
//! the image and the face rasterized at its pixel touches its 1-ring (same local surface, so
//! self-occlusion by another body part fails the test) with a depth within `depth_eps` of the
//! raster. Each match carries its template vertex so the negative loss can look up geodesic
//! distances ([`crate::geodesic_table::GeodesicTable`]).
//!
//! Camera prior: azimuth uniform in `[0, 360)`, elevation uniform in `elevation` (the paper's
//! views span -30..50 degrees), vertical field of view in `fov_deg`, both cameras looking at the
//! centre of the joint bounding sphere (jittered by `center_jitter` radii) from the distance
//! that frames the sphere times a margin in `margin`.
//!
//! RGB renders: each character gets its own random smooth colour field (a random skin-like
//! base colour mixed with a few Gaussian colour blobs centred on random template vertices) under
//! a headlight; colours are independent between the two characters so that matching cannot
//! rely on them.

use glam::{DVec3, Vec3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::{Rng, RngExt};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use stablescore_mesh::Mesh;
use stablescore_render::{
    BACKGROUND, Camera, Light, Projection, Raster, face_camera, normal_map, rasterize, rgb,
};

use crate::model::TemplateModel;
use crate::pose::{Pose, PoseLimits};
use crate::shape::{ShapeParams, ShapeTier};

/// The camera prior.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CameraPrior {
    /// Elevation range, degrees.
    pub elevation: (f64, f64),
    /// Vertical field of view range, degrees.
    pub fov_deg: (f64, f64),
    /// Framing margin range (1 = the bounding sphere touches the frustum).
    pub margin: (f64, f64),
    /// Look-at jitter, in bounding-sphere radii.
    pub center_jitter: f64,
    /// Probability that both images use the same camera.
    pub p_same: f64,
}

impl Default for CameraPrior {
    fn default() -> Self {
        Self {
            elevation: (-30.0, 50.0),
            fov_deg: (35.0, 45.0),
            margin: (1.0, 1.25),
            center_jitter: 0.05,
            p_same: 0.5,
        }
    }
}

/// Sampler settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SamplerConfig {
    /// Square image size, pixels.
    pub size: u32,
    pub camera: CameraPrior,
    pub pose_limits: PoseLimits,
    /// Probability that the second character has the first one's shape (pose-only pair).
    pub p_same_shape: f64,
    /// Probability that a shape is drawn from the extreme archetypes.
    pub p_extreme: f64,
    /// At most this many matches are kept (random subset).
    pub max_matches: usize,
    /// Depth tolerance of the visibility test, in pixel footprints at the vertex's depth.
    pub depth_eps_px: f64,
    /// Render RGB images too.
    pub rgb: bool,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            size: 512,
            camera: CameraPrior::default(),
            pose_limits: PoseLimits::default(),
            p_same_shape: 0.3,
            p_extreme: 0.3,
            max_matches: 4096,
            depth_eps_px: 3.0,
            rgb: true,
        }
    }
}

/// One rendered view of one character.
#[derive(Clone, Debug)]
pub struct View {
    pub camera: Camera,
    /// Camera-space unit normals, two-sided, row-major `size x size` (`[0; 3]` off the mask).
    pub normal: Vec<[f32; 3]>,
    /// Shaded linear RGB (empty when the config disables RGB).
    pub rgb: Vec<[f32; 3]>,
    /// Foreground mask.
    pub mask: Vec<bool>,
    /// The rasterization (face id, barycentrics, depth per pixel).
    pub raster: Raster,
}

/// A matched pixel pair: pixel coordinates (x right, y down, pixel centres at `+0.5`) in the
/// two images and the template vertex they show.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Match {
    pub a: [f32; 2],
    pub b: [f32; 2],
    pub vertex: u32,
}

/// Two renders and their matches.
#[derive(Clone, Debug)]
pub struct TrainingSample {
    pub a: View,
    pub b: View,
    pub matches: Vec<Match>,
    pub same_camera: bool,
    pub shape_a: ShapeParams,
    pub pose_a: Pose,
    pub shape_b: ShapeParams,
    pub pose_b: Pose,
    /// Posed vertices of the two characters (template topology).
    pub vertices_a: Vec<DVec3>,
    pub vertices_b: Vec<DVec3>,
}

/// Draws [`TrainingSample`]s from a template.
pub struct TrainingSampler<'a> {
    pub model: &'a TemplateModel,
    pub config: SamplerConfig,
    /// Sorted 1-ring of every template vertex (for the visibility test).
    neighbours: Vec<Vec<u32>>,
}

fn uniform<R: Rng + ?Sized>(rng: &mut R, (lo, hi): (f64, f64)) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// A random smooth colour field over the template (linear RGB per vertex).
pub fn random_colors<R: Rng + ?Sized>(rest: &[Vec3], rng: &mut R) -> Vec<Vec3> {
    let skin = Vec3::new(
        0.25 + 0.6 * rng.random::<f32>(),
        0.15 + 0.45 * rng.random::<f32>(),
        0.08 + 0.4 * rng.random::<f32>(),
    );
    let n_blobs = rng.random_range(2..8usize);
    let blobs: Vec<(Vec3, f32, Vec3)> = (0..n_blobs)
        .map(|_| {
            let c = rest[rng.random_range(0..rest.len())];
            let r = 0.05 + 0.3 * rng.random::<f32>();
            let col = Vec3::new(rng.random(), rng.random(), rng.random());
            (c, r, col)
        })
        .collect();
    rest.iter()
        .map(|p| {
            let mut c = skin;
            for (ctr, r, col) in &blobs {
                let w = (-(p.distance_squared(*ctr)) / (r * r)).exp();
                c = c * (1.0 - w) + *col * w;
            }
            c
        })
        .collect()
}

impl<'a> TrainingSampler<'a> {
    pub fn new(model: &'a TemplateModel, config: SamplerConfig) -> Self {
        let neighbours = vertex_neighbours(model.n_vertices(), &model.faces);
        Self {
            model,
            config,
            neighbours,
        }
    }

    fn draw_shape<R: Rng + ?Sized>(&self, rng: &mut R) -> ShapeParams {
        let tier = if rng.random_bool(self.config.p_extreme.clamp(0.0, 1.0)) {
            ShapeTier::Extreme
        } else {
            ShapeTier::Varied
        };
        ShapeParams::sample(rng, tier)
    }

    fn draw_camera<R: Rng + ?Sized>(&self, rng: &mut R, center: DVec3, radius: f64) -> Camera {
        draw_camera(&self.config.camera, self.config.size, rng, center, radius)
    }

    fn render(&self, v: &[DVec3], colors: Option<Vec<Vec3>>, cam: Camera) -> View {
        render_view(v, &self.model.faces, colors, cam)
    }

    /// Where vertex `i` (world `p`) shows up in `view`, if it is visible there.
    fn visible_pixel(&self, view: &View, i: usize, p: DVec3) -> Option<[f32; 2]> {
        visible_pixel(
            view,
            &self.model.faces,
            &self.neighbours,
            self.config.depth_eps_px,
            i,
            p,
        )
    }

    /// Draw one sample (deterministic in `seed`).
    pub fn sample(&self, seed: u64) -> TrainingSample {
        let mut rng = StdRng::seed_from_u64(seed);
        let cfg = &self.config;
        let shape_a = self.draw_shape(&mut rng);
        let shape_b = if rng.random_bool(cfg.p_same_shape.clamp(0.0, 1.0)) {
            shape_a.clone()
        } else {
            self.draw_shape(&mut rng)
        };
        let pose_a = Pose::sample(&mut rng, &cfg.pose_limits);
        let pose_b = Pose::sample(&mut rng, &cfg.pose_limits);
        let (ia, ib) = rayon::join(
            || self.model.instance(&shape_a, &pose_a),
            || self.model.instance(&shape_b, &pose_b),
        );
        let va: Vec<DVec3> = ia.posed.iter().map(|p| p.as_dvec3()).collect();
        let vb: Vec<DVec3> = ib.posed.iter().map(|p| p.as_dvec3()).collect();
        let (center, radius) = joint_sphere(&va, &vb);
        let same_camera = rng.random_bool(cfg.camera.p_same.clamp(0.0, 1.0));
        let cam_a = self.draw_camera(&mut rng, center, radius);
        let cam_b = if same_camera {
            cam_a.clone()
        } else {
            self.draw_camera(&mut rng, center, radius)
        };
        let (col_a, col_b) = if cfg.rgb {
            (
                Some(random_colors(&ia.rest, &mut rng)),
                Some(random_colors(&ib.rest, &mut rng)),
            )
        } else {
            (None, None)
        };
        let match_seed = rng.random::<u64>();
        let (a, b) = rayon::join(
            || self.render(&va, col_a, cam_a),
            || self.render(&vb, col_b, cam_b),
        );
        let mut matches: Vec<Match> = (0..va.len())
            .into_par_iter()
            .with_min_len(1024)
            .filter_map(|i| {
                let pa = self.visible_pixel(&a, i, va[i])?;
                let pb = self.visible_pixel(&b, i, vb[i])?;
                Some(Match {
                    a: pa,
                    b: pb,
                    vertex: i as u32,
                })
            })
            .collect();
        keep_random_matches(&mut matches, cfg.max_matches, match_seed);
        TrainingSample {
            a,
            b,
            matches,
            same_camera,
            shape_a,
            pose_a,
            shape_b,
            pose_b,
            vertices_a: va,
            vertices_b: vb,
        }
    }

    /// Samples for `seeds`, in parallel.
    pub fn batch(&self, seeds: &[u64]) -> Vec<TrainingSample> {
        seeds.par_iter().map(|&s| self.sample(s)).collect()
    }
}

/// At most `max` of `matches`, a random subset drawn with `seed`, in vertex order.
pub fn keep_random_matches(matches: &mut Vec<Match>, max: usize, seed: u64) {
    if matches.len() > max {
        use rand::seq::SliceRandom;
        let mut r = StdRng::seed_from_u64(seed);
        matches.shuffle(&mut r);
        matches.truncate(max);
        matches.sort_by_key(|m| m.vertex);
    }
}

/// Sorted 1-ring of every vertex of a mesh with `n` vertices and faces `f` (for the
/// visibility test).
pub fn vertex_neighbours(n: usize, f: &[[u32; 3]]) -> Vec<Vec<u32>> {
    let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
    for t in f {
        for k in 0..3 {
            neighbours[t[k] as usize].push(t[(k + 1) % 3]);
            neighbours[t[k] as usize].push(t[(k + 2) % 3]);
        }
    }
    for nb in neighbours.iter_mut() {
        nb.sort_unstable();
        nb.dedup();
    }
    neighbours
}

/// A camera drawn from `prior` (square `size` images) looking at the sphere
/// (`center`, `radius`).
pub fn draw_camera<R: Rng + ?Sized>(
    prior: &CameraPrior,
    size: u32,
    rng: &mut R,
    center: DVec3,
    radius: f64,
) -> Camera {
    let p = prior;
    let az = 360.0 * rng.random::<f64>();
    let el = uniform(rng, p.elevation).clamp(-85.0, 85.0);
    let fov = uniform(rng, p.fov_deg).clamp(5.0, 120.0);
    let margin = uniform(rng, p.margin).max(0.5);
    let jitter = DVec3::new(
        rng.random::<f64>() - 0.5,
        rng.random::<f64>() - 0.5,
        rng.random::<f64>() - 0.5,
    ) * (2.0 * p.center_jitter * radius);
    let target = center + jitter;
    let dir = stablescore_render::view_direction(az, el);
    let dist = margin * radius / (0.5 * fov.to_radians()).sin();
    let eye = target + dir * dist;
    let projection = Projection::Perspective {
        fov_y_deg: fov,
        near: (dist - 1.5 * radius).max(0.01 * dist),
        far: dist + 1.5 * radius,
    };
    Camera::look_at(eye, target, DVec3::Y, projection, size, size)
        .expect("camera from a valid prior: elevation within (-90, 90), positive distance")
}

/// The normal render (two-sided, camera-facing), the RGB render when `colors` are given,
/// and the mask of the mesh `(v, f)` seen by `cam`.
pub fn render_view(v: &[DVec3], f: &[[u32; 3]], colors: Option<Vec<Vec3>>, cam: Camera) -> View {
    let raster = rasterize(v, f, &cam);
    let mut normal = normal_map(&raster, v, f, &cam, true);
    face_camera(&mut normal, &raster);
    let rgb_img = match colors {
        Some(c) => {
            let mut mesh = Mesh::new(v.to_vec(), f.to_vec());
            mesh.color = Some(c);
            rgb(&raster, &mesh, &cam, &Light::default())
        }
        None => Vec::new(),
    };
    let mask = raster.face.iter().map(|&x| x != BACKGROUND).collect();
    View {
        camera: cam,
        normal,
        rgb: rgb_img,
        mask,
        raster,
    }
}

/// Where vertex `i` (world `p`) of the mesh with faces `f` and 1-rings `neighbours` shows up
/// in `view`, if it is visible there: in the image, the face rasterized at its pixel
/// touching its 1-ring, at a depth within `depth_eps_px` pixel footprints.
pub fn visible_pixel(
    view: &View,
    f: &[[u32; 3]],
    neighbours: &[Vec<u32>],
    depth_eps_px: f64,
    i: usize,
    p: DVec3,
) -> Option<[f32; 2]> {
    let cam = &view.camera;
    let q = cam.project(p);
    let in_view =
        q.depth > cam.projection.near() && q.depth < cam.projection.far() && cam.contains(q.x, q.y);
    if !in_view {
        return None;
    }
    let pix = view.raster.index(q.x as u32, q.y as u32);
    let face = view.raster.face[pix];
    if face == BACKGROUND {
        return None;
    }
    let eps = depth_eps_px * q.depth / cam.focal_px();
    if (q.depth - view.raster.depth[pix] as f64).abs() > eps.max(1e-4) {
        return None;
    }
    let nb = &neighbours[i];
    let touches = f[face as usize]
        .iter()
        .any(|&c| c as usize == i || nb.binary_search(&c).is_ok());
    touches.then_some([q.x as f32, q.y as f32])
}

/// Centre and radius of a sphere containing both vertex sets.
pub fn joint_sphere(a: &[DVec3], b: &[DVec3]) -> (DVec3, f64) {
    let (lo, hi) = a.iter().chain(b).fold(
        (DVec3::splat(f64::MAX), DVec3::splat(f64::MIN)),
        |(l, h), p| (l.min(*p), h.max(*p)),
    );
    let c = 0.5 * (lo + hi);
    let r = a.iter().chain(b).map(|p| p.distance(c)).fold(0.0, f64::max);
    (c, r.max(1e-3))
}

/// Preview: the two normal renders side by side with up to `n_lines` matches as lines.
pub fn sample_preview(s: &TrainingSample, n_lines: usize, with_rgb: bool) -> image::RgbImage {
    use crate::preview::{draw_dot, draw_line, hstack, hue_color};
    use rand::seq::SliceRandom;
    let to_img = |view: &View, data: &[[f32; 3]], normal: bool| {
        let w = view.raster.width;
        let mut img =
            image::RgbImage::from_pixel(w, view.raster.height, image::Rgb([255, 255, 255]));
        for (i, px) in img.pixels_mut().enumerate() {
            if view.mask[i] {
                let c = data[i];
                px.0 = if normal {
                    c.map(|x| ((0.5 * (x + 1.0)).clamp(0.0, 1.0) * 255.0) as u8)
                } else {
                    c.map(|x| (stablescore_render::shade::linear_to_srgb(x) * 255.0) as u8)
                };
            }
        }
        img
    };
    let mut panels = vec![
        to_img(&s.a, &s.a.normal, true),
        to_img(&s.b, &s.b.normal, true),
    ];
    if with_rgb && !s.a.rgb.is_empty() {
        panels.push(to_img(&s.a, &s.a.rgb, false));
        panels.push(to_img(&s.b, &s.b.rgb, false));
    }
    let mut img = hstack(&panels);
    let w = s.a.raster.width as f32;
    let mut ms = s.matches.clone();
    ms.shuffle(&mut StdRng::seed_from_u64(7));
    ms.truncate(n_lines);
    let (lo, hi) = s
        .vertices_a
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), p| (l.min(p.y), h.max(p.y)));
    for m in &ms {
        let y = s.vertices_a[m.vertex as usize].y;
        let col = hue_color(((y - lo) / (hi - lo).max(1e-9)) as f32 * 0.8);
        let pa = (m.a[0], m.a[1]);
        let pb = (m.b[0] + w, m.b[1]);
        draw_line(&mut img, pa, pb, col);
        draw_dot(&mut img, pa, 1, col);
        draw_dot(&mut img, pb, 1, col);
    }
    img
}
