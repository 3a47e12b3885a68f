//! Fuzzing of the registration config reader (`RegisterConfig::from_toml_str`) with
//! mutations of `configs/register.toml` (TOML-aware value replacement, line and byte
//! mutations, deep nesting) and random bytes: every input is `Ok` or an error naming
//! the file, never a panic. Long runs:
//! `STABLESCORE_FUZZ_CASES=1000000 cargo test --release -p stablescore-register --test it fuzz_config -- --nocapture`.

use crate::fuzz_common;

use fuzz_common::{cases_and_seed, fuzz_shipped_toml};
use stablescore_register::config::RegisterConfig;

#[test]
fn fuzz_register_config() {
    fuzz_shipped_toml(
        "fuzz_register_config",
        "register.toml",
        "config",
        cases_and_seed(3000, 13),
        RegisterConfig::from_toml_str,
    );
}
