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
    /// burn-ndarray (CPU).
    Ndarray,
    /// burn-wgpu (GPU; needs the `wgpu` build feature).
    Wgpu,
}

/// The plain (inference) device of a backend.
#[allow(deprecated)] // Device::ndarray(): burn-ndarray is deprecated upstream, still supported.
pub fn device(b: Backend) -> anyhow::Result<Device> {
    match b {
        Backend::Flex => Ok(Device::flex()),
        Backend::Ndarray => Ok(Device::ndarray()),
        #[cfg(feature = "wgpu")]
        Backend::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        #[cfg(not(feature = "wgpu"))]
        Backend::Wgpu => anyhow::bail!(
            "this binary was built without the wgpu backend: rebuild with `cargo build --release --features wgpu`"
        ),
    }
}

/// The 2D model as `--model PATH [--backbone-weights DIR]` name it: with `backbone` set,
/// `path` is an adapter trained on the frozen DINOv2 checkpoint in that directory (see
/// docs/dinov2.md); otherwise the U-Net model at `path`, or the weights embedded in the
/// binary.
pub fn model_with_backbone(
    path: Option<&std::path::Path>,
    backbone: Option<&std::path::Path>,
    device: &Device,
) -> anyhow::Result<LoadedModel> {
    match (path, backbone) {
        (Some(p), b) => stablescore_infer::load_any(p, b, device),
        (None, Some(_)) => anyhow::bail!(
            "--backbone-weights needs --model ADAPTER (an adapter trained on those weights)"
        ),
        (None, None) => load_default_model(device),
    }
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
}

/// The 2D model and the backend, as `register`, `batch`, `demo` and `bench-accuracy` take
/// them.
#[derive(clap::Args, Clone, Debug)]
pub struct ModelArgs {
    /// 2D correspondence model (default: the weights embedded in the binary).
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// DINOv2 checkpoint directory (config.json + model.safetensors) that the `--model`
    /// adapter was trained on (docs/dinov2.md).
    #[arg(long)]
    pub backbone_weights: Option<std::path::PathBuf>,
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
        model_with_backbone(
            self.model.as_deref(),
            self.backbone_weights.as_deref(),
            device,
        )
    }

    /// The model and backend as `report.json` records them.
    pub fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "backend": format!("{:?}", self.backend).to_lowercase(),
            "model": self.model.as_ref().map(|m| m.display().to_string()),
            "backbone_weights": self.backbone_weights.as_ref().map(|m| m.display().to_string()),
        })
    }
}
