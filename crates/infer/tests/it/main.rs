//! The package's integration tests, one module per file, linked into one binary
//! (one link of Burn instead of one per file).

mod common;
mod dinov2_adapter;
mod dinov2_loader;
mod dinov2_parity;
mod untrusted_files;
