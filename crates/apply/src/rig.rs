//! Rig transfer through a registration (paper Sec. 4.4): a skinned source registered
//! onto an unrigged target gives
//! - the registered mesh with the source's skin weights and a skeleton refitted to the
//!   deformed body ([`refit_skeleton`], [`rig_registered`]);
//! - the target's own topology with weights carried through `target_to_source.txt`
//!   ([`transfer_weights`], [`rig_target`]);
//!
//! plus linear blend skinning ([`forward_kinematics`], [`skin_vertices`]) to pose and
//! test the results.
//!
//! Conventions (as in the mesh crate's glTF reader / writer): joint `j`'s rest world
//! matrix is `W_j = IBM_j^{-1}`; posed world matrices `G_j = G_parent(j) L_j` from
//! local matrices `L_j`; a vertex moves as `p' = sum_k w_k G_{j_k} IBM_{j_k} p`.

use glam::{DMat3, DMat4, DVec3};
use serde::Serialize;
use stablescore_mesh::knn::PointKnn;
use stablescore_mesh::{Mesh, Skin};

use crate::correspondence::Correspondence;
use crate::error::{ApplyError, Result, Role};
use crate::linalg::{polar_rotation, sym_eigen3};
use crate::topology::check_same_topology;

/// Options of [`refit_skeleton`].
#[derive(Clone, Debug, PartialEq)]
pub struct RigTransferConfig {
    /// Number of nearest source vertices each joint starts from.
    pub k_anchors: usize,
    /// Anchor sets are doubled until the smallest / largest eigenvalue of their
    /// weighted covariance exceeds this (they span 3D), or all vertices are used.
    pub min_conditioning: f64,
    /// Rotate each joint frame by the rotation factor of its local affine map (keeps
    /// bone frames aligned with the deformed limbs); `false` keeps orientations.
    pub rotate_frames: bool,
}

impl Default for RigTransferConfig {
    /// 24 anchors, conditioning 1e-4, frames rotated.
    fn default() -> Self {
        Self {
            k_anchors: 24,
            min_conditioning: 1e-4,
            rotate_frames: true,
        }
    }
}

/// Rest world matrices `W_j = IBM_j^{-1}`.
pub fn rest_world(skin: &Skin) -> Vec<DMat4> {
    skin.inverse_bind.iter().map(|m| m.inverse()).collect()
}

/// Rest joint positions `W_j (0, 0, 0, 1)`.
pub fn joint_positions(skin: &Skin) -> Vec<DVec3> {
    rest_world(skin)
        .iter()
        .map(|w| w.transform_point3(DVec3::ZERO))
        .collect()
}

/// Rest local matrices `L_j = W_parent^{-1} W_j` (`W_j` for roots).
pub fn rest_local(skin: &Skin) -> Vec<DMat4> {
    let world = rest_world(skin);
    (0..world.len())
        .map(|j| match skin.parents[j] {
            Some(p) => world[p].inverse() * world[j],
            None => world[j],
        })
        .collect()
}

/// Posed world matrices `G_j = G_parent(j) L_j` from local matrices (parents may come
/// after children in the list). Errors on a parent cycle or out-of-range parent.
pub fn forward_kinematics(parents: &[Option<usize>], local: &[DMat4]) -> Result<Vec<DMat4>> {
    let n = parents.len();
    if local.len() != n {
        return Err(ApplyError::Mismatch(format!(
            "{} local matrices for {n} joints",
            local.len()
        )));
    }
    let mut world: Vec<Option<DMat4>> = vec![None; n];
    for start in 0..n {
        let mut chain = Vec::new();
        let mut cur = Some(start);
        while let Some(c) = cur {
            if c >= n {
                return Err(ApplyError::Invalid(format!(
                    "joint parent {c} out of range ({n} joints)"
                )));
            }
            if world[c].is_some() {
                break;
            }
            chain.push(c);
            if chain.len() > n {
                return Err(ApplyError::Invalid(
                    "the joint hierarchy has a cycle".into(),
                ));
            }
            cur = parents[c];
        }
        let mut acc = cur.and_then(|c| world[c]).unwrap_or(DMat4::IDENTITY);
        for &c in chain.iter().rev() {
            acc *= local[c];
            world[c] = Some(acc);
        }
    }
    Ok(world
        .into_iter()
        .map(|m| m.unwrap_or(DMat4::IDENTITY))
        .collect())
}

