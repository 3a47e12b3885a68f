//! The package's integration tests, one module per file, linked into one binary
//! (one link of Burn instead of one per file).

mod assets;
mod assets_offline;
mod character;
mod hard_poses;
mod pairs;
mod resolution;
mod sampler2d;
mod template;
