//! Training pairs from a collection of the user's own meshes: any topology per mesh, one
//! correspondence shared through a template (template point `k` is vertex `points[k]` of
//! every mesh), rendered on the fly with the template sampler's cameras, visibility test and
//! match format ([`crate::sampler2d`]).
//!
//! **Frame.** Every mesh is turned so that the collection's up axis is `+Y` (the renders'
//! up, as at inference), centred, and turned about its centre by the rigid fit (Kabsch) of
//! its template points onto the reference mesh's (mesh 0), so that all face one way; a
//! same-camera pair then shows the two characters from the same side, as the registration
//! does after its orientation stage. The whole collection is scaled by one factor so that
//! the reference has the area [`BODY_AREA_M2`] of a human body: the trainer's metric
//! thresholds (negative distance, midline margin) keep their meaning in any unit.
//!
//! A match is a template point visible in both renders (its vertex passes
//! [`crate::sampler2d::visible_pixel`] in each); its `vertex` field is the template point.

use glam::{DMat3, DVec3, Vec3};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;
use stablescore_mesh::linalg::rotation_between;

use crate::sampler2d::{
    Match, SamplerConfig, View, draw_camera, joint_sphere, keep_random_matches, random_colors,
    render_view, vertex_neighbours, visible_pixel,
};

/// Area of the reference mesh after scaling, m^2 (a human body's surface, as the template's).
pub const BODY_AREA_M2: f64 = 1.8;

/// One mesh of a collection, in the collection frame.
#[derive(Clone, Debug)]
pub struct CollectionMesh {
    pub name: String,
    pub v: Vec<DVec3>,
    pub f: Vec<[u32; 3]>,
    /// Mesh vertex of every template point.
    pub points: Vec<u32>,
    /// Template point of every vertex: its own, or the one of the nearest (in edges) vertex
    /// that has one (`u32::MAX` where none is reachable).
    pub vertex_point: Vec<u32>,
    neighbours: Vec<Vec<u32>>,
}

/// One input mesh of [`Collection::new`]: its name, `V`, `F` and the vertex of every
/// template point.
pub type NamedMesh = (String, Vec<DVec3>, Vec<[u32; 3]>, Vec<u32>);

/// Meshes sharing a correspondence through a template, in one frame.
#[derive(Clone, Debug)]
pub struct Collection {
    pub meshes: Vec<CollectionMesh>,
    /// Template points (the length of every mesh's `points`).
    pub n_points: usize,
    /// The scale applied to every input mesh.
    pub scale: f64,
}

/// The proper rotation `R` minimising `sum |R p_i - q_i|^2` over centred point sets
/// (Kabsch, by the SVD of `sum q_i p_i^T`).
pub fn kabsch(p: &[DVec3], q: &[DVec3]) -> DMat3 {
    let mut h = DMat3::ZERO;
    for (a, b) in p.iter().zip(q) {
        h += DMat3::from_cols(*b * a.x, *b * a.y, *b * a.z);
    }
    stablescore_mesh::linalg::closest_rotation(h)
}

fn area(v: &[DVec3], f: &[[u32; 3]]) -> f64 {
    f.iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| v[i as usize]);
            0.5 * (b - a).cross(c - a).length()
        })
        .sum()
}

/// Multi-source breadth-first search from the vertices that carry a point.
fn nearest_points(n: usize, neighbours: &[Vec<u32>], points: &[u32]) -> Vec<u32> {
    let mut out = vec![u32::MAX; n];
    let mut queue = std::collections::VecDeque::new();
    for (k, &i) in points.iter().enumerate() {
        if out[i as usize] == u32::MAX {
            out[i as usize] = k as u32;
            queue.push_back(i);
        }
    }
    while let Some(i) = queue.pop_front() {
        for &j in &neighbours[i as usize] {
            if out[j as usize] == u32::MAX {
                out[j as usize] = out[i as usize];
                queue.push_back(j);
            }
        }
    }
    out
}

