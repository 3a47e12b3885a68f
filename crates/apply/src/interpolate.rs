//! Shape interpolation between two registrations of one source (paper Fig. 6): both
//! have the source's topology, so shapes blend vertex by vertex.

use glam::DVec3;
use stablescore_mesh::Mesh;

use crate::error::{ApplyError, Result, Role};
use crate::topology::check_same_topology;

/// `p_i(t) = (1 - t) a_i + t b_i` (exact at `t = 0` and `t = 1`).
pub fn blend_positions(a: &[DVec3], b: &[DVec3], t: f64) -> Vec<DVec3> {
    a.iter()
        .zip(b)
        .map(|(&pa, &pb)| pa * (1.0 - t) + pb * t)
        .collect()
}

/// The mesh `a` with positions blended towards `b` ([`blend_positions`]); UVs,
/// texture and colours are `a`'s (both come from the same source). `t` outside
/// `[0, 1]` extrapolates.
///
/// Errors: `t` not finite, or `a` and `b` with different vertex counts or faces.
pub fn blend(a: &Mesh, b: &Mesh, t: f64) -> Result<Mesh> {
    if !t.is_finite() {
        return Err(ApplyError::Invalid(format!(
            "blend weight t = {t} is not finite"
        )));
    }
    check_same_topology(a, Role::A, b, Role::B)?;
    Ok(Mesh {
        v: blend_positions(&a.v, &b.v, t),
        skin: None,
        ..a.clone()
    })
}

/// `n` evenly spaced blend weights from 0 to 1 inclusive: `t_i = i / (n - 1)`
/// (`[0.5]` for `n = 1`). Errors for `n = 0`.
pub fn frame_times(n: usize) -> Result<Vec<f64>> {
    match n {
        0 => Err(ApplyError::Invalid(
            "the number of frames must be at least 1".into(),
        )),
        1 => Ok(vec![0.5]),
        _ => Ok((0..n).map(|i| i as f64 / (n - 1) as f64).collect()),
    }
}

/// One blended mesh per weight in `times`.
pub fn blend_frames(a: &Mesh, b: &Mesh, times: &[f64]) -> Result<Vec<Mesh>> {
    times.iter().map(|&t| blend(a, b, t)).collect()
}
