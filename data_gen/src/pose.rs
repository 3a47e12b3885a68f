//! Poses for the MPFB2 default rig: anatomical joint angles with plausible limits, the A-pose and
//! T-pose presets, MPFB pose files (`poses/*/*.json`, bone-local Blender Euler angles), and a
//! seeded sampler.
//!
//! Axes (model space, rest pose): `+X` is the character's left, `+Y` up, `+Z` forward. Every
//! angle below is a rotation in these rest axes about the joint (see [`crate::rig`]):
//!
//! - spine / neck: `flex` about `+X` (bend forward), `side` about `-Z` (bend to the left),
//!   `twist` about `+Y` (turn to the left); spread over spine05..spine01 and neck01..head;
//! - arm: `elevation` is absolute (0 = horizontal, `-pi/4` = A-pose, negative = down), reached
//!   by abduction about `+Z` (left) / `-Z` (right) at the shoulder; `flexion` then swings the
//!   arm forwards out of the frontal plane (about `d x Z`, `d` the abducted arm direction);
//!   `twist` turns it about its own axis; `elbow` is the absolute bend
//!   (0 = straight) about the elbow's hinge axis (the bone's Blender X axis); `wrist` bends the
//!   hand;
//! - leg: `abduction` spreads the thigh outwards, `flexion` raises it forwards (as for arms),
//!   `twist` about its axis, `knee` absolute bend (heel backwards), `ankle` about the foot's X;
//! - `finger_curl` bends every finger joint (thumbs half as much).

use std::collections::BTreeMap;
use std::path::Path;

use glam::{Affine3A, Quat, Vec3};
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::assets::{AssetError, Result};
use crate::rig::{Rig, Skeleton, blender_euler_xyz};

/// Angles of one arm (radians).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ArmAngles {
    /// Absolute elevation of the upper arm in the frontal plane (None = keep the rest pose).
    pub elevation: Option<f32>,
    pub flexion: f32,
    pub twist: f32,
    /// Absolute elbow bend (None = keep the rest bend).
    pub elbow: Option<f32>,
    pub wrist: f32,
}

impl Default for ArmAngles {
    fn default() -> Self {
        Self {
            elevation: None,
            flexion: 0.0,
            twist: 0.0,
            elbow: None,
            wrist: 0.0,
        }
    }
}

/// Angles of one leg (radians).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LegAngles {
    pub flexion: f32,
    pub abduction: f32,
    pub twist: f32,
    /// Absolute knee bend (None = keep the rest bend).
    pub knee: Option<f32>,
    pub ankle: f32,
}

/// A pose of the default rig: optional MPFB bone-local rotations, then anatomical angles.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Pose {
    /// Turn of the whole body about `+Y`.
    pub root_yaw: f32,
    pub spine_flex: f32,
    pub spine_side: f32,
    pub spine_twist: f32,
    pub neck_flex: f32,
    pub neck_side: f32,
    pub neck_twist: f32,
    pub arm_l: ArmAngles,
    pub arm_r: ArmAngles,
    pub leg_l: LegAngles,
    pub leg_r: LegAngles,
    pub finger_curl: f32,
    /// Bone-local Blender Euler XYZ rotations, as in MPFB pose files (applied first).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub local_euler: BTreeMap<String, [f32; 3]>,
}

/// Joint limits and how often the sampler uses each preset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PoseLimits {
    pub root_yaw: (f32, f32),
    pub spine_flex: (f32, f32),
    pub spine_side: (f32, f32),
    pub spine_twist: (f32, f32),
    pub neck_flex: (f32, f32),
    pub neck_side: (f32, f32),
    pub neck_twist: (f32, f32),
    pub arm_elevation: (f32, f32),
    pub arm_flexion: (f32, f32),
    pub arm_twist: (f32, f32),
    pub elbow: (f32, f32),
    pub wrist: (f32, f32),
    pub leg_flexion: (f32, f32),
    pub leg_abduction: (f32, f32),
    pub leg_twist: (f32, f32),
    pub knee: (f32, f32),
    pub ankle: (f32, f32),
    pub finger_curl: (f32, f32),
    /// Probability of returning the exact A-pose, T-pose.
    pub p_a_pose: f64,
    pub p_t_pose: f64,
    /// Probability that a joint group stays near neutral (small noise) instead of using its
    /// full range; keeps a share of calm poses.
    pub p_calm: f64,
    /// Probability of a hard pose ([`Pose::sample_hard`]: arms overhead or behind the back,
    /// hands on the body, crossed arms, deep bends, sitting, kneeling, lunges). 0 draws no extra
    /// random number, so standard poses of a seed stay as they were.
    pub p_hard: f64,
}

