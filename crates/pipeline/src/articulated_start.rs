//! Articulated start (beyond the paper): the proxy registration starts from a
//! piecewise-rigid pose of the source fitted to the layout prior's placements, instead of
//! from the rest pose.
//!
//! Why. Gradient steps on per-face Jacobians do not swing a limb through 150 degrees (arms
//! hanging on one body, raised overhead on the other): on the way the Chamfer term settles
//! the limb on the nearest target surface, the wrong one. The layout prior
//! ([`crate::layout_prior`]) knows where each source vertex goes (geodesic trilateration,
//! which does not depend on the pose), but its pull acts through the same small steps.
//!
//! How. The source is cut into `cells` geodesic Voronoi cells around farthest-point seeds.
//! The placed vertices of each cell give a rigid fit (Kabsch, weights `1 / (1 + residual)`)
//! `x -> R_p x + t_p`; a cell with fewer than `min_matches` placements or a fit whose RMS
//! exceeds `max_rms` takes the rotation of an adjacent fitted cell. Each face's Jacobian is
//! the rotation closest to the sum of its corners' cell rotations,
//!
//! ```text
//! J_f = polar(R_p(c0) + R_p(c1) + R_p(c2)),
//! ```
//!
//! the Poisson solve of these `J` gives the pose, and each component's translation is the
//! weighted mean offset of its placed vertices to their placements. The start is taken only
//! when some cell turns by more than `min_turn_deg` against the whole body's fit (an
//! articulated pair: aligned poses keep the rest start) and it brings the placed vertices
//! closer to their placements than the rest pose does (weighted squared distance at most
//! `max_cost_ratio` of the rest pose's).

use glam::{DMat3, DVec3};
use stablescore_mesh::geodesic::EdgeGraph;
use stablescore_mesh::linalg::{closest_rotation, sym_eigen3};
use stablescore_register::{JacobianField, PoissonSolver};

use crate::corr3d::VertexMatch;

/// Settings of the articulated start.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArticulatedStartConfig {
    /// Geodesic Voronoi cells the source is cut into (about a forearm each on a body).
    pub cells: usize,
    /// A cell needs this many placed vertices for a fit of its own.
    pub min_matches: usize,
    /// A cell's fit is used when its weighted RMS distance to the placements is at most
    /// this (unit frame: the target's area is 1).
    pub max_rms: f64,
    /// The start is taken only when some cell turns by more than this against the whole
    /// body's rigid fit, degrees.
    pub min_turn_deg: f64,
    /// ... and only when it brings the placed vertices this much closer to their
    /// placements than the rest pose (ratio of the weighted squared distances).
    pub max_cost_ratio: f64,
}

impl Default for ArticulatedStartConfig {
    fn default() -> Self {
        Self {
            cells: 48,
            min_matches: 8,
            max_rms: 0.03,
            min_turn_deg: 45.0,
            max_cost_ratio: 0.7,
        }
    }
}

impl ArticulatedStartConfig {
    /// Errors on values a plan file should not carry (`what` names the plan).
    pub fn check(&self, what: &str) -> anyhow::Result<()> {
        anyhow::ensure!(
            (1..=4096).contains(&self.cells) && (3..=1_000_000).contains(&self.min_matches),
            "{what}: articulated_start needs 1 to 4096 cells and min_matches of 3 or more (has {} and {})",
            self.cells,
            self.min_matches
        );
        anyhow::ensure!(
            self.max_rms.is_finite()
                && self.max_rms >= 0.0
                && (0.0..=180.0).contains(&self.min_turn_deg)
                && self.max_cost_ratio.is_finite()
                && self.max_cost_ratio >= 0.0,
            "{what}: articulated_start's max_rms and max_cost_ratio must be finite and not negative, min_turn_deg in 0..180"
        );
        Ok(())
    }
}

/// What the articulated start found (the stage's `articulated_*` figures).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ArticulatedReport {
    /// Whether the registration starts from it.
    pub used: bool,
    /// Cells with a fit of their own.
    pub fitted_cells: usize,
    /// The largest cell turn against the whole body's fit, degrees.
    pub max_turn_deg: f64,
    /// Weighted squared distance to the placements, start over rest pose.
    pub cost_ratio: f64,
}

