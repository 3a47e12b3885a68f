//! Edits of a plan as a user asks for them: `register`'s plan flags and the Python
//! package's `register(...)` keywords both fill a [`PlanEdits`], so the same request gives
//! the same plan everywhere (`--print-plan` shows it).

use std::path::PathBuf;

use anyhow::bail;
use stablescore_register::{DeformKind, RegisterConfig};

use super::{FrameConfig, Guidance, OrientationSearch, Plan, Stage, StageKind, UpChoice};
use crate::spectral::SpectralConfig;

/// What to change in a plan; `Default` changes nothing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlanEdits {
    /// The registration's settings from this TOML file, in place of the plan's `[register]`.
    pub register_config: Option<PathBuf>,
    /// The number of iterations (at least 1).
    pub iterations: Option<usize>,
    pub guidance: Option<Guidance>,
    pub deform: Option<DeformKind>,
    /// Drop the shear-resistant term.
    pub no_shear: bool,
    /// `auto`, or a forced axis `+x`, `-x`, `+y`, `-y`, `+z`, `-z`. A forced axis also takes
    /// the meshes as facing the same way, unless `orientation` asks for a search.
    pub up: Option<String>,
    /// `auto` (the plan's orientation stage as it is, the shipped one when it has none),
    /// `full` or `off`. Unasked, `guidance = none` drops the orientation stage too.
    pub orientation: Option<String>,
    /// ZoomOut refinement in place of the patch fit.
    pub refine_spectral: bool,
    pub no_geodesic_filter: bool,
    pub no_retry: bool,
    pub no_patch_fit: bool,
    pub no_layout_prior: bool,
    pub no_articulated_start: bool,
    /// Turn on the orientation stage's intrinsic proposals (`[stages.intrinsic]`).
    pub intrinsic_orientation: bool,
    /// `"azimuth:elevation,..."` in degrees, or `default` / `paper`.
    pub views: Option<String>,
    /// A landmark found wrong is an error.
    pub strict_landmarks: bool,
    pub landmark_weight: Option<f64>,
}

impl PlanEdits {
    /// `plan` with these edits, checked (`what` names the request in errors).
    pub fn apply(&self, mut plan: Plan, what: &str) -> anyhow::Result<Plan> {
        if let Some(p) = &self.register_config {
            plan.register = RegisterConfig::load(p)?;
        }
        if let Some(d) = self.deform {
            plan.register.deform = d;
        }
        if self.no_shear {
            plan.register.lambda_shear = 0.0;
        }
        if let Some(n) = self.iterations {
            if n == 0 {
                bail!("{what}: the number of iterations must be at least 1");
            }
            plan.register.iterations = n;
        }
        if let Some(g) = self.guidance {
            plan.guidance = g;
        }
        let up = self.up.as_deref().map(UpChoice::parse).transpose()?;
        if let Some(up) = up {
            let frame = plan.frame().copied().unwrap_or_default();
            plan = plan.with(Stage::Frame(FrameConfig { up, ..frame }));
        }
        match orientation_mode(self.orientation.as_deref(), plan.orientation())? {
            Some(Some(o)) => plan = plan.with(Stage::Orient(o)),
            Some(None) => plan = plan.without(StageKind::Orient),
            // Unasked: a forced up axis takes the meshes as aligned, and the geometry-only
            // baseline takes them as given.
            None => {
                if matches!(up, Some(UpChoice::Axis(_))) || self.guidance == Some(Guidance::None) {
                    plan = plan.without(StageKind::Orient);
                }
            }
        }
        if self.refine_spectral {
            plan = plan
                .without(StageKind::PatchFit)
                .with(Stage::Spectral(SpectralConfig::default()));
        }
        if self.no_geodesic_filter {
            plan.geodesic_filter = None;
        }
        if self.no_retry {
            plan = plan.without(StageKind::Retry);
        }
        if self.no_patch_fit {
            plan = plan.without(StageKind::PatchFit);
        }
        if self.no_layout_prior {
            plan.layout_prior = None;
        }
        if self.no_articulated_start {
            plan.articulated_start = None;
        }
        if self.intrinsic_orientation {
            let orient = plan.stages.iter_mut().find_map(|s| match s {
                Stage::Orient(o) => Some(o),
                _ => None,
            });
            match orient {
                Some(o) => o.intrinsic.enabled = true,
                None => bail!(
                    "{what}: the intrinsic orientation proposals need the orientation stage, which this plan does not run"
                ),
            }
        }
        if let Some(v) = &self.views {
            plan.views = stablescore_render::parse_views(v)
                .map_err(|e| anyhow::anyhow!("{what}: bad views {v:?}: {e}"))?;
        }
        if self.strict_landmarks {
            plan.landmarks.strict = true;
        }
        if let Some(w) = self.landmark_weight {
            plan.landmarks.weight = w;
        }
        plan.check(what)?;
        Ok(plan)
    }
}

