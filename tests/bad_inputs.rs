//! The bad-input corpus (`tests/bad_inputs/files`, made by `make_corpus.py`): every
//! malformed file gets a clear error that names it (and the line where the format has
//! lines), never a panic, and the valid records around a bad record line are kept.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

#[derive(serde::Deserialize)]
struct Case {
    file: String,
    args: Vec<String>,
    expect: Vec<String>,
    exit_nonzero: bool,
}

fn corpus() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/bad_inputs")
}

/// What goes wrong when the store's records are read back after an ingest that kept the two
/// good lines: every reader (`query` as table, csv and json, `export`) must succeed and
/// return both.
fn read_back(db: &Path, out: &Path) -> Vec<String> {
    let mut why = Vec::new();
    for format in ["table", "csv", "json"] {
        let q = Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .args(["query", "--format", format, "--db"])
            .arg(db)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&q.stdout);
        let rows = text
            .lines()
            .filter(|l| l.contains("v1") || l.contains("v2"))
            .count();
        if !q.status.success() || rows != 2 {
            why.push(format!(
                "`query --format {format}` exit {:?}, {rows} good records: {}",
                q.status.code(),
                String::from_utf8_lossy(&q.stderr).trim()
            ));
        }
    }
    let e = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["export", "--db"])
        .arg(db)
        .arg(out)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&e.stdout).to_string() + &String::from_utf8_lossy(&e.stderr);
    if !e.status.success() || !text.contains("exported 2 records") {
        why.push(format!(
            "`export` exit {:?}: {}",
            e.status.code(),
            text.trim()
        ));
    }
    why
}

#[test]
fn every_bad_input_gets_a_clear_error_and_no_panic() {
    let cases: Vec<Case> =
        serde_json::from_str(&std::fs::read_to_string(corpus().join("cases.json")).unwrap())
            .unwrap();
    assert!(
        cases.len() >= 50,
        "the corpus must hold at least 50 files, has {}",
        cases.len()
    );
    let scratch = std::env::temp_dir().join(format!("roadctx-bad-{}", std::process::id()));
    let mut failures = Vec::new();
    for (i, c) in cases.iter().enumerate() {
        let file = corpus().join("files").join(&c.file);
        let db = scratch.join(format!("db{i}"));
        let args: Vec<String> = c
            .args
            .iter()
            .map(|a| {
                a.replace("{file}", &file.display().to_string())
                    .replace("{db}", &db.display().to_string())
            })
            .collect();
        let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .args(&args)
            .output()
            .unwrap();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        let mut why = Vec::new();
        match out.status.code() {
            None => why.push("killed by a signal".to_string()),
            Some(101) => why.push("exit code 101 (a panic)".to_string()),
            Some(0) if c.exit_nonzero => why.push("exit code 0 for a bad file".to_string()),
            _ => {}
        }
        if text.contains("panicked") {
            why.push("panicked".into());
        }
        if !text.contains(&c.file) {
            why.push(format!("the message does not name `{}`", c.file));
        }
        for e in &c.expect {
            if !text.contains(e.as_str()) {
                why.push(format!("missing `{e}`"));
            }
        }
        if c.file.starts_with("rec_") && !c.file.ends_with(".gz") {
            // the good lines before and after the bad one are kept
            let q = Command::new(env!("CARGO_BIN_EXE_roadctx"))
                .args(["query", "--count", "--db"])
                .arg(&db)
                .output()
                .unwrap();
            let n = String::from_utf8_lossy(&q.stdout).trim().to_string();
            if n != "2" {
                why.push(format!("{n} records kept, expected the 2 good ones"));
            }
            why.extend(read_back(&db, &scratch.join(format!("export{i}"))));
        }
        if !why.is_empty() {
            let short: String = text.chars().take(400).collect();
            failures.push(format!(
                "{}: {}\n    output: {short}",
                c.file,
                why.join("; ")
            ));
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
    assert!(
        failures.is_empty(),
        "{} of {} bad inputs mishandled:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}
