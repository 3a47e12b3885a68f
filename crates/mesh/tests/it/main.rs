//! The package's integration tests, one module per file, linked into one binary
//! (one link of Burn instead of one per file).

mod bvh_closest;
mod clean_topology;
mod common;
mod decimate;
#[path = "../fuzz_common/mod.rs"]
mod fuzz_common;
mod geodesic_graph;
mod io_formats;
mod io_gltf;
mod io_gltf_validity;
mod io_roundtrip;
mod io_texture_formats;
mod io_truncated;
mod ops_operators;
mod spectral;
mod untrusted_refs;
mod zoomout;
