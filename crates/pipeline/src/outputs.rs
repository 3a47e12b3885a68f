//! Everything `register` and `demo` write into their output folder.
//!
//! - `registered.obj`: the source topology (and UVs) at the deformed positions, in the
//!   target's frame;
//! - `correspondence.txt`: per source vertex, the nearest target face and barycentrics;
//! - `target_to_source.txt`: per target vertex, the nearest face of the registered mesh
//!   (a source face) and barycentrics;
//! - `report.json`: the plan that ran, one report per stage (seconds, figures), the frame and
//!   orientation chosen, final and sampled losses; with landmarks, their check (the ones
//!   found wrong, with the numbers) and each one's residual after the registration;
//! - `preview.png`: source coloured by position (top) and target coloured through the map
//!   (bottom), both drawn upright (turned by the frame stage's up axis); landmarks as
//!   numbered dots on both rows (blue; red where the residual is large);
//! - with landmarks, the ones used: `landmarks_source.json`, `landmarks_target.json`
//!   (Wrap's named points on triangles) and `landmarks_source.pp`, `landmarks_target.pp`
//!   (MeshLab's picked points), to open and correct in those tools;
//! - with flow guidance, `flow/view_NN_matches.png` (source and target renders side by side
//!   with a few hundred semantic matches drawn as lines) and `flow/view_NN_flow.png`.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use image::RgbImage;
use stablescore_infer::ViewImage;
use stablescore_infer::viz::{flow_color_image, matches_image};
use stablescore_mesh::Mesh;
use stablescore_register::correspond::{SurfacePoint, project_onto, write_correspondence};
use stablescore_register::preview::{Mark, preview_marked, save_png};

use crate::landmarks::{meshlab_pp, wrap_json};
use crate::pipeline::PipelineOutput;

/// The dense maps of a finished registration.
pub struct Maps {
    /// Source vertex -> target surface point.
    pub forward: Vec<SurfacePoint>,
    /// Target vertex -> source surface point (on the registered mesh's faces).
    pub backward: Vec<SurfacePoint>,
    pub registered: Mesh,
}

/// Projects the registered source onto the target and back (paper: nearest face,
/// barycentric coordinates).
pub fn correspondence_maps(
    source: &Mesh,
    target: &Mesh,
    out: &PipelineOutput,
) -> anyhow::Result<Maps> {
    let mut registered = source.clone();
    registered.v = out.result.vertices.clone();
    let (forward, backward) = match &out.refined_maps {
        Some((f, b)) => (f.clone(), b.clone()),
        None => (
            project_onto(&target.v, &target.f, &registered.v, "target")?,
            project_onto(&registered.v, &registered.f, &target.v, "registered mesh")?,
        ),
    };
    Ok(Maps {
        forward,
        backward,
        registered,
    })
}

fn view_to_rgb(v: &ViewImage) -> RgbImage {
    let mut img = RgbImage::new(v.width as u32, v.height as u32);
    for (i, px) in img.pixels_mut().enumerate() {
        *px = if v.mask[i] {
            let n = v.pixels[i];
            image::Rgb([
                ((n[0] + 1.0) * 127.5).clamp(0.0, 255.0) as u8,
                ((n[1] + 1.0) * 127.5).clamp(0.0, 255.0) as u8,
                ((n[2] + 1.0) * 127.5).clamp(0.0, 255.0) as u8,
            ])
        } else {
            image::Rgb([255, 255, 255])
        };
    }
    img
}

