//! `stablescore transfer retopo|texture|rig`: the downstream applications of a
//! registration (paper Sec. 4.4, Fig. 6). Inputs are what `stablescore register`
//! writes: `registered.obj`, `correspondence.txt`, `target_to_source.txt`.

use std::path::PathBuf;

use super::common::InputArgs;
use stablescore_apply::jobs::{Direction, RetopoJob, RigJob, TextureJob};
use stablescore_apply::preview::{PreviewConfig, Shading};
use stablescore_apply::retopo::RetopoConfig;
use stablescore_apply::rig::RigTransferConfig;
use stablescore_apply::texture::BakeConfig;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(clap::Subcommand)]
pub enum Command {
    /// Re-topology: report how well the registered mesh (source topology) covers the
    /// target and how much its triangles distort; re-export it as GLB (with the
    /// source's UVs and texture).
    ///
    /// Writes OUT/registered.glb, OUT/registered_textured.obj (+ .mtl + PNG) when the
    /// source is textured, and OUT/retopo_report.json; prints the report.
    Retopo(RetopoArgs),
    /// Texture transfer: bake one mesh's appearance into the other's UV layout.
    ///
    /// to-source: the target's texture (or vertex colours) into the source's UVs, with
    /// --corr DIR/correspondence.txt. to-target: the source's into the target's UVs,
    /// with --corr DIR/target_to_source.txt. Writes OUT/<receiver>_textured.obj
    /// (+ .mtl + <receiver>_textured_texture.png, the baked texture),
    /// OUT/<receiver>_textured.glb and OUT/texture_preview.png (donor | result).
    Texture(TextureArgs),
    /// Rig transfer: carry a glTF skin from a rigged source onto the registered mesh
    /// (same weights, skeleton refitted inside the deformed body) and, with --target
    /// and --corr-back, onto the target's own topology.
    ///
    /// Writes OUT/registered_rigged.glb, OUT/target_rigged.glb, OUT/rig_report.json
    /// (joint moves) and OUT/rig_preview.png (coloured by dominant joint).
    Rig(RigArgs),
}

/// Preview image options shared by the subcommands.
#[derive(clap::Args, Clone)]
pub struct PreviewArgs {
    /// Do not render a preview PNG.
    #[arg(long)]
    pub no_preview: bool,
    /// Preview tile size in pixels (one tile per mesh and view).
    #[arg(long, default_value_t = 384)]
    pub preview_size: u32,
    /// Preview views as "azimuth:elevation" in degrees, comma separated (rows).
    #[arg(long, default_value = "0:10,180:10")]
    pub preview_views: String,
}

impl PreviewArgs {
    pub fn config(&self, shading: Shading) -> anyhow::Result<Option<PreviewConfig>> {
        if self.no_preview {
            return Ok(None);
        }
        anyhow::ensure!(
            (16..=4096).contains(&self.preview_size),
            "--preview-size must be between 16 and 4096, got {}",
            self.preview_size
        );
        let views = stablescore_render::parse_views(&self.preview_views)
            .map_err(|e| anyhow::anyhow!("bad --preview-views: {e}"))?;
        Ok(Some(PreviewConfig {
            tile: self.preview_size,
            views,
            shading,
            ..PreviewConfig::default()
        }))
    }
}