impl Collection {
    /// Builds a collection from `(name, V, F, points)` per mesh, with the meshes' up axis
    /// `up` (any non-zero vector). Mesh 0 is the reference. Errors name the mesh.
    pub fn new(meshes: Vec<NamedMesh>, up: DVec3) -> anyhow::Result<Self> {
        anyhow::ensure!(
            meshes.len() >= 2,
            "a collection needs at least 2 meshes, found {}",
            meshes.len()
        );
        anyhow::ensure!(
            up.is_finite() && up.length() > 1e-12,
            "the up axis must be a non-zero vector"
        );
        let n_points = meshes[0].3.len();
        anyhow::ensure!(
            n_points >= 3,
            "{}: fewer than 3 template points",
            meshes[0].0
        );
        let to_y = rotation_between(up.normalize(), DVec3::Y);
        let mut placed = Vec::with_capacity(meshes.len());
        for (name, v, f, points) in meshes {
            anyhow::ensure!(
                points.len() == n_points,
                "{name}: {} template points, the first mesh has {n_points}",
                points.len()
            );
            if let Some(&i) = points.iter().find(|&&i| i as usize >= v.len()) {
                anyhow::bail!(
                    "{name}: point vertex {i} out of range ({} vertices)",
                    v.len()
                );
            }
            if let Some(t) = f.iter().find(|t| t.iter().any(|&i| i as usize >= v.len())) {
                anyhow::bail!("{name}: face {t:?} out of range ({} vertices)", v.len());
            }
            anyhow::ensure!(v.iter().all(|p| p.is_finite()), "{name}: non-finite vertex");
            let v: Vec<DVec3> = v.iter().map(|p| to_y * *p).collect();
            let c = points.iter().map(|&i| v[i as usize]).sum::<DVec3>() / n_points as f64;
            placed.push((
                name,
                v.iter().map(|p| *p - c).collect::<Vec<_>>(),
                f,
                points,
            ));
        }
        let ref_pts: Vec<DVec3> = placed[0]
            .3
            .iter()
            .map(|&i| placed[0].1[i as usize])
            .collect();
        let a0 = area(&placed[0].1, &placed[0].2);
        anyhow::ensure!(a0 > 0.0, "{}: zero area", placed[0].0);
        let scale = (BODY_AREA_M2 / a0).sqrt();
        let meshes = placed
            .into_par_iter()
            .map(|(name, v, f, points)| {
                let p: Vec<DVec3> = points.iter().map(|&i| v[i as usize]).collect();
                let r = kabsch(&p, &ref_pts);
                let v: Vec<DVec3> = v.iter().map(|x| scale * (r * *x)).collect();
                let neighbours = vertex_neighbours(v.len(), &f);
                let vertex_point = nearest_points(v.len(), &neighbours, &points);
                CollectionMesh {
                    name,
                    v,
                    f,
                    points,
                    vertex_point,
                    neighbours,
                }
            })
            .collect();
        Ok(Self {
            meshes,
            n_points,
            scale,
        })
    }

    /// Signed lateral coordinate of every template point on the reference mesh, metres:
    /// along the horizontal principal axis of least spread (a body's left-right axis, its
    /// long axis being the other horizontal one or the vertical), so `|side| ~ 0` on the
    /// midline. The sign is arbitrary but one for the collection.
    pub fn point_sides(&self) -> Vec<f32> {
        let m = &self.meshes[0];
        let p: Vec<DVec3> = m.points.iter().map(|&i| m.v[i as usize]).collect();
        let c = p.iter().sum::<DVec3>() / p.len() as f64;
        let (mut xx, mut xz, mut zz) = (0.0, 0.0, 0.0);
        for q in &p {
            let d = *q - c;
            xx += d.x * d.x;
            xz += d.x * d.z;
            zz += d.z * d.z;
        }
        // Minor eigenvector of [[xx, xz], [xz, zz]].
        let tr = xx + zz;
        let det = xx * zz - xz * xz;
        let lo = 0.5 * tr - (0.25 * tr * tr - det).max(0.0).sqrt();
        let axis = if xz.abs() > 1e-12 {
            DVec3::new(xz, 0.0, lo - xx).normalize()
        } else if xx <= zz {
            DVec3::X
        } else {
            DVec3::Z
        };
        p.iter().map(|q| (*q - c).dot(axis) as f32).collect()
    }
}

/// A pair drawn from a collection.
#[derive(Clone, Debug)]
pub struct CollectionSample {
    pub a: View,
    pub b: View,
    pub matches: Vec<Match>,
    pub same_camera: bool,
    /// Indices of the two meshes.
    pub mesh_a: usize,
    pub mesh_b: usize,
}

/// Draws [`CollectionSample`]s: two meshes (the same one with probability
/// `config.p_same_shape`), cameras from `config.camera`.
pub struct CollectionSampler<'a> {
    pub collection: &'a Collection,
    pub config: SamplerConfig,
    /// Meshes pairs are drawn from (indices into the collection; all when empty).
    pub subset: Vec<usize>,
}

impl<'a> CollectionSampler<'a> {
    pub fn new(collection: &'a Collection, config: SamplerConfig) -> Self {
        Self {
            collection,
            config,
            subset: Vec::new(),
        }
    }

