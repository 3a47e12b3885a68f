//! The parametric human template: MakeHuman's hm08 body with macro and local morph targets and
//! the MPFB2 rigs, in metres, Y up, facing +Z (MakeHuman's axes, decimetres scaled by 0.1; the
//! origin stays MakeHuman's, near the crotch).
//!
//! Every mesh the model produces has the same vertex order and faces (the `body` group of
//! `base.obj`, quads split along their shorter rest diagonal), so the ground-truth map between
//! two instances is the identity.

use glam::{Affine3A, DMat4, Vec3};
use rayon::prelude::*;
use stablescore_mesh::{Mesh, Skin};

use crate::assets::{AssetError, AssetPaths, Result, ensure_assets};
use crate::obj::{GroupedObj, triangulate};
use crate::pose::Pose;
use crate::quality::{QualityReport, expected_normals, quality_report};
use crate::rig::{Rig, Skeleton};
use crate::shape::{LOCAL_MODIFIERS, MacroVar, MacroWeights, ShapeParams, anchors};
use crate::target::Target;

/// Decimetres (MakeHuman units) to metres.
pub const UNIT_SCALE: f32 = 0.1;

/// A corner target of the macro space: weight = product of the weights of its anchors.
#[derive(Clone, Debug)]
pub struct MacroTarget {
    pub name: String,
    pub anchors: Vec<(MacroVar, usize)>,
    pub target: Target,
}

impl MacroTarget {
    pub fn weight(&self, w: &MacroWeights) -> f32 {
        self.anchors.iter().map(|&(v, k)| w.get(v, k)).product()
    }
}

/// The template: base mesh, body topology, targets and rigs.
pub struct TemplateModel {
    /// Every `base.obj` vertex (body, helpers, joint cubes), metres, model axes.
    pub base_rest: Vec<Vec3>,
    /// Body vertex -> base-mesh vertex.
    pub body_to_base: Vec<u32>,
    /// Base-mesh vertex -> body vertex (None for helper geometry).
    pub base_to_body: Vec<Option<u32>>,
    /// Body triangles over body vertex indices, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
    pub macro_targets: Vec<MacroTarget>,
    /// Per [`LOCAL_MODIFIERS`] entry: its `(decr, incr)` target pairs.
    pub local_targets: Vec<Vec<(Target, Target)>>,
    /// The MPFB2 default rig (163 bones) used for posing.
    pub rig: Rig,
    /// The MPFB2 Mixamo-compatible rig (52 bones), for rig transfer.
    pub mixamo: Rig,
    /// The body's UV layout from `base.obj` (`uv` points, per-corner indices aligned with
    /// `faces`), carried by every mesh [`TemplateModel::to_mesh`] makes; `None` if the file's
    /// UVs do not cover the body faces.
    pub uv: Option<(Vec<glam::Vec2>, Vec<[u32; 3]>)>,
    pub paths: AssetPaths,
}

/// Per-corner UVs of `faces` taken from `group` (the same body loaded by the mesh crate, whose
/// triangulation may pick other diagonals or corner orders): each face is found by its vertex
/// set and its corners reordered. `None` if any face is missing.
fn body_uvs(faces: &[[u32; 3]], group: &Mesh) -> Option<(Vec<glam::Vec2>, Vec<[u32; 3]>)> {
    let (uv, f_uv) = (group.uv.as_ref()?, group.f_uv.as_ref()?);
    let key = |t: &[u32; 3]| {
        let mut k = *t;
        k.sort_unstable();
        k
    };
    let by_set: std::collections::HashMap<[u32; 3], usize> = group
        .f
        .iter()
        .enumerate()
        .map(|(i, t)| (key(t), i))
        .collect();
    let mut out = Vec::with_capacity(faces.len());
    for t in faces {
        let g = *by_set.get(&key(t))?;
        let corner = |v: u32| group.f[g].iter().position(|&x| x == v).map(|k| f_uv[g][k]);
        out.push([corner(t[0])?, corner(t[1])?, corner(t[2])?]);
    }
    Some((uv.clone(), out))
}

/// One shaped and posed character.
#[derive(Clone, Debug)]
pub struct Instance {
    /// Shaped rest-pose body vertices.
    pub rest: Vec<Vec3>,
    /// Posed body vertices.
    pub posed: Vec<Vec3>,
    /// Rest skeleton of the default rig on this shape.
    pub skeleton: Skeleton,
    /// Bone deformations of the pose.
    pub deformations: Vec<Affine3A>,
}

/// `(file stem, anchors, required)` of every macro target.
type MacroTargetSpec = (String, Vec<(MacroVar, usize)>, bool);