/// Writes all outputs; `names` are the source and target labels for the headers, `extra`
/// is merged into `report.json`. Returns the seconds spent.
pub fn write_outputs(
    dir: &Path,
    names: (&str, &str),
    source: &Mesh,
    target: &Mesh,
    out: &PipelineOutput,
    maps: &Maps,
    extra: serde_json::Value,
) -> anyhow::Result<f64> {
    let t = Instant::now();
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))?;
    // Every path written goes through the one output check (no symlink on the way out).
    let file = |rel: &str| -> anyhow::Result<std::path::PathBuf> {
        stablescore_mesh::io::output_path(dir, Path::new(rel)).map_err(anyhow::Error::msg)
    };
    stablescore_mesh::io::save(&file("registered.obj")?, &maps.registered)?;
    let header = |what: &str| {
        vec![
            format!("stablescore register: {what}"),
            format!(
                "source {} ({} vertices, {} faces)",
                names.0,
                source.v.len(),
                source.f.len()
            ),
            format!(
                "target {} ({} vertices, {} faces)",
                names.1,
                target.v.len(),
                target.f.len()
            ),
            "one line per query vertex: face b0 b1 b2 (0-based face, barycentrics)".to_string(),
        ]
    };
    write_correspondence(
        &file("correspondence.txt")?,
        &header("each source vertex on a target face"),
        &maps.forward,
    )?;
    write_correspondence(
        &file("target_to_source.txt")?,
        &header("each target vertex on a source face (of the registered mesh)"),
        &maps.backward,
    )?;
    let views = [(0.0, 10.0), (90.0, 10.0), (180.0, 10.0), (270.0, 10.0)];
    // Drawn upright: both meshes turned by the frame stage's up axis (a Z-up or X-up file
    // would otherwise be seen lying).
    let up = crate::plan::UpAxis::parse(&out.frame.up)?.to_y_up();
    let upright = |m: &Mesh| Mesh {
        v: m.v.iter().map(|p| up * *p).collect(),
        ..m.clone()
    };
    // The landmarks, numbered from 1 in their file's order; a large residual in red.
    let marks = |on_target: bool| -> Vec<Mark> {
        let Some(r) = &out.landmarks else {
            return Vec::new();
        };
        r.residuals
            .iter()
            .enumerate()
            .map(|(i, x)| Mark {
                point: up
                    * glam::DVec3::from_array(if on_target {
                        x.target_position
                    } else {
                        x.source_position
                    }),
                label: (i + 1).to_string(),
                highlight: x.large,
            })
            .collect()
    };
    let img = preview_marked(
        &upright(source),
        &upright(target),
        &maps.backward,
        &views,
        256,
        (&marks(false), &marks(true)),
    )?;
    save_png(&file("preview.png")?, &img)?;
    if !out.flows.is_empty() {
        let fdir = file("flow")?;
        std::fs::create_dir_all(&fdir)
            .with_context(|| format!("cannot create {}", fdir.display()))?;
        for (i, fl) in out.flows.iter().enumerate() {
            let s = view_to_rgb(&out.source_views[i]);
            let t = view_to_rgb(&out.target_views[i]);
            let m = matches_image(&s, &t, fl, 300);
            save_png(&file(&format!("flow/view_{i:02}_matches.png"))?, &m)?;
            save_png(
                &file(&format!("flow/view_{i:02}_flow.png"))?,
                &flow_color_image(fl, None),
            )?;
        }
    }
    if let Some(r) = &out.landmarks {
        // The landmarks used, for the user to open and correct in Wrap or MeshLab.
        let rs = &r.residuals;
        let files = [
            (
                "landmarks_source.json",
                wrap_json(rs.iter().map(|x| (x.name.as_str(), x.source_point))),
            ),
            (
                "landmarks_target.json",
                wrap_json(rs.iter().map(|x| (x.name.as_str(), x.target_point))),
            ),
            (
                "landmarks_source.pp",
                meshlab_pp(rs.iter().map(|x| (x.name.as_str(), x.source_position))),
            ),
            (
                "landmarks_target.pp",
                meshlab_pp(rs.iter().map(|x| (x.name.as_str(), x.target_position))),
            ),
        ];
        for (rel, text) in files {
            stablescore_mesh::io::atomic_write(&file(rel)?, text.as_bytes())?;
        }
    }
    let mut report = report_json(names, source, target, out, extra);
    if let Some(timings) = report.pointer_mut("/timings") {
        timings["outputs_s"] = t.elapsed().as_secs_f64().into();
    }
    let text = serde_json::to_string_pretty(&report)?;
    stablescore_mesh::io::atomic_write(&file("report.json")?, text.as_bytes())?;
    Ok(t.elapsed().as_secs_f64())
}

/// The content of `report.json` (without the seconds spent writing the outputs): the
/// meshes' names and counts, the run's iterations, losses and frames, the plan, one report
/// per stage, the landmarks' check and residuals, the timings; `extra` merged in.
pub fn report_json(
    names: (&str, &str),
    source: &Mesh,
    target: &Mesh,
    out: &PipelineOutput,
    extra: serde_json::Value,
) -> serde_json::Value {
    let mut report = serde_json::json!({
        "source": names.0,
        "target": names.1,
        "source_vertices": source.v.len(),
        "source_faces": source.f.len(),
        "target_vertices": target.v.len(),
        "target_faces": target.f.len(),
        "iterations_run": out.result.iterations_run,
        "stopped_early": out.result.stopped_early,
        "converged_at": out.result.converged_at,
        "final_losses": out.result.final_losses,
        "history": out.result.history,
        "source_frame": out.result.source_frame,
        "target_frame": out.result.target_frame,
        "flow_valid_pixels": out.flows.iter().map(|f| f.n_valid()).collect::<Vec<_>>(),
        "plan": out.plan,
        "frame": out.frame,
        "orientation": out.orientation,
        "corr3d_matches": out.corr3d_matches,
        "landmarks": out.landmarks,
        "stages": out.stages,
        "timings": {
            "pipeline_s": out.timings,
            "registration": out.result.timings,
        },
    });
    if let (Some(r), serde_json::Value::Object(e)) = (report.as_object_mut(), extra) {
        r.extend(e);
    }
    report
}
