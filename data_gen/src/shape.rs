//! Body shape parameters: MakeHuman macro modifiers (gender, age, muscle, weight, height,
//! proportions, ethnic mix, breast) and a set of local modifiers (head scale, limb lengths,
//! belly, ...), and how they weight the morph targets.
//!
//! Macro interpolation follows MakeHuman 1.1 (`apps/humanmodifier.py`, `human.py`): each macro
//! variable maps to weights of its anchor values, piecewise linearly, and a corner target such
//! as `universal-female-young-averagemuscle-averageweight` gets the product of the weights of its
//! components. With `x` the variable value in `[0, 1]`:
//!
//! - gender: `female = 1 - x`, `male = x`;
//! - age (0 = 1 year, 0.1875 = 11, 0.5 = 25, 1 = 90): below 0.5,
//!   `baby = max(0, 1 - 5.333 x)`, `young = max(0, 3.2 (x - 0.1875))`,
//!   `child = max(0, min(1, 5.333 x) - young)`, `old = 0`; above, `old = 2x - 1`, `young = 1 - old`;
//! - muscle, weight, cup size, firmness (min/average/max): below 0.5 `min = 1 - 2x`,
//!   `average = 2x`; above `max = 2x - 1`, `average = 2 - 2x`;
//! - height (min/max) and proportions (uncommon/ideal): `min = max(0, 1 - 2x)`,
//!   `max = max(0, 2x - 1)` (0.5 applies neither);
//! - ethnicity: the three values normalised to sum 1.
//!
//! Values slightly outside `[0, 1]` extrapolate the outer segment linearly (MakeHuman clamps);
//! age is always clamped. Local modifiers take a value in `[-1, 1]`: `v > 0` adds `v` times the
//! `-incr` target, `v < 0` adds `-v` times the `-decr` target.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// Macro and local shape parameters of one character. Defaults give MakeHuman's default body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ShapeParams {
    /// 0 female .. 1 male.
    pub gender: f32,
    /// 0 = 1 year, 0.1875 = 11 years, 0.5 = 25 years, 1 = 90 years.
    pub age: f32,
    /// 0 min .. 0.5 average .. 1 max (extrapolates a little beyond).
    pub muscle: f32,
    /// 0 min .. 0.5 average .. 1 max (extrapolates a little beyond).
    pub weight: f32,
    /// 0 short .. 0.5 average .. 1 tall.
    pub height: f32,
    /// 0 uncommon .. 0.5 regular .. 1 ideal.
    pub proportions: f32,
    pub african: f32,
    pub asian: f32,
    pub caucasian: f32,
    /// Breast size (female part only), 0..1.
    pub cupsize: f32,
    /// Breast firmness (female part only), 0..1.
    pub firmness: f32,
    pub local: LocalShape,
}

impl Default for ShapeParams {
    fn default() -> Self {
        Self {
            gender: 0.5,
            age: 0.5,
            muscle: 0.5,
            weight: 0.5,
            height: 0.5,
            proportions: 0.5,
            african: 1.0 / 3.0,
            asian: 1.0 / 3.0,
            caucasian: 1.0 / 3.0,
            cupsize: 0.5,
            firmness: 0.5,
            local: LocalShape::default(),
        }
    }
}

/// Local modifiers, nominally in `[-1, 1]` (0 = no change; values beyond extrapolate). Each maps to one or more MakeHuman
/// decr/incr target pairs (see [`LOCAL_MODIFIERS`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LocalShape {
    pub head_scale: f32,
    pub head_fat: f32,
    pub neck_length: f32,
    pub neck_thickness: f32,
    pub shoulder_width: f32,
    pub torso_length: f32,
    pub torso_width: f32,
    pub bust: f32,
    pub waist: f32,
    pub belly: f32,
    pub hips: f32,
    pub buttocks: f32,
    pub upperarm_length: f32,
    pub lowerarm_length: f32,
    pub arm_thickness: f32,
    pub upperleg_length: f32,
    pub lowerleg_length: f32,
    pub leg_thickness: f32,
    pub hand_scale: f32,
    pub foot_scale: f32,
    pub finger_length: f32,
}

