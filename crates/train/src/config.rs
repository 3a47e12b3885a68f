//! Training configuration (TOML, every field optional with a default).

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use stablescore_infer::loss::{NegativeMining, NegativePenalty};
use stablescore_infer::{AdapterConfig, BodyFrame, ImageKind, ModelConfig, UNetConfig};

/// Backbone names in the TOML file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneName {
    /// The compact U-Net, trained from scratch with the adapter (the default).
    #[default]
    Unet,
    /// A frozen DINOv2 loaded from `backbone_weights`; only the adapter trains.
    Dinov2,
}

/// Model architecture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelSection {
    /// Square input size; a multiple of 16 for the U-Net, of 14 for DINOv2.
    pub input_size: usize,
    pub embed_dim: usize,
    pub backbone: BackboneName,
    /// DINOv2 checkpoint: a directory with `config.json` and `model.safetensors` (as
    /// downloaded from `facebook/dinov2-small|base|large`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub backbone_weights: Option<PathBuf>,
    /// DINOv2 blocks whose patch tokens feed the adapter (1-based; empty = the last 4).
    pub backbone_layers: Vec<usize>,
    /// Apply DINOv2's final LayerNorm to each selected block's tokens.
    pub backbone_final_norm: bool,
    /// U-Net only.
    pub encoder_channels: Vec<usize>,
    pub decoder_channels: Vec<usize>,
    pub bottleneck_dilations: Vec<usize>,
    pub global_context: bool,
    pub init_temperature: f64,
    /// How the training characters stand, stored in the model for the registration's
    /// frame stage: `upright` (humans: the long axis vertical) or `level` (quadrupeds: the
    /// long axis horizontal, +Y up).
    pub frame: FrameName,
}

/// Body frame names in the TOML file ([`stablescore_infer::BodyFrame`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameName {
    #[default]
    Upright,
    Level,
}

impl Default for ModelSection {
    fn default() -> Self {
        let m = ModelConfig::new();
        Self {
            input_size: m.input_size,
            embed_dim: m.adapter.embed_dim,
            backbone: BackboneName::Unet,
            backbone_weights: None,
            backbone_layers: Vec::new(),
            backbone_final_norm: true,
            encoder_channels: m.unet.encoder_channels,
            decoder_channels: m.unet.decoder_channels,
            bottleneck_dilations: m.unet.bottleneck_dilations,
            global_context: m.unet.global_context,
            init_temperature: m.adapter.init_temperature,
            frame: FrameName::Upright,
        }
    }
}

impl ModelSection {
    pub fn model_config(&self) -> ModelConfig {
        ModelConfig::new()
            .with_input_size(self.input_size)
            .with_image_kind(ImageKind::Normal)
            .with_frame(match self.frame {
                FrameName::Upright => BodyFrame::Upright,
                FrameName::Level => BodyFrame::Level,
            })
            .with_unet(
                UNetConfig::new()
                    .with_encoder_channels(self.encoder_channels.clone())
                    .with_decoder_channels(self.decoder_channels.clone())
                    .with_bottleneck_dilations(self.bottleneck_dilations.clone())
                    .with_global_context(self.global_context),
            )
            .with_adapter(
                AdapterConfig::new()
                    .with_embed_dim(self.embed_dim)
                    .with_init_temperature(self.init_temperature),
            )
    }
}

/// Penalty names in the TOML file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PenaltyName {
    Abs,
    ReluSquared,
}

/// Mining names in the TOML file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MiningName {
    All,
    Hardest,
}

/// Optimisation and loss.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimSection {
    pub steps: usize,
    /// Image pairs per step.
    pub batch_pairs: usize,
    /// Matched points sampled per pair.
    pub points_per_pair: usize,
    /// Points per view of a pair drawn from anywhere on its render, matched or not, that
    /// enter only the negative loss (`point_batch`): far points of a view from the other
    /// side must not look alike either. 0 (the shipped model's training): matched points only.
    pub unmatched_points: usize,
    /// Peak learning rate (AdamW), after a linear warm-up, then cosine decay to `lr_min`.
    pub lr: f64,
    pub lr_min: f64,
    pub warmup_steps: usize,
    pub weight_decay: f32,
    /// Gradient norm clip (0 = off).
    pub grad_clip: f32,
    /// `lambda_neg` of `L = L_con + lambda_neg L_neg` (paper: 5.0).
    pub lambda_neg: f64,
    /// Template geodesic distance (metres) above which a pair is a negative for `L_neg`.
    pub neg_threshold: f32,
    pub neg_penalty: PenaltyName,
    pub neg_mining: MiningName,
    pub seed: u64,
}