impl Default for PoseLimits {
    fn default() -> Self {
        Self {
            root_yaw: (0.0, 0.0),
            spine_flex: (-0.3, 0.6),
            spine_side: (-0.35, 0.35),
            spine_twist: (-0.5, 0.5),
            neck_flex: (-0.4, 0.5),
            neck_side: (-0.35, 0.35),
            neck_twist: (-0.7, 0.7),
            arm_elevation: (-1.25, 1.2),
            arm_flexion: (-0.5, 1.4),
            arm_twist: (-0.5, 0.5),
            elbow: (0.0, 2.0),
            wrist: (-0.5, 0.5),
            leg_flexion: (-0.3, 1.35),
            leg_abduction: (-0.12, 0.6),
            leg_twist: (-0.4, 0.4),
            knee: (0.0, 1.9),
            ankle: (-0.4, 0.4),
            finger_curl: (0.0, 0.8),
            p_a_pose: 0.05,
            p_t_pose: 0.05,
            p_calm: 0.3,
            p_hard: 0.0,
        }
    }
}

impl PoseLimits {
    /// The hard pose set: every draw is a hard pose ([`Pose::sample_hard`]).
    pub fn hard() -> Self {
        Self {
            p_hard: 1.0,
            ..Self::default()
        }
    }

    /// Wide ranges for the hard set's free limbs: arms up to about 170 degrees from hanging
    /// (1.45 rad above horizontal) and behind the body, thighs above level, deep bends.
    pub fn wide() -> Self {
        Self {
            spine_flex: (-0.6, 1.3),
            spine_side: (-0.7, 0.7),
            spine_twist: (-0.8, 0.8),
            arm_elevation: (-1.35, 1.45),
            arm_flexion: (-0.8, 1.6),
            arm_twist: (-0.7, 0.7),
            elbow: (0.0, 2.3),
            leg_flexion: (-0.5, 2.0),
            leg_abduction: (-0.25, 0.8),
            knee: (0.0, 2.3),
            p_a_pose: 0.0,
            p_t_pose: 0.0,
            p_calm: 0.1,
            ..Self::default()
        }
    }
}

/// Arm archetypes of the hard set (each drawn with jitter inside its ranges).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArmArchetype {
    Down,
    Overhead,
    Forward,
    Behind,
    HandOnHead,
    HandOnHip,
    HandOnChest,
    /// Both forearms folded across the chest (always both arms).
    Crossed,
    /// Uniform within [`PoseLimits::wide`].
    Free,
}

/// Leg archetypes of the hard set; each gives both legs (which side leads is random).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LegArchetype {
    Stand,
    /// Hips and knees about 90 degrees.
    Sit,
    /// Thighs down, shins folded back.
    Kneel,
    Lunge,
    /// One thigh across the other.
    Crossed,
    RaisedKnee,
    Wide,
    Free,
}

/// Spine archetypes of the hard set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpineArchetype {
    Upright,
    ForwardBend,
    BackBend,
    SideBend,
    Twist,
    Free,
}

pub const ARMS: [ArmArchetype; 9] = [
    ArmArchetype::Down,
    ArmArchetype::Overhead,
    ArmArchetype::Forward,
    ArmArchetype::Behind,
    ArmArchetype::HandOnHead,
    ArmArchetype::HandOnHip,
    ArmArchetype::HandOnChest,
    ArmArchetype::Crossed,
    ArmArchetype::Free,
];
/// The archetypes one arm can take alone (crossed arms take both).
const ONE_ARM: [ArmArchetype; 8] = [
    ArmArchetype::Down,
    ArmArchetype::Overhead,
    ArmArchetype::Forward,
    ArmArchetype::Behind,
    ArmArchetype::HandOnHead,
    ArmArchetype::HandOnHip,
    ArmArchetype::HandOnChest,
    ArmArchetype::Free,
];
pub const LEGS: [LegArchetype; 8] = [
    LegArchetype::Stand,
    LegArchetype::Sit,
    LegArchetype::Kneel,
    LegArchetype::Lunge,
    LegArchetype::Crossed,
    LegArchetype::RaisedKnee,
    LegArchetype::Wide,
    LegArchetype::Free,
];
pub const SPINES: [SpineArchetype; 6] = [
    SpineArchetype::Upright,
    SpineArchetype::ForwardBend,
    SpineArchetype::BackBend,
    SpineArchetype::SideBend,
    SpineArchetype::Twist,
    SpineArchetype::Free,
];

