//! What `roadctx check` finds in rule files: the checker's diagnostics (names, types, units,
//! ranges, horizons, names unique within what one path loads), then each file loaded as
//! `replay` and the daemon load it (its site file read, the zones its rules name found). The
//! CLI prints the report; the Python bindings hand it over as objects.

use std::collections::BTreeMap;
use std::path::PathBuf;

use roadctx_grammar::check::{check_file_with, collect_rule_files, CheckOptions};
use roadctx_grammar::diag::{Diagnostics, Format};

/// A file that passed the checker but cannot be loaded.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadProblem {
    /// The rule file.
    pub file: String,
    /// What is wrong with it, in short (`its site file is bad`).
    pub what: &'static str,
    /// The loader's message.
    pub message: String,
}

/// The findings of a check.
#[derive(Debug, Default)]
pub struct CheckReport {
    /// Rule files found.
    pub files: usize,
    /// The checker's diagnostics, errors and warnings, with their sources.
    pub diagnostics: Diagnostics,
    /// Files that passed the checker but cannot be loaded (each one error).
    pub load_problems: Vec<LoadProblem>,
    /// Errors, load problems included.
    pub errors: usize,
    /// Warnings.
    pub warnings: usize,
}

impl CheckReport {
    /// One JSON object per line, as `roadctx check --error-format json` prints them.
    pub fn json_lines(&self) -> String {
        let mut out = self.diagnostics.render(Format::Json);
        for p in &self.load_problems {
            out.push_str(
                &serde_json::json!({
                    "level": "error",
                    "code": "load",
                    "file": p.file,
                    "message": format!("{}: {}", p.what, p.message),
                })
                .to_string(),
            );
            out.push('\n');
        }
        out
    }
}

/// Checks the rule files at `paths` (files, or directories searched for `*.rules`).
pub fn check_paths(paths: &[PathBuf]) -> std::io::Result<CheckReport> {
    let files = collect_rule_files(paths)?;
    let mut report = CheckReport {
        files: files.len(),
        ..CheckReport::default()
    };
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
        report.errors += d.error_count();
        report.warnings += d.warning_count();
        report.diagnostics.extend(d);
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
        report.errors += d.error_count();
        report.diagnostics.extend(d);
    }
    // What the checker cannot see: the site file itself, and the zones rules name in it.
    for c in &ok {
        let file = c.files.first().map(|f| f.name.clone()).unwrap_or_default();
        if let Err(e) = crate::runtime::compile_checked(vec![c.clone()], None, &BTreeMap::new()) {
            let what = match &e {
                crate::runtime::LoadError::Site(_) => "its site file is bad",
                _ => "it cannot be loaded",
            };
            report.load_problems.push(LoadProblem {
                file,
                what,
                message: e.to_string(),
            });
        }
    }
    report.errors += report.load_problems.len();
    Ok(report)
}
