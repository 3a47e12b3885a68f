//! The package's integration tests, one module per file, linked into one binary
//! (one link of Burn instead of one per file).

mod camera;
mod common;
mod png;
mod raster;
mod rig;
mod shade;
mod visibility;
