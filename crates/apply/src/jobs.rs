//! File-level pipelines behind the `stablescore transfer ...` and
//! `stablescore interpolate` commands: load the inputs, run the application, write
//! the outputs (atomically) and say what was written. Errors name the file.

use std::path::{Path, PathBuf};

use serde::Serialize;
use stablescore_mesh::Mesh;
use stablescore_mesh::io::LoadOptions;

use crate::correspondence::load_correspondence;
use crate::error::{ApplyError, Result, Role};
use crate::interpolate::{blend, frame_times};
use crate::preview::{PreviewConfig, preview_strip_labelled, save_png};
use crate::retopo::{RetopoConfig, RetopoReport, retopo_report};
use crate::rig::{JointMove, RigTransferConfig, color_by_joint, rig_registered, rig_target};
use crate::texture::{
    BakeConfig, bake_texture, transfer_vertex_colors, with_source_appearance, with_texture,
};
use crate::topology::{conform_to_count, conform_to_topology};

/// Load a mesh (any format the mesh crate reads; the files it names follow `inputs`);
/// errors name the file.
pub fn load_mesh(path: &Path, inputs: &LoadOptions) -> Result<Mesh> {
    Ok(stablescore_mesh::io::load_with(path, inputs)?)
}

/// Save a mesh by extension (obj: with MTL + PNG when textured; ply; glb).
pub fn save_mesh(path: &Path, mesh: &Mesh) -> Result<()> {
    Ok(stablescore_mesh::io::save(path, mesh)?)
}

/// `dir/name`, checked by the one output-path check (plain relative, no symlink out).
fn out_file(dir: &Path, name: impl AsRef<Path>) -> Result<PathBuf> {
    stablescore_mesh::io::output_path(dir, name.as_ref()).map_err(|message| ApplyError::Io {
        path: dir.to_path_buf(),
        message,
    })
}

/// Create the output directory (and parents).
pub fn ensure_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| ApplyError::Io {
        path: dir.to_path_buf(),
        message: format!("cannot create output directory: {e}"),
    })
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| ApplyError::Invalid(format!("cannot serialize {}: {e}", path.display())))?;
    crate::error::write_atomic(path, text.as_bytes())
}

/// The files a job wrote (plus the companions the OBJ writer adds).
fn obj_companions(obj: &Path, mesh: &Mesh) -> Vec<PathBuf> {
    let mut out = vec![obj.to_path_buf()];
    if mesh.texture.is_some() && mesh.uv.is_some() {
        let stem = obj
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let dir = obj.parent().unwrap_or(Path::new(""));
        out.push(dir.join(format!("{stem}.mtl")));
        out.push(dir.join(format!("{stem}_texture.png")));
    }
    out
}

// ---------------------------------------------------------------------------------
// Re-topology

/// `transfer retopo`: report on a registration and re-export it.
#[derive(Clone, Debug)]
pub struct RetopoJob {
    /// How the files the meshes name are read (textures: in their own folder by default).
    pub inputs: LoadOptions,
    pub registered: PathBuf,
    pub source: PathBuf,
    pub target: PathBuf,
    pub out: PathBuf,
    pub config: RetopoConfig,
}

/// What [`RetopoJob::run`] produced.
#[derive(Clone, Debug)]
pub struct RetopoOutput {
    pub report: RetopoReport,
    pub files: Vec<PathBuf>,
    /// Why the re-export has no texture, when it has none.
    pub note: Option<String>,
}

impl RetopoJob {
    /// Writes `registered.glb` (the registered mesh with the source's UVs and texture
    /// or colours when it has them), `registered_textured.obj` (+ MTL + PNG) when the
    /// source is textured, and `retopo_report.json`.
    pub fn run(&self) -> Result<RetopoOutput> {
        let registered = load_mesh(&self.registered, &self.inputs)?;
        let source = load_mesh(&self.source, &self.inputs)?;
        let target = load_mesh(&self.target, &self.inputs)?;
        let source = conform_to_topology(&source, &registered, Role::Registered).map_err(|e| {
            with_files(
                e,
                &[("source", &self.source), ("registered", &self.registered)],
            )
        })?;
        let report = retopo_report(&registered, &source, &target, &self.config)?;
        ensure_dir(&self.out)?;
        let mut files = Vec::new();
        let (export, note) = match with_source_appearance(&registered, &source) {
            Ok(m) => (m, None),
            Err(ApplyError::Missing { .. }) => (
                Mesh {
                    uv: source.uv.clone(),
                    f_uv: source.f_uv.clone(),
                    ..Mesh::new(registered.v.clone(), registered.f.clone())
                },
                Some(format!(
                    "{} has no texture or vertex colours: registered.glb carries geometry (and UVs) only",
                    self.source.display()
                )),
            ),
            Err(e) => return Err(e),
        };
        let glb = out_file(&self.out, "registered.glb")?;
        save_mesh(&glb, &export)?;
        files.push(glb);
        if export.texture.is_some() {
            let obj = out_file(&self.out, "registered_textured.obj")?;
            save_mesh(&obj, &export)?;
            files.extend(obj_companions(&obj, &export));
        }
        let json = out_file(&self.out, "retopo_report.json")?;
        write_json(&json, &report)?;
        files.push(json);
        Ok(RetopoOutput {
            report,
            files,
            note,
        })
    }
}