/// The rotation angle of `r`, degrees.
fn angle_deg(r: DMat3) -> f64 {
    ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// Row-major entries of `m` (the order of [`JacobianField::jacobians`]).
fn row_major(m: DMat3) -> [f64; 9] {
    m.transpose().to_cols_array()
}

/// The rotation of the rigid fit whose cross-covariance is `h = sum_i w_i q_i p_i^T`
/// (centred), for any `h` of rank 2 or more (a flat cell has rank 2): with `v1`, `v2` the
/// leading eigenvectors of `h^T h` and `u_k = h v_k / |h v_k|`,
/// `R = u1 v1^T + u2 v2^T + (u1 x u2)(v1 x v2)^T` (Kabsch with the reflection corrected:
/// a rotation maps `v1 x v2` to `u1 x u2`). `None` below rank 2.
fn kabsch_rotation(h: DMat3) -> Option<DMat3> {
    let (vals, vecs) = sym_eigen3(h.transpose() * h);
    // NaN-safe: a NaN eigenvalue fails `is_finite`.
    if !vals[0].is_finite() || vals[0] <= 0.0 || vals[1] <= 1e-18 * vals[0] {
        return None;
    }
    let (v1, v2) = (vecs.col(0), vecs.col(1));
    let (u1, u2) = ((h * v1).normalize(), (h * v2).normalize());
    let outer = |a: DVec3, b: DVec3| DMat3::from_cols(a * b.x, a * b.y, a * b.z);
    Some(outer(u1, v1) + outer(u2, v2) + outer(u1.cross(u2), v1.cross(v2)))
}

/// The weighted rigid fit `x -> R x + t` of `p` onto `q` (no scale: both unit frames have
/// area 1): `R` and the weighted RMS distance after it (`R = I` below rank 2).
pub(crate) fn rigid_fit(p: &[DVec3], q: &[DVec3], w: &[f64]) -> (DMat3, f64) {
    let sw: f64 = w.iter().sum::<f64>().max(1e-300);
    let pc = p.iter().zip(w).map(|(a, w)| *a * *w).sum::<DVec3>() / sw;
    let qc = q.iter().zip(w).map(|(a, w)| *a * *w).sum::<DVec3>() / sw;
    let mut h = DMat3::ZERO;
    for ((a, b), w) in p.iter().zip(q).zip(w) {
        let (a, b) = (*a - pc, *b - qc);
        h += DMat3::from_cols(b * (a.x * w), b * (a.y * w), b * (a.z * w));
    }
    let r = kabsch_rotation(h).unwrap_or(DMat3::IDENTITY);
    let ms = p
        .iter()
        .zip(q)
        .zip(w)
        .map(|((a, b), w)| w * (r * (*a - pc) + qc - *b).length_squared())
        .sum::<f64>()
        / sw;
    (r, ms.sqrt())
}

/// The articulated start of the source `v`, `f` (the registration's cleaned source in its
/// unit frame) for the layout prior's `matches` onto `target_v`, with the registration's
/// `solver`: the field to start from and what was found, or the report alone when the
/// start is not taken (see the module docs).
pub fn articulated_start(
    v: &[DVec3],
    f: &[[u32; 3]],
    solver: &PoissonSolver,
    target_v: &[DVec3],
    matches: &[VertexMatch],
    cfg: &ArticulatedStartConfig,
) -> anyhow::Result<(Option<JacobianField>, ArticulatedReport)> {
    let mut report = ArticulatedReport::default();
    let placed: Vec<(usize, DVec3, f64)> = matches
        .iter()
        .filter(|m| (m.source as usize) < v.len() && (m.target as usize) < target_v.len())
        .map(|m| {
            (
                m.source as usize,
                target_v[m.target as usize],
                f64::from(m.similarity).max(0.0),
            )
        })
        .collect();
    if placed.len() < cfg.min_matches.max(3) || v.is_empty() || f.is_empty() {
        return Ok((None, report));
    }
    let graph = EdgeGraph::new(v, f)?;
    let seeds = graph.farthest_point_sampling(cfg.cells.max(1), 0);
    let (_, cell) = graph.dijkstra_multi(&seeds);
    let n_cells = seeds.len();

    // The whole body's rigid fit, and each cell's.
    let fit = |idx: &[usize]| {
        let p: Vec<DVec3> = idx.iter().map(|&k| v[placed[k].0]).collect();
        let q: Vec<DVec3> = idx.iter().map(|&k| placed[k].1).collect();
        let w: Vec<f64> = idx.iter().map(|&k| placed[k].2).collect();
        rigid_fit(&p, &q, &w)
    };
    let all: Vec<usize> = (0..placed.len()).collect();
    let (body, _) = fit(&all);
    let mut members = vec![Vec::new(); n_cells];
    for (k, &(i, _, _)) in placed.iter().enumerate() {
        if let Some(c) = cell.get(i).filter(|&&c| (c as usize) < n_cells) {
            members[*c as usize].push(k);
        }
    }
    let mut rotation: Vec<Option<DMat3>> = members
        .iter()
        .map(|m| {
            (m.len() >= cfg.min_matches)
                .then(|| fit(m))
                .filter(|(_, rms)| *rms <= cfg.max_rms)
                .map(|(r, _)| r)
        })
        .collect();
    report.fitted_cells = rotation.iter().flatten().count();
    report.max_turn_deg = rotation
        .iter()
        .flatten()
        .map(|r| angle_deg(body.transpose() * *r))
        .fold(0.0, f64::max);
    if report.fitted_cells == 0 || report.max_turn_deg <= cfg.min_turn_deg {
        return Ok((None, report));
    }

    // Cells without a fit take an adjacent fitted cell's rotation, ring by ring; what no
    // fitted cell reaches (another component) takes the body's.
    let mut adjacent = vec![Vec::new(); n_cells];
    for t in f {
        for k in 0..3 {
            let (a, b) = (
                cell[t[k] as usize] as usize,
                cell[t[(k + 1) % 3] as usize] as usize,
            );
            if a != b && a < n_cells && b < n_cells && !adjacent[a].contains(&b) {
                adjacent[a].push(b);
                adjacent[b].push(a);
            }
        }
    }
    loop {
        let next: Vec<Option<DMat3>> = (0..n_cells)
            .map(|c| rotation[c].or_else(|| adjacent[c].iter().find_map(|&d| rotation[d])))
            .collect();
        let changed = next.iter().flatten().count() > rotation.iter().flatten().count();
        rotation = next;
        if !changed {
            break;
        }
    }
    let cell_rotation = |i: u32| {
        cell.get(i as usize)
            .and_then(|&c| rotation.get(c as usize).copied().flatten())
            .unwrap_or(body)
    };
    let mut jacobians = Vec::with_capacity(9 * f.len());
    for t in f {
        let sum = t.iter().fold(DMat3::ZERO, |s, &c| s + cell_rotation(c));
        jacobians.extend(row_major(closest_rotation(sum)));
    }

    // The pose, and each component's translation onto the placements.
    let x = solver.solve_jacobians(&jacobians);
    let pose: Vec<DVec3> = x
        .chunks_exact(3)
        .map(|p| DVec3::new(p[0], p[1], p[2]))
        .collect();
    let comp = solver.components();
    let mut shift = vec![(DVec3::ZERO, 0.0f64); solver.n_components()];
    for &(i, q, w) in &placed {
        let s = &mut shift[comp[i] as usize];
        s.0 += (q - pose[i]) * w;
        s.1 += w;
    }
    let translations: Vec<DVec3> = shift
        .iter()
        .map(|(d, w)| if *w > 0.0 { *d / *w } else { DVec3::ZERO })
        .collect();
    let cost = |at: &dyn Fn(usize) -> DVec3| {
        placed
            .iter()
            .map(|&(i, q, w)| w * (at(i) - q).length_squared())
            .sum::<f64>()
    };
    let rest = cost(&|i| v[i]);
    let start = cost(&|i| pose[i] + translations[comp[i] as usize]);
    report.cost_ratio = if rest > 0.0 { start / rest } else { 1.0 };
    if !report.cost_ratio.is_finite() || report.cost_ratio > cfg.max_cost_ratio {
        return Ok((None, report));
    }
    report.used = true;
    Ok((
        Some(JacobianField {
            jacobians,
            translations,
        }),
        report,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablescore_mesh::ops::primitives::grid;

    /// Kabsch on a flat set (rank 2) and a full one recovers the turn exactly.
    #[test]
    fn the_rigid_fit_recovers_a_turn_of_flat_and_full_point_sets() {
        let r = DMat3::from_rotation_z(2.0) * DMat3::from_rotation_x(-0.7);
        let t = DVec3::new(0.3, -1.0, 2.0);
        let flat: Vec<DVec3> = (0..12)
            .map(|i| DVec3::new((i % 4) as f64, (i / 4) as f64 * 0.5, 0.0))
            .collect();
        let full: Vec<DVec3> = flat
            .iter()
            .enumerate()
            .map(|(i, p)| *p + DVec3::Z * (i as f64 * 0.37).sin())
            .collect();
        for p in [flat, full] {
            let q: Vec<DVec3> = p.iter().map(|&x| r * x + t).collect();
            let w = vec![1.0; p.len()];
            let (got, rms) = rigid_fit(&p, &q, &w);
            assert!(rms < 1e-9, "{rms}");
            assert!((got - r).abs_diff_eq(DMat3::ZERO, 1e-9), "{got:?}");
        }
    }

    /// A strip bent at its middle: the right half turned by 90 degrees about the fold. The
    /// placements are the bent positions; the start reproduces the bend (both halves rigid)
    /// far better than the rest pose, and a straight strip's placements leave it unused.
    #[test]
    fn a_strip_folded_in_the_middle_starts_folded() {
        // x in [0, 2.4], y in [0, 0.4]; the half x > 1.2 turned by 90 degrees about the
        // line x = 1.2, z = 0 (the y axis through the middle): a fold upwards.
        let (v, f) = grid(25, 5, 0.1, 0.1);
        let turn = DMat3::from_rotation_y(-std::f64::consts::FRAC_PI_2);
        let c = DVec3::new(1.2, 0.0, 0.0);
        let fold = |p: DVec3| if p.x <= 1.2 { p } else { c + turn * (p - c) };
        let target: Vec<DVec3> = v.iter().map(|&p| fold(p)).collect();
        let matches = VertexMatch::identity(v.len());
        let solver = PoissonSolver::new(&v, &f, "strip").expect("solver");
        let cfg = ArticulatedStartConfig {
            cells: 24,
            min_matches: 4,
            max_rms: 0.05,
            min_turn_deg: 30.0,
            ..Default::default()
        };
        let (field, report) =
            articulated_start(&v, &f, &solver, &target, &matches, &cfg).expect("start");
        let field =
            field.unwrap_or_else(|| panic!("a fold of 90 degrees is articulated: {report:?}"));
        // Each half turns 45 degrees against the whole strip's fit (which splits the fold).
        assert!(report.used && report.max_turn_deg > 40.0, "{report:?}");
        assert!(report.cost_ratio < 0.2, "{report:?}");
        // Far from the fold the start is the folded strip.
        let x = solver.solve_jacobians(&field.jacobians);
        let comp = solver.components();
        for (i, p) in v.iter().enumerate() {
            if (p.x - 1.2).abs() > 0.5 {
                let at = DVec3::new(x[3 * i], x[3 * i + 1], x[3 * i + 2])
                    + field.translations[comp[i] as usize];
                assert!(
                    at.distance(target[i]) < 0.1,
                    "vertex {i} at {at}, wants {}",
                    target[i]
                );
            }
        }
        // The straight strip is not articulated: no start.
        let (none, report) = articulated_start(&v, &f, &solver, &v, &matches, &cfg).unwrap();
        assert!(
            none.is_none() && !report.used && report.max_turn_deg < 1.0,
            "{report:?}"
        );
    }
}
