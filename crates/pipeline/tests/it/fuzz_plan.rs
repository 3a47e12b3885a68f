//! Fuzzing of the plan reader (`Plan::from_toml_str`) with mutations of `configs/plan.toml`
//! (TOML-aware value replacement, line and byte mutations) and random bytes: every input is
//! `Ok` or an error naming the file, never a panic. Long runs:
//! `STABLESCORE_FUZZ_CASES=1000000 cargo test --release -p stablescore-pipeline --test it fuzz_plan -- --nocapture`.

use crate::fuzz_common;

use fuzz_common::{Rng, mutate, mutate_toml};
use stablescore_pipeline::Plan;

#[test]
fn fuzz_plan() {
    let cases: usize = std::env::var("STABLESCORE_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000);
    let seed: u64 = std::env::var("STABLESCORE_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(17);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/plan.toml");
    let text = std::fs::read_to_string(path).expect("configs/plan.toml");
    Plan::from_toml_str(&text, "plan.toml").expect("the shipped plan loads");
    let mut rng = Rng::new(seed);
    let (mut n_ok, mut failures) = (0usize, Vec::new());
    for i in 0..cases {
        let (data, what) = if i % 2 == 0 {
            mutate_toml(&mut rng, text.as_bytes())
        } else {
            mutate(&mut rng, text.as_bytes(), true)
        };
        let input = String::from_utf8_lossy(&data).into_owned();
        match std::panic::catch_unwind(|| Plan::from_toml_str(&input, "fuzz.toml")) {
            Ok(Ok(_)) => n_ok += 1,
            Ok(Err(e)) => {
                let msg = e.to_string();
                if !msg.contains("fuzz.toml") {
                    failures.push(format!("case {i} ({what}): error without the file: {msg}"));
                }
            }
            Err(_) => failures.push(format!("case {i} ({what}): panic on\n{input}")),
        }
    }
    for f in failures.iter().take(10) {
        eprintln!("  {f}");
    }
    assert!(failures.is_empty(), "{} failing cases", failures.len());
    assert!(
        n_ok > 0,
        "no mutated plan was accepted: the mutations are too coarse"
    );
}
