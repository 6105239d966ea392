//! `roadctx bench …`: measurement verbs. `configs` is the configuration study, `authoring`
//! times `check` and the language server, `store` the store as its history grows.

use clap::Subcommand;

use super::{bench_authoring, bench_configs, bench_store};

/// Benchmarks and studies.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: BenchCommand,
}

/// Which study.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// The configuration study (paper Tables 3–4): mAP per context, latency, memory, energy.
    Configs(bench_configs::Args),
    /// How fast `check` and the language server answer on large rule files.
    Authoring(bench_authoring::Args),
    /// The store at a unit's scale: open time, memory and history queries as history grows.
    Store(bench_store::Args),
}

/// Runs the chosen study.
pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.command {
        BenchCommand::Configs(c) => bench_configs::run(c),
        BenchCommand::Authoring(c) => bench_authoring::run(c),
        BenchCommand::Store(c) => bench_store::run(c),
    }
}
