//! Re-topology report: how well the registered mesh (the source's topology deformed
//! onto the target) covers the target, and how much its triangles distort.

use std::fmt::Write;

use glam::DVec3;
use serde::Serialize;
use stablescore_mesh::Mesh;
use stablescore_mesh::bvh::Bvh;
use stablescore_mesh::ops::{face_areas, face_normals};
use stablescore_mesh::sample::{eval_points, sample_surface};

use crate::error::{Result, Role};
use crate::topology::check_same_topology;

/// Options of [`retopo_report`].
#[derive(Clone, Debug, PartialEq)]
pub struct RetopoConfig {
    /// Area-uniform surface samples per mesh for the Chamfer distance.
    pub samples: usize,
    pub seed: u64,
    /// A face is degenerate when its area is below `degenerate_area * mean face area`.
    pub degenerate_area: f64,
}

impl Default for RetopoConfig {
    /// 20 000 samples, seed 0, degenerate below 1e-6 of the mean face area.
    fn default() -> Self {
        Self {
            samples: 20_000,
            seed: 0,
            degenerate_area: 1e-6,
        }
    }
}

/// Distances from points of one surface to another.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Deviation {
    pub mean: f64,
    pub rms: f64,
    pub max: f64,
}

impl Deviation {
    fn of(d: &[f64]) -> Self {
        if d.is_empty() {
            return Self::default();
        }
        let n = d.len() as f64;
        Self {
            mean: d.iter().sum::<f64>() / n,
            rms: (d.iter().map(|x| x * x).sum::<f64>() / n).sqrt(),
            max: d.iter().copied().fold(0.0, f64::max),
        }
    }
}

/// Per-corner angle changes (degrees) between matching triangles.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct AngleDistortion {
    pub mean_deg: f64,
    pub p95_deg: f64,
    pub max_deg: f64,
}

/// The report written to `retopo_report.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RetopoReport {
    pub n_vertices: usize,
    pub n_faces: usize,
    /// Diagonal of the target's bounding box (the unit of the relative numbers).
    pub target_diagonal: f64,
    /// Surface samples of the registered mesh -> target surface.
    pub registered_to_target: Deviation,
    /// Surface samples of the target -> registered surface (holes, missed parts).
    pub target_to_registered: Deviation,
    /// Registered vertices -> target surface (0 when they were projected).
    pub vertex_to_target: Deviation,
    /// Symmetric Chamfer distance `(mean(r->t) + mean(t->r)) / 2`.
    pub chamfer: f64,
    /// `chamfer / target_diagonal`.
    pub chamfer_relative: f64,
    /// Faces whose normal points against the target normal at the closest point of
    /// their centroid (`n_r . n_t < 0`).
    pub flipped_faces: usize,
    pub flipped_fraction: f64,
    /// Faces with area below the threshold (registered, and source for reference).
    pub degenerate_faces: usize,
    pub degenerate_faces_source: usize,
    /// Corner angles of the registered mesh against the source's.
    pub angle_distortion: AngleDistortion,
    /// Mean `|log2(a_r / a_s)|` of normalized face areas `a = A_f / sum A`.
    pub area_distortion_log2: f64,
}

/// Interior angles (radians) at the three corners of each face (0 for degenerate).
pub fn corner_angles(v: &[DVec3], f: &[[u32; 3]]) -> Vec<[f64; 3]> {
    f.iter()
        .map(|t| {
            let p = t.map(|k| v[k as usize]);
            let mut out = [0.0; 3];
            for k in 0..3 {
                let e1 = p[(k + 1) % 3] - p[k];
                let e2 = p[(k + 2) % 3] - p[k];
                let (l1, l2) = (e1.length(), e2.length());
                out[k] = if l1 > 0.0 && l2 > 0.0 {
                    (e1.dot(e2) / (l1 * l2)).clamp(-1.0, 1.0).acos()
                } else {
                    0.0
                };
            }
            out
        })
        .collect()
}

fn count_degenerate(areas: &[f64], rel: f64) -> usize {
    let mean = areas.iter().sum::<f64>() / areas.len().max(1) as f64;
    areas
        .iter()
        .filter(|&&a| a.is_nan() || a <= rel * mean)
        .count()
}

/// Distances from `n` area-uniform samples of `from` to the surface in `bvh`.
fn sample_distances(from: &Mesh, bvh: &Bvh, n: usize, seed: u64) -> Vec<f64> {
    let samples = sample_surface(&from.v, &from.f, n, seed);
    let pts = eval_points(&from.v, &from.f, &samples);
    bvh.closest_points(&pts)
        .iter()
        .map(|h| h.distance)
        .collect()
}

fn diagonal(m: &Mesh) -> f64 {
    let (lo, hi) = m.bounding_box();
    (hi - lo).length()
}

