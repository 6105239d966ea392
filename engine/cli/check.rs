//! `roadctx check [PATHS...]`: parse and check rule files (names, types, units, parameter
//! ranges, horizons, unused parameters, names unique across the files), then load each file
//! as `replay` and the daemon would: its site file read and validated (lanes, topology,
//! zones) and every zone a rule names found in it. Directories are searched for `*.rules`.
//! Exit 0 when no file has an error, 1 otherwise.

use roadctx_grammar::check::{check_file_with, collect_rule_files, CheckOptions};
use roadctx_grammar::diag::{Diagnostics, Format};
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
    let files = collect_rule_files(&paths)?;
    let (mut errors, mut warnings) = (0, 0);
    let mut all = Diagnostics::new();
    let mut ok = Vec::new();
    let mut roots = Vec::new();
    for (file, root) in &files {
        let opts = CheckOptions {
            rules_root: Some(root.clone()),
        };
        let d = match check_file_with(file, &opts) {
            Ok(mut c) => {
                let w = std::mem::take(&mut c.warnings);
                ok.push(c);
                roots.push(root.clone());
                w
            }
            Err(d) => d,
        };
        errors += d.error_count();
        warnings += d.warning_count();
        all.extend(d);
    }
    // Names are unique within what one path loads (a folder, or a file), as `replay --rules`
    // and the daemon load it.
    let mut distinct = roots.clone();
    distinct.dedup();
    for root in distinct {
        let set: Vec<_> = ok
            .iter()
            .zip(&roots)
            .filter(|(_, r)| **r == root)
            .map(|(c, _)| c.clone())
            .collect();
        let d = roadctx_grammar::check::check_unique(&set);
        errors += d.error_count();
        all.extend(d);
    }
    // What the checker cannot see: the site file itself, and the zones rules name in it.
    let mut load_errors = Vec::new();
    for c in &ok {
        let file = c.files.first().map(|f| f.name.clone()).unwrap_or_default();
        if let Err(e) = roadctx::runtime::compile_checked(
            vec![c.clone()],
            None,
            &std::collections::BTreeMap::new(),
        ) {
            let what = match &e {
                roadctx::runtime::LoadError::Site(_) => "its site file is bad",
                _ => "it cannot be loaded",
            };
            load_errors.push((file, what, e.to_string()));
        }
    }
    errors += load_errors.len();
    match a.error_format {
        ErrorFormat::Human => {
            eprint!("{}", all.render_human(std::io::stderr().is_terminal()));
            for (file, what, e) in &load_errors {
                eprintln!("error: `{file}`: {what}: {e}");
            }
            eprintln!(
                "checked {} file{}: {errors} error{}, {warnings} warning{}",
                files.len(),
                plural(files.len()),
                plural(errors),
                plural(warnings)
            );
        }
        ErrorFormat::Json => {
            print!("{}", all.render(Format::Json));
            for (file, what, e) in &load_errors {
                println!(
                    "{}",
                    serde_json::json!({ "level": "error", "code": "load", "file": file, "message": format!("{what}: {e}") })
                );
            }
        }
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
