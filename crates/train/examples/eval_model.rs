//! Scores a model file on the held-out validation pairs of a training configuration, split
//! by same / different camera, next to the raw normal-colour and identity baselines.
//!
//! `cargo run --release -p stablescore-train --example eval_model -- [--collection DIR]
//! CONFIG [MODEL]...` (no MODEL: the untrained initialisation of the configured
//! architecture, seed fixed; `--collection`: the folder of a `source = "collection"`
//! configuration).

use std::path::PathBuf;

use burn::prelude::*;
use stablescore_train::trainer::{build_source, validate_model, validate_raw, validation_pairs};
use stablescore_train::validate::evaluate_identity;
use stablescore_train::{TrainConfig, TrainPair, ValMetrics};

fn row(name: &str, split: &str, m: &ValMetrics) {
    println!(
        "| {name} | {split} | {:.3} | {:.3} | {:.3} | {:.3} | {} |",
        m.pck05, m.pck10, m.flip_rate, m.mean_error, m.n_points
    );
}

fn main() -> anyhow::Result<()> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let collection = match args.iter().position(|a| a == "--collection") {
        Some(i) if i + 1 < args.len() => {
            let dir = PathBuf::from(args.remove(i + 1));
            args.remove(i);
            Some(dir)
        }
        Some(_) => anyhow::bail!("--collection needs a folder"),
        None => None,
    };
    let Some(cfg_path) = args.first() else {
        anyhow::bail!("usage: eval_model [--collection DIR] CONFIG [MODEL]...");
    };
    let cfg = TrainConfig::load(&PathBuf::from(cfg_path))?;
    let source = build_source(&cfg, collection.as_deref())?;
    let all = validation_pairs(&cfg, source.as_ref())?;
    let split = |same: bool| -> Vec<TrainPair> {
        all.iter()
            .filter(|p| p.same_camera == Some(same))
            .cloned()
            .collect()
    };
    let sets = [
        ("all", all.clone()),
        ("same camera", split(true)),
        ("different camera", split(false)),
    ];
    let device = Device::flex();
    println!("| model | pairs | PCK@5% | PCK@10% | flip rate | mean err / H | points |");
    println!("|---|---|---|---|---|---|---|");
    for (name, set) in &sets {
        let grid = cfg.model.input_size / 2;
        row(
            "identity (pred = source pixel)",
            &format!("{name} ({})", set.len()),
            &evaluate_identity(set, grid, cfg.val.max_points),
        );
        row(
            "raw normal colours, NN",
            &format!("{name} ({})", set.len()),
            &validate_raw(&cfg, set, source.as_ref()),
        );
    }
    let models: Vec<Option<String>> = if args.len() > 1 {
        args[1..].iter().cloned().map(Some).collect()
    } else {
        vec![None]
    };
    for m in models {
        let (label, loaded) = match &m {
            Some(p) => (
                p.clone(),
                stablescore_infer::model::load_model(&PathBuf::from(p), &device)?,
            ),
            None => {
                let config = cfg.model.model_config();
                (
                    "untrained".to_string(),
                    stablescore_infer::LoadedModel::new(config.clone(), config.init(&device)?),
                )
            }
        };
        for (name, set) in &sets {
            let v = validate_model(
                &loaded.model,
                &loaded.config,
                set,
                source.as_ref(),
                cfg.val.max_points,
                &device,
            )?;
            row(&label, &format!("{name} ({})", set.len()), &v);
        }
    }
    Ok(())
}
