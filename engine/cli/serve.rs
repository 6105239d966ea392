//! `roadctx serve --config roadctx.toml`: the roadside-unit daemon (see `roadctx::serve`).
//! Runs until SIGTERM or SIGINT, then drains the feeds, flushes the store and exits 0.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context as _;
use roadctx::serve::{self, config::Config};

/// Arguments of `roadctx serve`.
#[derive(clap::Args)]
pub struct Args {
    /// The configuration file (see `deploy/roadctx.toml`).
    #[arg(long, default_value = "roadctx.toml")]
    config: PathBuf,
    /// Check the configuration and exit.
    #[arg(long)]
    check_config: bool,
    /// Start even when the rules folder holds no rule that loads (as `[rules]
    /// allow_no_rules = true`); `/health` says `degraded` meanwhile.
    #[arg(long)]
    allow_no_rules: bool,
}

/// Runs `roadctx serve`.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let mut cfg = Config::load(&a.config)?;
    if let Some(r) = cfg.rules.as_mut() {
        r.allow_no_rules |= a.allow_no_rules;
    }
    if a.check_config {
        cfg.check_files()?;
        eprintln!("configuration `{}` is valid", a.config.display());
        return Ok(0);
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, stop.clone())
            .with_context(|| format!("cannot install the handler for signal {sig}"))?;
    }
    let runtime: Arc<dyn roadctx::flow::rules::EvaluatorFactory> =
        Arc::new(roadctx::flow::runtime::RuntimeFactory {
            // live input: a unit that stops sending has its objects aged out
            silent_after: Some(roadctx::flow::runtime::SILENT_AFTER),
            budget_steps: cfg.rules.as_ref().map(|r| r.eval_budget_steps),
            site: cfg.rules.as_ref().and_then(|r| r.site.clone()),
            ..Default::default()
        });
    serve::run(cfg, Some(runtime), stop, |_| {})?;
    Ok(0)
}