fn macro_target_list() -> Vec<MacroTargetSpec> {
    use MacroVar::*;
    let mut out = Vec::new();
    let n = |v| anchors(v).len();
    let name = |v, k| anchors(v)[k];
    for g in 0..n(Gender) {
        for a in 0..n(Age) {
            for m in 0..n(Muscle) {
                for w in 0..n(Weight) {
                    let base = format!(
                        "{}-{}-{}-{}",
                        name(Gender, g),
                        name(Age, a),
                        name(Muscle, m),
                        name(Weight, w)
                    );
                    let an = vec![(Gender, g), (Age, a), (Muscle, m), (Weight, w)];
                    out.push((format!("macrodetails/universal-{base}"), an.clone(), true));
                    // One required file per anchor of `var` on top of the base's anchors.
                    let mut one_more = |var: MacroVar, folder: &str| {
                        for k in 0..n(var) {
                            let mut an = an.clone();
                            an.push((var, k));
                            let stem = format!("macrodetails/{folder}/{base}-{}", name(var, k));
                            out.push((stem, an, true));
                        }
                    };
                    one_more(Height, "height");
                    if a > 0 {
                        one_more(Proportions, "proportions");
                    }
                    if g == 0 && a > 0 {
                        for c in 0..n(Cup) {
                            for f in 0..n(Firmness) {
                                let mut an = an.clone();
                                an.push((Cup, c));
                                an.push((Firmness, f));
                                // averagecup-averagefirmness is the neutral breast: no file.
                                out.push((
                                    format!("breast/{base}-{}-{}", name(Cup, c), name(Firmness, f)),
                                    an,
                                    false,
                                ));
                            }
                        }
                    }
                }
            }
            for r in 0..n(Race) {
                out.push((
                    format!(
                        "macrodetails/{}-{}-{}",
                        name(Race, r),
                        name(Gender, g),
                        name(Age, a)
                    ),
                    vec![(Race, r), (Gender, g), (Age, a)],
                    true,
                ));
            }
        }
    }
    out
}

impl TemplateModel {
    /// Fetch the assets if needed and load the model.
    pub fn load() -> Result<Self> {
        let paths = ensure_assets()?;
        Self::load_from(&paths)
    }

    /// Load from extracted assets.
    pub fn load_from(paths: &AssetPaths) -> Result<Self> {
        let obj_path = paths.base_obj();
        let obj = GroupedObj::read(&obj_path)?;
        let base_rest: Vec<Vec3> = obj.v.iter().map(|p| *p * UNIT_SCALE).collect();
        let n_base = base_rest.len();
        let body = obj
            .group("body")
            .ok_or_else(|| AssetError::parse(&obj_path, "no 'body' group"))?;
        let body_to_base = obj.group_vertices("body");
        let mut base_to_body = vec![None; n_base];
        for (i, &b) in body_to_base.iter().enumerate() {
            base_to_body[b as usize] = Some(i as u32);
        }
        let polys: Vec<Vec<u32>> = body
            .iter()
            .map(|p| {
                p.iter()
                    .map(|&b| base_to_body[b as usize].unwrap_or(0))
                    .collect()
            })
            .collect();
        let rest_body: Vec<Vec3> = body_to_base
            .iter()
            .map(|&b| base_rest[b as usize])
            .collect();
        let faces = triangulate(&polys, &rest_body);

        let tdir = paths.targets();
        let list = macro_target_list();
        let loaded: Vec<Option<MacroTarget>> = list
            .par_iter()
            .map(|(name, an, required)| {
                let p = tdir.join(format!("{name}.target.gz"));
                if !*required && !p.exists() {
                    return Ok(None);
                }
                let target = Target::load(&p, n_base, UNIT_SCALE)?;
                Ok((!target.is_empty()).then(|| MacroTarget {
                    name: name.clone(),
                    anchors: an.clone(),
                    target,
                }))
            })
            .collect::<Result<_>>()?;
        let macro_targets: Vec<MacroTarget> = loaded.into_iter().flatten().collect();

        let local_targets: Vec<Vec<(Target, Target)>> = LOCAL_MODIFIERS
            .par_iter()
            .map(|m| {
                m.pairs
                    .iter()
                    .map(|(d, i)| {
                        let ld = |s: &str| {
                            Target::load(&tdir.join(format!("{s}.target.gz")), n_base, UNIT_SCALE)
                        };
                        Ok((ld(d)?, ld(i)?))
                    })
                    .collect::<Result<Vec<_>>>()
            })
            .collect::<Result<_>>()?;

        let n_body = body_to_base.len();
        let load_rig = |name: &str| {
            Rig::load(
                name,
                &paths.rig(name),
                &paths.weights(name),
                &obj,
                &base_to_body,
                n_body,
            )
        };
        let rig = load_rig("default")?;
        let mixamo = load_rig("mixamo")?;
        // The mesh crate's OBJ reader keeps the body's vertex order (body = the leading base
        // vertices) and its UVs; a mismatch only costs the UVs.
        let uv = stablescore_mesh::io::load_obj_group(&obj_path, "body")
            .ok()
            .filter(|g| {
                g.v.len() == body_to_base.len()
                    && g.v.iter().zip(&body_to_base).all(|(p, &b)| {
                        (p.as_vec3() * UNIT_SCALE).distance(base_rest[b as usize]) < 1e-5
                    })
            })
            .and_then(|g| body_uvs(&faces, &g));
        Ok(Self {
            uv,
            base_rest,
            body_to_base,
            base_to_body,
            faces,
            macro_targets,
            local_targets,
            rig,
            mixamo,
            paths: paths.clone(),
        })
    }

