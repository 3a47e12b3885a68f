//! `stablescore landmarks suggest MESH --out FILE`: a starter set of named landmarks on a
//! human mesh, for the user to check and correct in Wrap or MeshLab, then to pass to
//! `register --source-landmarks/--target-landmarks` (paired by name).
//!
//! The template (the MakeHuman body in its rest pose) carries named landmarks: the tips of
//! the head, the hands and the feet, then geodesic farthest points from them. It is
//! registered onto MESH with the plan (2D model and geometry), and each landmark is
//! carried over by the registration's map. Its reliability is the registration's: see
//! docs/inputs.md#suggested-landmarks.

use std::path::PathBuf;

use anyhow::Context;
use stablescore_data_gen::landmarks::template_landmarks;
use stablescore_data_gen::{Pose, ShapeParams, TemplateModel, ensure_assets};
use stablescore_pipeline::PairInput;
use stablescore_pipeline::landmarks::{eval, meshlab_pp, wrap_json};
use stablescore_register::preview::{Mark, preview_marked, save_png};

use super::common::InputArgs;
use super::plan_args::RunArgs;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(clap::Subcommand)]
pub enum Command {
    /// Write a starter set of named landmarks for a human MESH (the template registered onto
    /// it, its tips of the head, hands and feet carried over); check them before use.
    Suggest(SuggestArgs),
}

#[derive(clap::Args)]
pub struct SuggestArgs {
    /// A human body mesh (any topology; the 2D model reads bodies).
    pub mesh: PathBuf,
    /// The landmark file: Wrap's named points on triangles (`.json`) or MeshLab's picked
    /// points (`.pp`), by the ending; the other format and a preview (`FILE.png`: the
    /// template above, the mesh coloured through the map below, the landmarks numbered)
    /// are written beside it.
    #[arg(long)]
    pub out: PathBuf,
    /// Geodesic farthest points added after the five tips (head, hands, feet).
    #[arg(long, default_value_t = 5)]
    pub extra: usize,
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Command::Suggest(a) => suggest(a),
    }
}

fn suggest(args: SuggestArgs) -> anyhow::Result<()> {
    let Some(plan) = args.run.plan_to_run()? else {
        return Ok(());
    };
    let ext = args
        .out
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    let (json_path, pp_path) = match ext.as_deref() {
        Some("json") => (args.out.clone(), args.out.with_extension("pp")),
        Some("pp") => (args.out.with_extension("json"), args.out.clone()),
        _ => anyhow::bail!(
            "--out {}: name a .json (Wrap points) or .pp (MeshLab points) file",
            args.out.display()
        ),
    };
    let mesh = args.inputs.load_or_say(&args.mesh)?;
    let paths = ensure_assets().context("landmarks suggest needs the MakeHuman template assets")?;
    let template = TemplateModel::load_from(&paths).context("cannot load the template")?;
    let rest = template.mesh(&ShapeParams::default(), &Pose::rest());
    let named = template_landmarks(&rest, &template.body_parts(), args.extra)?;
    let mesh_name = args.mesh.display().to_string();
    let done = args.run.run_pair(
        &plan,
        PairInput {
            source: &rest,
            target: &mesh,
            names: ("template", &mesh_name),
            out: None,
            gt: None,
            extra: serde_json::json!({}),
        },
        None,
    )?;
    let points: Vec<(&str, _)> = named
        .iter()
        .map(|(n, i)| (n.as_str(), done.maps.forward[*i as usize]))
        .collect();
    let positions: Vec<(&str, [f64; 3])> = points
        .iter()
        .map(|(n, p)| (*n, eval(&mesh, *p).to_array()))
        .collect();
    stablescore_mesh::io::atomic_write_creating_dir(
        &json_path,
        wrap_json(points.iter().copied()).as_bytes(),
    )?;
    stablescore_mesh::io::atomic_write(&pp_path, meshlab_pp(positions.iter().copied()).as_bytes())?;
    let marks = |on_mesh: bool| -> Vec<Mark> {
        named
            .iter()
            .zip(&positions)
            .enumerate()
            .map(|(k, ((_, i), (_, p)))| Mark {
                point: if on_mesh {
                    glam::DVec3::from_array(*p)
                } else {
                    rest.v[*i as usize]
                },
                label: (k + 1).to_string(),
                highlight: false,
            })
            .collect()
    };
    let views = [(0.0, 10.0), (90.0, 10.0), (180.0, 10.0), (270.0, 10.0)];
    let img = preview_marked(
        &rest,
        &mesh,
        &done.maps.backward,
        &views,
        256,
        (&marks(false), &marks(true)),
    )?;
    let png = PathBuf::from(format!("{}.png", args.out.display()));
    save_png(&png, &img)?;
    // A mesh with the template's topology (a `gen-pairs` body) knows where each landmark
    // truly is, its own copy of the template vertex: the miss is printed (the figure of
    // docs/inputs.md#suggested-landmarks).
    let same_topology = mesh.f == rest.f && mesh.v.len() == rest.v.len();
    let scale = mesh.area().sqrt().max(1e-300);
    let miss = |i: u32, p: &[f64; 3]| {
        100.0 * mesh.v[i as usize].distance(glam::DVec3::from_array(*p)) / scale
    };
    print!(
        "{:>3}  {:<12} {:>10} {:>10} {:>10}",
        "#", "name", "x", "y", "z"
    );
    println!("{}", if same_topology { "   miss x100" } else { "" });
    for (k, ((_, i), (n, p))) in named.iter().zip(&positions).enumerate() {
        print!(
            "{:>3}  {n:<12} {:>10.4} {:>10.4} {:>10.4}",
            k + 1,
            p[0],
            p[1],
            p[2]
        );
        if same_topology {
            print!(" {:>12.2}", miss(*i, p));
        }
        println!();
    }
    if same_topology {
        let misses: Vec<f64> = named
            .iter()
            .zip(&positions)
            .map(|((_, i), (_, p))| miss(*i, p))
            .collect();
        let mean = misses.iter().sum::<f64>() / misses.len().max(1) as f64;
        let worst = misses.iter().copied().fold(0.0, f64::max);
        println!(
            "the mesh has the template's topology: miss from the true vertex (x100 of sqrt(area)) mean {mean:.2}, largest {worst:.2}"
        );
    }
    eprintln!(
        "wrote {} and {} ({} landmarks) and the preview {}; they are where the template's \
         registration put them: check each one (a limb the registration placed wrong takes its \
         tip along) before registering with them",
        json_path.display(),
        pp_path.display(),
        named.len(),
        png.display()
    );
    Ok(())
}
