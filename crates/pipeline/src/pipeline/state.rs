//! What the stages pass along: the working meshes, turned once by the frame and orientation
//! stages; the registration's results; and the one undo of those turns on the outputs.

use super::register_stages::ProxyRun;
use super::*;
use crate::plan::UpAxis;
use glam::DMat3;
use stablescore_register::frame::Similarity;

/// A target turned by [`State::turned_target`].
pub(super) struct TurnedTarget {
    pub(super) target: Mesh,
    pub(super) diagnostics: Diagnostics,
    turn: (DMat3, Similarity),
}

pub(super) struct State {
    /// The source and target as the stages see them.
    pub(super) source: Mesh,
    pub(super) target: Mesh,
    /// The frame stage's up axis (both meshes turned by its `to_y_up`), and whether it was
    /// detected.
    pub(super) up: UpAxis,
    pub(super) up_detected: bool,
    /// The orientation stage's turn `r` of the source (the *target* was turned by `r^T`
    /// about its centre in `frame`, its unit frame before the turn).
    pub(super) turn: Option<(DMat3, Similarity)>,
    /// The target and diagnostics before that turn (the retry may turn the target again).
    unturned: Option<(Mesh, Diagnostics)>,
    pub(super) orientation: Option<OrientationChoice>,
    /// The proxy stage's result, for the retry and the fine stage.
    pub(super) proxy: Option<ProxyRun>,
    /// The registration at full resolution (vertices in the working target's frame).
    pub(super) out: Option<PipelineOutput>,
    pub(super) reports: Vec<StageReport>,
    /// The run's diagnostics, turned with the working meshes.
    pub(super) diagnostics: Diagnostics,
}

impl State {
    pub(super) fn new(source: &Mesh, target: &Mesh, diagnostics: &Diagnostics) -> Self {
        Self {
            source: source.clone(),
            target: target.clone(),
            up: UpAxis::PosY,
            up_detected: false,
            turn: None,
            unturned: None,
            orientation: None,
            proxy: None,
            out: None,
            reports: Vec::new(),
            diagnostics: diagnostics.clone(),
        }
    }

    /// Turns both meshes so that `up` points along +Y.
    pub(super) fn set_up(&mut self, up: UpAxis, detected: bool) -> anyhow::Result<()> {
        let u = up.to_y_up();
        for m in [&mut self.source, &mut self.target] {
            for p in &mut m.v {
                *p = u * *p;
            }
        }
        self.diagnostics = self.diagnostics.mapped(|p| u * p, |p| u * p)?;
        self.up = up;
        self.up_detected = detected;
        Ok(())
    }

    /// Turns the target by `r^T` about its centre, so that the source turned by `r` would
    /// face like it: the camera rig keeps seeing the source (the user's reference, usually
    /// facing the front view) as it is. A second call replaces the first turn.
    pub(super) fn turn_target(&mut self, r: DMat3) -> anyhow::Result<()> {
        let turned = self.turned_target(r)?;
        self.set_turned_target(turned);
        Ok(())
    }

    /// The target and diagnostics as [`State::turn_target`] would leave them, and the
    /// turn's record, without changing the state.
    pub(super) fn turned_target(&self, r: DMat3) -> anyhow::Result<TurnedTarget> {
        let (target, diagnostics) = match &self.unturned {
            Some((t, d)) => (t, d),
            None => (&self.target, &self.diagnostics),
        };
        let tf = Similarity::unit_frame(&target.v, &target.f);
        let turn = |p: DVec3| tf.from_unit(r.transpose() * tf.to_unit(p));
        let mut target = target.clone();
        for p in &mut target.v {
            *p = turn(*p);
        }
        Ok(TurnedTarget {
            diagnostics: diagnostics.mapped(|p| p, turn)?,
            target,
            turn: (r, tf),
        })
    }

    /// Takes a [`State::turned_target`] as the working target.
    pub(super) fn set_turned_target(&mut self, t: TurnedTarget) {
        if self.unturned.is_none() {
            let old = (
                std::mem::replace(&mut self.target, t.target),
                std::mem::replace(&mut self.diagnostics, t.diagnostics),
            );
            self.unturned = Some(old);
        } else {
            self.target = t.target;
            self.diagnostics = t.diagnostics;
        }
        self.turn = Some(t.turn);
    }

    /// A point of the working target's frame in the input target's frame (the turns undone).
    fn undo(&self, working: &Similarity, p: DVec3) -> DVec3 {
        let p = match &self.turn {
            Some((r, tf)) => tf.from_unit(*r * working.to_unit(p)),
            None => p,
        };
        self.up.to_y_up().transpose() * p
    }

    /// The output with every position back in the input target's frame.
    pub(super) fn finish(
        mut self,
        plan: &Plan,
        source: &Mesh,
        target: &Mesh,
    ) -> anyhow::Result<PipelineOutput> {
        let Some(mut out) = self.out.take() else {
            anyhow::bail!("the plan ran no registration at full resolution");
        };
        let turned = self.turn.is_some() || self.up != UpAxis::PosY;
        if turned {
            let working = Similarity::unit_frame(&self.target.v, &self.target.f);
            for p in &mut out.result.vertices {
                *p = self.undo(&working, *p);
            }
            if let Some(v) = &mut out.before_patch_fit {
                for p in v {
                    *p = self.undo(&working, *p);
                }
            }
            // The Jacobian field describes the map in the working frame.
            out.result.field = None;
            out.result.source_frame = Similarity::unit_frame(&source.v, &source.f);
            out.result.target_frame = Similarity::unit_frame(&target.v, &target.f);
        }
        out.plan = plan.clone();
        out.frame = FrameReport {
            up: self.up.name().to_string(),
            detected: self.up_detected,
        };
        out.orientation = self.orientation.take();
        if let Some(o) = &mut out.orientation
            && self.up_detected
        {
            o.source_up = self.up.name().to_string();
        }
        out.timings = BTreeMap::new();
        for r in &self.reports {
            for (k, v) in &r.metrics {
                out.timings.insert(k.clone(), *v);
            }
        }
        out.stages = std::mem::take(&mut self.reports);
        Ok(out)
    }
}
