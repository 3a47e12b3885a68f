//! MPFB2 rigs (`rigs/standard/rig.<name>.json`) and skin weights (`weights.<name>.json`):
//! bone hierarchy, joint placement from the shaped mesh, Blender bone frames, forward kinematics
//! and linear blend skinning.
//!
//! Joint placement: each bone's head and tail is the mean of a set of base-mesh vertices, given by
//! the rig's strategy: `VERTEX` (one vertex), `CUBE` (the vertices of a `joint-*` helper cube of
//! `base.obj`) or `MEAN` (a listed set). Targets move the helper cubes with the body, so the
//! skeleton follows the shape.
//!
//! Bone frames follow Blender (`vec_roll_to_mat3`): the bone's Y axis points head to tail, the
//! frame is the smallest rotation taking world Y to that direction, then rolled about it by
//! `roll`. Blender's world is Z up, so frames are computed on `(x, -z, y)` and mapped back.
//!
//! Posing: every bone `b` gets a rotation `Q_b` expressed in rest (world) axes about its head
//! `h_b`. The deformation of a bone is `D_b = D_parent(b) * T(h_b) Q_b T(-h_b)`, which is what
//! Blender computes for a local pose rotation `L_b` when `Q_b = B_b L_b B_b^T` (`B_b` the rest
//! frame). Linear blend skinning: `v' = sum_b w_vb D_b v`.

use std::collections::HashMap;
use std::path::Path;

use glam::{Affine3A, Mat3, Mat3A, Quat, Vec3, Vec3A};
use serde_json::Value;

use crate::assets::{AssetError, Result};
use crate::obj::GroupedObj;

/// Per-vertex bone weights in compressed rows: the influences of body vertex `i` are
/// `bone[offsets[i]..offsets[i+1]]` with matching `weight`, normalised to sum 1.
#[derive(Clone, Debug, Default)]
pub struct SkinWeights {
    pub offsets: Vec<u32>,
    pub bone: Vec<u16>,
    pub weight: Vec<f32>,
}

impl SkinWeights {
    /// Influences of vertex `i`.
    pub fn of(&self, i: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
        self.bone[a..b]
            .iter()
            .zip(&self.weight[a..b])
            .map(|(&j, &w)| (j as usize, w))
    }