/// Posed world matrices when each joint `j` in `rotations` turns by the rotation
/// `R` about its own origin: `L'_j = L_j R` (all other joints at rest).
pub fn pose_with_rotations(skin: &Skin, rotations: &[(usize, DMat3)]) -> Result<Vec<DMat4>> {
    let mut local = rest_local(skin);
    for &(j, r) in rotations {
        let l = local.get_mut(j).ok_or_else(|| {
            ApplyError::Invalid(format!(
                "pose: joint {j} does not exist ({} joints)",
                skin.parents.len()
            ))
        })?;
        *l *= DMat4::from_mat3(r);
    }
    forward_kinematics(&skin.parents, &local)
}

/// Linear blend skinning `p'_i = sum_k w_ik (G_{j_ik} IBM_{j_ik}) p_i`; vertices
/// with zero total weight stay where they are. Weights are used as stored (they sum
/// to 1 for skinned vertices).
pub fn skin_vertices(v: &[DVec3], skin: &Skin, posed_world: &[DMat4]) -> Vec<DVec3> {
    let m: Vec<DMat4> = posed_world
        .iter()
        .zip(&skin.inverse_bind)
        .map(|(g, ibm)| *g * *ibm)
        .collect();
    v.iter()
        .enumerate()
        .map(|(i, &p)| {
            let (js, ws) = (skin.joints[i], skin.weights[i]);
            let mut acc = DVec3::ZERO;
            let mut total = 0.0;
            for k in 0..4 {
                let w = f64::from(ws[k]);
                if w != 0.0 && (js[k] as usize) < m.len() {
                    acc += m[js[k] as usize].transform_point3(p) * w;
                    total += w;
                }
            }
            if total > 0.0 { acc } else { p }
        })
        .collect()
}

/// Index of the largest weight's joint per vertex (`None` for unskinned vertices).
pub fn dominant_joint(skin: &Skin) -> Vec<Option<usize>> {
    skin.joints
        .iter()
        .zip(&skin.weights)
        .map(|(j, w)| {
            let k = (0..4).max_by(|&a, &b| w[a].total_cmp(&w[b]))?;
            (w[k] > 0.0).then_some(j[k] as usize)
        })
        .collect()
}

/// A local affine map `y = c' + L (x - c)` fitted to anchor pairs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalAffine {
    pub center: DVec3,
    pub center_deformed: DVec3,
    pub linear: DMat3,
}

impl LocalAffine {
    pub fn apply(&self, x: DVec3) -> DVec3 {
        self.center_deformed + self.linear * (x - self.center)
    }
}

/// Weighted least-squares affine map from `x_i` to `y_i`:
/// `c = sum w x / sum w`, `c' = sum w y / sum w`, `C = sum w (x - c)(x - c)^T`,
/// `D = sum w (y - c')(x - c)^T`, `L = D C^{-1}`. Equivalently the joint is the
/// minimum-weighted-norm affine combination `sum lambda_i x_i` (`sum lambda = 1`) of
/// the anchors, re-evaluated as `sum lambda_i y_i`; either way an affine deformation
/// of the anchors is reproduced exactly.
///
/// When the anchors are (nearly) planar (`lambda_3 < conditioning lambda_1`), the
/// in-plane part uses the pseudo-inverse and the plane normal `n` is sent to the
/// deformed plane normal `n'` scaled by the square root of the area change:
/// `L = D C^+ + s n' n^T`. Collinear or single anchors give a translation.
pub fn fit_local_affine(x: &[DVec3], y: &[DVec3], w: &[f64], conditioning: f64) -> LocalAffine {
    let total: f64 = w.iter().sum();
    let (c, cd) = if total > 0.0 {
        (
            x.iter().zip(w).map(|(p, &wi)| *p * wi).sum::<DVec3>() / total,
            y.iter().zip(w).map(|(p, &wi)| *p * wi).sum::<DVec3>() / total,
        )
    } else {
        (DVec3::ZERO, DVec3::ZERO)
    };
    let mut cov = DMat3::ZERO;
    let mut d = DMat3::ZERO;
    for ((p, q), &wi) in x.iter().zip(y).zip(w) {
        let (a, b) = (*p - c, *q - cd);
        cov += outer(a, a) * wi;
        d += outer(b, a) * wi;
    }
    let (vals, vecs) = sym_eigen3(cov);
    let linear = if vals[0] <= 0.0 || vals[1] < conditioning * vals[0] {
        DMat3::IDENTITY
    } else if vals[2] >= conditioning * vals[0] {
        d * cov.inverse()
    } else {
        let (e1, e2, n) = (vecs.x_axis, vecs.y_axis, vecs.z_axis);
        let pinv = outer(e1, e1) / vals[0] + outer(e2, e2) / vals[1];
        let lp = d * pinv;
        let cross = (lp * e1).cross(lp * e2);
        let area = cross.length();
        if area > 0.0 {
            lp + outer(cross / area * area.sqrt(), n)
        } else {
            lp
        }
    };
    LocalAffine {
        center: c,
        center_deformed: cd,
        linear,
    }
}

fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// Per joint: where it was, where it went, how many anchors were used.
#[derive(Clone, Debug, Serialize)]
pub struct JointMove {
    pub name: String,
    pub rest: [f64; 3],
    pub refit: [f64; 3],
    pub anchors: usize,
}

/// The refitted skeleton: a skin with new inverse bind matrices, plus diagnostics.
#[derive(Clone, Debug)]
pub struct RefitSkeleton {
    pub skin: Skin,
    pub moves: Vec<JointMove>,
    /// The local affine map of each joint.
    pub maps: Vec<LocalAffine>,
}

/// Move the skeleton of `skin` (bound to positions `rest`) with the deformation
/// `rest -> deformed` (same vertex numbering).
///
/// Joint `j` at rest position `J_j` takes its `k` nearest rest vertices (grown until
/// they span 3D, see [`RigTransferConfig`]) with Gaussian weights
/// `w_i = exp(-(d_i / d_max)^2)`, fits the local affine map `A_j`
/// ([`fit_local_affine`]) and moves to `J'_j = A_j(J_j)`. The new rest world matrix
/// is `W'_j = [R_j M_j | J'_j]` where `W_j = [M_j | J_j]` and `R_j` is the rotation
/// factor of `A_j`'s linear part (identity when `rotate_frames` is off or it has
/// none); the new inverse bind matrix is `IBM'_j = W'_j^{-1}`. Weights are unchanged.
pub fn refit_skeleton(
    skin: &Skin,
    rest: &[DVec3],
    deformed: &[DVec3],
    config: &RigTransferConfig,
) -> Result<RefitSkeleton> {
    if rest.len() != deformed.len() {
        return Err(ApplyError::Mismatch(format!(
            "{} rest positions but {} deformed positions",
            rest.len(),
            deformed.len()
        )));
    }
    let knn = PointKnn::new(rest)?;
    let world = rest_world(skin);
    let mut new_world = Vec::with_capacity(world.len());
    let mut moves = Vec::with_capacity(world.len());
    let mut maps = Vec::with_capacity(world.len());
    for (j, w) in world.iter().enumerate() {
        let joint = w.transform_point3(DVec3::ZERO);
        let mut k = config.k_anchors.clamp(1, rest.len());
        let (map, used) = loop {
            let nn = knn.knn(joint, k);
            let d_max = nn.iter().map(|&(_, d2)| d2).fold(0.0, f64::max).sqrt();
            let xs: Vec<DVec3> = nn.iter().map(|&(i, _)| rest[i]).collect();
            let ys: Vec<DVec3> = nn.iter().map(|&(i, _)| deformed[i]).collect();
            let ws: Vec<f64> = nn
                .iter()
                .map(|&(_, d2)| {
                    if d_max > 0.0 {
                        (-d2 / (d_max * d_max)).exp()
                    } else {
                        1.0
                    }
                })
                .collect();
            let map = fit_local_affine(&xs, &ys, &ws, config.min_conditioning);
            let (vals, _) = sym_eigen3(
                xs.iter()
                    .zip(&ws)
                    .map(|(p, &wi)| outer(*p - map.center, *p - map.center) * wi)
                    .fold(DMat3::ZERO, |a, b| a + b),
            );
            let spans = vals[0] > 0.0 && vals[2] >= config.min_conditioning * vals[0];
            if spans || k >= rest.len() {
                break (map, k);
            }
            k = (k * 2).min(rest.len());
        };
        let moved = map.apply(joint);
        let basis = DMat3::from_mat4(*w);
        let rot = if config.rotate_frames {
            polar_rotation(map.linear).unwrap_or(DMat3::IDENTITY)
        } else {
            DMat3::IDENTITY
        };
        let b = rot * basis;
        new_world.push(DMat4::from_cols(
            b.x_axis.extend(0.0),
            b.y_axis.extend(0.0),
            b.z_axis.extend(0.0),
            moved.extend(1.0),
        ));
        moves.push(JointMove {
            name: skin
                .joint_names
                .get(j)
                .cloned()
                .unwrap_or_else(|| format!("joint{j}")),
            rest: joint.to_array(),
            refit: moved.to_array(),
            anchors: used,
        });
        maps.push(map);
    }
    let mut out = skin.clone();
    out.inverse_bind = new_world.iter().map(|m| m.inverse()).collect();
    Ok(RefitSkeleton {
        skin: out,
        moves,
        maps,
    })
}

