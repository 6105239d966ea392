//! `roadctx fmt [--check] [PATHS...]`: rewrite rule files in the canonical layout (comments
//! kept). With `--check`, change nothing and exit 1 when a file would change.

use roadctx_grammar::check::collect_rule_files;
use roadctx_grammar::format_str;
use std::io::IsTerminal;
use std::path::PathBuf;

/// Arguments of `roadctx fmt`.
#[derive(clap::Args)]
pub struct Args {
    /// Rule files, or directories searched for `*.rules` (default: `rules`).
    paths: Vec<PathBuf>,
    /// Report files that are not formatted instead of rewriting them.
    #[arg(long)]
    check: bool,
}

/// Runs `roadctx fmt`.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let paths = if a.paths.is_empty() {
        vec![PathBuf::from("rules")]
    } else {
        a.paths
    };
    let mut failed = false;
    for (file, _) in collect_rule_files(&paths)? {
        let name = file.display().to_string();
        let src = match roadctx_grammar::check::read_rule_text(&file) {
            Ok(s) => s,
            Err(d) => {
                eprint!("{}", d.render_human(std::io::stderr().is_terminal()));
                failed = true;
                continue;
            }
        };
        let formatted = match format_str(&name, &src) {
            Ok(f) => f,
            Err(d) => {
                eprint!("{}", d.render_human(std::io::stderr().is_terminal()));
                failed = true;
                continue;
            }
        };
        if formatted == src {
            continue;
        }
        if a.check {
            println!("would reformat {name}");
            failed = true;
        } else {
            std::fs::write(&file, formatted)
                .map_err(|e| anyhow::anyhow!("cannot write `{name}`: {e}"))?;
            println!("formatted {name}");
        }
    }
    Ok(i32::from(failed))
}
