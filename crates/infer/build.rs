//! Embeds the shipped default weights (`models/corr2d.ssc` at the repository root) when the
//! file exists; otherwise embeds an empty buffer and the crate reports "no default model".

use std::path::PathBuf;

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let src = manifest.join("../../models/corr2d.ssc");
    let out =
        PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets it")).join("default_model.bin");
    println!("cargo:rerun-if-changed={}", src.display());
    let bytes = std::fs::read(&src).unwrap_or_default();
    std::fs::write(&out, bytes).expect("write OUT_DIR/default_model.bin");
}