    /// Draws one sample (deterministic in `seed`).
    pub fn sample(&self, seed: u64) -> CollectionSample {
        let mut rng = StdRng::seed_from_u64(seed);
        let cfg = &self.config;
        let pool: Vec<usize> = if self.subset.is_empty() {
            (0..self.collection.meshes.len()).collect()
        } else {
            self.subset.clone()
        };
        let ia = pool[rng.random_range(0..pool.len())];
        let ib = if pool.len() == 1 || rng.random_bool(cfg.p_same_shape.clamp(0.0, 1.0)) {
            ia
        } else {
            let k = rng.random_range(0..pool.len() - 1);
            let j = pool[k];
            if j == ia { pool[pool.len() - 1] } else { j }
        };
        let (ma, mb) = (&self.collection.meshes[ia], &self.collection.meshes[ib]);
        let (center, radius) = joint_sphere(&ma.v, &mb.v);
        let same_camera = rng.random_bool(cfg.camera.p_same.clamp(0.0, 1.0));
        let cam_a = draw_camera(&cfg.camera, cfg.size, &mut rng, center, radius);
        let cam_b = if same_camera {
            cam_a.clone()
        } else {
            draw_camera(&cfg.camera, cfg.size, &mut rng, center, radius)
        };
        let colors = |m: &CollectionMesh, rng: &mut StdRng| {
            cfg.rgb.then(|| {
                let rest: Vec<Vec3> = m.v.iter().map(|p| p.as_vec3()).collect();
                random_colors(&rest, rng)
            })
        };
        let (col_a, col_b) = (colors(ma, &mut rng), colors(mb, &mut rng));
        let match_seed = rng.random::<u64>();
        let (a, b) = rayon::join(
            || render_view(&ma.v, &ma.f, col_a, cam_a),
            || render_view(&mb.v, &mb.f, col_b, cam_b),
        );
        let eps = cfg.depth_eps_px;
        let mut matches: Vec<Match> = (0..self.collection.n_points)
            .into_par_iter()
            .with_min_len(1024)
            .filter_map(|k| {
                let (i, j) = (ma.points[k] as usize, mb.points[k] as usize);
                let pa = visible_pixel(&a, &ma.f, &ma.neighbours, eps, i, ma.v[i])?;
                let pb = visible_pixel(&b, &mb.f, &mb.neighbours, eps, j, mb.v[j])?;
                Some(Match {
                    a: pa,
                    b: pb,
                    vertex: k as u32,
                })
            })
            .collect();
        keep_random_matches(&mut matches, cfg.max_matches, match_seed);
        CollectionSample {
            a,
            b,
            matches,
            same_camera,
            mesh_a: ia,
            mesh_b: ib,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An elongated box-like ellipsoid (long along X, tall along Y, thin along Z).
    fn body() -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let (v, f) = stablescore_mesh::ops::primitives::icosphere(3);
        (
            v.iter().map(|p| *p * DVec3::new(2.0, 1.0, 0.5)).collect(),
            f,
        )
    }

    #[test]
    fn meshes_are_brought_into_one_frame_and_scale() {
        let (v, f) = body();
        let n = v.len();
        // The second mesh: the first with Z up (turned), yawed, shifted, scaled by 3, and
        // its vertices listed in reverse (another vertex order, same points).
        let turn = rotation_between(DVec3::Y, DVec3::Z);
        let yaw = DMat3::from_axis_angle(DVec3::Z, 1.1);
        let rev: Vec<DVec3> = v
            .iter()
            .rev()
            .map(|p| yaw * (turn * *p) * 3.0 + DVec3::new(5.0, -2.0, 1.0))
            .collect();
        let f_rev: Vec<[u32; 3]> = f
            .iter()
            .map(|t| t.map(|i| (n - 1 - i as usize) as u32))
            .collect();
        let points_a: Vec<u32> = (0..n as u32).collect();
        let points_b: Vec<u32> = (0..n as u32).map(|i| n as u32 - 1 - i).collect();
        // Mesh a is given with Z up too.
        let a: Vec<DVec3> = v.iter().map(|p| turn * *p).collect();
        let c = Collection::new(
            vec![
                ("a".into(), a, f.clone(), points_a),
                ("b".into(), rev, f_rev, points_b),
            ],
            DVec3::Z,
        )
        .unwrap();
        let (ma, mb) = (&c.meshes[0], &c.meshes[1]);
        // Up is +Y again: the tall axis (1.0) is Y, the thin one (0.5) Z.
        let ext = |m: &CollectionMesh, axis: DVec3| {
            m.v.iter().map(|p| p.dot(axis)).fold(f64::MIN, f64::max)
        };
        let s = c.scale;
        assert!((ext(ma, DVec3::X) - 2.0 * s).abs() < 1e-9);
        assert!((ext(ma, DVec3::Y) - 1.0 * s).abs() < 1e-9);
        assert!((area(&ma.v, &ma.f) - BODY_AREA_M2).abs() < 1e-9);
        // Mesh b lands on mesh a point for point, at 3 times the size.
        for k in (0..n).step_by(37) {
            let (pa, pb) = (ma.v[ma.points[k] as usize], mb.v[mb.points[k] as usize]);
            assert!((pb - 3.0 * pa).length() < 1e-6, "{k}: {pa} vs {pb}");
        }
        // Every vertex carries its own point; the sides are antisymmetric in Z.
        assert!(
            ma.vertex_point
                .iter()
                .enumerate()
                .all(|(i, &k)| k == i as u32)
        );
        let side = c.point_sides();
        let zmax = (0..n)
            .max_by(|&i, &j| ma.v[i].z.total_cmp(&ma.v[j].z))
            .unwrap();
        let zmin = (0..n)
            .min_by(|&i, &j| ma.v[i].z.total_cmp(&ma.v[j].z))
            .unwrap();
        assert!((side[zmax] + side[zmin]).abs() < 1e-4 && side[zmax].abs() > 0.1);
    }

    #[test]
    fn samples_match_the_same_template_point_in_both_views() {
        let (v, f) = body();
        let n = v.len();
        // The second mesh: the first bent (a smooth displacement), vertex order reversed.
        let bent: Vec<DVec3> = v
            .iter()
            .rev()
            .map(|p| *p + DVec3::new(0.0, 0.2 * (p.x * 0.8).sin(), 0.0))
            .collect();
        let f_rev: Vec<[u32; 3]> = f
            .iter()
            .map(|t| t.map(|i| (n - 1 - i as usize) as u32))
            .collect();
        let c = Collection::new(
            vec![
                ("a".into(), v.clone(), f.clone(), (0..n as u32).collect()),
                (
                    "b".into(),
                    bent,
                    f_rev,
                    (0..n as u32).map(|i| n as u32 - 1 - i).collect(),
                ),
            ],
            DVec3::Y,
        )
        .unwrap();
        let cfg = SamplerConfig {
            size: 96,
            rgb: false,
            p_same_shape: 0.0,
            ..Default::default()
        };
        let sampler = CollectionSampler::new(&c, cfg);
        let s = sampler.sample(3);
        assert_ne!(s.mesh_a, s.mesh_b);
        assert!(s.matches.len() > 50, "{} matches", s.matches.len());
        // Each match's pixels are where its point's vertex projects in each view.
        for m in s.matches.iter().step_by(11) {
            let k = m.vertex as usize;
            let (ma, mb) = (&c.meshes[s.mesh_a], &c.meshes[s.mesh_b]);
            let qa = s.a.camera.project(ma.v[ma.points[k] as usize]);
            let qb = s.b.camera.project(mb.v[mb.points[k] as usize]);
            assert!((qa.x as f32 - m.a[0]).abs() < 1e-3 && (qa.y as f32 - m.a[1]).abs() < 1e-3);
            assert!((qb.x as f32 - m.b[0]).abs() < 1e-3 && (qb.y as f32 - m.b[1]).abs() < 1e-3);
        }
        // Deterministic in the seed.
        assert_eq!(sampler.sample(3).matches, s.matches);
    }

    #[test]
    fn bad_collections_are_refused_with_the_mesh_named() {
        let (v, f) = body();
        let n = v.len() as u32;
        let ok = || {
            (
                "a".to_string(),
                v.clone(),
                f.clone(),
                (0..n).collect::<Vec<u32>>(),
            )
        };
        let e = Collection::new(vec![ok()], DVec3::Y)
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least 2"), "{e}");
        let short = ("b".to_string(), v.clone(), f.clone(), (0..n - 1).collect());
        let e = Collection::new(vec![ok(), short], DVec3::Y)
            .unwrap_err()
            .to_string();
        assert!(e.contains("b:") && e.contains("template points"), "{e}");
        let mut far: Vec<u32> = (0..n).collect();
        far[3] = n + 5;
        let e = Collection::new(
            vec![ok(), ("c".into(), v.clone(), f.clone(), far)],
            DVec3::Y,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("c:") && e.contains("out of range"), "{e}");
        let e = Collection::new(vec![ok(), ok()], DVec3::ZERO)
            .unwrap_err()
            .to_string();
        assert!(e.contains("up axis"), "{e}");
    }
}
