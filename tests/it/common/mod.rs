//! Helpers shared by the end-to-end tests of the `stablescore` binary.

use std::process::{Command, Output};

/// Runs the binary with `args`.
pub fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_stablescore"))
        .args(args)
        .output()
        .expect("spawn stablescore")
}

/// The stdout of a run that must have succeeded (else fails with both streams).
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The files `register` writes into its `--out` folder (a `batch` pair's folder too).
pub const REGISTER_OUTPUTS: [&str; 5] = [
    "registered.obj",
    "correspondence.txt",
    "target_to_source.txt",
    "report.json",
    "preview.png",
];

/// A path as a command-line argument.
pub fn s(p: &std::path::Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// The JSON file at `path` (as a [`serde_json::Value`] or any other type it holds).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> T {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// `gen-pairs --out PAIRS --n 1 --seed 3 --character --texture-size SIZE`, which must
/// succeed; returns the pair's folder `PAIRS/pair_000`.
pub fn gen_character_pair(pairs: &std::path::Path, texture_size: &str) -> std::path::PathBuf {
    ok(&run(&[
        "gen-pairs",
        "--out",
        s(pairs),
        "--n",
        "1",
        "--seed",
        "3",
        "--character",
        "--texture-size",
        texture_size,
    ]));
    pairs.join("pair_000")
}

/// `CARGO_TARGET_TMPDIR/NAME`, emptied: a test's own folder, fresh on every run.
pub fn fresh_tmp_dir(name: &str) -> std::path::PathBuf {
    let root = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&root);
    root
}
