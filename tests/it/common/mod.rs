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
