//! Diagnostics for ground-truth experiments, one tool with a shared pair loader and scorer
//! (`pair.rs`):
//!
//! ```sh
//! cargo run --release -p stablescore-pipeline --example diagnose -- COMMAND ARGS...
//! ```
//!
//! | command | arguments | what it tells |
//! |---|---|---|
//! | `flow-accuracy` | `PAIR_DIR [REG_DIR]` | how right the 2D model's flows are, per view; with a registration, split between vertices it got right and wrong |
//! | `error-parts` | `PAIRS_DIR BATCH_DIR` | where on the body the error sits (template-connectivity sources) |
//! | `patch-fit` | `PAIRS_DIR BATCH_DIR [KEY=VALUE ...]` | the patch fit on finished registrations (e.g. of `--no-patch-fit`), for its settings |
//! | `trilaterate` | `PAIR_DIR [ANCHORS] [NEAR]` | how well geodesic trilateration places vertices from true anchors |
//! | `proposals` | `SOURCE TARGET gt.txt\|A.vts,B.vts` | the intrinsic orientation proposals: each turn against the truth's, and its map's error |
//! | `spectral` | `SOURCE TARGET REG_DIR gt.txt\|A.vts,B.vts` | the spectral refinement of a finished registration, per basis and size |
//!
//! `PAIR_DIR` / `PAIRS_DIR` come from `gen-pairs`; `REG_DIR` / `BATCH_DIR` from `register`,
//! `batch` or `bench-accuracy --out`.

mod error_parts;
mod flow_accuracy;
mod pair;
mod patch_fit;
mod proposals;
mod spectral;
mod trilaterate;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (command, rest) = args.split_first().ok_or_else(|| {
        anyhow::anyhow!("usage: diagnose COMMAND ARGS... (see the file's header)")
    })?;
    match command.as_str() {
        "flow-accuracy" => flow_accuracy::run(rest),
        "error-parts" => error_parts::run(rest),
        "patch-fit" => patch_fit::run(rest),
        "trilaterate" => trilaterate::run(rest),
        "spectral" => spectral::run(rest),
        "proposals" => proposals::run(rest),
        other => anyhow::bail!(
            "unknown command {other:?}: flow-accuracy, error-parts, patch-fit, trilaterate, spectral or proposals"
        ),
    }
}