    pub fn n_vertices(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// The bone with the largest weight at each vertex.
    pub fn dominant_bone(&self) -> Vec<u16> {
        (0..self.n_vertices())
            .map(|i| {
                self.of(i)
                    .fold(
                        (0usize, -1.0f32),
                        |best, (j, w)| if w > best.1 { (j, w) } else { best },
                    )
                    .0 as u16
            })
            .collect()
    }

    /// The four largest influences of each vertex, renormalised (glTF-style skins).
    pub fn top4(&self) -> (Vec<[u16; 4]>, Vec<[f32; 4]>) {
        let n = self.n_vertices();
        let mut joints = Vec::with_capacity(n);
        let mut weights = Vec::with_capacity(n);
        for i in 0..n {
            let mut inf: Vec<(usize, f32)> = self.of(i).collect();
            inf.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            inf.truncate(4);
            let s: f32 = inf.iter().map(|x| x.1).sum();
            let mut j = [0u16; 4];
            let mut w = [0f32; 4];
            for (k, (b, x)) in inf.iter().enumerate() {
                j[k] = *b as u16;
                w[k] = if s > 0.0 { x / s } else { 0.0 };
            }
            joints.push(j);
            weights.push(w);
        }
        (joints, weights)
    }
}

/// A rig: bones in parent-before-child order, joint placement rules, rolls and skin weights.
#[derive(Clone, Debug)]
pub struct Rig {
    pub name: String,
    pub bones: Vec<String>,
    pub parents: Vec<Option<usize>>,
    /// Base-mesh vertices whose mean is the head of each bone.
    pub head_vertices: Vec<Vec<u32>>,
    /// Base-mesh vertices whose mean is the tail of each bone.
    pub tail_vertices: Vec<Vec<u32>>,
    /// Blender roll (radians) of each bone.
    pub roll: Vec<f32>,
    /// Skin weights over the body vertices.
    pub weights: SkinWeights,
    index: HashMap<String, usize>,
}

/// Rest joints of a rig placed on one shaped mesh.
#[derive(Clone, Debug)]
pub struct Skeleton {
    pub heads: Vec<Vec3>,
    pub tails: Vec<Vec3>,
    /// Rest frame of each bone (columns: bone X, Y = head->tail, Z), in model axes.
    pub frames: Vec<Mat3>,
}

/// Blender's `vec_roll_to_mat3` for a unit direction `nor` (Blender axes, Z up).
pub fn blender_bone_frame(nor: Vec3, roll: f32) -> Mat3 {
    const SAFE_THRESHOLD: f32 = 6.1e-3;
    const CRITICAL_THRESHOLD: f32 = 2.5e-4;
    let (x, y, z) = (nor.x, nor.y, nor.z);
    let mut theta = 1.0 + y;
    let theta_alt = x * x + z * z;
    let b = if theta > SAFE_THRESHOLD || theta_alt > CRITICAL_THRESHOLD * CRITICAL_THRESHOLD {
        if theta <= SAFE_THRESHOLD {
            theta = theta_alt * 0.5 + theta_alt * theta_alt * 0.125;
        }
        // Columns (Blender stores m[col][row]).
        Mat3::from_cols(
            Vec3::new(1.0 - x * x / theta, -x, -x * z / theta),
            Vec3::new(x, y, z),
            Vec3::new(-x * z / theta, -z, 1.0 - z * z / theta),
        )
    } else {
        Mat3::from_cols(
            Vec3::new(-1.0, 0.0, 0.0),
            Vec3::new(0.0, -1.0, 0.0),
            Vec3::Z,
        )
    };
    Mat3::from_axis_angle(nor, roll) * b
}

/// Model axes (Y up, +Z forward) to Blender axes (Z up, -Y forward): `(x, y, z) -> (x, -z, y)`.
pub const MODEL_TO_BLENDER: Mat3 = Mat3::from_cols(
    Vec3::new(1.0, 0.0, 0.0),
    Vec3::new(0.0, 0.0, 1.0),
    Vec3::new(0.0, -1.0, 0.0),
);

fn parse_placement(
    bone: &str,
    v: &Value,
    obj: &GroupedObj,
    n_base: usize,
    path: &Path,
) -> Result<Vec<u32>> {
    let err = |m: String| AssetError::parse(path, format!("bone '{bone}': {m}"));
    let strategy = v.get("strategy").and_then(Value::as_str).unwrap_or("");
    let idx = match strategy {
        "VERTEX" => vec![
            v.get("vertex_index")
                .and_then(Value::as_u64)
                .ok_or_else(|| err("VERTEX without vertex_index".into()))? as u32,
        ],
        "CUBE" => {
            let name = v
                .get("cube_name")
                .and_then(Value::as_str)
                .ok_or_else(|| err("CUBE without cube_name".into()))?;
            let vs = obj.group_vertices(name);
            if vs.is_empty() {
                return Err(err(format!("joint cube '{name}' not in base.obj")));
            }
            vs
        }
        "MEAN" => v
            .get("vertex_indices")
            .and_then(Value::as_array)
            .ok_or_else(|| err("MEAN without vertex_indices".into()))?
            .iter()
            .map(|x| x.as_u64().map(|i| i as u32))
            .collect::<Option<Vec<u32>>>()
            .ok_or_else(|| err("bad vertex_indices".into()))?,
        s => return Err(err(format!("unknown placement strategy '{s}'"))),
    };
    if idx.is_empty() || idx.iter().any(|&i| i as usize >= n_base) {
        return Err(err(format!(
            "placement vertex out of range (base mesh has {n_base})"
        )));
    }
    Ok(idx)
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|e| AssetError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| AssetError::parse(path, format!("JSON: {e}")))
}

