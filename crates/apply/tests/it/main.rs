//! The package's integration tests, one module per file, linked into one binary
//! (one link of Burn instead of one per file).

mod common;
mod correspondence;
mod interpolate;
mod jobs;
mod retopo;
mod rig;
mod texture;
