//! `stablescore`: dense 3D character correspondence (Stable-SCore, CVPR 2025) in pure Rust.
//!
//! Pipeline: mesh -> multi-view render -> 2D correspondence -> NJF registration -> outputs.

use clap::{Parser, Subcommand};

mod cmd;

#[derive(Parser)]
#[command(
    name = "stablescore",
    version,
    about = "Dense 3D character correspondence (Stable-SCore) in pure Rust"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job: register a demo pair made from the template and score it.
    Demo(cmd::demo::Args),
    /// Accuracy benchmark of the pipeline and its ablations on gen-pairs folders.
    BenchAccuracy(cmd::bench_accuracy::Args),
    /// Register many pairs (manifest, or one source onto a folder): resumable, shardable.
    Batch(cmd::batch::Args),
    /// Print counts, area, bounding box and topology diagnostics of a mesh.
    Info(cmd::info::Args),
    /// Render a mesh from a ring of views to PNG files.
    Render(cmd::render::Args),
    /// Register SOURCE onto TARGET and write the dense correspondence.
    Register(cmd::register::Args),
    /// Score a predicted correspondence against ground truth (geodesic error).
    Eval(cmd::eval::Args),
    /// Generate source/target pairs with ground truth from the parametric template.
    GenPairs(cmd::gen_pairs::Args),
    /// Train the 2D correspondence adapter on pairs rendered from the template.
    Train(cmd::train::Args),
    /// Compute multi-view semantic flow between two meshes with the 2D model.
    Flow(cmd::flow::Args),
    /// Transfer a texture or a rig through a registration.
    Transfer(cmd::transfer::Args),
    /// Blend two registrations of one source (shape interpolation).
    Interpolate(cmd::interpolate::Args),
    /// Landmarks: `suggest` writes a starter set for a human mesh.
    Landmarks(cmd::landmarks::Args),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => cmd::demo::run(a),
        Command::BenchAccuracy(a) => cmd::bench_accuracy::run(a),
        Command::Batch(a) => cmd::batch::run(a),
        Command::Info(a) => cmd::info::run(a),
        Command::Render(a) => cmd::render::run(a),
        Command::Register(a) => cmd::register::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::GenPairs(a) => cmd::gen_pairs::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Flow(a) => cmd::flow::run(a),
        Command::Transfer(a) => cmd::transfer::run(a),
        Command::Interpolate(a) => cmd::interpolate::run(a),
        Command::Landmarks(a) => cmd::landmarks::run(a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
