//! `roadctx lsp`: the rule language's server over stdio ([`roadctx::lsp`]); an editor starts
//! it (see `editors/README.md`).

/// Serve the Language Server Protocol on stdin/stdout.
#[derive(clap::Args)]
pub struct Args {
    /// Accepted for editors that pass it (stdio is the only transport).
    #[arg(long)]
    stdio: bool,
}

/// Runs the verb.
pub fn run(_a: Args) -> anyhow::Result<i32> {
    roadctx::lsp::run_stdio()?;
    Ok(0)
}