fn require_skin(mesh: &Mesh, role: Role) -> Result<&Skin> {
    match &mesh.skin {
        Some(s) if !s.joint_names.is_empty() => Ok(s),
        _ => Err(ApplyError::missing(
            role,
            "skin (joints and weights)",
            "rig transfer needs a rigged source: a glTF/GLB file with a skin, JOINTS_0 and WEIGHTS_0",
        )),
    }
}

/// (a) The registered mesh rigged with the source's skin: same weights, skeleton
/// refitted to the deformed positions ([`refit_skeleton`]); the source's UVs,
/// texture and colours are kept. `source` must have `registered`'s topology.
pub fn rig_registered(
    source: &Mesh,
    registered: &Mesh,
    config: &RigTransferConfig,
) -> Result<(Mesh, RefitSkeleton)> {
    let skin = require_skin(source, Role::Source)?;
    check_same_topology(source, Role::Source, registered, Role::Registered)?;
    let refit = refit_skeleton(skin, &source.v, &registered.v, config)?;
    let mesh = crate::texture::dress(registered, source, Some(refit.skin.clone()));
    Ok((mesh, refit))
}

/// Per-vertex joint indices and weights, as in [`Skin::joints`] / [`Skin::weights`].
pub type SkinRows = (Vec<[u16; 4]>, Vec<[f32; 4]>);

/// Skin weights at surface points of the source: per point `(face, b)`, the joint
/// weights `omega_j = sum_k b_k w_{v_k, j}` interpolated over the face corners, the
/// four largest kept and renormalised to sum 1 (all zero where the source is
/// unskinned). Returns `(joints, weights)` per point.
pub fn transfer_weights(
    skin: &Skin,
    source_f: &[[u32; 3]],
    corr: &Correspondence,
) -> Result<SkinRows> {
    corr.check_faces(source_f.len(), "target-to-source correspondence")?;
    let mut joints = Vec::with_capacity(corr.len());
    let mut weights = Vec::with_capacity(corr.len());
    let mut acc: Vec<(u16, f64)> = Vec::with_capacity(12);
    for (&fi, b) in corr.face.iter().zip(&corr.bary) {
        acc.clear();
        for (k, &vi) in source_f[fi as usize].iter().enumerate() {
            let (js, ws) = (skin.joints[vi as usize], skin.weights[vi as usize]);
            for s in 0..4 {
                let w = f64::from(ws[s]) * b[k];
                if w > 0.0 {
                    match acc.iter_mut().find(|(j, _)| *j == js[s]) {
                        Some((_, x)) => *x += w,
                        None => acc.push((js[s], w)),
                    }
                }
            }
        }
        // Largest first; ties by joint index so the result is deterministic.
        acc.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        acc.truncate(4);
        let total: f64 = acc.iter().map(|x| x.1).sum();
        let mut j4 = [0u16; 4];
        let mut w4 = [0f32; 4];
        if total > 0.0 {
            for (s, &(j, w)) in acc.iter().enumerate() {
                j4[s] = j;
                w4[s] = (w / total) as f32;
            }
        }
        joints.push(j4);
        weights.push(w4);
    }
    Ok((joints, weights))
}

/// (b) The target's own mesh rigged with the refitted skeleton `refit_skin`
/// ([`rig_registered`]) and weights carried from the source through `corr_back`
/// (per target vertex a point on a source face, [`transfer_weights`]).
/// `source_f` are the faces the correspondence refers to (the registered topology).
pub fn rig_target(
    target: &Mesh,
    refit_skin: &Skin,
    source_f: &[[u32; 3]],
    corr_back: &Correspondence,
) -> Result<Mesh> {
    if corr_back.len() != target.v.len() {
        return Err(ApplyError::Mismatch(format!(
            "the target-to-source correspondence has {} entries but the target mesh has {} vertices",
            corr_back.len(),
            target.v.len()
        )));
    }
    let (joints, weights) = transfer_weights(refit_skin, source_f, corr_back)?;
    let mut mesh = target.clone();
    mesh.skin = Some(Skin {
        joints,
        weights,
        ..refit_skin.clone()
    });
    Ok(mesh)
}

/// The mesh coloured by dominant joint (palette colours, grey where unskinned),
/// texture dropped, for previews.
pub fn color_by_joint(mesh: &Mesh) -> Mesh {
    let mut out = Mesh {
        texture: None,
        uv: None,
        f_uv: None,
        skin: None,
        ..mesh.clone()
    };
    if let Some(skin) = &mesh.skin {
        let pal = crate::preview::palette(skin.joint_names.len().max(1));
        out.color = Some(
            dominant_joint(skin)
                .iter()
                .map(|j| j.map_or(glam::Vec3::splat(0.3), |j| pal[j % pal.len()]))
                .collect(),
        );
    }
    out
}