/// One local modifier: its field name and the `(decr, incr)` target files (relative to
/// `targets/`, without `.target.gz`) it drives together.
pub struct LocalModifier {
    pub name: &'static str,
    pub pairs: &'static [(&'static str, &'static str)],
}

macro_rules! pair {
    ($dir:literal, $stem:literal) => {
        (
            concat!($dir, "/", $stem, "-decr"),
            concat!($dir, "/", $stem, "-incr"),
        )
    };
}

/// A [`LocalModifier`]: its name, the folder of its targets and their stems (each stem a
/// `-decr` / `-incr` pair).
macro_rules! local {
    ($name:literal, $dir:literal: $($stem:literal),+) => {
        LocalModifier {
            name: $name,
            pairs: &[$(pair!($dir, $stem)),+],
        }
    };
}

/// Local modifiers in [`LocalShape`] field order.
pub const LOCAL_MODIFIERS: &[LocalModifier] = &[
    local!("head_scale", "head": "head-scale-vert", "head-scale-horiz", "head-scale-depth"),
    local!("head_fat", "head": "head-fat"),
    local!("neck_length", "neck": "measure-neck-height"),
    local!("neck_thickness", "neck": "measure-neck-circ"),
    local!("shoulder_width", "torso": "measure-shoulder-dist"),
    local!("torso_length", "torso": "torso-scale-vert"),
    local!("torso_width", "torso": "torso-scale-horiz"),
    local!("bust", "torso": "measure-bust-circ"),
    local!("waist", "torso": "measure-waist-circ"),
    local!("belly", "stomach": "stomach-pregnant"),
    local!("hips", "torso": "measure-hips-circ"),
    local!("buttocks", "buttocks": "buttocks-volume"),
    local!("upperarm_length", "arms": "measure-upperarm-length"),
    local!("lowerarm_length", "arms": "measure-lowerarm-length"),
    local!("arm_thickness", "arms": "l-upperarm-fat", "r-upperarm-fat", "l-lowerarm-fat", "r-lowerarm-fat"),
    local!("upperleg_length", "legs": "measure-upperleg-height"),
    local!("lowerleg_length", "legs": "measure-lowerleg-height"),
    local!("leg_thickness", "legs": "measure-thigh-circ", "measure-calf-circ"),
    local!("hand_scale", "hands": "l-hand-scale", "r-hand-scale"),
    local!("foot_scale", "feet": "l-foot-scale", "r-foot-scale"),
    local!("finger_length", "hands": "l-hand-fingers-length", "r-hand-fingers-length"),
];

impl LocalShape {
    /// Values in [`LOCAL_MODIFIERS`] order.
    pub fn values(&self) -> [f32; 21] {
        [
            self.head_scale,
            self.head_fat,
            self.neck_length,
            self.neck_thickness,
            self.shoulder_width,
            self.torso_length,
            self.torso_width,
            self.bust,
            self.waist,
            self.belly,
            self.hips,
            self.buttocks,
            self.upperarm_length,
            self.lowerarm_length,
            self.arm_thickness,
            self.upperleg_length,
            self.lowerleg_length,
            self.leg_thickness,
            self.hand_scale,
            self.foot_scale,
            self.finger_length,
        ]
    }

    /// Mutable access by [`LOCAL_MODIFIERS`] index.
    pub fn value_mut(&mut self, i: usize) -> Option<&mut f32> {
        Some(match i {
            0 => &mut self.head_scale,
            1 => &mut self.head_fat,
            2 => &mut self.neck_length,
            3 => &mut self.neck_thickness,
            4 => &mut self.shoulder_width,
            5 => &mut self.torso_length,
            6 => &mut self.torso_width,
            7 => &mut self.bust,
            8 => &mut self.waist,
            9 => &mut self.belly,
            10 => &mut self.hips,
            11 => &mut self.buttocks,
            12 => &mut self.upperarm_length,
            13 => &mut self.lowerarm_length,
            14 => &mut self.arm_thickness,
            15 => &mut self.upperleg_length,
            16 => &mut self.lowerleg_length,
            17 => &mut self.leg_thickness,
            18 => &mut self.hand_scale,
            19 => &mut self.foot_scale,
            20 => &mut self.finger_length,
            _ => return None,
        })
    }
}