/// Prefix a mismatch error with the files it concerns.
fn with_files(e: ApplyError, files: &[(&str, &Path)]) -> ApplyError {
    match e {
        ApplyError::Mismatch(m) => {
            let list: Vec<String> = files
                .iter()
                .map(|(what, p)| format!("{what} = {}", p.display()))
                .collect();
            ApplyError::Mismatch(format!("{} ({})", m, list.join(", ")))
        }
        other => other,
    }
}

// ---------------------------------------------------------------------------------
// Texture

/// Which way a texture goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// The target's appearance into the source's UV layout (`correspondence.txt`).
    ToSource,
    /// The source's appearance into the target's UV layout (`target_to_source.txt`).
    ToTarget,
}

/// `transfer texture`: bake one mesh's appearance into the other's UV layout.
#[derive(Clone, Debug)]
pub struct TextureJob {
    /// How the files the meshes name are read (textures: in their own folder by default).
    pub inputs: LoadOptions,
    pub source: PathBuf,
    pub target: PathBuf,
    /// Per receiving vertex a donor surface point.
    pub corr: PathBuf,
    pub direction: Direction,
    pub out: PathBuf,
    pub bake: BakeConfig,
    /// When the receiver has no UVs, write per-vertex colours instead of failing.
    pub vertex_colors: bool,
    pub preview: Option<PreviewConfig>,
}

/// What [`TextureJob::run`] produced.
#[derive(Clone, Debug, Serialize)]
pub struct TextureOutput {
    pub files: Vec<PathBuf>,
    pub texels_covered: usize,
    pub texels_same_face: usize,
    pub texels_projected: usize,
    pub vertex_colors: bool,
}

impl TextureJob {
    /// Writes `<receiver>_textured.obj` (+ MTL + `<...>_texture.png`, the baked
    /// texture) and `<receiver>_textured.glb`, or with `vertex_colors` and no UVs
    /// `<receiver>_colored.ply` / `.obj`; plus `texture_preview.png` (donor | result).
    pub fn run(&self) -> Result<TextureOutput> {
        let source = load_mesh(&self.source, &self.inputs)?;
        let target = load_mesh(&self.target, &self.inputs)?;
        let corr = load_correspondence(&self.corr, None)?;
        let (receiver, receiver_path, donor, donor_path, name) = match self.direction {
            Direction::ToSource => (source, &self.source, target, &self.target, "source"),
            Direction::ToTarget => (target, &self.target, source, &self.source, "target"),
        };
        let file_hint = match self.direction {
            Direction::ToSource => "correspondence.txt (one line per source vertex)",
            Direction::ToTarget => "target_to_source.txt (one line per target vertex)",
        };
        let (flag, receiver_name) = match self.direction {
            Direction::ToSource => ("to-source", "source"),
            Direction::ToTarget => ("to-target", "target"),
        };
        let receiver = conform_to_count(&receiver, Role::Receiver, corr.len(), "")
            .map_err(|_| {
                ApplyError::Mismatch(format!(
                    "{} has {} correspondence lines, but the {receiver_name} ({}) has {} vertices: --direction {flag} needs {file_hint}",
                    self.corr.display(),
                    corr.len(),
                    receiver_path.display(),
                    receiver.v.len()
                ))
            })?;
        let name_files = |e: ApplyError| {
            e.name_files(&[(Role::Receiver, receiver_path), (Role::Donor, donor_path)])
        };
        corr.check_faces(donor.f.len(), &self.corr.display().to_string())?;
        ensure_dir(&self.out)?;
        let mut files = Vec::new();
        let (result, out) = if receiver.uv.is_none() {
            if !self.vertex_colors {
                return Err(name_files(ApplyError::missing(
                    Role::Receiver,
                    "UV coordinates to bake a texture into",
                    "pass --vertex-colors to write per-vertex colours instead; for the source's texture on the target shape, `transfer retopo` re-exports registered.obj with the source's UVs",
                )));
            }
            let colors = transfer_vertex_colors(&receiver, &donor, &corr).map_err(name_files)?;
            let mesh = Mesh {
                color: Some(colors),
                texture: None,
                skin: None,
                ..receiver.clone()
            };
            for ext in ["ply", "obj"] {
                let p = out_file(&self.out, format!("{name}_colored.{ext}"))?;
                save_mesh(&p, &mesh)?;
                files.push(p);
            }
            (
                mesh,
                TextureOutput {
                    files: Vec::new(),
                    texels_covered: 0,
                    texels_same_face: 0,
                    texels_projected: 0,
                    vertex_colors: true,
                },
            )
        } else {
            let baked = bake_texture(&receiver, &donor, &corr, &self.bake).map_err(name_files)?;
            let stats = TextureOutput {
                files: Vec::new(),
                texels_covered: baked.n_covered(),
                texels_same_face: baked.n_same_face,
                texels_projected: baked.n_projected,
                vertex_colors: false,
            };
            let mesh = Mesh {
                color: None,
                skin: None,
                ..with_texture(&receiver, baked.image)
            };
            let obj = out_file(&self.out, format!("{name}_textured.obj"))?;
            save_mesh(&obj, &mesh)?;
            files.extend(obj_companions(&obj, &mesh));
            let glb = out_file(&self.out, format!("{name}_textured.glb"))?;
            save_mesh(&glb, &mesh)?;
            files.push(glb);
            (mesh, stats)
        };
        if let Some(cfg) = &self.preview {
            let donor_name = match self.direction {
                Direction::ToSource => "TARGET (DONOR)",
                Direction::ToTarget => "SOURCE (DONOR)",
            };
            let result_name = format!("{name} (BAKED)");
            let img = preview_strip_labelled(&[&donor, &result], &[donor_name, &result_name], cfg)?;
            let p = out_file(&self.out, "texture_preview.png")?;
            save_png(&p, &img)?;
            files.push(p);
        }
        Ok(TextureOutput { files, ..out })
    }
}