fn uniform<R: Rng + ?Sized>(rng: &mut R, (lo, hi): (f32, f32)) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

fn pick<R: Rng + ?Sized, T: Copy>(rng: &mut R, items: &[T]) -> T {
    items[rng.random_range(0..items.len())]
}

impl ArmArchetype {
    /// One arm of this archetype: (elevation, flexion, twist, elbow) ranges, radians.
    fn ranges(self) -> [(f32, f32); 4] {
        match self {
            Self::Down => [(-1.35, -1.0), (-0.2, 0.3), (-0.3, 0.3), (0.0, 0.5)],
            Self::Overhead => [(1.15, 1.45), (-0.2, 0.4), (-0.3, 0.3), (0.0, 0.6)],
            Self::Forward => [(-0.3, 0.3), (1.0, 1.5), (-0.3, 0.3), (0.0, 0.8)],
            Self::Behind => [(-1.2, -0.8), (-0.8, -0.5), (-0.3, 0.3), (0.4, 1.4)],
            Self::HandOnHead => [(0.45, 0.8), (0.3, 0.6), (-0.2, 0.2), (2.1, 2.4)],
            Self::HandOnHip => [(-0.8, -0.55), (-0.35, -0.1), (1.0, 1.3), (1.4, 1.8)],
            Self::HandOnChest => [(-1.2, -0.95), (0.5, 0.8), (0.6, 0.9), (2.1, 2.4)],
            Self::Crossed => [(-1.1, -0.85), (1.0, 1.25), (1.0, 1.3), (1.9, 2.2)],
            Self::Free => {
                let w = PoseLimits::wide();
                [w.arm_elevation, w.arm_flexion, w.arm_twist, w.elbow]
            }
        }
    }

    /// One arm of this archetype.
    pub fn draw<R: Rng + ?Sized>(self, rng: &mut R) -> ArmAngles {
        let [e, f, t, b] = self.ranges();
        ArmAngles {
            elevation: Some(uniform(rng, e)),
            flexion: uniform(rng, f),
            twist: uniform(rng, t),
            elbow: Some(uniform(rng, b)),
            wrist: uniform(rng, (-0.4, 0.4)),
        }
    }
}

impl LegArchetype {
    /// (leading leg, other leg).
    pub fn draw<R: Rng + ?Sized>(self, rng: &mut R) -> (LegAngles, LegAngles) {
        let mut leg = |flexion: (f32, f32), abduction: (f32, f32), knee: (f32, f32)| LegAngles {
            flexion: uniform(rng, flexion),
            abduction: uniform(rng, abduction),
            twist: uniform(rng, (-0.2, 0.2)),
            knee: Some(uniform(rng, knee)),
            ankle: uniform(rng, (-0.3, 0.3)),
        };
        match self {
            Self::Stand => (
                leg((-0.1, 0.15), (0.0, 0.15), (0.0, 0.2)),
                leg((-0.1, 0.15), (0.0, 0.15), (0.0, 0.2)),
            ),
            Self::Sit => (
                leg((1.4, 1.7), (0.05, 0.3), (1.4, 1.75)),
                leg((1.4, 1.7), (0.05, 0.3), (1.4, 1.75)),
            ),
            Self::Kneel => (
                leg((-0.1, 0.2), (0.05, 0.2), (2.0, 2.3)),
                leg((-0.1, 0.2), (0.05, 0.2), (2.0, 2.3)),
            ),
            Self::Lunge => (
                leg((0.9, 1.3), (0.05, 0.2), (1.2, 1.6)),
                leg((-0.55, -0.3), (0.0, 0.15), (0.1, 0.5)),
            ),
            Self::Crossed => (
                leg((0.3, 0.5), (-0.4, -0.3), (0.1, 0.4)),
                leg((-0.1, 0.1), (0.0, 0.1), (0.0, 0.2)),
            ),
            Self::RaisedKnee => (
                leg((1.7, 2.0), (0.0, 0.3), (1.6, 2.1)),
                leg((-0.1, 0.1), (0.0, 0.15), (0.0, 0.2)),
            ),
            Self::Wide => (
                leg((-0.1, 0.2), (0.5, 0.8), (0.0, 0.5)),
                leg((-0.1, 0.2), (0.5, 0.8), (0.0, 0.5)),
            ),
            Self::Free => {
                let w = PoseLimits::wide();
                (
                    leg(w.leg_flexion, w.leg_abduction, w.knee),
                    leg(w.leg_flexion, w.leg_abduction, w.knee),
                )
            }
        }
    }
}

