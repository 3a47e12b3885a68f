//! Fuzzing of the training config reader (`TrainConfig::load`: TOML parse + validate)
//! with mutations of `configs/train.toml` and `configs/train-dinov2.toml` and random
//! bytes: every input is `Ok` or an error naming the file, never a panic; accepted
//! configs also give a learning-rate schedule without panicking. Long runs:
//! `STABLESCORE_FUZZ_CASES=1000000 cargo test --release -p stablescore-train --test it fuzz_config -- --nocapture`.

use crate::fuzz_common;

use fuzz_common::{Rng, mutate, mutate_toml};
use stablescore_train::config::TrainConfig;

#[test]
fn fuzz_train_config() {
    let cases: usize = std::env::var("STABLESCORE_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3000);
    let seed: u64 = std::env::var("STABLESCORE_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(13);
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
    let (mut n_ok, mut failures) = (0usize, Vec::new());
    let start = std::time::Instant::now();
    for i in 0..cases {
        let (name, text) = &seeds[i % seeds.len()];
        let (data, what) = if i % 3 != 2 {
            mutate_toml(&mut rng, text)
        } else {
            mutate(&mut rng, text, true)
        };
        std::fs::write(&file, &data).expect("write fuzz config");
        let result = std::panic::catch_unwind(|| {
            TrainConfig::load(&file).map(|cfg| {
                // Use what was accepted: the schedule over and past its steps.
                let steps = cfg.train.steps;
                for s in [0, 1, steps / 2, steps, steps.saturating_add(10)] {
                    let _ = cfg.train.lr_at(s);
                }
                let _ = cfg.train.loss_config();
            })
        });
        match result {
            Ok(Ok(())) => n_ok += 1,
            Ok(Err(e)) => {
                let msg = format!("{e:#}");
                if !msg.contains("fuzz.toml") {
                    failures.push(format!(
                        "case {i} ({name}: {what}): error without the file: {msg}"
                    ));
                }
            }
            Err(_) => failures.push(format!(
                "case {i} ({name}: {what}): panic on\n{}",
                String::from_utf8_lossy(&data)
            )),
        }
    }
    eprintln!(
        "fuzz_train_config: {cases} cases in {:.2} s, {n_ok} accepted, {} failing",
        start.elapsed().as_secs_f64(),
        failures.len()
    );
    for f in failures.iter().take(10) {
        eprintln!("  {f}");
    }
    assert!(failures.is_empty(), "{} failing cases", failures.len());
    assert!(
        n_ok > 0,
        "no mutated config was accepted: the mutations are too coarse"
    );
}