/// Compare the registered mesh with the target (coverage) and with the source
/// (triangle quality). `registered` must have the source's topology.
pub fn retopo_report(
    registered: &Mesh,
    source: &Mesh,
    target: &Mesh,
    config: &RetopoConfig,
) -> Result<RetopoReport> {
    check_same_topology(source, Role::Source, registered, Role::Registered)?;
    let target_bvh = Bvh::new(&target.v, &target.f)?;
    let registered_bvh = Bvh::new(&registered.v, &registered.f)?;
    let r_to_t = Deviation::of(&sample_distances(
        registered,
        &target_bvh,
        config.samples,
        config.seed,
    ));
    let t_to_r = Deviation::of(&sample_distances(
        target,
        &registered_bvh,
        config.samples,
        config.seed.wrapping_add(1),
    ));
    let v_hits = target_bvh.closest_points(&registered.v);
    let vertex_to_target = Deviation::of(&v_hits.iter().map(|h| h.distance).collect::<Vec<_>>());

    let target_normals = face_normals(&target.v, &target.f);
    let reg_normals = face_normals(&registered.v, &registered.f);
    let centroids: Vec<DVec3> = (0..registered.f.len())
        .map(|i| registered.tri(i).iter().sum::<DVec3>() / 3.0)
        .collect();
    let hits = target_bvh.closest_points(&centroids);
    let flipped_faces = reg_normals
        .iter()
        .zip(&hits)
        .filter(|(n, h)| n.dot(target_normals[h.face as usize]) < 0.0)
        .count();

    let reg_areas = face_areas(&registered.v, &registered.f);
    let src_areas = face_areas(&source.v, &source.f);
    let a_ang = corner_angles(&registered.v, &registered.f);
    let s_ang = corner_angles(&source.v, &source.f);
    let mut diffs: Vec<f64> = a_ang
        .iter()
        .zip(&s_ang)
        .flat_map(|(a, s)| (0..3).map(move |k| (a[k] - s[k]).abs().to_degrees()))
        .collect();
    diffs.sort_by(f64::total_cmp);
    let angle_distortion = AngleDistortion {
        mean_deg: diffs.iter().sum::<f64>() / diffs.len().max(1) as f64,
        p95_deg: diffs
            .get(((diffs.len() as f64 * 0.95) as usize).min(diffs.len().saturating_sub(1)))
            .copied()
            .unwrap_or(0.0),
        max_deg: diffs.last().copied().unwrap_or(0.0),
    };
    let (sum_r, sum_s) = (reg_areas.iter().sum::<f64>(), src_areas.iter().sum::<f64>());
    let (mut acc, mut cnt) = (0.0, 0usize);
    for (ar, as_) in reg_areas.iter().zip(&src_areas) {
        let (nr, ns) = (ar / sum_r, as_ / sum_s);
        if nr > 0.0 && ns > 0.0 && nr.is_finite() && ns.is_finite() {
            acc += (nr / ns).log2().abs();
            cnt += 1;
        }
    }
    let target_diagonal = diagonal(target);
    let chamfer = 0.5 * (r_to_t.mean + t_to_r.mean);
    let n_faces = registered.f.len();
    Ok(RetopoReport {
        n_vertices: registered.v.len(),
        n_faces,
        target_diagonal,
        registered_to_target: r_to_t,
        target_to_registered: t_to_r,
        vertex_to_target,
        chamfer,
        chamfer_relative: if target_diagonal > 0.0 {
            chamfer / target_diagonal
        } else {
            0.0
        },
        flipped_faces,
        flipped_fraction: flipped_faces as f64 / n_faces.max(1) as f64,
        degenerate_faces: count_degenerate(&reg_areas, config.degenerate_area),
        degenerate_faces_source: count_degenerate(&src_areas, config.degenerate_area),
        angle_distortion,
        area_distortion_log2: acc / cnt.max(1) as f64,
    })
}

impl RetopoReport {
    /// A markdown table of the report (distances also as % of the target diagonal).
    pub fn to_table(&self) -> String {
        let pct = |x: f64| {
            if self.target_diagonal > 0.0 {
                100.0 * x / self.target_diagonal
            } else {
                0.0
            }
        };
        let mut s = String::new();
        let _ = writeln!(s, "| metric | value |");
        let _ = writeln!(s, "|---|---|");
        let _ = writeln!(
            s,
            "| vertices / faces | {} / {} |",
            self.n_vertices, self.n_faces
        );
        let _ = writeln!(s, "| target bbox diagonal | {:.6} |", self.target_diagonal);
        for (name, d) in [
            ("registered -> target", &self.registered_to_target),
            ("target -> registered", &self.target_to_registered),
            ("vertices -> target", &self.vertex_to_target),
        ] {
            let _ = writeln!(
                s,
                "| {name} mean / max | {:.6} / {:.6} ({:.3}% / {:.3}% of diag) |",
                d.mean,
                d.max,
                pct(d.mean),
                pct(d.max)
            );
        }
        let _ = writeln!(
            s,
            "| Chamfer (symmetric mean) | {:.6} ({:.3}% of diag) |",
            self.chamfer,
            pct(self.chamfer)
        );
        let _ = writeln!(
            s,
            "| flipped faces | {} ({:.2}%) |",
            self.flipped_faces,
            100.0 * self.flipped_fraction
        );
        let _ = writeln!(
            s,
            "| degenerate faces (registered / source) | {} / {} |",
            self.degenerate_faces, self.degenerate_faces_source
        );
        let a = &self.angle_distortion;
        let _ = writeln!(
            s,
            "| angle distortion mean / p95 / max | {:.2} / {:.2} / {:.2} deg |",
            a.mean_deg, a.p95_deg, a.max_deg
        );
        let _ = writeln!(
            s,
            "| area distortion mean abs log2 | {:.4} |",
            self.area_distortion_log2
        );
        s
    }
}
