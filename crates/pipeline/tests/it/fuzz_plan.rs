//! Fuzzing of the plan reader (`Plan::from_toml_str`) with mutations of `configs/plan.toml`
//! (TOML-aware value replacement, line and byte mutations) and random bytes: every input is
//! `Ok` or an error naming the file, never a panic. Long runs:
//! `STABLESCORE_FUZZ_CASES=1000000 cargo test --release -p stablescore-pipeline --test it fuzz_plan -- --nocapture`.

use crate::fuzz_common;

use fuzz_common::{cases_and_seed, fuzz_shipped_toml};
use stablescore_pipeline::Plan;

#[test]
fn fuzz_plan() {
    fuzz_shipped_toml(
        "fuzz_plan",
        "plan.toml",
        "plan",
        cases_and_seed(2000, 17),
        Plan::from_toml_str,
    );
}
