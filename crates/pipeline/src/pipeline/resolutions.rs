//! The coarse-to-fine schedule: the proxy stage (and its retry), the carry-over and the
//! full-resolution stage.

use super::job::*;
use super::*;
use crate::config::*;
use crate::geodesic_filter::GeodesicFilterConfig;
use crate::prepare::*;
use stablescore_mesh::Mesh;
use stablescore_register::multires::ProxyDeformation;
use stablescore_register::{RegisterConfig, RunControl};
use std::collections::BTreeMap;
use std::time::Instant;

impl Job<'_> {
    /// The coarse-to-fine schedule ([`MultiresConfig`]): the refinement stages on a
    /// decimated proxy of the source, its deformation carried to the full source, and a
    /// short full-resolution stage. Plain [`stages`](Self::stages) when it is off or the
    /// source is small.
    pub(super) fn resolutions(
        &self,
        source: &Mesh,
        target: &Mesh,
    ) -> anyhow::Result<PipelineOutput> {
        let mr = &self.cfg.register.multires;
        let total = self
            .control
            .iterations
            .unwrap_or(self.cfg.register.iterations);
        if mr.proxy_faces == 0
            || source.f.len() * 2 < mr.proxy_faces * 3
            || self.cfg.register.deform != stablescore_register::DeformKind::Jacobian
            || total < 2 * mr.fine_iterations.max(1)
        {
            return self.stages(source, target);
        }
        // Reused when made beforehand for this source (decimate_s is then 0).
        let (prep, decimate_s) = match &self.cfg.prepared {
            Some(p) if p.fits(source, mr) => (p.clone(), 0.0),
            _ => {
                let p = SourcePreparation::new(source, mr)?;
                let s = p.decimate_s;
                (std::sync::Arc::new(p), s)
            }
        };
        let (fine_mesh, proxy) = (&prep.fine, &prep.proxy);

        // The proxy stage, with the sampling densities of the losses scaled to its size.
        let coarse_iters = total - mr.fine_iterations;
        let coarse_ctl = RunControl {
            iterations: Some(coarse_iters),
            ..self.control.clone()
        };
        let mut coarse_cfg = self.cfg.clone();
        if mr.proxy_target_samples > 0 {
            coarse_cfg.register.chamfer.target_samples = mr.proxy_target_samples;
        }
        if mr.proxy_flow_pixels > 0 {
            coarse_cfg.max_pixels_per_view = mr.proxy_flow_pixels;
        }
        let coarse_job = Job {
            cfg: &coarse_cfg,
            control: &coarse_ctl,
            ..self.clone_ref()
        };
        let mut coarse = coarse_job.stages(proxy, target)?;
        let mut fine_filter = self.cfg.geodesic_filter;
        if let (Some(rc), Some(g)) = (&self.cfg.retry, &self.cfg.geodesic_filter)
            && let Some(&reference) = coarse.timings.get("geo_inlier_distortion")
            && reference > 0.0
            && !coarse.result.stopped_early
        {
            let t = Instant::now();
            let d1 = registration_distortion(proxy, &coarse.result.vertices, target, rc.samples)?;
            let mut checks = vec![
                ("check_distortion", d1),
                ("check_reference", reference),
                ("check_s", t.elapsed().as_secs_f64()),
            ];
            if d1 > rc.ratio * reference {
                let t = Instant::now();
                let strict = GeodesicFilterConfig {
                    near_anchors: rc.near_anchors,
                    near_agreement: rc.near_agreement,
                    ..*g
                };
                let retry_cfg = PipelineConfig {
                    geodesic_filter: Some(strict),
                    ..coarse_cfg.clone()
                };
                let retry_job = Job {
                    cfg: &retry_cfg,
                    control: &coarse_ctl,
                    ..self.clone_ref()
                };
                let second = retry_job.stages(proxy, target)?;
                let d2 =
                    registration_distortion(proxy, &second.result.vertices, target, rc.samples)?;
                let kept = d2 < d1 && !second.result.stopped_early;
                checks.push(("retry_distortion", d2));
                checks.push(("retry_kept", if kept { 1.0 } else { 0.0 }));
                checks.push(("retry_s", t.elapsed().as_secs_f64()));
                if kept {
                    coarse = second;
                    fine_filter = Some(strict);
                }
            }
            for (k, v) in checks {
                coarse.timings.insert(k.to_string(), v);
            }
        }
        let carry = ProxyDeformation::of(proxy, &coarse.result)?;
        // Stopped during the proxy stage: the full stage sees the stop at once and returns
        // the carried deformation.

        let fine_cfg = PipelineConfig {
            register: RegisterConfig {
                learning_rate: self.cfg.register.learning_rate * mr.fine_lr_scale,
                lambda_identity_start: self.cfg.register.lambda_identity_end,
                ..self.cfg.register.clone()
            },
            geodesic_filter: fine_filter,
            layout_prior: None,
            ..self.cfg.clone()
        };
        let fine_ctl = RunControl {
            iterations: Some(mr.fine_iterations),
            ..self.control.clone()
        };
        let fine_job = Job {
            cfg: &fine_cfg,
            control: &fine_ctl,
            ..self.clone_ref()
        };
        let fine_source = fine_mesh.as_ref().unwrap_or(source);
        let mut out = fine_job.stage(fine_source, target, &fine_ctl, Some(&carry))?;
        let mut timings = BTreeMap::new();
        if let Some(mid) = fine_mesh {
            // The full source follows the fine stage's deformation through its own Poisson
            // system: one solve, no optimisation (and no guidance) at full resolution.
            let t = Instant::now();
            let carry = ProxyDeformation::of(mid, &out.result)?;
            let full_ctl = RunControl {
                iterations: Some(0),
                ..self.control.clone()
            };
            let mut full = fine_job.stage(source, target, &full_ctl, Some(&carry))?;
            full.result.iterations_run = out.result.iterations_run;
            full.result.stopped_early = out.result.stopped_early;
            full.result.converged_at = out.result.converged_at;
            full.result.final_losses = std::mem::take(&mut out.result.final_losses);
            full.result.history = std::mem::take(&mut out.result.history);
            full.result.timings = out.result.timings.clone();
            for (k, v) in &full.timings {
                timings.insert(format!("full_{k}"), *v);
            }
            timings.insert("full_s".to_string(), t.elapsed().as_secs_f64());
            timings.insert("fine_faces".to_string(), mid.f.len() as f64);
            full.source_views = std::mem::take(&mut out.source_views);
            full.target_views = std::mem::take(&mut out.target_views);
            full.flows = std::mem::take(&mut out.flows);
            full.cameras = std::mem::take(&mut out.cameras);
            // The fine stage's views, flows and timings describe the guided run.
            full.timings = std::mem::take(&mut out.timings);
            out = full;
        }
        timings.insert("decimate_s".to_string(), decimate_s);
        timings.insert("proxy_faces".to_string(), proxy.f.len() as f64);
        for (k, v) in &coarse.timings {
            timings.insert(format!("proxy_{k}"), *v);
        }
        let rt = &coarse.result.timings;
        timings.insert("proxy_iteration_ms".to_string(), rt.iteration_ms);
        for (k, v) in [
            ("solve", rt.solve_ms),
            ("regularizers", rt.regularizers_ms),
            ("backward", rt.backward_ms),
            ("optimizer", rt.optimizer_ms),
        ]
        .into_iter()
        .chain(rt.losses_ms.iter().map(|(k, v)| (k.as_str(), *v)))
        {
            timings.insert(format!("proxy_{k}_ms"), v);
        }
        for (k, v) in &out.timings {
            timings.insert(format!("fine_{k}"), *v);
        }
        out.timings = timings;
        out.result.iterations_run += coarse.result.iterations_run;
        Ok(out)
    }
}
