//! Fuzzing of the training config reader (`TrainConfig::load`: TOML parse + validate)
//! with mutations of `configs/train.toml` and `configs/train-dinov2.toml` and random
//! bytes: every input is `Ok` or an error naming the file, never a panic; accepted
//! configs also give a learning-rate schedule without panicking. Long runs:
//! `STABLESCORE_FUZZ_CASES=1000000 cargo test --release -p stablescore-train --test it fuzz_config -- --nocapture`.

use crate::fuzz_common;

use fuzz_common::{Rng, Tally, cases_and_seed, mutate, mutate_toml};
use stablescore_train::config::TrainConfig;

#[test]
fn fuzz_train_config() {
    let (cases, seed) = cases_and_seed(3000, 13);
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs");
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("fuzz.toml");
    let mut seeds = Vec::new();
    for name in ["train.toml", "train-dinov2.toml"] {
        let text = std::fs::read(format!("{root}/{name}")).expect("shipped config");
        seeds.push((name, text));
    }
    // The shipped UNet config loads (the DINOv2 one needs its weights' path to exist
    // only at use time; it must at least parse or fail cleanly).
    assert!(TrainConfig::load(std::path::Path::new(&format!("{root}/train.toml"))).is_ok());
    let mut rng = Rng::new(seed);
    let mut tally = Tally::new();
    for i in 0..cases {
        let (name, text) = &seeds[i % seeds.len()];
        let (data, what) = if i % 3 != 2 {
            mutate_toml(&mut rng, text)
        } else {
            mutate(&mut rng, text, true)
        };
        std::fs::write(&file, &data).expect("write fuzz config");
        tally.case(
            &format!("case {i} ({name}: {what})"),
            "fuzz.toml",
            || String::from_utf8_lossy(&data).into_owned(),
            || {
                TrainConfig::load(&file)
                    .map(|cfg| {
                        // Use what was accepted: the schedule over and past its steps.
                        let steps = cfg.train.steps;
                        for s in [0, 1, steps / 2, steps, steps.saturating_add(10)] {
                            let _ = cfg.train.lr_at(s);
                        }
                        let _ = cfg.train.loss_config();
                    })
                    .map_err(|e| format!("{e:#}"))
            },
        );
    }
    tally.finish("fuzz_train_config", cases);
    assert!(
        tally.n_ok > 0,
        "no mutated config was accepted: the mutations are too coarse"
    );
}

/// Every shipped training config but the DINOv2 one (its weights' path must exist) loads
/// as it is: the commands of docs/model.md and docs/train-your-domain.md name them.
#[test]
fn every_shipped_training_config_loads() {
    let root = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs"));
    let mut names: Vec<String> = std::fs::read_dir(root)
        .expect("configs")
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("train") && n.ends_with(".toml") && !n.contains("dinov2"))
        .collect();
    names.sort();
    assert!(
        names.iter().any(|n| n == "train-quadruped-continue.toml"),
        "{names:?}"
    );
    for name in &names {
        if let Err(e) = TrainConfig::load(&root.join(name)) {
            panic!("{name}: {e:#}");
        }
    }
}
