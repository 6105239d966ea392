//! `roadctx check [PATHS...]`: parse and check rule files (names, types, units, parameter
//! ranges, horizons, unused parameters, names unique across the files), then load each file
//! as `replay` and the daemon would: its site file read and validated (lanes, topology,
//! zones) and every zone a rule names found in it. Directories are searched for `*.rules`.
//! Exit 0 when no file has an error, 1 otherwise.

use std::io::IsTerminal;
use std::path::PathBuf;

/// Arguments of `roadctx check`.
#[derive(clap::Args)]
pub struct Args {
    /// Rule files, or directories searched for `*.rules` (default: `rules`, or the standard
    /// rules built into roadctx when there is no `rules` folder here).
    paths: Vec<PathBuf>,
    /// How diagnostics are printed: `human` (stderr) or `json` (one object per line, stdout).
    #[arg(long, value_enum, default_value_t = ErrorFormat::Human)]
    error_format: ErrorFormat,
    /// Treat warnings as errors.
    #[arg(long)]
    deny_warnings: bool,
}

/// Diagnostic output formats.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ErrorFormat {
    /// For people: the source line underlined, with `help:`.
    Human,
    /// One JSON object per diagnostic.
    Json,
}

/// Runs `roadctx check`.
pub fn run(a: Args) -> anyhow::Result<i32> {
    // held until the end: a temporary folder of standard rules is removed when it drops
    let std_dir;
    let paths = if a.paths.is_empty() {
        std_dir = super::std_rules::RulesDir::resolve(None)?;
        vec![std_dir.path.clone()]
    } else {
        a.paths
    };
    let report = roadctx::flow::check::check_paths(&paths)?;
    let (errors, warnings) = (report.errors, report.warnings);
    match a.error_format {
        ErrorFormat::Human => {
            eprint!(
                "{}",
                report
                    .diagnostics
                    .render_human(std::io::stderr().is_terminal())
            );
            for p in &report.load_problems {
                eprintln!("error: `{}`: {}: {}", p.file, p.what, p.message);
            }
            eprintln!(
                "checked {} file{}: {errors} error{}, {warnings} warning{}",
                report.files,
                plural(report.files),
                plural(errors),
                plural(warnings)
            );
        }
        ErrorFormat::Json => print!("{}", report.json_lines()),
    }
    Ok(i32::from(errors > 0 || (a.deny_warnings && warnings > 0)))
}

fn plural(n: usize) -> &'static str {
    if n == 1 {
        ""
    } else {
        "s"
    }
}