impl SpineArchetype {
    /// (flex, side, twist) ranges; side and twist get a random sign.
    pub fn ranges(self) -> [(f32, f32); 3] {
        match self {
            Self::Upright => [(-0.1, 0.15), (0.0, 0.1), (0.0, 0.15)],
            Self::ForwardBend => [(0.9, 1.3), (0.0, 0.15), (0.0, 0.2)],
            Self::BackBend => [(-0.7, -0.45), (0.0, 0.1), (0.0, 0.15)],
            Self::SideBend => [(-0.1, 0.2), (0.5, 0.7), (0.0, 0.2)],
            Self::Twist => [(-0.1, 0.3), (0.0, 0.15), (0.55, 0.8)],
            Self::Free => {
                let w = PoseLimits::wide();
                [w.spine_flex, (0.0, w.spine_side.1), (0.0, w.spine_twist.1)]
            }
        }
    }
}

const SPINE: [&str; 5] = ["spine05", "spine04", "spine03", "spine02", "spine01"];
const NECK: [&str; 4] = ["neck01", "neck02", "neck03", "head"];

fn sided(name: &str, left: bool) -> String {
    format!("{name}.{}", if left { "L" } else { "R" })
}

/// Angle between two directions.
fn angle_between(a: Vec3, b: Vec3) -> f32 {
    a.normalize_or_zero()
        .dot(b.normalize_or_zero())
        .clamp(-1.0, 1.0)
        .acos()
}

impl Pose {
    /// The rest pose of MakeHuman (arms about 45 degrees down, elbows slightly bent).
    pub fn rest() -> Self {
        Self::default()
    }

    /// A-pose: arms 45 degrees below horizontal, elbows and knees straight.
    pub fn a_pose() -> Self {
        Self::arms_at(-std::f32::consts::FRAC_PI_4)
    }

    /// T-pose: arms horizontal, elbows and knees straight.
    pub fn t_pose() -> Self {
        Self::arms_at(0.0)
    }

    fn arms_at(elevation: f32) -> Self {
        let arm = ArmAngles {
            elevation: Some(elevation),
            elbow: Some(0.0),
            ..Default::default()
        };
        let leg = LegAngles {
            knee: Some(0.0),
            ..Default::default()
        };
        Self {
            arm_l: arm.clone(),
            arm_r: arm,
            leg_l: leg.clone(),
            leg_r: leg,
            ..Default::default()
        }
    }

