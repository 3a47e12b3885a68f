//! `stablescore flow SOURCE TARGET --out DIR [--model FILE] [--views ...] [--size N]`:
//! multi-view semantic flow between two meshes with the 2D correspondence model.
//!
//! Both meshes are framed together by one camera rig (same camera per view, as the paper
//! requires) and rendered as two-sided camera-space normal maps. Per view `i` it writes
//! `view_ii_src.png`, `view_ii_tgt.png` (renders), `view_ii_flow.png` (colour-coded flow:
//! hue = direction, saturation = magnitude), `view_ii_flow.npy` (float32 `H x W x 4`:
//! flow x, flow y, confidence, valid) and `view_ii_matches.png` (both renders side by side
//! with matches drawn as lines), plus `flow.json` with the views and timings.

use std::path::PathBuf;
use std::time::Instant;

use super::common::{InputArgs, ModelFileArgs};
use anyhow::Context;
use burn::prelude::Device;
use stablescore_infer::flow::{FlowConfig, semantic_flows};
use stablescore_infer::model::LoadedModel;
use stablescore_infer::viz::{flow_color_image, matches_image, write_flow_npy};
use stablescore_infer::{MatchFilter, ViewImage};
use stablescore_render as render;

#[derive(clap::Args)]
pub struct Args {
    /// Source mesh (obj, off, ply, gltf, glb).
    pub source: PathBuf,
    /// Target mesh.
    pub target: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub model: ModelFileArgs,
    /// Views as "azimuth:elevation" in degrees, comma separated, or "default" / "paper".
    #[arg(long)]
    pub views: Option<String>,
    /// Render size in pixels (square); the flow is computed at this resolution.
    #[arg(long, default_value_t = 512)]
    pub size: u32,
    /// Side of the matching grid (embeddings upsampled to it; 0 = native model resolution).
    #[arg(long, default_value_t = 128)]
    pub match_size: usize,
    /// Cycle-consistency tolerance in matching-grid cells (0 = strict mutual NN).
    #[arg(long, default_value_t = 1.5)]
    pub cycle_tolerance: f32,
    /// Minimum cosine similarity of a kept match.
    #[arg(long, default_value_t = 0.0)]
    pub min_similarity: f32,
    /// Match lines drawn per view.
    #[arg(long, default_value_t = 300)]
    pub lines: usize,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.size >= 16 && args.size <= 4096,
        "--size must be between 16 and 4096"
    );
    let device = Device::flex();
    let t_load = Instant::now();
    let model: LoadedModel = args.model.load(&device)?;
    let src = args.inputs.load_or_say(&args.source)?;
    let tgt = args.inputs.load_or_say(&args.target)?;
    let load_s = t_load.elapsed().as_secs_f64();
    let views = super::common::views_or_default(args.views.as_deref())?;
    let rig_cfg = render::RigConfig {
        width: args.size,
        height: args.size,
        ..Default::default()
    };
    let rig = render::ViewRig::for_meshes(&[&src, &tgt], &views, &rig_cfg)
        .context("cannot frame the meshes")?;
    super::common::create_out_dir(&args.out)?;

    let t_render = Instant::now();
    let rendered: Vec<((render::Raster, ViewImage), (render::Raster, ViewImage))> =
        stablescore_pipeline::render_views(&src.v, &src.f, &rig.cameras)
            .into_iter()
            .zip(stablescore_pipeline::render_views(
                &tgt.v,
                &tgt.f,
                &rig.cameras,
            ))
            .collect();
    // A model trained on colour renders gets colour renders (texture or vertex colours).
    let rendered = if model.config.image_kind == stablescore_infer::ImageKind::Rgb {
        for (m, path) in [(&src, &args.source), (&tgt, &args.target)] {
            anyhow::ensure!(
                stablescore_pipeline::has_appearance(m),
                "{}: the 2D model takes RGB renders, but this mesh has neither a UV texture \
                 nor vertex colours",
                path.display()
            );
        }
        let si = stablescore_pipeline::render_rgb_views(&src, &rig.cameras);
        let ti = stablescore_pipeline::render_rgb_views(&tgt, &rig.cameras);
        rendered
            .into_iter()
            .zip(si.into_iter().zip(ti))
            .map(|(((sr, _), (tr, _)), (a, b))| ((sr, a), (tr, b)))
            .collect()
    } else {
        rendered
    };
    let render_s = t_render.elapsed().as_secs_f64();

    let cfg = FlowConfig {
        match_size: args.match_size,
        filter: MatchFilter {
            cycle_tolerance: args.cycle_tolerance,
            min_similarity: args.min_similarity,
        },
        batch: 8,
    };
    let pairs: Vec<(&ViewImage, &ViewImage)> = rendered.iter().map(|(s, t)| (&s.1, &t.1)).collect();
    let t_flow = Instant::now();
    let flows = semantic_flows(&model, &pairs, &cfg, &device)?;
    let flow_s = t_flow.elapsed().as_secs_f64();

    let t_write = Instant::now();
    let mut per_view = Vec::new();
    for (i, (((rs, vs), (rt, vt)), f)) in rendered.iter().zip(&flows).enumerate() {
        let bg = render::Background::White;
        let si = render::normal_image(rs, &vs.pixels, bg)?;
        let ti = render::normal_image(rt, &vt.pixels, bg)?;
        let name = |s: &str| args.out.join(format!("view_{i:02}_{s}"));
        let save = |img: &image::RgbImage, s: &str| -> anyhow::Result<()> {
            render::write_png_atomic(
                &name(s),
                img.as_raw(),
                img.width(),
                img.height(),
                image::ExtendedColorType::Rgb8,
            )?;
            Ok(())
        };
        save(&si, "src.png")?;
        save(&ti, "tgt.png")?;
        save(&flow_color_image(f, None), "flow.png")?;
        save(&matches_image(&si, &ti, f, args.lines), "matches.png")?;
        write_flow_npy(&name("flow.npy"), f)?;
        let fg = vs.foreground();
        per_view.push(serde_json::json!({
            "view": i,
            "azimuth": rig.views[i].0,
            "elevation": rig.views[i].1,
            "source_foreground_px": fg,
            "valid_px": f.n_valid(),
            "valid_fraction": f.n_valid() as f64 / fg.max(1) as f64,
        }));
        println!(
            "view {i:02} (az {:>5.1}, el {:>5.1}): {} of {} source pixels matched",
            rig.views[i].0,
            rig.views[i].1,
            f.n_valid(),
            fg
        );
    }
    let write_s = t_write.elapsed().as_secs_f64();
    let summary = serde_json::json!({
        "source": args.source.display().to_string(),
        "target": args.target.display().to_string(),
        "model": args.model.model.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "embedded default".into()),
        "size": args.size,
        "match_size": args.match_size,
        "cycle_tolerance": args.cycle_tolerance,
        "views": per_view,
        "seconds": {"load": load_s, "render": render_s, "flow": flow_s, "write": write_s},
    });
    stablescore_mesh::io::atomic_write_creating_dir(
        &args.out.join("flow.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    println!(
        "{} views at {}x{}: render {:.2} s, embeddings + matching {:.2} s, writing {:.2} s",
        flows.len(),
        args.size,
        args.size,
        render_s,
        flow_s,
        write_s
    );
    Ok(())
}