impl Rig {
    /// Load a rig and its weights. `base_to_body` maps base-mesh vertices to body vertices
    /// (weights on non-body vertices are dropped; each body vertex's weights are renormalised).
    pub fn load(
        name: &str,
        rig_path: &Path,
        weights_path: &Path,
        obj: &GroupedObj,
        base_to_body: &[Option<u32>],
        n_body: usize,
    ) -> Result<Self> {
        let json = read_json(rig_path)?;
        let bones_json = json.get("bones").unwrap_or(&json);
        let map = bones_json
            .as_object()
            .ok_or_else(|| AssetError::parse(rig_path, "expected an object of bones"))?;
        let parent_of = |b: &Value| -> Option<String> {
            b.get("parent")
                .and_then(Value::as_str)
                .filter(|s| !s.is_empty())
                .map(str::to_string)
        };
        let roots: Vec<&String> = map
            .iter()
            .filter(|(_, b)| parent_of(b).is_none())
            .map(|(k, _)| k)
            .collect();
        if roots.len() != 1 {
            return Err(AssetError::parse(
                rig_path,
                format!("expected one root bone, found {}", roots.len()),
            ));
        }
        // Depth-first order from the root, children in file order (as anny does).
        let mut bones: Vec<String> = Vec::with_capacity(map.len());
        let mut parents: Vec<Option<usize>> = Vec::with_capacity(map.len());
        let mut stack: Vec<(String, Option<usize>)> = vec![(roots[0].clone(), None)];
        while let Some((b, p)) = stack.pop() {
            let id = bones.len();
            bones.push(b.clone());
            parents.push(p);
            let children: Vec<&String> = map
                .iter()
                .filter(|(_, v)| parent_of(v).as_deref() == Some(b.as_str()))
                .map(|(k, _)| k)
                .collect();
            for c in children.into_iter().rev() {
                stack.push((c.clone(), Some(id)));
            }
        }
        if bones.len() != map.len() {
            return Err(AssetError::parse(
                rig_path,
                format!(
                    "{} bones are not reachable from the root",
                    map.len() - bones.len()
                ),
            ));
        }
        let n_base = obj.v.len();
        let mut head_vertices = Vec::with_capacity(bones.len());
        let mut tail_vertices = Vec::with_capacity(bones.len());
        let mut roll = Vec::with_capacity(bones.len());
        for b in &bones {
            let v = &map[b];
            let h = v
                .get("head")
                .ok_or_else(|| AssetError::parse(rig_path, format!("bone '{b}' has no head")))?;
            let t = v
                .get("tail")
                .ok_or_else(|| AssetError::parse(rig_path, format!("bone '{b}' has no tail")))?;
            head_vertices.push(parse_placement(b, h, obj, n_base, rig_path)?);
            tail_vertices.push(parse_placement(b, t, obj, n_base, rig_path)?);
            roll.push(v.get("roll").and_then(Value::as_f64).unwrap_or(0.0) as f32);
        }
        let index: HashMap<String, usize> = bones
            .iter()
            .enumerate()
            .map(|(i, b)| (b.clone(), i))
            .collect();

        // Weights: {"weights": {bone: [[vertex, weight], ...]}}.
        let wjson = read_json(weights_path)?;
        let wmap = wjson
            .get("weights")
            .and_then(Value::as_object)
            .ok_or_else(|| AssetError::parse(weights_path, "expected a 'weights' object"))?;
        let mut rows: Vec<Vec<(u16, f32)>> = vec![Vec::new(); n_body];
        for (bone, list) in wmap {
            let Some(&bi) = index.get(bone) else {
                return Err(AssetError::parse(
                    weights_path,
                    format!("weights for unknown bone '{bone}'"),
                ));
            };
            let list = list.as_array().ok_or_else(|| {
                AssetError::parse(weights_path, format!("bone '{bone}': expected a list"))
            })?;
            for e in list {
                let (vi, w) = match e.as_array().map(|a| a.as_slice()) {
                    Some([vi, w]) => (vi.as_u64(), w.as_f64()),
                    _ => (None, None),
                };
                let (Some(vi), Some(w)) = (vi, w) else {
                    return Err(AssetError::parse(
                        weights_path,
                        format!("bone '{bone}': bad entry {e}"),
                    ));
                };
                if vi as usize >= n_base || !w.is_finite() {
                    return Err(AssetError::parse(
                        weights_path,
                        format!("bone '{bone}': bad entry {e}"),
                    ));
                }
                if let Some(Some(body)) = base_to_body.get(vi as usize)
                    && w > 0.0
                {
                    rows[*body as usize].push((bi as u16, w as f32));
                }
            }
        }
        let mut weights = SkinWeights {
            offsets: Vec::with_capacity(n_body + 1),
            ..Default::default()
        };
        weights.offsets.push(0);
        let root = 0u16;
        for row in rows.iter_mut() {
            row.sort_by_key(|x| x.0);
            let s: f32 = row.iter().map(|x| x.1).sum();
            if s <= 0.0 {
                // Unweighted vertices follow the root.
                weights.bone.push(root);
                weights.weight.push(1.0);
            } else {
                for &(b, w) in row.iter() {
                    weights.bone.push(b);
                    weights.weight.push(w / s);
                }
            }
            weights.offsets.push(weights.bone.len() as u32);
        }
        Ok(Self {
            name: name.to_string(),
            bones,
            parents,
            head_vertices,
            tail_vertices,
            roll,
            weights,
            index,
        })
    }