    pub fn n_vertices(&self) -> usize {
        self.body_to_base.len()
    }

    /// All base-mesh vertices with the shape applied:
    /// `v = v_base + sum_t w_t(params) d_t + sum_l |x_l| d_l^{sign x_l}`.
    pub fn shaped_base(&self, p: &ShapeParams) -> Vec<Vec3> {
        let mut v = self.base_rest.clone();
        let w = p.macro_weights();
        for t in &self.macro_targets {
            let x = t.weight(&w);
            if x.abs() > 1e-6 {
                t.target.apply(x, &mut v);
            }
        }
        for (pairs, &x) in self.local_targets.iter().zip(p.local.values().iter()) {
            for (decr, incr) in pairs {
                if x > 0.0 {
                    incr.apply(x, &mut v);
                } else if x < 0.0 {
                    decr.apply(-x, &mut v);
                }
            }
        }
        v
    }

    /// The body vertices of a shaped base mesh.
    pub fn body_of(&self, base: &[Vec3]) -> Vec<Vec3> {
        self.body_to_base
            .iter()
            .map(|&b| base[b as usize])
            .collect()
    }

    /// Shape, place the default rig, and pose.
    pub fn instance(&self, shape: &ShapeParams, pose: &Pose) -> Instance {
        let base = self.shaped_base(shape);
        let rest = self.body_of(&base);
        let skeleton = self.rig.skeleton(&base);
        let q = pose.rotations(&self.rig, &skeleton);
        let deformations = self.rig.deformations(&skeleton, &q, pose.root_transform());
        let posed = self.rig.skin(&rest, &deformations);
        Instance {
            rest,
            posed,
            skeleton,
            deformations,
        }
    }

    /// A posed body as a [`Mesh`] (f64 positions, template faces).
    pub fn mesh(&self, shape: &ShapeParams, pose: &Pose) -> Mesh {
        let inst = self.instance(shape, pose);
        self.to_mesh(&inst.posed)
    }

    /// Wrap body vertices with the template faces.
    pub fn to_mesh(&self, v: &[Vec3]) -> Mesh {
        let mut m = Mesh::new(v.iter().map(|p| p.as_dvec3()).collect(), self.faces.clone());
        if let Some((uv, f_uv)) = &self.uv {
            m.uv = Some(uv.clone());
            m.f_uv = Some(f_uv.clone());
        }
        m
    }

    /// A glTF-style skin of `rig` for a rest-pose mesh of this shape: joints at the rig's rest
    /// frames (inverse bind = inverse of `[frame | head]`), four influences per vertex.
    pub fn skin(&self, rig: &Rig, shaped_base: &[Vec3]) -> Skin {
        let skel = rig.skeleton(shaped_base);
        let inverse_bind = skel
            .frames
            .iter()
            .zip(&skel.heads)
            .map(|(f, h)| {
                let m = DMat4::from_cols(
                    f.x_axis.as_dvec3().extend(0.0),
                    f.y_axis.as_dvec3().extend(0.0),
                    f.z_axis.as_dvec3().extend(0.0),
                    h.as_dvec3().extend(1.0),
                );
                m.inverse()
            })
            .collect();
        let (joints, weights) = rig.weights.top4();
        Skin {
            joint_names: rig.bones.clone(),
            parents: rig.parents.clone(),
            inverse_bind,
            joints,
            weights,
        }
    }

    /// A rest-pose body of `shape` carrying `rig`'s skin (bind pose = this mesh), e.g. as the
    /// source of a rig transfer.
    pub fn skinned_rest_mesh(&self, shape: &ShapeParams, rig: &Rig) -> Mesh {
        let base = self.shaped_base(shape);
        let mut mesh = self.to_mesh(&self.body_of(&base));
        mesh.skin = Some(self.skin(rig, &base));
        mesh
    }

    /// Triangle-quality statistics of a posed instance, flipped faces judged against the
    /// skinning deformation.
    pub fn quality(&self, inst: &Instance) -> QualityReport {
        let m = self.rig.blended_linear(&inst.deformations);
        let e = expected_normals(&inst.rest, &self.faces, &m);
        quality_report(&inst.posed, &self.faces, Some(&e))
    }

    /// Coarse body region of every template vertex (from its dominant default-rig bone).
    pub fn body_parts(&self) -> Vec<crate::rig::BodyPart> {
        self.rig
            .weights
            .dominant_bone()
            .iter()
            .map(|&b| crate::rig::body_part(&self.rig.bones[b as usize]))
            .collect()
    }

    /// Names of the macro targets that were loaded (for diagnostics).
    pub fn macro_target_names(&self) -> Vec<&str> {
        self.macro_targets.iter().map(|t| t.name.as_str()).collect()
    }

    /// The rest frame rotation of a bone in world axes (identity if unknown).
    pub fn bone_frame(&self, skel: &Skeleton, bone: &str) -> Option<glam::Mat3> {
        self.rig.bone(bone).map(|b| skel.frames[b])
    }
}