    /// Read an MPFB pose file (`{"bone_rotations": {bone: [x, y, z]}}`, Blender Euler XYZ in
    /// the bone's local frame).
    pub fn from_mpfb_json(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| AssetError::io(path, e))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| AssetError::parse(path, format!("JSON: {e}")))?;
        let rot = v
            .get("bone_rotations")
            .and_then(|r| r.as_object())
            .ok_or_else(|| AssetError::parse(path, "no 'bone_rotations' object"))?;
        let mut local_euler = BTreeMap::new();
        for (bone, e) in rot {
            let arr: Option<Vec<f32>> = e
                .as_array()
                .and_then(|a| a.iter().map(|x| x.as_f64().map(|x| x as f32)).collect());
            match arr.as_deref() {
                Some([x, y, z]) if x.is_finite() && y.is_finite() && z.is_finite() => {
                    local_euler.insert(bone.clone(), [*x, *y, *z]);
                }
                _ => {
                    return Err(AssetError::parse(
                        path,
                        format!("bone '{bone}': expected [x, y, z]"),
                    ));
                }
            }
        }
        Ok(Self {
            local_euler,
            ..Default::default()
        })
    }

    /// The global transform applied to the root (yaw about +Y).
    pub fn root_transform(&self) -> Affine3A {
        Affine3A::from_rotation_y(self.root_yaw)
    }

    /// Rest-axes rotation of every bone of `rig` (identity for bones this pose does not move).
    pub fn rotations(&self, rig: &Rig, skel: &Skeleton) -> Vec<Quat> {
        let mut q = vec![Quat::IDENTITY; rig.n_bones()];
        for (bone, e) in &self.local_euler {
            if let Some(b) = rig.bone(bone) {
                let f = Quat::from_mat3(&skel.frames[b]);
                q[b] = f * blender_euler_xyz(Vec3::from_array(*e)) * f.conjugate();
            }
        }
        // Premultiply a world rotation onto bone `name`.
        fn apply_to(q: &mut [Quat], rig: &Rig, name: &str, r: Quat) {
            if let Some(b) = rig.bone(name) {
                q[b] = r * q[b];
            }
        }
        // Flexion, side bend and twist, each spread evenly over the spine's (neck's) bones.
        let chains: [(&[&str], f32, f32, f32); 2] = [
            (&SPINE, self.spine_flex, self.spine_side, self.spine_twist),
            (&NECK, self.neck_flex, self.neck_side, self.neck_twist),
        ];
        for (chain, flex, side, twist) in chains {
            let n = chain.len() as f32;
            let r = Quat::from_rotation_x(flex / n)
                * Quat::from_rotation_z(-side / n)
                * Quat::from_rotation_y(twist / n);
            for s in chain {
                apply_to(&mut q, rig, s, r);
            }
        }
        // The two segments of a limb from the heads of its three bones.
        let segments = |top: &str, mid: &str, end: &str, left: bool| -> Option<(Vec3, Vec3)> {
            let head = |name: &str| rig.bone(&sided(name, left)).map(|b| skel.heads[b]);
            let (a, b, c) = (head(top)?, head(mid)?, head(end)?);
            Some((b - a, c - b))
        };
        // A hinge joint (elbow, knee): absolute bend about the bone's X axis, oriented so
        // + bends; `None` keeps the rest bend.
        let bend_hinge =
            |q: &mut [Quat], name: &str, a: Vec3, b: Vec3, fallback: Vec3, bend: Option<f32>| {
                if let Some(i) = rig.bone(name) {
                    let x = skel.frames[i].x_axis;
                    let bend_rest = angle_between(a, b);
                    let axis = hinge_axis(x, a, b, fallback);
                    let target = bend.unwrap_or(bend_rest);
                    q[i] = Quat::from_axis_angle(axis, target - bend_rest) * q[i];
                }
            };
        // A rotation about the bone's own X axis (wrist, ankle).
        let turn_x = |q: &mut [Quat], name: &str, angle: f32| {
            if let Some(i) = rig.bone(name) {
                q[i] = Quat::from_axis_angle(skel.frames[i].x_axis, angle) * q[i];
            }
        };
        for left in [true, false] {
            let side = if left { 1.0 } else { -1.0 };
            let arm = if left { &self.arm_l } else { &self.arm_r };
            let Some((upper, fore)) = segments("upperarm01", "lowerarm01", "wrist", left) else {
                continue;
            };
            let elbow = sided("lowerarm01", left);
            bend_hinge(&mut q, &elbow, upper, fore, Vec3::Z, arm.elbow);
            turn_x(&mut q, &sided("wrist", left), arm.wrist);
            // Shoulder: twist about the arm, abduction to the target elevation, then flexion.
            let rest_elev = upper.y.atan2(upper.x.abs().max(1e-6));
            let abd = arm.elevation.map(|e| e - rest_elev).unwrap_or(0.0);
            // Above horizontal, the clavicle takes a quarter of the raise.
            let above = arm.elevation.map(|e| e.max(0.0)).unwrap_or(0.0);
            let clav = 0.25 * above;
            let r = swing(upper, side, abd, clav, arm.flexion, arm.twist);
            apply_to(&mut q, rig, &sided("upperarm01", left), r);
            apply_to(
                &mut q,
                rig,
                &sided("shoulder01", left),
                Quat::from_axis_angle(side * Vec3::Z, clav),
            );

            let leg = if left { &self.leg_l } else { &self.leg_r };
            let Some((thigh, shin)) = segments("upperleg01", "lowerleg01", "foot", left) else {
                continue;
            };
            let knee = sided("lowerleg01", left);
            bend_hinge(&mut q, &knee, thigh, shin, -Vec3::Z, leg.knee);
            turn_x(&mut q, &sided("foot", left), leg.ankle);
            let r = swing(thigh, side, leg.abduction, 0.0, leg.flexion, leg.twist);
            apply_to(&mut q, rig, &sided("upperleg01", left), r);

            if self.finger_curl != 0.0 {
                for f in 1..=5 {
                    for k in 1..=3 {
                        let name = sided(&format!("finger{f}-{k}"), left);
                        if let Some(b) = rig.bone(&name) {
                            let amount = if f == 1 { 0.5 } else { 1.0 } * self.finger_curl;
                            let x = skel.frames[b].x_axis;
                            let d = skel.tails[b] - skel.heads[b];
                            // Curl towards the palm: the side the rest hand bends to (-Y of the
                            // palm is unknown here), so use the hinge rule with "down" as the
                            // fallback direction.
                            let axis = hinge_axis(x, d, d, -Vec3::Y);
                            q[b] = Quat::from_axis_angle(axis, amount) * q[b];
                        }
                    }
                }
            }
        }
        q
    }

    /// Draw a pose within `limits` (deterministic for a seeded `rng`); with probability
    /// `limits.p_hard` a hard pose ([`Pose::sample_hard`]).
    pub fn sample<R: Rng + ?Sized>(rng: &mut R, limits: &PoseLimits) -> Self {
        if limits.p_hard > 0.0 && rng.random_bool(limits.p_hard.clamp(0.0, 1.0)) {
            return Self::sample_hard(rng);
        }
        let u = rng.random::<f64>();
        if u < limits.p_a_pose {
            return Self::a_pose();
        }
        if u < limits.p_a_pose + limits.p_t_pose {
            return Self::t_pose();
        }
        let calm = limits.p_calm;
        let draw = |rng: &mut R, (lo, hi): (f32, f32), neutral: f32, is_calm: bool| -> f32 {
            if is_calm {
                let span = 0.1 * (hi - lo);
                (neutral + span * (rng.random::<f32>() - 0.5)).clamp(lo.min(hi), hi.max(lo))
            } else {
                lo + (hi - lo) * rng.random::<f32>()
            }
        };
        let mut p = Pose::default();
        let c = rng.random_bool(calm);
        p.root_yaw = draw(rng, limits.root_yaw, 0.0, false);
        p.spine_flex = draw(rng, limits.spine_flex, 0.0, c);
        p.spine_side = draw(rng, limits.spine_side, 0.0, c);
        p.spine_twist = draw(rng, limits.spine_twist, 0.0, c);
        let c = rng.random_bool(calm);
        p.neck_flex = draw(rng, limits.neck_flex, 0.0, c);
        p.neck_side = draw(rng, limits.neck_side, 0.0, c);
        p.neck_twist = draw(rng, limits.neck_twist, 0.0, c);
        for left in [true, false] {
            let c = rng.random_bool(calm);
            let arm = ArmAngles {
                elevation: Some(draw(
                    rng,
                    limits.arm_elevation,
                    -std::f32::consts::FRAC_PI_4,
                    c,
                )),
                flexion: draw(rng, limits.arm_flexion, 0.0, c),
                twist: draw(rng, limits.arm_twist, 0.0, c),
                elbow: Some(draw(rng, limits.elbow, 0.3, c)),
                wrist: draw(rng, limits.wrist, 0.0, c),
            };
            let c = rng.random_bool(calm);
            let leg = LegAngles {
                flexion: draw(rng, limits.leg_flexion, 0.0, c),
                abduction: draw(rng, limits.leg_abduction, 0.05, c),
                twist: draw(rng, limits.leg_twist, 0.0, c),
                knee: Some(draw(rng, limits.knee, 0.1, c)),
                ankle: draw(rng, limits.ankle, 0.0, c),
            };
            if left {
                p.arm_l = arm;
                p.leg_l = leg;
            } else {
                p.arm_r = arm;
                p.leg_r = leg;
            }
        }
        let c = rng.random_bool(calm);
        p.finger_curl = draw(rng, limits.finger_curl, 0.1, c);
        p
    }

    /// A hard pose: an arm archetype per arm (the same one on both sides half of the time,
    /// always for crossed arms), a leg archetype and a spine archetype, each jittered inside
    /// its ranges ([`ArmArchetype`], [`LegArchetype`], [`SpineArchetype`]).
    pub fn sample_hard<R: Rng + ?Sized>(rng: &mut R) -> Self {
        let left = pick(rng, &ARMS);
        let right = if left == ArmArchetype::Crossed || rng.random_bool(0.5) {
            left
        } else {
            pick(rng, &ONE_ARM)
        };
        let (lead, other) = pick(rng, &LEGS).draw(rng);
        let [flex, side, twist] = pick(rng, &SPINES).ranges();
        let sign = |rng: &mut R| if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let mut p = Pose {
            arm_l: left.draw(rng),
            arm_r: right.draw(rng),
            spine_flex: uniform(rng, flex),
            spine_side: sign(rng) * uniform(rng, side),
            spine_twist: sign(rng) * uniform(rng, twist),
            neck_flex: uniform(rng, (-0.4, 0.5)),
            neck_side: uniform(rng, (-0.3, 0.3)),
            neck_twist: uniform(rng, (-0.7, 0.7)),
            finger_curl: uniform(rng, (0.0, 0.8)),
            ..Pose::default()
        };
        (p.leg_l, p.leg_r) = if rng.random_bool(0.5) {
            (lead, other)
        } else {
            (other, lead)
        };
        p
    }

    /// How far apart two poses are: the summed absolute differences of the limb and spine
    /// angles (elevation and bends of `None` taken as the rest values), radians.
    pub fn distance(&self, other: &Pose) -> f32 {
        let arm = |a: &ArmAngles, b: &ArmAngles| {
            (a.elevation.unwrap_or(-0.8) - b.elevation.unwrap_or(-0.8)).abs()
                + (a.flexion - b.flexion).abs()
                + (a.elbow.unwrap_or(0.3) - b.elbow.unwrap_or(0.3)).abs()
        };
        let leg = |a: &LegAngles, b: &LegAngles| {
            (a.flexion - b.flexion).abs()
                + (a.abduction - b.abduction).abs()
                + (a.knee.unwrap_or(0.1) - b.knee.unwrap_or(0.1)).abs()
        };
        arm(&self.arm_l, &other.arm_l)
            + arm(&self.arm_r, &other.arm_r)
            + leg(&self.leg_l, &other.leg_l)
            + leg(&self.leg_r, &other.leg_r)
            + (self.spine_flex - other.spine_flex).abs()
            + (self.spine_side - other.spine_side).abs()
            + (self.spine_twist - other.spine_twist).abs()
    }

    /// Every `.json` pose shipped under `poses/` that parses.
    pub fn shipped(poses_dir: &Path) -> Vec<(String, Pose)> {
        let mut out = Vec::new();
        let Ok(dirs) = std::fs::read_dir(poses_dir) else {
            return out;
        };
        let mut files: Vec<_> = dirs
            .flatten()
            .filter_map(|d| std::fs::read_dir(d.path()).ok())
            .flat_map(|r| r.flatten().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "json"))
            .collect();
        files.sort();
        for f in files {
            if let Ok(p) = Pose::from_mpfb_json(&f) {
                let name = f
                    .strip_prefix(poses_dir)
                    .unwrap_or(&f)
                    .to_string_lossy()
                    .into_owned();
                out.push((name, p));
            }
        }
        out
    }
}

