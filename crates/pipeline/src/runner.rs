//! One pair, as `register`, `batch`, `demo` and `bench-accuracy` all run it: park the
//! vertices no face uses, run the plan, make the maps, write the outputs, score against a
//! ground truth.

use crate::outputs::{Maps, correspondence_maps, report_json, write_outputs};
use crate::pipeline::{PipelineOutput, RunContext, run_pipeline};
use crate::plan::Plan;
use burn::prelude::Device;
use stablescore_infer::model::LoadedModel;
use stablescore_mesh::Mesh;
use stablescore_mesh::clean::park_unreferenced;
use stablescore_register::correspond::project_onto;
use stablescore_register::eval::{EvalSummary, geodesic_errors, summarize};
use std::path::Path;
use std::time::Instant;

/// What every pair of a run shares.
pub struct PairRunner<'a> {
    pub plan: &'a Plan,
    pub model: Option<&'a LoadedModel>,
    /// The plain device of the 2D model; the registration runs on its autodiff.
    pub device: &'a Device,
}

/// One pair's inputs.
pub struct PairInput<'a> {
    pub source: &'a Mesh,
    pub target: &'a Mesh,
    /// How the meshes are named in the outputs and notes (their paths).
    pub names: (&'a str, &'a str),
    /// Where the outputs go (`None`: nothing is written).
    pub out: Option<&'a Path>,
    /// Per source vertex its true target vertex (scored when given).
    pub gt: Option<&'a [u32]>,
    /// More fields of `report.json`.
    pub extra: serde_json::Value,
}

/// One pair's results.
pub struct PairResult {
    pub out: PipelineOutput,
    pub maps: Maps,
    /// The geodesic error of the forward map (x100 of sqrt(target area)), with a truth.
    pub errors: Option<EvalSummary>,
    /// Wall-clock seconds of the pair (run, maps, outputs).
    pub seconds: f64,
    /// The meshes as registered: the inputs with the vertices no face uses parked on the
    /// surface (what the outputs' previews and headers show).
    pub source: Mesh,
    pub target: Mesh,
}

impl PairResult {
    /// `report.json`'s content for this pair (`names` as in [`PairInput::names`], `extra`
    /// merged in).
    pub fn report(&self, names: (&str, &str), extra: serde_json::Value) -> serde_json::Value {
        report_json(
            names,
            &self.source,
            &self.target,
            &self.out,
            self.with_errors(extra),
        )
    }

    /// Writes `register`'s outputs into `dir` (see [`crate::outputs`]); returns the seconds
    /// spent.
    pub fn write(
        &self,
        dir: &Path,
        names: (&str, &str),
        extra: serde_json::Value,
    ) -> anyhow::Result<f64> {
        let extra = self.with_errors(extra);
        write_outputs(
            dir,
            names,
            &self.source,
            &self.target,
            &self.out,
            &self.maps,
            extra,
        )
    }

    /// `extra` with the pair's seconds and, with a truth, its geodesic error.
    fn with_errors(&self, mut extra: serde_json::Value) -> serde_json::Value {
        if let Some(o) = extra.as_object_mut() {
            o.insert("total_s".into(), self.seconds.into());
            if let Some(e) = &self.errors
                && let Ok(v) = serde_json::to_value(e)
            {
                o.insert("geodesic_error_x100".into(), v);
            }
        }
        extra
    }
}

impl PairRunner<'_> {
    /// Registers the pair with `run`'s control and work made beforehand.
    pub fn run(&self, pair: PairInput<'_>, run: &RunContext) -> anyhow::Result<PairResult> {
        let t = Instant::now();
        // Vertices no face uses take no part in the registration, but cameras and bounds
        // are made from all vertices: a far stray would shrink the meshes in every view.
        // The registration cleans the source itself (its strays follow the rough alignment
        // in registered.obj); the target and the previews get them parked on the surface.
        let source_parked = parked(pair.source, pair.names.0);
        let (target_parked, parked_target) = park_unreferenced(pair.target);
        note_parked(pair.names.1, parked_target.len());
        let mut out = run_pipeline(
            pair.source,
            &target_parked,
            self.model,
            self.plan,
            run,
            self.device.clone().autodiff(),
            self.device,
        )?;
        let mut maps = correspondence_maps(pair.source, &target_parked, &out)?;
        // The parked target vertices' lines in target_to_source.txt: their own positions
        // projected onto the registered mesh, like every other target vertex.
        if !parked_target.is_empty() {
            let points: Vec<_> = parked_target
                .iter()
                .map(|&i| pair.target.v[i as usize])
                .collect();
            let reg = &maps.registered;
            let back = project_onto(&reg.v, &reg.f, &points, "registered mesh")?;
            for (&i, p) in parked_target.iter().zip(back) {
                maps.backward[i as usize] = p;
            }
        }
        if let (Some(report), Some(l)) = (&mut out.landmarks, &run.landmarks) {
            let meshes = (pair.source, &maps.registered, &target_parked);
            report.measure(l, meshes, &self.plan.landmarks);
        }
        let errors = match pair.gt {
            Some(gt) => Some(summarize(&geodesic_errors(
                &pair.target.v,
                &pair.target.f,
                &maps.forward,
                gt,
            )?)),
            None => None,
        };
        let mut result = PairResult {
            out,
            maps,
            errors,
            seconds: t.elapsed().as_secs_f64(),
            source: source_parked,
            target: target_parked,
        };
        if let Some(dir) = pair.out {
            result.write(dir, pair.names, pair.extra)?;
            result.seconds = t.elapsed().as_secs_f64();
        }
        Ok(result)
    }
}

/// The mesh with its unreferenced vertices parked on the surface, said on stderr.
fn parked(mesh: &Mesh, name: &str) -> Mesh {
    let (m, moved) = park_unreferenced(mesh);
    note_parked(name, moved.len());
    m
}

fn note_parked(name: &str, n: usize) {
    if n > 0 {
        eprintln!(
            "note: {name}: {n} vertices are used by no face; they are left out of the registration \
             (their lines in the outputs are kept, the numbering is unchanged)"
        );
    }
}