impl Default for OptimSection {
    fn default() -> Self {
        Self {
            steps: 3000,
            batch_pairs: 8,
            points_per_pair: 256,
            unmatched_points: 0,
            lr: 1e-3,
            lr_min: 2e-5,
            warmup_steps: 100,
            weight_decay: 1e-4,
            grad_clip: 1.0,
            lambda_neg: 5.0,
            neg_threshold: 0.25,
            neg_penalty: PenaltyName::Abs,
            neg_mining: MiningName::All,
            seed: 0,
        }
    }
}

impl OptimSection {
    pub fn penalty(&self) -> NegativePenalty {
        match self.neg_penalty {
            PenaltyName::Abs => NegativePenalty::Abs,
            PenaltyName::ReluSquared => NegativePenalty::ReluSquared,
        }
    }

    pub fn mining(&self) -> NegativeMining {
        match self.neg_mining {
            MiningName::All => NegativeMining::All,
            MiningName::Hardest => NegativeMining::Hardest,
        }
    }

    /// The loss settings.
    pub fn loss_config(&self) -> stablescore_infer::loss::LossConfig {
        stablescore_infer::loss::LossConfig {
            lambda_neg: self.lambda_neg,
            penalty: self.penalty(),
            mining: self.mining(),
        }
    }

    /// Learning rate at `step` (0-based): linear warm-up to `lr`, then cosine to `lr_min`:
    /// `lr(s) = lr_min + (lr - lr_min) (1 + cos(pi (s - w) / (S - w))) / 2`.
    pub fn lr_at(&self, step: usize) -> f64 {
        let w = self.warmup_steps;
        if step < w {
            return self.lr * (step + 1) as f64 / w as f64;
        }
        let span = self.steps.saturating_sub(w).max(1) as f64;
        let t = ((step - w) as f64 / span).min(1.0);
        self.lr_min + (self.lr - self.lr_min) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

/// Where pairs come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceName {
    /// The parametric template (data_gen), rendered on the fly.
    Template,
    /// Procedural stick figures (tests, smoke runs).
    Synthetic,
    /// The user's own meshes sharing a correspondence through a template
    /// ([`CollectionSection`]; the folder is `train --collection DIR`).
    Collection,
}

/// How a correspondence to the template is given for each mesh of a collection.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MapName {
    /// `CORRES/NAME.vts` when present, else `CORRES/NAME.txt`, else the identity.
    #[default]
    Auto,
    /// `CORRES/NAME.vts`: line k is the 1-based vertex of template point k (the public
    /// sets' convention).
    Vts,
    /// `CORRES/NAME.txt`: line k is the 0-based vertex of template point k.
    Txt,
    /// Shared connectivity: template point k is vertex k of every mesh (a rigged
    /// character's poses, a morph family).
    Identity,
}

/// A folder of meshes that share a correspondence to a template (`[data.collection]`).
/// Paths are relative to the folder given by `train --collection DIR` and cannot leave it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollectionSection {
    /// Subfolder holding the meshes (`.obj`, `.off`, `.ply`, `.glb`, `.gltf`), e.g.
    /// `train`; `.` for the folder itself.
    pub meshes: String,
    /// Subfolder holding the correspondence files.
    pub corres: String,
    pub map: MapName,
    /// The meshes' up axis: `+x`, `-x`, `+y`, `-y`, `+z` or `-z`.
    pub up: String,
    /// The reference mesh (its name without extension; empty: the first in name order):
    /// every mesh is turned onto it, and the negatives' geodesics are measured on it.
    pub reference: String,
    /// Meshes held out of training for validation: with N >= 2, every N-th in name order
    /// starting with the second (the reference first); 0: validate on the training meshes.
    pub val_every: usize,
}

impl Default for CollectionSection {
    fn default() -> Self {
        Self {
            meshes: ".".to_string(),
            corres: "corres".to_string(),
            map: MapName::Auto,
            up: "+y".to_string(),
            reference: String::new(),
            val_every: 0,
        }
    }
}

