//! The registration stages of the coarse-to-fine schedule: the proxy stage, its retry, the
//! carry-over and the fine stage; and the one full-resolution stage.

use super::guidance::RawFlows;
use super::job::*;
use super::state::State;
use super::*;
use crate::geodesic_filter::GeodesicFilterConfig;
use crate::orientation::angle_deg;
use crate::plan::*;
use glam::DMat3;
use stablescore_register::multires::ProxyDeformation;
use stablescore_register::{RegisterConfig, RunControl};
use std::time::Instant;

/// The proxy stage's result, kept for the retry and the fine stage.
pub(super) struct ProxyRun {
    prep: Arc<SourcePreparation>,
    /// The plan with the loss samplings scaled to the proxy, and its control.
    cfg: Plan,
    control: RunControl,
    out: PipelineOutput,
    /// The inlier distortion of the filter's consistent matches (how non-isometric the two
    /// bodies are), the retry's reference.
    inlier_distortion: Option<f64>,
    /// The raw flows of the proxy's renders (the retry filters them again).
    flows: Option<RawFlows>,
    /// The geodesic filter the fine stage uses (the retry's, when it was kept).
    fine_filter: Option<GeodesicFilterConfig>,
}

/// Iterations of the whole registration (the `--iters` override, or the plan's).
fn total_iterations(job: &Job<'_>) -> usize {
    job.control
        .iterations
        .unwrap_or(job.cfg.register.iterations)
}

/// Whether the coarse-to-fine schedule applies to this source ([`MultiresConfig`]): it
/// is on, the source is large enough for a proxy, the deformation is NJF, and there are
/// iterations for both stages.
fn proxy_applies(job: &Job<'_>, source: &Mesh) -> bool {
    let mr = &job.cfg.register.multires;
    mr.proxy_faces > 0
        && source.f.len() * 2 >= mr.proxy_faces * 3
        && job.cfg.register.deform == stablescore_register::DeformKind::Jacobian
        && total_iterations(job) >= 2 * mr.fine_iterations.max(1)
}

/// The registration settings of the fine stage: the learning rate scaled by
/// `fine_lr_scale`, the identity weight from its end value, and the Chamfer matches
/// refreshed every `fine_chamfer_refresh_every` iterations (0: as in the plan).
fn fine_register_config(r: &RegisterConfig) -> RegisterConfig {
    let mr = &r.multires;
    RegisterConfig {
        learning_rate: r.learning_rate * mr.fine_lr_scale,
        lambda_identity_start: r.lambda_identity_end,
        chamfer: stablescore_register::config::ChamferConfig {
            refresh_every: match mr.fine_chamfer_refresh_every {
                0 => r.chamfer.refresh_every,
                k => k,
            },
            ..r.chamfer.clone()
        },
        ..r.clone()
    }
}

