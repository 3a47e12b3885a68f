//! Pieces shared by the commands: backend, model, stop flag, input rules.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use burn::tensor::Device;
use stablescore_infer::model::{LoadedModel, load_default_model};

/// Burn backend of the registration and the 2D model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// burn-flex: Burn's pure-Rust CPU backend (the default, fastest on CPU).
    Flex,
    /// burn-ndarray (CPU; needs the `ndarray` build feature).
    Ndarray,
    /// burn-wgpu (GPU; needs the `wgpu` build feature).
    Wgpu,
}

/// The plain (inference) device of a backend.
#[allow(deprecated)] // Device::ndarray(): burn-ndarray is deprecated upstream, still supported.
pub fn device(b: Backend) -> anyhow::Result<Device> {
    match b {
        Backend::Flex => Ok(Device::flex()),
        #[cfg(feature = "ndarray")]
        Backend::Ndarray => Ok(Device::ndarray()),
        #[cfg(not(feature = "ndarray"))]
        Backend::Ndarray => anyhow::bail!(
            "this binary was built without the ndarray backend: rebuild with `cargo build --release --features ndarray`"
        ),
        #[cfg(feature = "wgpu")]
        Backend::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        #[cfg(not(feature = "wgpu"))]
        Backend::Wgpu => anyhow::bail!(
            "this binary was built without the wgpu backend: rebuild with `cargo build --release --features wgpu`"
        ),
    }
}

/// `--views` ("azimuth:elevation,..." in degrees, or "default" / "paper"), or the
/// registration rig's default views when it is not given.
pub fn views_or_default(views: Option<&str>) -> anyhow::Result<Vec<(f64, f64)>> {
    use anyhow::Context;
    match views {
        Some(s) => stablescore_render::parse_views(s).with_context(|| format!("bad --views '{s}'")),
        None => Ok(stablescore_render::default_views()),
    }
}

/// Create the output directory `dir` (and its parents); the error names it.
pub fn create_out_dir(dir: &std::path::Path) -> anyhow::Result<()> {
    use anyhow::Context;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))
}

/// A stop flag set by Ctrl-C (a second Ctrl-C exits at once).
pub fn stop_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let _ = ctrlc::set_handler(move || {
        if s.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\ninterrupted: stopping after this iteration and writing the result");
    });
    stop
}

/// How the files that a mesh names (textures, material libraries, glTF buffers) are read.
#[derive(clap::Args, Clone, Copy, Debug, Default)]
pub struct InputArgs {
    /// Let meshes read the files they name (glTF buffers and images, OBJ mtllib and
    /// map_Kd) from outside their own folder: absolute paths, `..` above it, symlinks that
    /// leave it. RISK: a mesh from elsewhere can then make this run read any file you can
    /// read, and a texture read that way is embedded in the files `transfer` and `retopo`
    /// write. Off by default (such references are refused with a warning). Devices, FIFOs
    /// and files over the size caps are refused either way.
    #[arg(long)]
    pub allow_external_refs: bool,
}

impl InputArgs {
    /// The loader's options.
    pub fn options(&self) -> stablescore_mesh::io::LoadOptions {
        stablescore_mesh::io::LoadOptions {
            allow_external_refs: self.allow_external_refs,
        }
    }

    /// Load a mesh under these rules (warnings printed); errors name the file.
    pub fn load(&self, path: &std::path::Path) -> anyhow::Result<stablescore_mesh::Mesh> {
        Ok(stablescore_mesh::io::load_with(path, &self.options())?)
    }

    /// [`InputArgs::load`], its error headed "cannot load PATH".
    pub fn load_or_say(&self, path: &std::path::Path) -> anyhow::Result<stablescore_mesh::Mesh> {
        use anyhow::Context;
        self.load(path)
            .with_context(|| format!("cannot load {}", path.display()))
    }
}

/// The 2D model file, as `register`, `batch`, `demo`, `bench-accuracy` and `flow` take it.
#[derive(clap::Args, Clone, Debug)]
pub struct ModelFileArgs {
    /// 2D correspondence model (default: the weights embedded in the binary).
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// DINOv2 checkpoint directory (config.json + model.safetensors) that the `--model`
    /// adapter was trained on (docs/dinov2.md).
    #[arg(long)]
    pub backbone_weights: Option<std::path::PathBuf>,
}

impl ModelFileArgs {
    /// The 2D model these flags name: with `--backbone-weights`, `--model` is an adapter
    /// trained on the frozen DINOv2 checkpoint in that directory (see docs/dinov2.md);
    /// otherwise the U-Net model at `--model`, or the weights embedded in the binary.
    pub fn load(&self, device: &Device) -> anyhow::Result<LoadedModel> {
        match (self.model.as_deref(), self.backbone_weights.as_deref()) {
            (Some(p), b) => stablescore_infer::load_any(p, b, device),
            (None, Some(_)) => anyhow::bail!(
                "--backbone-weights needs --model ADAPTER (an adapter trained on those weights)"
            ),
            (None, None) => load_default_model(device),
        }
    }
}

/// The 2D model and the backend, as `register`, `batch`, `demo` and `bench-accuracy` take
/// them.
#[derive(clap::Args, Clone, Debug)]
pub struct ModelArgs {
    #[command(flatten)]
    pub file: ModelFileArgs,
    /// Burn backend.
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: Backend,
}

impl ModelArgs {
    /// The plain device of the backend.
    pub fn device(&self) -> anyhow::Result<Device> {
        device(self.backend)
    }

    /// The 2D model when `plan` needs one.
    pub fn load_for(
        &self,
        plan: &stablescore_pipeline::Plan,
        device: &Device,
    ) -> anyhow::Result<Option<LoadedModel>> {
        if !plan.needs_model() {
            return Ok(None);
        }
        self.load(device).map(Some)
    }

    /// The 2D model.
    pub fn load(&self, device: &Device) -> anyhow::Result<LoadedModel> {
        self.file.load(device)
    }

    /// The model and backend as `report.json` records them.
    pub fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "backend": format!("{:?}", self.backend).to_lowercase(),
            "model": self.file.model.as_ref().map(|m| m.display().to_string()),
            "backbone_weights": self.file.backbone_weights.as_ref().map(|m| m.display().to_string()),
        })
    }

    /// [`ModelArgs::describe`] with one more entry `key: value` (what the command adds).
    pub fn describe_with(&self, key: &str, value: serde_json::Value) -> serde_json::Value {
        let mut d = self.describe();
        if let Some(o) = d.as_object_mut() {
            o.insert(key.into(), value);
        }
        d
    }
}
