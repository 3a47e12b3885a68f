//! The package's integration tests, one module per file, linked into one binary
//! (one link of Burn instead of one per file).

mod common;
#[path = "../../../mesh/tests/fuzz_common/mod.rs"]
mod fuzz_common;
mod fuzz_config;
mod train_dinov2;
mod train_synthetic;