// ---------------------------------------------------------------------------------
// Rig

/// `transfer rig`: carry a skin onto the registered mesh and (optionally) the target.
#[derive(Clone, Debug)]
pub struct RigJob {
    /// How the files the meshes name are read (textures: in their own folder by default).
    pub inputs: LoadOptions,
    /// The rigged source (glTF / GLB with a skin).
    pub source: PathBuf,
    pub registered: PathBuf,
    /// The target and its `target_to_source.txt`, both or neither.
    pub target: Option<PathBuf>,
    pub corr_back: Option<PathBuf>,
    pub out: PathBuf,
    pub config: RigTransferConfig,
    pub preview: Option<PreviewConfig>,
}

/// Written to `rig_report.json`.
#[derive(Clone, Debug, Serialize)]
pub struct RigOutput {
    pub files: Vec<PathBuf>,
    pub joints: Vec<JointMove>,
    pub target_vertices: Option<usize>,
}

impl RigJob {
    /// Writes `registered_rigged.glb`, `target_rigged.glb` (with a target),
    /// `rig_report.json` and `rig_preview.png` (source | registered | target,
    /// coloured by dominant joint).
    pub fn run(&self) -> Result<RigOutput> {
        let target_pair = match (&self.target, &self.corr_back) {
            (Some(t), Some(c)) => Some((t, c)),
            (None, None) => None,
            (Some(_), None) => {
                return Err(ApplyError::Invalid(
                    "--target needs --corr-back (the target_to_source.txt written by register)"
                        .into(),
                ));
            }
            (None, Some(_)) => {
                return Err(ApplyError::Invalid(
                    "--corr-back needs --target (the mesh the file has one line per vertex of)"
                        .into(),
                ));
            }
        };
        let source = load_mesh(&self.source, &self.inputs)?;
        if source.skin.is_none() {
            return Err(ApplyError::missing(
                Role::Source,
                "skin (joints and weights)",
                "rig transfer needs a rigged glTF/GLB source with a skin, JOINTS_0 and WEIGHTS_0",
            )
            .name_file(Role::Source, &self.source));
        }
        let registered = load_mesh(&self.registered, &self.inputs)?;
        let source = conform_to_topology(&source, &registered, Role::Registered).map_err(|e| {
            with_files(
                e,
                &[("source", &self.source), ("registered", &self.registered)],
            )
        })?;
        let (rigged, refit) = rig_registered(&source, &registered, &self.config)
            .map_err(|e| e.name_file(Role::Source, &self.source))?;
        ensure_dir(&self.out)?;
        let mut files = Vec::new();
        let p = out_file(&self.out, "registered_rigged.glb")?;
        save_mesh(&p, &rigged)?;
        files.push(p);
        let mut target_mesh = None;
        if let Some((t, c)) = target_pair {
            let target = load_mesh(t, &self.inputs)?;
            let corr = load_correspondence(c, Some(target.v.len()))?;
            corr.check_faces(registered.f.len(), &c.display().to_string())?;
            let rigged_target = rig_target(&target, &refit.skin, &registered.f, &corr)?;
            let p = out_file(&self.out, "target_rigged.glb")?;
            save_mesh(&p, &rigged_target)?;
            files.push(p);
            target_mesh = Some(rigged_target);
        }
        if let Some(cfg) = &self.preview {
            let mut panels = vec![color_by_joint(&source), color_by_joint(&rigged)];
            if let Some(t) = &target_mesh {
                panels.push(color_by_joint(t));
            }
            let refs: Vec<&Mesh> = panels.iter().collect();
            let img = preview_strip_labelled(
                &refs,
                &["SOURCE", "REGISTERED (RIGGED)", "TARGET (RIGGED)"],
                cfg,
            )?;
            let p = out_file(&self.out, "rig_preview.png")?;
            save_png(&p, &img)?;
            files.push(p);
        }
        let json = out_file(&self.out, "rig_report.json")?;
        files.push(json.clone());
        let out = RigOutput {
            files,
            joints: refit.moves,
            target_vertices: target_mesh.as_ref().map(|m| m.v.len()),
        };
        write_json(&json, &out)?;
        Ok(out)
    }
}