impl Job<'_> {
    /// Every iteration on the source itself (no proxy).
    pub(super) fn full(&self, state: &mut State, report: &mut StageReport) -> anyhow::Result<()> {
        let out = self.stage(&state.source, &state.target, self.control, None, None)?;
        report.metrics.extend(out.timings.clone());
        state.out = Some(out);
        Ok(())
    }

    /// The proxy stage: all but the fine stage's iterations on a decimated proxy of the
    /// source, with the sampling densities of the losses scaled to its size. A source too
    /// small for a proxy is registered at full resolution instead.
    pub(super) fn proxy(&self, state: &mut State, report: &mut StageReport) -> anyhow::Result<()> {
        if !proxy_applies(self, &state.source) {
            report.note = Some("the source is registered at full resolution (too small for a proxy, or the schedule is off)".to_string());
            return self.full(state, report);
        }
        let mr = &self.cfg.register.multires;
        // Reused when made beforehand for this source (decimate_s is then 0).
        let (prep, decimate_s) = match &self.run.prepared {
            Some(p) if p.fits(&state.source, mr) => (p.clone(), 0.0),
            _ => {
                let p = SourcePreparation::new(&state.source, mr)?;
                let s = p.decimate_s;
                (Arc::new(p), s)
            }
        };
        let control = RunControl {
            iterations: Some(total_iterations(self) - mr.fine_iterations),
            ..self.control.clone()
        };
        let mut cfg = self.cfg.clone();
        if mr.proxy_target_samples > 0 {
            cfg.register.chamfer.target_samples = mr.proxy_target_samples;
        }
        if mr.proxy_flow_pixels > 0 {
            cfg.max_pixels_per_view = mr.proxy_flow_pixels;
        }
        let mut flows = None;
        let out = self.with(&cfg, &control).stage(
            &prep.proxy,
            &state.target,
            &control,
            None,
            Some(&mut flows),
        )?;
        report.metrics.insert("decimate_s".to_string(), decimate_s);
        report
            .metrics
            .insert("proxy_faces".to_string(), prep.proxy.f.len() as f64);
        iteration_metrics("proxy", &out, report);
        state.proxy = Some(ProxyRun {
            inlier_distortion: out.guide.inlier_distortion,
            fine_filter: self.cfg.geodesic_filter,
            prep,
            cfg,
            control,
            out,
            flows,
        });
        Ok(())
    }

    /// The retry ([`RetryConfig`]): when the proxy's map distorts the geodesic distances
    /// well beyond the consistent matches, the proxy stage runs again from the same flows
    /// with the stricter filter, and from the orientation search's other turns with their
    /// own flows; the least distorted result is kept (with its turn).
    pub(super) fn retry(
        &self,
        rc: &RetryConfig,
        state: &mut State,
        report: &mut StageReport,
    ) -> anyhow::Result<()> {
        let Some(mut p) = state.proxy.take() else {
            report.note = Some("nothing to retry (no proxy stage ran)".to_string());
            return Ok(());
        };
        let result = self.retry_proxy(rc, &mut p, state, report);
        state.proxy = Some(p);
        result
    }

    fn retry_proxy(
        &self,
        rc: &RetryConfig,
        p: &mut ProxyRun,
        state: &mut State,
        report: &mut StageReport,
    ) -> anyhow::Result<()> {
        let (Some(g), Some(reference)) = (&self.cfg.geodesic_filter, p.inlier_distortion) else {
            report.note = Some("no check without the geodesic filter".to_string());
            return Ok(());
        };
        if reference <= 0.0 || p.out.result.stopped_early {
            report.note = Some("no check (no reference distortion, or stopped)".to_string());
            return Ok(());
        }
        let proxy = &p.prep.proxy;
        let t = Instant::now();
        let (d1, d1b) =
            registration_distortions(proxy, &p.out.result.vertices, &state.target, rc.samples)?;
        let m = &mut report.metrics;
        m.insert("proxy_check_distortion".to_string(), d1);
        m.insert("proxy_check_backward".to_string(), d1b);
        m.insert("proxy_check_reference".to_string(), reference);
        m.insert("proxy_check_s".to_string(), t.elapsed().as_secs_f64());
        m.insert(
            "proxy_check_turn_deg".to_string(),
            registration_turn(proxy, &p.out.result.vertices).1,
        );
        if d1 <= rc.ratio * reference {
            return Ok(());
        }
        let t = Instant::now();
        let strict = GeodesicFilterConfig {
            near_anchors: rc.near_anchors,
            near_agreement: rc.near_agreement,
            ..*g
        };
        let cfg = Plan {
            geodesic_filter: Some(strict),
            ..p.cfg.clone()
        };
        let second = self.with(&cfg, &p.control).stage(
            proxy,
            &state.target,
            &p.control,
            None,
            Some(&mut p.flows),
        )?;
        let d2 =
            registration_distortion(proxy, &second.result.vertices, &state.target, rc.samples)?;
        let kept = d2 < d1 && !second.result.stopped_early;
        let m = &mut report.metrics;
        m.insert("proxy_retry_distortion".to_string(), d2);
        m.insert("proxy_retry_kept".to_string(), if kept { 1.0 } else { 0.0 });
        m.insert("proxy_retry_s".to_string(), t.elapsed().as_secs_f64());
        // 1: the retry filtered the proxy stage's flows again (no 2D model run).
        let reused = if second.guide.flows_cached { 1.0 } else { 0.0 };
        m.insert("proxy_retry_flows_reused".to_string(), reused);
        let mut best = d1;
        if kept {
            iteration_metrics("proxy", &second, report);
            p.out = second;
            p.fine_filter = Some(strict);
            best = d2;
        }
        // The orientation search's other turns, each from scratch (its own renders and
        // flows, the plan's filter).
        // (Not with the user's landmarks: they fix the turn. The proposal's belong to the
        // chosen turn and stay out of the others' runs.)
        let others = match (&state.orientation, &self.landmarks) {
            (Some(o), None) => o.other_turns(rc.other_turns, rc.other_turn_min_deg),
            (Some(o), Some(l)) if l.from_proposal => {
                o.other_turns(rc.other_turns, rc.other_turn_min_deg)
            }
            _ => Vec::new(),
        };
        let chosen = state
            .orientation
            .as_ref()
            .map_or(DMat3::IDENTITY, |o| o.matrix());
        for (k, (r, score)) in others.into_iter().enumerate() {
            if self.control.stopped() {
                break;
            }
            let t = Instant::now();
            let turned = state.turned_target(r)?;
            let mut job = self.with(&p.cfg, &p.control);
            job.diagnostics = turned.diagnostics.clone();
            job.landmarks = None;
            let mut flows = None;
            let out = job.stage(proxy, &turned.target, &p.control, None, Some(&mut flows))?;
            let d =
                registration_distortion(proxy, &out.result.vertices, &turned.target, rc.samples)?;
            let turn_kept = d < rc.other_turn_ratio * best && !out.result.stopped_early;
            let m = &mut report.metrics;
            let name = |what: &str| format!("proxy_turn_retry_{k}_{what}");
            m.insert(name("distortion"), d);
            m.insert(name("deg"), angle_deg(chosen.transpose() * r));
            m.insert(name("kept"), if turn_kept { 1.0 } else { 0.0 });
            m.insert(name("s"), t.elapsed().as_secs_f64());
            if turn_kept {
                best = d;
                iteration_metrics("proxy", &out, report);
                p.out = out;
                p.flows = flows;
                p.inlier_distortion = p.out.guide.inlier_distortion;
                p.fine_filter = self.cfg.geodesic_filter;
                state.set_turned_target(turned);
                if let Some(o) = &mut state.orientation {
                    o.rotation = crate::orientation::rows(r);
                    o.angle_deg = angle_deg(r);
                    o.score = score;
                    const AGAIN: &str = ", then turned again by the retry";
                    if !o.path.ends_with(AGAIN) {
                        o.path.push_str(AGAIN);
                    }
                }
                report.note = Some(format!(
                    "the proxy map of another turn of the search distorts less ({d:.4} against {d1:.4}): kept with it"
                ));
            }
        }
        Ok(())
    }

    /// The fine stage: the proxy's deformation carried to the source (through a
    /// mid-resolution mesh for a large source) and a short guided run, without the layout
    /// prior, at a lower learning rate.
    pub(super) fn fine(&self, state: &mut State, report: &mut StageReport) -> anyhow::Result<()> {
        let Some(p) = state.proxy.take() else {
            report.note =
                Some("nothing to do (the source was registered at full resolution)".to_string());
            return Ok(());
        };
        let mr = &self.cfg.register.multires;
        let source = &state.source;
        let target = &state.target;
        let carry = ProxyDeformation::of(&p.prep.proxy, &p.out.result)?;
        // Stopped during the proxy stage: the fine stage sees the stop at once and returns
        // the carried deformation.
        let cfg = Plan {
            register: fine_register_config(&self.cfg.register),
            geodesic_filter: p.fine_filter,
            layout_prior: None,
            ..self.cfg.clone()
        };
        let control = RunControl {
            iterations: Some(mr.fine_iterations),
            ..self.control.clone()
        };
        let job = self.with(&cfg, &control);
        let fine_source = p.prep.fine.as_ref().unwrap_or(source);
        let mut out = job.stage(fine_source, target, &control, Some(&carry), None)?;
        let m = &mut report.metrics;
        if let Some(mid) = &p.prep.fine {
            // The full source follows the fine stage's deformation through its own Poisson
            // system: one solve, no optimisation (and no guidance) at full resolution.
            let t = Instant::now();
            let carry = ProxyDeformation::of(mid, &out.result)?;
            let full_ctl = RunControl {
                iterations: Some(0),
                ..self.control.clone()
            };
            let mut full = job.stage(source, target, &full_ctl, Some(&carry), None)?;
            full.result.iterations_run = out.result.iterations_run;
            full.result.stopped_early = out.result.stopped_early;
            full.result.converged_at = out.result.converged_at;
            full.result.final_losses = std::mem::take(&mut out.result.final_losses);
            full.result.history = std::mem::take(&mut out.result.history);
            full.result.timings = out.result.timings.clone();
            for (k, v) in &full.timings {
                m.insert(format!("full_{k}"), *v);
            }
            m.insert("full_s".to_string(), t.elapsed().as_secs_f64());
            m.insert("fine_faces".to_string(), mid.f.len() as f64);
            // The fine stage's views, flows and timings describe the guided run.
            full.source_views = std::mem::take(&mut out.source_views);
            full.target_views = std::mem::take(&mut out.target_views);
            full.flows = std::mem::take(&mut out.flows);
            full.cameras = std::mem::take(&mut out.cameras);
            full.timings = std::mem::take(&mut out.timings);
            out = full;
        }
        iteration_metrics("fine", &out, report);
        out.result.iterations_run += p.out.result.iterations_run;
        state.out = Some(out);
        Ok(())
    }
}