/// A macro variable, in the order used by [`MacroWeights`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MacroVar {
    Gender,
    Age,
    Muscle,
    Weight,
    Height,
    Proportions,
    Race,
    Cup,
    Firmness,
}

/// Anchor names of each macro variable, as they appear in target file names.
pub fn anchors(var: MacroVar) -> &'static [&'static str] {
    match var {
        MacroVar::Gender => &["female", "male"],
        MacroVar::Age => &["baby", "child", "young", "old"],
        MacroVar::Muscle => &["minmuscle", "averagemuscle", "maxmuscle"],
        MacroVar::Weight => &["minweight", "averageweight", "maxweight"],
        MacroVar::Height => &["minheight", "maxheight"],
        MacroVar::Proportions => &["uncommonproportions", "idealproportions"],
        MacroVar::Race => &["african", "asian", "caucasian"],
        MacroVar::Cup => &["mincup", "averagecup", "maxcup"],
        MacroVar::Firmness => &["minfirmness", "averagefirmness", "maxfirmness"],
    }
}

/// Weights of the anchors of every macro variable for one [`ShapeParams`].
#[derive(Clone, Debug, PartialEq)]
pub struct MacroWeights {
    pub gender: [f32; 2],
    pub age: [f32; 4],
    pub muscle: [f32; 3],
    pub weight: [f32; 3],
    pub height: [f32; 2],
    pub proportions: [f32; 2],
    pub race: [f32; 3],
    pub cup: [f32; 3],
    pub firmness: [f32; 3],
}

/// MakeHuman's min/average/max weights: `x < 0.5`: `(1 - 2x, 2x, 0)`, else `(0, 2 - 2x, 2x - 1)`.
pub fn three_anchor_weights(x: f32) -> [f32; 3] {
    if x < 0.5 {
        [1.0 - 2.0 * x, 2.0 * x, 0.0]
    } else {
        [0.0, 2.0 - 2.0 * x, 2.0 * x - 1.0]
    }
}

/// MakeHuman's two-sided weights around a neutral 0.5: `(max(0, 1 - 2x), max(0, 2x - 1))`.
pub fn two_sided_weights(x: f32) -> [f32; 2] {
    [(1.0 - 2.0 * x).max(0.0), (2.0 * x - 1.0).max(0.0)]
}

/// MakeHuman's age weights `(baby, child, young, old)`; `x` is clamped to `[0, 1]`.
pub fn age_weights(x: f32) -> [f32; 4] {
    let a = x.clamp(0.0, 1.0);
    if a < 0.5 {
        let baby = (1.0 - a * 5.333).max(0.0);
        let young = ((a - 0.1875) * 3.2).max(0.0);
        let child = ((5.333 * a).min(1.0) - young).max(0.0);
        [baby, child, young, 0.0]
    } else {
        let old = (a * 2.0 - 1.0).max(0.0);
        [0.0, 0.0, 1.0 - old, old]
    }
}

impl ShapeParams {
    /// Anchor weights of every macro variable.
    pub fn macro_weights(&self) -> MacroWeights {
        let g = self.gender.clamp(-0.1, 1.1);
        let r = [
            self.african.max(0.0),
            self.asian.max(0.0),
            self.caucasian.max(0.0),
        ];
        let s: f32 = r.iter().sum();
        let race = if s > 1e-6 {
            [r[0] / s, r[1] / s, r[2] / s]
        } else {
            [1.0 / 3.0; 3]
        };
        MacroWeights {
            gender: [1.0 - g, g],
            age: age_weights(self.age),
            muscle: three_anchor_weights(self.muscle.clamp(-0.2, 1.2)),
            weight: three_anchor_weights(self.weight.clamp(-0.2, 1.2)),
            height: two_sided_weights(self.height.clamp(-0.2, 1.2)),
            proportions: two_sided_weights(self.proportions.clamp(0.0, 1.0)),
            race,
            cup: three_anchor_weights(self.cupsize.clamp(0.0, 1.0)),
            firmness: three_anchor_weights(self.firmness.clamp(0.0, 1.0)),
        }
    }