/// `Some(Some(search))` / `Some(None)` (off) when asked; `None` when not. `auto` keeps the
/// plan's own search (`current`: a plan file's, such as the quadruped plan's), and gives a
/// plan without the stage the shipped one.
fn orientation_mode(
    mode: Option<&str>,
    current: Option<&OrientationSearch>,
) -> anyhow::Result<Option<Option<OrientationSearch>>> {
    let Some(s) = mode else {
        return Ok(None);
    };
    Ok(Some(match s.trim().to_ascii_lowercase().as_str() {
        "auto" => Some(current.cloned().unwrap_or_else(OrientationSearch::auto)),
        "full" => Some(OrientationSearch::default()),
        "off" | "none" => None,
        other => bail!("unknown orientation {other:?} (use auto, full or off)"),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_edits_leave_the_shipped_plan() {
        let plan = PlanEdits::default().apply(Plan::shipped(), "t").unwrap();
        assert_eq!(plan, Plan::shipped());
    }

    #[test]
    fn geometry_only_drops_the_orientation_unless_asked_and_a_forced_axis_too() {
        let none = PlanEdits {
            guidance: Some(Guidance::None),
            iterations: Some(7),
            ..Default::default()
        };
        let plan = none.apply(Plan::shipped(), "t").unwrap();
        assert_eq!(plan.guidance, Guidance::None);
        assert_eq!(plan.register.iterations, 7);
        assert!(!plan.has(StageKind::Orient));
        let asked = PlanEdits {
            orientation: Some("full".into()),
            ..none
        };
        let plan = asked.apply(Plan::shipped(), "t").unwrap();
        assert_eq!(plan.orientation(), Some(&OrientationSearch::default()));
        let axis = PlanEdits {
            up: Some("+z".into()),
            ..Default::default()
        };
        assert!(
            !axis
                .apply(Plan::shipped(), "t")
                .unwrap()
                .has(StageKind::Orient)
        );
    }

    #[test]
    fn orientation_auto_keeps_a_plans_own_search_and_adds_the_shipped_one_to_a_plan_without() {
        let search = OrientationSearch {
            turn_prior: 0.0,
            keep: 3,
            ..OrientationSearch::auto()
        };
        let own = Plan::shipped().with(Stage::Orient(search.clone()));
        let auto = PlanEdits {
            up: Some("-y".into()),
            orientation: Some("auto".into()),
            ..Default::default()
        };
        let kept = auto.apply(own.clone(), "t").unwrap();
        assert_eq!(kept.orientation(), Some(&search));
        let bare = auto
            .apply(own.clone().without(StageKind::Orient), "t")
            .unwrap();
        assert_eq!(bare.orientation(), Some(&OrientationSearch::auto()));
        let full = PlanEdits {
            orientation: Some("full".into()),
            ..auto
        };
        assert_eq!(
            full.apply(own, "t").unwrap().orientation(),
            Some(&OrientationSearch::default())
        );
    }

    #[test]
    fn bad_edits_are_refused_with_the_request_named() {
        let zero = PlanEdits {
            iterations: Some(0),
            ..Default::default()
        };
        let e = zero.apply(Plan::shipped(), "my request").unwrap_err();
        assert!(e.to_string().contains("my request"), "{e}");
        let orient = PlanEdits {
            orientation: Some("sideways".into()),
            ..Default::default()
        };
        let e = orient.apply(Plan::shipped(), "t").unwrap_err();
        assert!(e.to_string().contains("sideways"), "{e}");
        let views = PlanEdits {
            views: Some("north".into()),
            ..Default::default()
        };
        assert!(views.apply(Plan::shipped(), "t").is_err());
    }

    #[test]
    fn the_articulated_start_is_shipped_turned_off_by_its_flag_and_checked() {
        assert!(Plan::shipped().articulated_start.is_some());
        let off = PlanEdits {
            no_articulated_start: true,
            ..Default::default()
        };
        let plan = off.apply(Plan::shipped(), "t").unwrap();
        assert_eq!(plan.articulated_start, None);
        let mut bad = Plan::shipped();
        if let Some(a) = bad.articulated_start.as_mut() {
            a.cells = 0;
        }
        let e = bad.check("my plan").unwrap_err().to_string();
        assert!(
            e.contains("my plan") && e.contains("articulated_start"),
            "{e}"
        );
    }

    #[test]
    fn the_intrinsic_orientation_settings_of_a_plan_file_are_checked() {
        let text = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/plan.toml");
        let text = std::fs::read_to_string(text).unwrap();
        assert!(text.contains("extremities = 5"));
        let bad = text.replace("extremities = 5", "extremities = 12");
        let e = Plan::from_toml_str(&bad, "my plan.toml")
            .and_then(|p| p.check("my plan.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("my plan.toml") && e.contains("extremities"),
            "{e}"
        );
    }

    #[test]
    fn the_retry_settings_of_a_plan_file_are_checked() {
        let text = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/plan.toml");
        let text = std::fs::read_to_string(text).unwrap();
        for (good, bad, field) in [
            ("other_turns = 2", "other_turns = 9", "other_turns"),
            (
                "other_turn_min_deg = 60.0",
                "other_turn_min_deg = 200.0",
                "other_turn_min_deg",
            ),
            (
                "other_turn_ratio = 0.8",
                "other_turn_ratio = 0.0",
                "other_turn_ratio",
            ),
            ("ratio = 1.3", "ratio = -1.0", "ratio"),
        ] {
            assert!(text.contains(good), "{good}");
            let e = Plan::from_toml_str(&text.replace(good, bad), "my plan.toml")
                .and_then(|p| p.check("my plan.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains("my plan.toml") && e.contains(field), "{e}");
        }
    }

    #[test]
    fn the_intrinsic_orientation_flag_turns_the_proposals_on_and_needs_the_stage() {
        let on = PlanEdits {
            intrinsic_orientation: true,
            ..Default::default()
        };
        let plan = on.apply(Plan::shipped(), "t").unwrap();
        let enabled = |p: &Plan| {
            p.stages.iter().any(|s| match s {
                Stage::Orient(o) => o.intrinsic.enabled,
                _ => false,
            })
        };
        assert!(!enabled(&Plan::shipped()));
        assert!(enabled(&plan));
        let off = PlanEdits {
            intrinsic_orientation: true,
            orientation: Some("off".into()),
            ..Default::default()
        };
        let e = off
            .apply(Plan::shipped(), "my line")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("my line") && e.contains("orientation stage"),
            "{e}"
        );
    }
}
