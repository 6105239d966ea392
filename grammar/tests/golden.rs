//! Golden files. `tests/ok/*.rules` must check clean; their tree (with spans), horizons and
//! warnings are compared with `*.ast.json`, and `fmt` must be idempotent and keep the tree.
//! `tests/err/*.rules` start with `// expect: CODE...`; checking must report those codes, and
//! the rendered diagnostics are compared with `*.stderr`. Every diagnostic code has a case.
//! Run with `BLESS=1` to (re)write the snapshots after reviewing a change.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_grammar::check::{check_file_with, CheckOptions, CheckedFile};
use roadctx_grammar::diag::{Code, Diagnostics};
use roadctx_grammar::{format_file, parse_str};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

fn bless() -> bool {
    std::env::var_os("BLESS").is_some()
}

fn cases(dir: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "rules"))
        .collect();
    v.sort();
    v
}

fn check(path: &Path, root: &str) -> Result<CheckedFile, Diagnostics> {
    let opts = CheckOptions {
        rules_root: Some(PathBuf::from(root)),
    };
    check_file_with(path, &opts)
}

/// Compares `actual` with the snapshot at `path` (or writes it under BLESS).
fn snapshot(path: &Path, actual: &str, failures: &mut Vec<String>) {
    if bless() {
        std::fs::write(path, actual).unwrap();
        return;
    }
    match std::fs::read_to_string(path) {
        Ok(expected) if expected == actual => {}
        Ok(expected) => failures.push(format!(
            "{} differs:\n--- expected\n{expected}\n--- actual\n{actual}",
            path.display()
        )),
        Err(_) => failures.push(format!(
            "{} is missing (run with BLESS=1):\n{actual}",
            path.display()
        )),
    }
}

#[test]
fn ok_cases() {
    let mut failures = Vec::new();
    let all = cases("tests/ok");
    assert!(all.len() >= 5, "too few ok cases");
    for path in all {
        let checked = match check(&path, "tests/ok") {
            Ok(c) => c,
            Err(d) => {
                failures.push(format!("{} should check clean:\n{}", path.display(), d));
                continue;
            }
        };
        let file = &checked.files[0];
        let rules: Vec<serde_json::Value> = checked
            .rules
            .iter()
            .map(|r| {
                serde_json::json!({
                    "rule": r.rule.name.name,
                    "horizon": r.horizon,
                    "params_used": r.params_used,
                })
            })
            .collect();
        let warnings: Vec<&str> = checked
            .warnings
            .items
            .iter()
            .map(|d| d.code.as_str())
            .collect();
        let snap = serde_json::json!({
            "rules": rules,
            "warnings": warnings,
            "params": checked.params,
            "ast": file,
        });
        let text = serde_json::to_string_pretty(&snap).unwrap() + "\n";
        snapshot(&path.with_extension("ast.json"), &text, &mut failures);

        // fmt keeps the meaning and is idempotent
        let once = format_file(file);
        let reparsed = match parse_str(&file.name, &once) {
            Ok(f) => f,
            Err(d) => {
                failures.push(format!(
                    "fmt output of {} does not parse:\n{d}\n{once}",
                    path.display()
                ));
                continue;
            }
        };
        if reparsed.items != file.items {
            failures.push(format!(
                "fmt changed the tree of {}:\n{once}",
                path.display()
            ));
        }
        if reparsed.comments.len() != file.comments.len() {
            failures.push(format!("fmt lost comments of {}:\n{once}", path.display()));
        }
        let twice = format_file(&reparsed);
        if twice != once {
            failures.push(format!(
                "fmt is not idempotent on {}:\n--- once\n{once}\n--- twice\n{twice}",
                path.display()
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

fn expected_codes(src: &str) -> Vec<String> {
    let first = src.lines().next().unwrap_or_default();
    first
        .strip_prefix("// expect:")
        .unwrap_or_else(|| panic!("first line must be `// expect: CODE...`, got `{first}`"))
        .split_whitespace()
        .map(str::to_string)
        .collect()
}

#[test]
fn err_cases() {
    let mut failures = Vec::new();
    let mut covered = BTreeSet::new();
    let all = cases("tests/err");
    assert!(
        all.len() >= 40,
        "at least 40 error cases, found {}",
        all.len()
    );
    for path in all {
        // (one case is not UTF-8 on purpose)
        let src = String::from_utf8_lossy(&std::fs::read(&path).unwrap()).into_owned();
        let want = expected_codes(&src);
        let diags = match check(&path, "tests/err") {
            Ok(c) => c.warnings,
            Err(d) => d,
        };
        let got: Vec<&str> = diags.items.iter().map(|d| d.code.as_str()).collect();
        for w in &want {
            if !got.contains(&w.as_str()) {
                failures.push(format!(
                    "{}: expected {w}, got {got:?}\n{}",
                    path.display(),
                    diags.render_human(false)
                ));
            }
            covered.insert(w.clone());
        }
        if got.is_empty() {
            failures.push(format!("{}: no diagnostic at all", path.display()));
        }
        let rendered = diags.render_human(false) + "---\n" + &diags.render_json();
        snapshot(&path.with_extension("stderr"), &rendered, &mut failures);
    }
    // codes exercised elsewhere: E0002 needs a file over 8 MiB (parse::tests covers it)
    let elsewhere = ["E0002"];
    for c in Code::ALL {
        if !covered.contains(c.as_str()) && !elsewhere.contains(&c.as_str()) {
            failures.push(format!("no error case covers {c} ({})", c.summary()));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

#[test]
fn standard_rules_check_clean_and_are_formatted() {
    let mut failures = Vec::new();
    let root = PathBuf::from("../rules");
    let files = roadctx_grammar::check::collect_rule_files(std::slice::from_ref(&root)).unwrap();
    assert!(files.len() >= 4, "standard rules missing: {files:?}");
    for (path, root) in files {
        let opts = CheckOptions {
            rules_root: Some(root),
        };
        match check_file_with(&path, &opts) {
            Ok(c) => {
                if !c.warnings.is_empty() {
                    failures.push(format!("{} has warnings:\n{}", path.display(), c.warnings));
                }
                let src = std::fs::read_to_string(&path).unwrap();
                let f = format_file(&c.files[0]);
                if f != src {
                    failures.push(format!(
                        "{} is not in canonical layout; fmt gives:\n{f}",
                        path.display()
                    ));
                }
            }
            Err(d) => failures.push(format!("{}:\n{d}", path.display())),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}
