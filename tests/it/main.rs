//! The package's integration tests, one module per file, linked into one binary
//! (one link of Burn instead of one per file).

mod cli_apply;
mod cli_basic;
mod cli_batch;
mod cli_dinov2;
mod cli_dirty;
mod cli_landmarks;
mod cli_register;
mod common;