/// A registration stage's figures, `prefix_` before their names: its stage's, and the
/// registration's time per iteration and per part.
fn iteration_metrics(prefix: &str, out: &PipelineOutput, report: &mut StageReport) {
    let m = &mut report.metrics;
    for (k, v) in &out.timings {
        m.insert(format!("{prefix}_{k}"), *v);
    }
    let rt = &out.result.timings;
    m.insert(format!("{prefix}_iteration_ms"), rt.iteration_ms);
    for (k, v) in [
        ("solve", rt.solve_ms),
        ("host_terms", rt.host_terms_ms),
        ("regularizers", rt.regularizers_ms),
        ("backward", rt.backward_ms),
        ("optimizer", rt.optimizer_ms),
    ]
    .into_iter()
    .chain(rt.losses_ms.iter().map(|(k, v)| (k.as_str(), *v)))
    {
        m.insert(format!("{prefix}_{k}_ms"), v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fine_stage_scales_the_rate_starts_the_identity_at_its_end_and_refreshes_as_set() {
        let base = RegisterConfig::default();
        let mut r = RegisterConfig {
            learning_rate: 0.002,
            lambda_identity_start: 0.01,
            lambda_identity_end: 0.0001,
            chamfer: stablescore_register::config::ChamferConfig {
                refresh_every: 4,
                ..base.chamfer.clone()
            },
            multires: stablescore_register::config::MultiresConfig {
                fine_lr_scale: 0.3,
                fine_chamfer_refresh_every: 0,
                ..base.multires.clone()
            },
            ..base
        };
        let f = fine_register_config(&r);
        assert!((f.learning_rate - 0.0006).abs() < 1e-15);
        assert_eq!(f.lambda_identity_start, 0.0001);
        assert_eq!(f.chamfer.refresh_every, 4, "0 keeps the plan's");
        r.multires.fine_chamfer_refresh_every = 8;
        let f = fine_register_config(&r);
        assert_eq!(f.chamfer.refresh_every, 8);
        assert_eq!(f.chamfer.target_samples, r.chamfer.target_samples);
        assert_eq!(f.iterations, r.iterations);
    }
}
