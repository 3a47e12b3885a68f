//! `stablescore render MESH --out DIR`: multi-view renders to PNG.

use std::path::PathBuf;

use super::common::InputArgs;
use stablescore_render as render;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    Normal,
    Rgb,
    Mask,
    Depth,
}

#[derive(clap::Args)]
pub struct Args {
    /// Mesh file (obj, off, ply, gltf, glb).
    pub mesh: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Image size in pixels (square).
    #[arg(long, default_value_t = 512)]
    pub size: u32,
    /// Views as "azimuth:elevation" in degrees, comma separated (default: the registration rig).
    #[arg(long)]
    pub views: Option<String>,
    /// What to write per view.
    #[arg(long, value_enum, default_value_t = Mode::Normal)]
    pub mode: Mode,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mesh = args.inputs.load_or_say(&args.mesh)?;
    anyhow::ensure!(
        args.size >= 8 && args.size <= 8192,
        "--size must be between 8 and 8192"
    );
    let views = super::common::views_or_default(args.views.as_deref())?;
    super::common::create_out_dir(&args.out)?;
    let config = render::RigConfig {
        width: args.size,
        height: args.size,
        ..Default::default()
    };
    let rig = render::ViewRig::for_meshes(&[&mesh], &views, &config)?;
    let mode = match args.mode {
        Mode::Normal => "normal",
        Mode::Rgb => "rgb",
        Mode::Mask => "mask",
        Mode::Depth => "depth",
    };
    for (i, cam) in rig.cameras.iter().enumerate() {
        let raster = render::rasterize(&mesh.v, &mesh.f, cam);
        let path = args.out.join(format!("view_{i:02}_{mode}.png"));
        let bg = render::Background::Black;
        match args.mode {
            Mode::Normal => {
                let mut n = render::normal_map(&raster, &mesh.v, &mesh.f, cam, true);
                render::face_camera(&mut n, &raster);
                render::save_normal_png(&path, &raster, &n, bg)?
            }
            Mode::Rgb => {
                let rgb = render::rgb(&raster, &mesh, cam, &render::Light::default());
                render::save_rgb_png(&path, &raster, &rgb, bg)?
            }
            Mode::Mask => render::save_mask_png(&path, &raster)?,
            Mode::Depth => render::save_depth_png(&path, &raster)?,
        }
        println!("{}", path.display());
    }
    Ok(())
}