    /// Index of a bone by name.
    pub fn bone(&self, name: &str) -> Option<usize> {
        self.index.get(name).copied()
    }

    pub fn n_bones(&self) -> usize {
        self.bones.len()
    }

    /// Place the joints on a shaped base mesh (all base vertices, model axes).
    pub fn skeleton(&self, base: &[Vec3]) -> Skeleton {
        let mean =
            |ix: &[u32]| ix.iter().map(|&i| base[i as usize]).sum::<Vec3>() / ix.len() as f32;
        let heads: Vec<Vec3> = self.head_vertices.iter().map(|ix| mean(ix)).collect();
        let tails: Vec<Vec3> = self.tail_vertices.iter().map(|ix| mean(ix)).collect();
        let b2m = MODEL_TO_BLENDER.transpose();
        let frames = heads
            .iter()
            .zip(&tails)
            .zip(&self.roll)
            .map(|((h, t), &r)| {
                let d = MODEL_TO_BLENDER * (*t - *h);
                let nor = d.try_normalize().unwrap_or(Vec3::Z);
                b2m * blender_bone_frame(nor, r)
            })
            .collect();
        Skeleton {
            heads,
            tails,
            frames,
        }
    }

    /// Forward kinematics: the deformation `D_b` of every bone for rest-axes rotations `q`
    /// (one per bone) about the bone heads, then a global `root` transform.
    pub fn deformations(&self, skel: &Skeleton, q: &[Quat], root: Affine3A) -> Vec<Affine3A> {
        let mut d: Vec<Affine3A> = Vec::with_capacity(self.n_bones());
        for (b, &qb) in q.iter().enumerate().take(self.n_bones()) {
            let h = skel.heads[b];
            let local = Affine3A::from_rotation_translation(qb, h - qb * h);
            let parent = match self.parents[b] {
                Some(p) => d[p],
                None => root,
            };
            d.push(parent * local);
        }
        d
    }

    /// Linear blend skinning of the rest body vertices with deformations `d`.
    pub fn skin(&self, rest: &[Vec3], d: &[Affine3A]) -> Vec<Vec3> {
        use rayon::prelude::*;
        let w = &self.weights;
        rest.par_iter()
            .enumerate()
            .with_min_len(1024)
            .map(|(i, &p)| {
                let mut m = Mat3A::ZERO;
                let mut t = Vec3A::ZERO;
                for (b, x) in w.of(i) {
                    m += d[b].matrix3 * x;
                    t += d[b].translation * x;
                }
                Vec3::from(m * Vec3A::from(p) + t)
            })
            .collect()
    }
}

impl Rig {
    /// The linear part `sum_b w_vb R_b` of the skinning transform at every vertex.
    pub fn blended_linear(&self, d: &[Affine3A]) -> Vec<Mat3> {
        (0..self.weights.n_vertices())
            .map(|i| {
                let mut m = Mat3A::ZERO;
                for (b, x) in self.weights.of(i) {
                    m += d[b].matrix3 * x;
                }
                Mat3::from(m)
            })
            .collect()
    }
}

/// Coarse body regions, from bone names of the MPFB2 rigs (default and Mixamo).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum BodyPart {
    Head,
    Torso,
    LeftArm,
    LeftHand,
    RightArm,
    RightHand,
    LeftLeg,
    LeftFoot,
    RightLeg,
    RightFoot,
}

/// The body region a bone belongs to.
pub fn body_part(bone: &str) -> BodyPart {
    let b = bone.strip_prefix("mixamorig:").unwrap_or(bone);
    let lower = b.to_ascii_lowercase();
    let left = b.ends_with(".L") || b.starts_with("Left");
    let right = b.ends_with(".R") || b.starts_with("Right");
    let has = |s: &str| lower.contains(s);
    let side = |l: BodyPart, r: BodyPart, mid: BodyPart| {
        if left {
            l
        } else if right {
            r
        } else {
            mid
        }
    };
    if has("finger") || has("metacarpal") || (has("hand") && !has("forearm")) {
        return side(BodyPart::LeftHand, BodyPart::RightHand, BodyPart::Torso);
    }
    if has("wrist") || has("arm") || has("shoulder") {
        return side(BodyPart::LeftArm, BodyPart::RightArm, BodyPart::Torso);
    }
    if has("toe") || has("foot") {
        return side(BodyPart::LeftFoot, BodyPart::RightFoot, BodyPart::Torso);
    }
    if has("leg") {
        return side(BodyPart::LeftLeg, BodyPart::RightLeg, BodyPart::Torso);
    }
    if has("neck")
        || has("head")
        || has("jaw")
        || has("eye")
        || has("tongue")
        || has("oris")
        || has("levator")
        || has("oculi")
        || has("orbicularis")
        || has("risorius")
        || has("temporalis")
        || has("special")
        || has("ear")
    {
        return BodyPart::Head;
    }
    BodyPart::Torso
}