    /// Whether every value is finite.
    pub fn is_finite(&self) -> bool {
        [
            self.gender,
            self.age,
            self.muscle,
            self.weight,
            self.height,
            self.proportions,
            self.african,
            self.asian,
            self.caucasian,
            self.cupsize,
            self.firmness,
        ]
        .iter()
        .chain(self.local.values().iter())
        .all(|x| x.is_finite())
    }
}

impl MacroWeights {
    /// Weight of anchor `k` of `var`.
    pub fn get(&self, var: MacroVar, k: usize) -> f32 {
        let s: &[f32] = match var {
            MacroVar::Gender => &self.gender,
            MacroVar::Age => &self.age,
            MacroVar::Muscle => &self.muscle,
            MacroVar::Weight => &self.weight,
            MacroVar::Height => &self.height,
            MacroVar::Proportions => &self.proportions,
            MacroVar::Race => &self.race,
            MacroVar::Cup => &self.cup,
            MacroVar::Firmness => &self.firmness,
        };
        s[k]
    }
}

/// How varied sampled shapes are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapeTier {
    /// Adult, close to average proportions.
    Average,
    /// The macro ranges of MakeHuman (adults and teenagers) and mild local changes.
    Varied,
    /// Archetypes far from average: child, elderly, obese, thin, muscular, big head, long or
    /// short limbs, with strong local changes and slight extrapolation.
    Extreme,
}

/// The archetypes [`ShapeTier::Extreme`] draws from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Archetype {
    Child,
    Elderly,
    Obese,
    Thin,
    Muscular,
    BigHead,
    LongLimbs,
    ShortLimbs,
}

pub const ARCHETYPES: [Archetype; 8] = [
    Archetype::Child,
    Archetype::Elderly,
    Archetype::Obese,
    Archetype::Thin,
    Archetype::Muscular,
    Archetype::BigHead,
    Archetype::LongLimbs,
    Archetype::ShortLimbs,
];

fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

impl ShapeParams {
    /// Draw a shape of the given tier (deterministic for a seeded `rng`).
    pub fn sample<R: Rng + ?Sized>(rng: &mut R, tier: ShapeTier) -> Self {
        match tier {
            ShapeTier::Average => Self::sample_average(rng),
            ShapeTier::Varied => Self::sample_varied(rng),
            ShapeTier::Extreme => {
                let a = ARCHETYPES[rng.random_range(0..ARCHETYPES.len())];
                Self::sample_archetype(rng, a)
            }
        }
    }