#[derive(clap::Args)]
pub struct RetopoArgs {
    /// The registered mesh (DIR/registered.obj from `stablescore register`).
    #[arg(long)]
    pub registered: PathBuf,
    /// The source mesh that was registered (for UVs, texture and triangle quality).
    #[arg(long)]
    pub source: PathBuf,
    /// The target mesh it was registered onto.
    #[arg(long)]
    pub target: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Surface samples per mesh for the Chamfer distance.
    #[arg(long, default_value_t = 20_000)]
    pub samples: usize,
    #[command(flatten)]
    pub inputs: InputArgs,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DirectionArg {
    /// The target's appearance into the source's UV layout (--corr correspondence.txt).
    ToSource,
    /// The source's appearance into the target's UV layout (--corr target_to_source.txt).
    ToTarget,
}

#[derive(clap::Args)]
pub struct TextureArgs {
    /// The source mesh (obj, ply, gltf, glb).
    #[arg(long)]
    pub source: PathBuf,
    /// The target mesh.
    #[arg(long)]
    pub target: PathBuf,
    /// Correspondence with one line per receiving vertex: DIR/correspondence.txt for
    /// to-source, DIR/target_to_source.txt for to-target.
    #[arg(long)]
    pub corr: PathBuf,
    /// Which mesh receives the texture.
    #[arg(long, value_enum, default_value_t = DirectionArg::ToSource)]
    pub direction: DirectionArg,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Baked texture size in texels (square).
    #[arg(long, default_value_t = 1024)]
    pub size: u32,
    /// Texels of padding grown around each UV island (hides seams).
    #[arg(long, default_value_t = 4)]
    pub dilate: u32,
    /// When the receiving mesh has no UVs, write per-vertex colours (PLY + OBJ)
    /// instead of failing.
    #[arg(long)]
    pub vertex_colors: bool,
    #[command(flatten)]
    pub preview: PreviewArgs,
    #[command(flatten)]
    pub inputs: InputArgs,
}

#[derive(clap::Args)]
pub struct RigArgs {
    /// The rigged source: a glTF / GLB file with a skin (JOINTS_0 / WEIGHTS_0).
    #[arg(long)]
    pub source: PathBuf,
    /// The registered mesh (DIR/registered.obj) of this source.
    #[arg(long)]
    pub registered: PathBuf,
    /// The target mesh, to rig its own topology as well (needs --corr-back).
    #[arg(long)]
    pub target: Option<PathBuf>,
    /// DIR/target_to_source.txt: per target vertex a point on a source face.
    #[arg(long)]
    pub corr_back: Option<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Nearest source vertices each joint is re-expressed from.
    #[arg(long, default_value_t = 24)]
    pub anchors: usize,
    /// Keep joint orientations instead of rotating them with the local deformation.
    #[arg(long)]
    pub keep_orientations: bool,
    #[command(flatten)]
    pub preview: PreviewArgs,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Command::Retopo(a) => retopo(a),
        Command::Texture(a) => texture(a),
        Command::Rig(a) => rig(a),
    }
}

/// One "wrote FILE" line per file a job wrote.
pub fn print_files(files: &[PathBuf]) {
    for f in files {
        println!("wrote {}", f.display());
    }
}

fn retopo(a: RetopoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.samples > 0, "--samples must be positive");
    let out = RetopoJob {
        inputs: a.inputs.options(),
        registered: a.registered,
        source: a.source,
        target: a.target,
        out: a.out,
        config: RetopoConfig {
            samples: a.samples,
            ..RetopoConfig::default()
        },
    }
    .run()?;
    print!("{}", out.report.to_table());
    if let Some(note) = &out.note {
        eprintln!("note: {note}");
    }
    print_files(&out.files);
    Ok(())
}

fn texture(a: TextureArgs) -> anyhow::Result<()> {
    let out = TextureJob {
        inputs: a.inputs.options(),
        source: a.source,
        target: a.target,
        corr: a.corr,
        direction: match a.direction {
            DirectionArg::ToSource => Direction::ToSource,
            DirectionArg::ToTarget => Direction::ToTarget,
        },
        out: a.out,
        bake: BakeConfig {
            size: a.size,
            dilate: a.dilate,
        },
        vertex_colors: a.vertex_colors,
        preview: a.preview.config(Shading::Rgb)?,
    }
    .run()?;
    if out.vertex_colors {
        println!("receiving mesh has no UVs: transferred per-vertex colours");
    } else {
        println!(
            "baked {} texels ({} from one donor face, {} projected)",
            out.texels_covered, out.texels_same_face, out.texels_projected
        );
    }
    print_files(&out.files);
    Ok(())
}

fn rig(a: RigArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.anchors >= 4,
        "--anchors must be at least 4 (an affine fit needs 4 points)"
    );
    let out = RigJob {
        inputs: a.inputs.options(),
        source: a.source,
        registered: a.registered,
        target: a.target,
        corr_back: a.corr_back,
        out: a.out,
        config: RigTransferConfig {
            k_anchors: a.anchors,
            rotate_frames: !a.keep_orientations,
            ..RigTransferConfig::default()
        },
        preview: a.preview.config(Shading::Rgb)?,
    }
    .run()?;
    println!("| joint | rest | refit | moved by |");
    println!("|---|---|---|---|");
    for j in &out.joints {
        let d = glam::DVec3::from(j.refit) - glam::DVec3::from(j.rest);
        println!(
            "| {} | ({:.4}, {:.4}, {:.4}) | ({:.4}, {:.4}, {:.4}) | {:.4} |",
            j.name,
            j.rest[0],
            j.rest[1],
            j.rest[2],
            j.refit[0],
            j.refit[1],
            j.refit[2],
            d.length()
        );
    }
    print_files(&out.files);
    Ok(())
}