// ---------------------------------------------------------------------------------
// Interpolation

/// One blend or an evenly spaced sequence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Blend {
    /// A single weight `t` (0 = A, 1 = B).
    At(f64),
    /// `n` frames from A to B inclusive.
    Frames(usize),
}

/// `interpolate`: blend two registrations of one source.
#[derive(Clone, Debug)]
pub struct InterpolateJob {
    /// How the files the meshes name are read (textures: in their own folder by default).
    pub inputs: LoadOptions,
    pub a: PathBuf,
    pub b: PathBuf,
    pub out: PathBuf,
    pub blend: Blend,
    pub preview: Option<PreviewConfig>,
}

/// What [`InterpolateJob::run`] produced.
#[derive(Clone, Debug)]
pub struct InterpolateOutput {
    pub files: Vec<PathBuf>,
    pub times: Vec<f64>,
}

impl InterpolateJob {
    /// Writes `blend_t<t>.obj` (single weight, 3 decimals) or `frame_000.obj`, ...
    /// and `interpolation_preview.png` (frames side by side, shared framing).
    pub fn run(&self) -> Result<InterpolateOutput> {
        let a = load_mesh(&self.a, &self.inputs)?;
        let b = load_mesh(&self.b, &self.inputs)?;
        let times = match self.blend {
            Blend::At(t) => {
                if !(0.0..=1.0).contains(&t) {
                    return Err(ApplyError::Invalid(format!("--t must be in 0..1, got {t}")));
                }
                vec![t]
            }
            Blend::Frames(n) => frame_times(n)?,
        };
        let frames = times
            .iter()
            .map(|&t| blend(&a, &b, t))
            .collect::<Result<Vec<_>>>()
            .map_err(|e| with_files(e, &[("A", &self.a), ("B", &self.b)]))?;
        ensure_dir(&self.out)?;
        let mut files = Vec::new();
        for (i, (m, t)) in frames.iter().zip(&times).enumerate() {
            let name = match self.blend {
                Blend::At(_) => format!("blend_t{t:.3}.obj"),
                Blend::Frames(_) => format!("frame_{i:03}.obj"),
            };
            let p = out_file(&self.out, name)?;
            save_mesh(&p, m)?;
            files.extend(obj_companions(&p, m));
        }
        if let Some(cfg) = &self.preview {
            let cfg = PreviewConfig {
                shared_framing: true,
                ..cfg.clone()
            };
            let mut panels: Vec<&Mesh> = vec![&a];
            panels.extend(frames.iter());
            panels.push(&b);
            // Frames already start at A and end at B; show the ends only for a single blend.
            let (refs, names): (Vec<&Mesh>, Vec<String>) = match self.blend {
                Blend::At(t) => (panels, vec!["A".into(), format!("T = {t:.2}"), "B".into()]),
                Blend::Frames(_) => (
                    frames.iter().collect(),
                    (0..frames.len()).map(|k| format!("FRAME {k}")).collect(),
                ),
            };
            let names: Vec<&str> = names.iter().map(String::as_str).collect();
            let img = preview_strip_labelled(&refs, &names, &cfg)?;
            let p = out_file(&self.out, "interpolation_preview.png")?;
            save_png(&p, &img)?;
            files.push(p);
        }
        Ok(InterpolateOutput { files, times })
    }
}