/// Ball-joint rotation of a limb with rest direction `d0`: twist about `d0`, abduction about
/// `side * Z` (`abd - parent_share`, the parent taking the rest), then flexion about
/// `d1 x Z` (`d1` the abducted direction), which swings the limb forwards from wherever the
/// abduction put it in the frontal plane.
fn swing(d0: Vec3, side: f32, abd: f32, parent_share: f32, flexion: f32, twist: f32) -> Quat {
    let d0 = d0.normalize_or_zero();
    let r_abd = Quat::from_axis_angle(side * Vec3::Z, abd);
    let d1 = r_abd * d0;
    let axis = d1.cross(Vec3::Z).try_normalize().unwrap_or(-Vec3::X);
    Quat::from_axis_angle(axis, flexion)
        * Quat::from_axis_angle(side * Vec3::Z, abd - parent_share)
        * Quat::from_axis_angle(d0, side * twist)
}

/// The hinge axis `±x` that bends a joint: positive rotation should increase the angle between
/// `a` (parent segment) and `b` (child segment). When they are nearly parallel, the sign is the
/// one that moves the child's end towards `fallback`.
fn hinge_axis(x: Vec3, a: Vec3, b: Vec3, fallback: Vec3) -> Vec3 {
    let x = x.normalize_or_zero();
    let c = a.normalize_or_zero().cross(b.normalize_or_zero());
    let s = if c.length() > 0.15 {
        x.dot(c)
    } else {
        // d(end)/d(theta) = x cross b: make it point towards the fallback direction.
        x.cross(b).dot(fallback)
    };
    if s >= 0.0 { x } else { -x }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn hinge_axis_bends_outward() {
        // Upper segment along -Y, child bent towards +Z: the axis must increase the bend.
        let a = -Vec3::Y;
        let b = Vec3::new(0.0, -1.0, 0.5);
        let ax = hinge_axis(Vec3::X, a, b, Vec3::Z);
        let b2 = Quat::from_axis_angle(ax, 0.1) * b;
        assert!(angle_between(a, b2) > angle_between(a, b));
        // Straight segments: fall back to moving the end towards +Z.
        let ax = hinge_axis(-Vec3::X, a, a, Vec3::Z);
        let e = Quat::from_axis_angle(ax, 0.1) * a;
        assert!(e.z > 0.0);
    }

    #[test]
    fn sampler_is_deterministic_and_within_limits() {
        let lim = PoseLimits::default();
        let mut r1 = StdRng::seed_from_u64(3);
        let mut r2 = StdRng::seed_from_u64(3);
        for _ in 0..200 {
            let a = Pose::sample(&mut r1, &lim);
            let b = Pose::sample(&mut r2, &lim);
            assert_eq!(a, b);
            let inr = |x: f32, (lo, hi): (f32, f32)| x >= lo - 1e-6 && x <= hi + 1e-6;
            assert!(inr(a.spine_flex, lim.spine_flex));
            assert!(inr(a.neck_twist, lim.neck_twist));
            for arm in [&a.arm_l, &a.arm_r] {
                assert!(inr(arm.elevation.unwrap(), lim.arm_elevation));
                assert!(inr(arm.elbow.unwrap(), lim.elbow));
            }
            for leg in [&a.leg_l, &a.leg_r] {
                assert!(inr(leg.flexion, lim.leg_flexion));
                assert!(inr(leg.knee.unwrap(), lim.knee));
            }
        }
    }

    #[test]
    fn hard_poses_reach_the_hard_ranges() {
        let mut rng = StdRng::seed_from_u64(11);
        let hard: Vec<Pose> = (0..400)
            .map(|_| Pose::sample(&mut rng, &PoseLimits::hard()))
            .collect();
        let share = |f: &dyn Fn(&Pose) -> bool| {
            hard.iter().filter(|p| f(p)).count() as f64 / hard.len() as f64
        };
        let arms = |p: &Pose| [p.arm_l.clone(), p.arm_r.clone()];
        let legs = |p: &Pose| [p.leg_l.clone(), p.leg_r.clone()];
        // Overhead (beyond the standard sampler's 1.2 rad), behind the back, folded elbows.
        let overhead = share(&|p| arms(p).iter().any(|a| a.elevation.unwrap() > 1.2));
        let behind = share(&|p| arms(p).iter().any(|a| a.flexion < -0.5));
        let sitting = share(&|p| {
            legs(p)
                .iter()
                .all(|l| l.flexion > 1.35 && l.knee.unwrap() > 1.35)
        });
        let kneeling = share(&|p| legs(p).iter().all(|l| l.knee.unwrap() > 1.95));
        let bend = share(&|p| p.spine_flex > 0.9);
        for (name, x) in [
            ("overhead", overhead),
            ("behind", behind),
            ("sitting", sitting),
            ("kneeling", kneeling),
            ("forward bend", bend),
        ] {
            assert!(x > 0.05, "{name}: {x}");
        }
        // The standard sampler never goes there.
        let mut rng = StdRng::seed_from_u64(11);
        let lim = PoseLimits::default();
        for _ in 0..400 {
            let p = Pose::sample(&mut rng, &lim);
            assert!(arms(&p).iter().all(|a| a.elevation.unwrap() <= 1.2 + 1e-6));
            assert!(p.spine_flex <= 0.6 + 1e-6);
        }
    }

    #[test]
    fn pose_distance_is_a_distance() {
        let mut rng = StdRng::seed_from_u64(5);
        let a = Pose::sample_hard(&mut rng);
        let b = Pose::sample_hard(&mut rng);
        let c = Pose::sample_hard(&mut rng);
        assert_eq!(a.distance(&a), 0.0);
        assert!(a.distance(&b) > 0.0);
        assert!((a.distance(&b) - b.distance(&a)).abs() < 1e-6);
        assert!(a.distance(&c) <= a.distance(&b) + b.distance(&c) + 1e-5);
        // Arms down against arms overhead: both elevations differ by about 2.5 rad.
        let mut down = Pose::a_pose();
        down.arm_l.elevation = Some(-1.2);
        down.arm_r.elevation = Some(-1.2);
        let mut up = down.clone();
        up.arm_l.elevation = Some(1.3);
        up.arm_r.elevation = Some(1.3);
        assert!((down.distance(&up) - 5.0).abs() < 1e-5);
    }

    #[test]
    fn pose_json_roundtrip() {
        let mut p = Pose::t_pose();
        p.local_euler.insert("foot.L".into(), [0.1, 0.2, 0.3]);
        let s = serde_json::to_string(&p).unwrap();
        let q: Pose = serde_json::from_str(&s).unwrap();
        assert_eq!(p, q);
    }

    #[test]
    fn mpfb_pose_file_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("bad.json");
        std::fs::write(&f, r#"{"bone_rotations": {"foot.L": [1, 2]}}"#).unwrap();
        let e = Pose::from_mpfb_json(&f).unwrap_err().to_string();
        assert!(e.contains("bad.json") && e.contains("foot.L"), "{e}");
        std::fs::write(&f, r#"{"bone_rotations": {"foot.L": [1, 2, 3]}}"#).unwrap();
        let p = Pose::from_mpfb_json(&f).unwrap();
        assert_eq!(p.local_euler["foot.L"], [1.0, 2.0, 3.0]);
    }
}
