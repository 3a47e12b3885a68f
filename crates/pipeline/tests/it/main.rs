//! The package's integration tests, one module per file, linked into one binary
//! (one link of Burn instead of one per file).

mod common;
mod flow_loss;
mod frame_and_orientation;
#[path = "../../../mesh/tests/fuzz_common/mod.rs"]
mod fuzz_common;
mod fuzz_landmarks;
mod fuzz_manifest;
mod fuzz_plan;
mod geodesic_filter;
mod layout_prior;
mod multires_large;
mod orientation_auto;
mod patch_fit;
mod retry;
mod rgb_input;
mod spectral_refine;