    fn sample_race<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        self.african = rng.random::<f32>() + 0.05;
        self.asian = rng.random::<f32>() + 0.05;
        self.caucasian = rng.random::<f32>() + 0.05;
    }

    fn sample_average<R: Rng + ?Sized>(rng: &mut R) -> Self {
        let mut p = Self {
            gender: rng.random::<f32>(),
            age: uniform(rng, 0.4, 0.6),
            muscle: uniform(rng, 0.4, 0.6),
            weight: uniform(rng, 0.4, 0.6),
            height: uniform(rng, 0.35, 0.65),
            proportions: uniform(rng, 0.4, 0.7),
            cupsize: uniform(rng, 0.3, 0.7),
            firmness: uniform(rng, 0.3, 0.7),
            ..Default::default()
        };
        p.sample_race(rng);
        for i in 0..LOCAL_MODIFIERS.len() {
            if let Some(v) = p.local.value_mut(i) {
                *v = uniform(rng, -0.1, 0.1);
            }
        }
        p
    }

    fn sample_varied<R: Rng + ?Sized>(rng: &mut R) -> Self {
        let mut p = Self {
            gender: rng.random::<f32>(),
            age: uniform(rng, 0.25, 1.0),
            muscle: rng.random::<f32>(),
            weight: uniform(rng, 0.05, 0.95),
            height: rng.random::<f32>(),
            proportions: rng.random::<f32>(),
            cupsize: rng.random::<f32>(),
            firmness: rng.random::<f32>(),
            ..Default::default()
        };
        p.sample_race(rng);
        for i in 0..LOCAL_MODIFIERS.len() {
            if let Some(v) = p.local.value_mut(i) {
                *v = uniform(rng, -0.35, 0.35);
            }
        }
        p
    }

    /// A strongly non-average body of the given archetype.
    pub fn sample_archetype<R: Rng + ?Sized>(rng: &mut R, a: Archetype) -> Self {
        let mut p = Self::sample_varied(rng);
        for i in 0..LOCAL_MODIFIERS.len() {
            if let Some(v) = p.local.value_mut(i) {
                *v *= 0.6;
            }
        }
        let l = &mut p.local;
        match a {
            Archetype::Child => {
                p.age = uniform(rng, 0.06, 0.2);
                p.weight = uniform(rng, 0.3, 0.8);
                p.muscle = uniform(rng, 0.2, 0.6);
                l.head_scale = uniform(rng, 0.0, 0.5);
            }
            Archetype::Elderly => {
                p.age = uniform(rng, 0.85, 1.0);
                p.muscle = uniform(rng, 0.0, 0.4);
                p.weight = uniform(rng, 0.3, 1.0);
                l.belly = uniform(rng, 0.0, 0.6);
            }
            Archetype::Obese => {
                p.age = uniform(rng, 0.35, 0.9);
                // Fat needs low muscle: max weight at average muscle is only a heavy build.
                p.weight = uniform(rng, 0.92, 1.12);
                p.muscle = uniform(rng, 0.0, 0.3);
                l.belly = uniform(rng, 0.3, 1.0);
                l.waist = uniform(rng, 0.2, 0.8);
                l.hips = uniform(rng, 0.0, 0.6);
                l.arm_thickness = uniform(rng, 0.2, 0.8);
                l.leg_thickness = uniform(rng, 0.2, 0.7);
            }
            Archetype::Thin => {
                p.age = uniform(rng, 0.3, 0.8);
                p.weight = uniform(rng, -0.08, 0.1);
                p.muscle = uniform(rng, 0.0, 0.35);
                l.waist = uniform(rng, -0.8, -0.2);
                l.arm_thickness = uniform(rng, -0.7, -0.2);
                l.leg_thickness = uniform(rng, -0.6, -0.1);
            }
            Archetype::Muscular => {
                p.age = uniform(rng, 0.35, 0.7);
                p.muscle = uniform(rng, 0.92, 1.12);
                p.weight = uniform(rng, 0.45, 0.8);
                l.shoulder_width = uniform(rng, 0.2, 0.8);
                l.arm_thickness = uniform(rng, 0.0, 0.5);
            }
            Archetype::BigHead => {
                // Beyond 1 extrapolates the (linear) head-scale targets: +15% per unit.
                l.head_scale = uniform(rng, 0.8, 1.8);
                l.head_fat = uniform(rng, 0.0, 0.6);
                l.neck_length = uniform(rng, -0.6, 0.2);
            }
            Archetype::LongLimbs => {
                l.upperarm_length = uniform(rng, 0.5, 1.0);
                l.lowerarm_length = uniform(rng, 0.5, 1.0);
                l.upperleg_length = uniform(rng, 0.5, 1.0);
                l.lowerleg_length = uniform(rng, 0.5, 1.0);
                l.hand_scale = uniform(rng, 0.0, 0.6);
                l.finger_length = uniform(rng, 0.0, 0.8);
                l.neck_length = uniform(rng, 0.0, 0.8);
            }
            Archetype::ShortLimbs => {
                l.upperarm_length = uniform(rng, -1.0, -0.5);
                l.lowerarm_length = uniform(rng, -1.0, -0.5);
                l.upperleg_length = uniform(rng, -1.0, -0.5);
                l.lowerleg_length = uniform(rng, -1.0, -0.5);
                l.torso_width = uniform(rng, 0.0, 0.6);
                l.foot_scale = uniform(rng, -0.5, 0.3);
            }
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn age_weights_match_makehuman_anchors() {
        assert_eq!(age_weights(0.0), [1.0, 0.0, 0.0, 0.0]);
        let c = age_weights(0.1875);
        assert!(c[0].abs() < 1e-3 && (c[1] - 1.0).abs() < 1e-3 && c[2] == 0.0);
        assert_eq!(age_weights(0.5), [0.0, 0.0, 1.0, 0.0]);
        assert_eq!(age_weights(1.0), [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(age_weights(0.75), [0.0, 0.0, 0.5, 0.5]);
        // Partition of unity everywhere (up to MakeHuman's 5.333 rounding).
        for k in 0..=100 {
            let w = age_weights(k as f32 / 100.0);
            let s: f32 = w.iter().sum();
            assert!((s - 1.0).abs() < 2e-3, "age {k}: {w:?}");
            assert!(w.iter().all(|&x| x >= 0.0));
        }
    }

    #[test]
    fn three_anchor_and_two_sided() {
        assert_eq!(three_anchor_weights(0.5), [0.0, 1.0, 0.0]);
        assert_eq!(three_anchor_weights(0.0), [1.0, 0.0, 0.0]);
        assert_eq!(three_anchor_weights(0.75), [0.0, 0.5, 0.5]);
        // Linear extrapolation beyond the range.
        let w = three_anchor_weights(1.1);
        assert!((w[2] - 1.2).abs() < 1e-6 && (w[1] + 0.2).abs() < 1e-6);
        assert_eq!(two_sided_weights(0.5), [0.0, 0.0]);
        assert_eq!(two_sided_weights(0.25), [0.5, 0.0]);
        assert_eq!(two_sided_weights(1.0), [0.0, 1.0]);
    }

    #[test]
    fn default_weights_are_neutral() {
        let w = ShapeParams::default().macro_weights();
        assert_eq!(w.gender, [0.5, 0.5]);
        assert_eq!(w.age, [0.0, 0.0, 1.0, 0.0]);
        assert_eq!(w.muscle, [0.0, 1.0, 0.0]);
        assert_eq!(w.height, [0.0, 0.0]);
        for r in w.race {
            assert!((r - 1.0 / 3.0).abs() < 1e-6);
        }
    }

    #[test]
    fn sampling_is_deterministic_and_in_range() {
        for tier in [ShapeTier::Average, ShapeTier::Varied, ShapeTier::Extreme] {
            let a: Vec<ShapeParams> = {
                let mut rng = StdRng::seed_from_u64(7);
                (0..50)
                    .map(|_| ShapeParams::sample(&mut rng, tier))
                    .collect()
            };
            let b: Vec<ShapeParams> = {
                let mut rng = StdRng::seed_from_u64(7);
                (0..50)
                    .map(|_| ShapeParams::sample(&mut rng, tier))
                    .collect()
            };
            assert_eq!(a, b);
            for p in &a {
                assert!(p.is_finite());
                assert!((0.0..=1.0).contains(&p.age));
                assert!((-0.2..=1.2).contains(&p.weight));
                assert!(p.local.values().iter().all(|v| (-1.0..=1.8).contains(v)));
            }
        }
    }

    #[test]
    fn local_table_matches_fields() {
        assert_eq!(LOCAL_MODIFIERS.len(), LocalShape::default().values().len());
        let mut l = LocalShape::default();
        for i in 0..LOCAL_MODIFIERS.len() {
            *l.value_mut(i).unwrap() = i as f32 + 1.0;
        }
        let v = l.values();
        for (i, x) in v.iter().enumerate() {
            assert_eq!(*x, i as f32 + 1.0);
        }
        assert!(l.value_mut(LOCAL_MODIFIERS.len()).is_none());
        // The JSON field names are the table names.
        let json = serde_json::to_value(&l).unwrap();
        for m in LOCAL_MODIFIERS {
            assert!(json.get(m.name).is_some(), "{}", m.name);
        }
    }

    #[test]
    fn serde_roundtrip_with_defaults() {
        let p: ShapeParams =
            serde_json::from_str(r#"{"age": 0.1, "local": {"belly": 0.5}}"#).unwrap();
        assert_eq!(p.age, 0.1);
        assert_eq!(p.local.belly, 0.5);
        assert_eq!(p.gender, 0.5);
        let s = serde_json::to_string(&p).unwrap();
        let q: ShapeParams = serde_json::from_str(&s).unwrap();
        assert_eq!(p, q);
    }
}