impl CollectionSection {
    /// The up axis as a unit vector.
    pub fn up_vector(&self) -> anyhow::Result<glam::DVec3> {
        use glam::DVec3;
        Ok(match self.up.trim() {
            "+x" | "x" => DVec3::X,
            "-x" => DVec3::NEG_X,
            "+y" | "y" => DVec3::Y,
            "-y" => DVec3::NEG_Y,
            "+z" | "z" => DVec3::Z,
            "-z" => DVec3::NEG_Z,
            other => {
                anyhow::bail!("data.collection.up = {other:?}: expected +x, -x, +y, -y, +z or -z")
            }
        })
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DataSection {
    pub source: SourceName,
    /// Probability that both views share the camera (paper: 0.5).
    pub p_same_camera: f64,
    pub p_same_shape: f64,
    pub p_extreme: f64,
    /// Probability that a pose is a hard one (`gen-pairs --poses hard`'s set: arms overhead
    /// or behind the back, hands on the body, crossed arms, deep bends, sitting, kneeling,
    /// lunges); 0 keeps the standard poses.
    pub p_hard_pose: f64,
    /// Farthest-point samples of the template geodesic table.
    pub geodesic_samples: usize,
    /// Batches rendered ahead by the loader thread.
    pub prefetch: usize,
    pub collection: CollectionSection,
}

impl Default for DataSection {
    fn default() -> Self {
        Self {
            source: SourceName::Template,
            p_same_camera: 0.5,
            p_same_shape: 0.3,
            p_extreme: 0.3,
            p_hard_pose: 0.0,
            geodesic_samples: 3000,
            prefetch: 2,
            collection: CollectionSection::default(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValSection {
    /// Validate every this many steps (0 = only at the end).
    pub every: usize,
    /// Held-out pairs (seeds disjoint from training).
    pub pairs: usize,
    /// Base seed of the held-out pairs.
    pub seed: u64,
    /// Matches scored per pair.
    pub max_points: usize,
}

impl Default for ValSection {
    fn default() -> Self {
        Self {
            every: 250,
            pairs: 24,
            seed: 1 << 40,
            max_points: 400,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckpointSection {
    /// Save a checkpoint every this many steps (0 = only at the end / on Ctrl-C).
    pub every: usize,
}

impl Default for CheckpointSection {
    fn default() -> Self {
        Self { every: 250 }
    }
}

/// The whole training configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub model: ModelSection,
    pub train: OptimSection,
    pub data: DataSection,
    pub val: ValSection,
    pub checkpoint: CheckpointSection,
}

impl TrainConfig {
    /// Parses and validates a TOML file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        use stablescore_mesh::io::untrusted::{MAX_CONFIG_FILE_BYTES, read_text_file};
        let text = read_text_file(path, MAX_CONFIG_FILE_BYTES)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let cfg: Self = toml::from_str(&text)
            .with_context(|| format!("{}: bad training config", path.display()))?;
        cfg.validate()
            .with_context(|| format!("{}: invalid training config", path.display()))?;
        Ok(cfg)
    }

    pub fn to_toml(&self) -> anyhow::Result<String> {
        Ok(toml::to_string_pretty(self)?)
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        match self.model.backbone {
            BackboneName::Unet => self
                .model
                .model_config()
                .validate()
                .map_err(anyhow::Error::msg)?,
            BackboneName::Dinov2 => {
                let m = &self.model;
                anyhow::ensure!(
                    m.backbone_weights.is_some(),
                    "model.backbone = \"dinov2\" needs model.backbone_weights (a directory \
                     with config.json and model.safetensors)"
                );
                anyhow::ensure!(
                    m.input_size > 0 && m.input_size.is_multiple_of(14),
                    "model.input_size {} must be a positive multiple of 14 (the DINOv2 patch)",
                    m.input_size
                );
                anyhow::ensure!(m.embed_dim > 0, "model.embed_dim must be positive");
            }
        }
        let t = &self.train;
        anyhow::ensure!(t.batch_pairs > 0, "train.batch_pairs must be positive");
        anyhow::ensure!(
            t.points_per_pair >= 2,
            "train.points_per_pair must be at least 2"
        );
        // The far mask is (points + unmatched)^2 per pair; a 64 x 64 grid has 4096 cells.
        anyhow::ensure!(
            t.unmatched_points <= 4096,
            "train.unmatched_points {} is more than a 64 x 64 grid's cells (4096)",
            t.unmatched_points
        );
        anyhow::ensure!(
            t.lr > 0.0 && t.lr_min >= 0.0,
            "train.lr must be positive, lr_min >= 0"
        );
        anyhow::ensure!(t.lambda_neg >= 0.0, "train.lambda_neg must be >= 0");
        anyhow::ensure!(t.neg_threshold >= 0.0, "train.neg_threshold must be >= 0");
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.data.p_same_camera),
            "data.p_same_camera must be in [0, 1]"
        );
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.data.p_hard_pose),
            "data.p_hard_pose must be in [0, 1]"
        );
        anyhow::ensure!(self.val.pairs > 0, "val.pairs must be positive");
        if self.data.source == SourceName::Collection {
            self.data.collection.up_vector()?;
            anyhow::ensure!(
                self.data.collection.val_every != 1,
                "data.collection.val_every = 1 would hold out every mesh (0: none, N >= 2: every N-th)"
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collection_sections_parse_and_check_the_up_axis() {
        let cfg: TrainConfig = toml::from_str(
            "[model]\nframe = \"level\"\n[data]\nsource = \"collection\"\n\
             [data.collection]\nmeshes = \"train\"\nmap = \"vts\"\nup = \"+z\"\n",
        )
        .unwrap();
        assert_eq!(cfg.data.source, SourceName::Collection);
        assert_eq!(cfg.data.collection.map, MapName::Vts);
        assert_eq!(cfg.data.collection.corres, "corres");
        assert_eq!(cfg.data.collection.up_vector().unwrap(), glam::DVec3::Z);
        assert_eq!(cfg.model.model_config().frame, BodyFrame::Level);
        assert!(cfg.validate().is_ok());
        let mut bad = cfg.clone();
        bad.data.collection.up = "up".into();
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("data.collection.up"), "{e}");
        assert!(toml::from_str::<TrainConfig>("[data.collection]\nmesh = \"x\"\n").is_err());
    }

    #[test]
    fn empty_toml_gives_defaults_and_partial_overrides() {
        let cfg: TrainConfig = toml::from_str("").unwrap();
        assert_eq!(cfg, TrainConfig::default());
        let cfg: TrainConfig =
            toml::from_str("[train]\nsteps = 7\nneg_mining = \"hardest\"\n").unwrap();
        assert_eq!(cfg.train.steps, 7);
        assert_eq!(cfg.train.mining(), NegativeMining::Hardest);
        assert_eq!(cfg.train.batch_pairs, 8);
        // Round trip.
        let back: TrainConfig = toml::from_str(&cfg.to_toml().unwrap()).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors() {
        assert!(toml::from_str::<TrainConfig>("[train]\nstpes = 7\n").is_err());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "[model]\ninput_size = 100\n").unwrap();
        let err = format!("{:#}", TrainConfig::load(&p).unwrap_err());
        assert!(
            err.contains("c.toml") && err.contains("input_size"),
            "{err}"
        );
        std::fs::write(&p, "[data]\np_hard_pose = 1.5\n").unwrap();
        let err = format!("{:#}", TrainConfig::load(&p).unwrap_err());
        assert!(
            err.contains("c.toml") && err.contains("p_hard_pose"),
            "{err}"
        );
        // The shipped configs load, and the hard-pose ones ask for hard poses.
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        for (name, p_hard) in [
            ("train.toml", 0.0),
            ("train-finetune.toml", 0.0),
            ("train-hard.toml", 0.5),
            ("eval-hard.toml", 1.0),
        ] {
            let cfg = TrainConfig::load(&root.join(name)).unwrap();
            assert_eq!(cfg.data.p_hard_pose, p_hard, "{name}");
        }
    }

    #[test]
    fn dinov2_section_parses_and_is_checked() {
        let cfg: TrainConfig = toml::from_str(
            "[model]\nbackbone = \"dinov2\"\nbackbone_weights = \"w/dinov2-small\"\n\
             backbone_layers = [9, 12]\ninput_size = 448\n",
        )
        .unwrap();
        assert_eq!(cfg.model.backbone, BackboneName::Dinov2);
        assert_eq!(cfg.model.backbone_layers, vec![9, 12]);
        assert!(cfg.validate().is_ok());
        let back: TrainConfig = toml::from_str(&cfg.to_toml().unwrap()).unwrap();
        assert_eq!(back, cfg);
        let mut bad = cfg.clone();
        bad.model.input_size = 448 + 2;
        assert!(format!("{:#}", bad.validate().unwrap_err()).contains("14"));
        bad.model.input_size = 448;
        bad.model.backbone_weights = None;
        assert!(format!("{:#}", bad.validate().unwrap_err()).contains("backbone_weights"));
        // The default (U-Net) config serialises without the DINOv2 path.
        let text = TrainConfig::default().to_toml().unwrap();
        assert!(!text.contains("backbone_weights") && text.contains("backbone = \"unet\""));
    }

    #[test]
    fn lr_schedule_warms_up_and_decays() {
        let t = OptimSection {
            steps: 110,
            warmup_steps: 10,
            lr: 1.0,
            lr_min: 0.0,
            ..Default::default()
        };
        assert!((t.lr_at(0) - 0.1).abs() < 1e-12);
        assert!((t.lr_at(9) - 1.0).abs() < 1e-12);
        assert!((t.lr_at(10) - 1.0).abs() < 1e-12);
        // Half way through the cosine: (1 + cos(pi/2)) / 2 = 0.5.
        assert!((t.lr_at(60) - 0.5).abs() < 1e-12);
        assert!(t.lr_at(110).abs() < 1e-12);
    }
}
