//! One module per subcommand: each has `Args` (clap) and `run(Args) -> anyhow::Result<()>`.

pub mod batch;
pub mod bench_accuracy;
pub mod common;
pub mod demo;
pub mod eval;
pub mod flow;
pub mod gen_pairs;
pub mod info;
pub mod interpolate;
pub mod landmarks;
pub mod plan_args;
pub mod register;
pub mod render;
pub mod train;
pub mod transfer;