/// Euler angles `(x, y, z)` in Blender's default `XYZ` order (X applied first) to a quaternion.
pub fn blender_euler_xyz(e: Vec3) -> Quat {
    Quat::from_rotation_z(e.z) * Quat::from_rotation_y(e.y) * Quat::from_rotation_x(e.x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
        (a - b).length() < tol
    }

    #[test]
    fn bone_frame_y_is_direction_and_orthonormal() {
        for d in [
            Vec3::new(0.3, 0.5, -0.8),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, -1.0, 0.0),
            Vec3::new(1e-5, -1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        ] {
            let n = d.normalize();
            for roll in [0.0, 0.7, -2.0] {
                let m = blender_bone_frame(n, roll);
                assert!(close(m.y_axis, n, 1e-4), "{d:?}");
                let mtm = m.transpose() * m;
                assert!(mtm.abs_diff_eq(Mat3::IDENTITY, 1e-4), "{mtm:?}");
                assert!((m.determinant() - 1.0).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn bone_frame_is_smallest_rotation_and_roll_turns_about_y() {
        // Bone along world Y: identity frame at zero roll.
        assert!(blender_bone_frame(Vec3::Y, 0.0).abs_diff_eq(Mat3::IDENTITY, 1e-6));
        // Bone along +X (Blender): smallest rotation from Y to X is -90 degrees about Z.
        let m = blender_bone_frame(Vec3::X, 0.0);
        assert!(close(m.x_axis, Vec3::new(0.0, -1.0, 0.0), 1e-5), "{m:?}");
        assert!(close(m.z_axis, Vec3::Z, 1e-5));
        // Roll rotates X and Z about the bone axis.
        let r = blender_bone_frame(Vec3::X, std::f32::consts::FRAC_PI_2);
        // R_x(90) (0, -1, 0) = (0, 0, -1).
        assert!(close(r.x_axis, -Vec3::Z, 1e-5), "{r:?}");
    }

    #[test]
    fn model_to_blender_axes() {
        assert!(close(MODEL_TO_BLENDER * Vec3::Y, Vec3::Z, 1e-6));
        assert!(close(MODEL_TO_BLENDER * Vec3::Z, -Vec3::Y, 1e-6));
        assert!(close(MODEL_TO_BLENDER * Vec3::X, Vec3::X, 1e-6));
        assert!((MODEL_TO_BLENDER.determinant() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn euler_xyz_applies_x_first() {
        let q = blender_euler_xyz(Vec3::new(
            std::f32::consts::FRAC_PI_2,
            0.0,
            std::f32::consts::FRAC_PI_2,
        ));
        // X first: Y -> Z; then Z about Z stays Z.
        assert!(close(q * Vec3::Y, Vec3::Z, 1e-5));
        // X first: X stays X; then Z turns X to Y.
        assert!(close(q * Vec3::X, Vec3::Y, 1e-5));
    }

    /// A two-bone chain along +Y with all weight on bone 1 for the top vertex.
    fn chain() -> (Rig, Skeleton) {
        let rig = Rig {
            name: "t".into(),
            bones: vec!["a".into(), "b".into()],
            parents: vec![None, Some(0)],
            head_vertices: vec![vec![0], vec![1]],
            tail_vertices: vec![vec![1], vec![2]],
            roll: vec![0.0, 0.0],
            weights: SkinWeights {
                offsets: vec![0, 1, 3, 4],
                bone: vec![0, 0, 1, 1],
                weight: vec![1.0, 0.5, 0.5, 1.0],
            },
            index: [("a".to_string(), 0), ("b".to_string(), 1)]
                .into_iter()
                .collect(),
        };
        let base = vec![Vec3::ZERO, Vec3::Y, 2.0 * Vec3::Y];
        let skel = rig.skeleton(&base);
        (rig, skel)
    }

    #[test]
    fn fk_and_lbs_closed_form() {
        let (rig, skel) = chain();
        let rest = vec![Vec3::ZERO, Vec3::Y, 2.0 * Vec3::Y];
        // Rest pose: identity.
        let d = rig.deformations(&skel, &[Quat::IDENTITY; 2], Affine3A::IDENTITY);
        let v = rig.skin(&rest, &d);
        for (a, b) in v.iter().zip(&rest) {
            assert!(close(*a, *b, 1e-6));
        }
        // Bend bone b by 90 degrees about Z at its head (0,1,0): the tip goes to (-1, 1, 0).
        let q = [
            Quat::IDENTITY,
            Quat::from_rotation_z(std::f32::consts::FRAC_PI_2),
        ];
        let d = rig.deformations(&skel, &q, Affine3A::IDENTITY);
        let v = rig.skin(&rest, &d);
        assert!(close(v[2], Vec3::new(-1.0, 1.0, 0.0), 1e-5), "{:?}", v[2]);
        assert!(close(v[1], Vec3::Y, 1e-6));
        // Rotating the parent carries the child: 90 degrees about Z at the origin.
        let q = [
            Quat::from_rotation_z(std::f32::consts::FRAC_PI_2),
            Quat::IDENTITY,
        ];
        let d = rig.deformations(&skel, &q, Affine3A::IDENTITY);
        let v = rig.skin(&rest, &d);
        assert!(close(v[2], Vec3::new(-2.0, 0.0, 0.0), 1e-5));
        // Blended vertex: half of each bone's transform.
        let q = [Quat::IDENTITY, Quat::from_rotation_z(std::f32::consts::PI)];
        let d = rig.deformations(&skel, &q, Affine3A::IDENTITY);
        let v = rig.skin(&rest, &d);
        // The tip rotates 180 degrees about (0,1,0): (0,2,0) -> (0,0,0).
        assert!(close(v[2], Vec3::ZERO, 1e-5), "{:?}", v[2]);
        // The middle vertex (0,1,0) sits on the joint: both bones keep it.
        assert!(close(v[1], Vec3::Y, 1e-5));
    }

    #[test]
    fn body_parts_of_bone_names() {
        assert_eq!(body_part("finger2-3.L"), BodyPart::LeftHand);
        assert_eq!(body_part("metacarpal1.R"), BodyPart::RightHand);
        assert_eq!(body_part("lowerarm01.L"), BodyPart::LeftArm);
        assert_eq!(body_part("upperarm02.R"), BodyPart::RightArm);
        assert_eq!(body_part("wrist.L"), BodyPart::LeftArm);
        assert_eq!(body_part("shoulder01.R"), BodyPart::RightArm);
        assert_eq!(body_part("clavicle.L"), BodyPart::Torso);
        assert_eq!(body_part("upperleg01.L"), BodyPart::LeftLeg);
        assert_eq!(body_part("toe3-2.R"), BodyPart::RightFoot);
        assert_eq!(body_part("foot.L"), BodyPart::LeftFoot);
        assert_eq!(body_part("spine03"), BodyPart::Torso);
        assert_eq!(body_part("pelvis.L"), BodyPart::Torso);
        assert_eq!(body_part("neck02"), BodyPart::Head);
        assert_eq!(body_part("oris03.L"), BodyPart::Head);
        assert_eq!(body_part("mixamorig:LeftForeArm"), BodyPart::LeftArm);
        assert_eq!(body_part("mixamorig:LeftHandIndex2"), BodyPart::LeftHand);
        assert_eq!(body_part("mixamorig:RightUpLeg"), BodyPart::RightLeg);
        assert_eq!(body_part("mixamorig:RightToeBase"), BodyPart::RightFoot);
        assert_eq!(body_part("mixamorig:Head"), BodyPart::Head);
        assert_eq!(body_part("mixamorig:Spine1"), BodyPart::Torso);
    }

    #[test]
    fn top4_renormalises() {
        let w = SkinWeights {
            offsets: vec![0, 6],
            bone: vec![0, 1, 2, 3, 4, 5],
            weight: vec![0.05, 0.3, 0.1, 0.25, 0.2, 0.1],
        };
        let (j, x) = w.top4();
        assert_eq!(j[0], [1, 3, 4, 2]);
        let s: f32 = x[0].iter().sum();
        assert!((s - 1.0).abs() < 1e-6);
        assert!((x[0][0] - 0.3 / 0.85).abs() < 1e-6);
        assert_eq!(w.dominant_bone(), vec![1]);
    }
}
