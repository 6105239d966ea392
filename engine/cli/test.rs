//! `roadctx test`: runs the `test` blocks of rule files. One line per case (`ok` / `FAIL`),
//! each failure with the expected and actual events and the condition values compared with
//! their margin; `--coverage` lists rules and conditions no test exercised; the last line is
//! exactly `N passed, N failed`; exit 1 on any failure.

use std::path::PathBuf;

use roadctx::runtime::testing::{collect, run_file, Coverage};
use roadctx_grammar::check::{check_file_with, CheckOptions};

/// Run the rule unit tests.
#[derive(clap::Args)]
pub struct Args {
    /// Rule files or directories (default: `rules`, or the standard rules built into roadctx
    /// when there is no `rules` folder here).
    paths: Vec<PathBuf>,
    /// List rules and conditions that no test exercised.
    #[arg(long)]
    coverage: bool,
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    // held until the end: a temporary folder of standard rules is removed when it drops
    let std_dir;
    let paths = if a.paths.is_empty() {
        std_dir = super::std_rules::RulesDir::resolve(None)?;
        vec![std_dir.path.clone()]
    } else {
        a.paths
    };
    let files = collect(&paths)?;
    let (mut passed, mut failed) = (0usize, 0usize);
    let mut cov = Coverage::default();
    for (file, root) in files {
        let checked = match check_file_with(
            &file,
            &CheckOptions {
                rules_root: Some(root),
            },
        ) {
            Ok(c) => c,
            Err(d) => {
                eprint!("{}", d.render_human(false));
                println!("FAIL {}: the rule file has errors", file.display());
                failed += 1;
                continue;
            }
        };
        for r in run_file(&checked, &mut cov) {
            match r {
                Ok(c) if c.passed() => {
                    passed += 1;
                    println!("ok   {} :: {} ({} expectations)", c.file, c.name, c.expects);
                }
                Ok(c) => {
                    failed += 1;
                    println!("FAIL {} :: {}", c.file, c.name);
                    for f in &c.failures {
                        println!("    {f}");
                    }
                }
                Err(e) => {
                    failed += 1;
                    println!("FAIL {e}");
                }
            }
        }
    }
    if a.coverage {
        let gaps = cov.gaps();
        let conds: usize = cov.rules.values().map(|(_, c)| c.len()).sum();
        println!(
            "coverage: {} rules, {} conditions; {} gaps",
            cov.rules.len(),
            conds,
            gaps.len()
        );
        for g in gaps {
            println!("  not exercised: {g}");
        }
    }
    println!("{passed} passed, {failed} failed");
    Ok(if failed > 0 { 1 } else { 0 })
}
