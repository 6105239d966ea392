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

/// `roadctx run` over a scene with a truncated camera image: that frame is skipped with a
/// message naming the frame and the file, the others are perceived and stored (live, the
/// frames before it give exactly the records a clean run gives; on a recorded run the
/// background model's look-ahead stops at the bad frame instead of failing its
/// neighbours), and the exit status is 1.
#[test]
fn a_malformed_sensor_file_skips_its_frame_and_keeps_the_rest() {
    let dir = std::env::temp_dir().join(format!("roadctx-bad-frame-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let scene = dir.join("scene");
    let synth = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["synth", "--frames", "10", "--scale", "0.25", "--out"])
        .arg(&scene)
        .output()
        .unwrap();
    assert!(
        synth.status.success(),
        "{}",
        String::from_utf8_lossy(&synth.stderr)
    );
    let rules = Path::new(env!("CARGO_MANIFEST_DIR")).join("rules");
    let run = |db: &Path, live: bool| {
        Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .arg("run")
            .args(live.then_some("--live"))
            .arg(&scene)
            .arg("--rules")
            .arg(&rules)
            .arg("--db")
            .arg(db)
            .arg("--frames-out")
            .arg(dir.join("annotated"))
            .output()
            .unwrap()
    };
    let records = |db: &Path| -> Vec<String> {
        let q = Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .args(["query", "--format", "json", "--db"])
            .arg(db)
            .output()
            .unwrap();
        assert!(q.status.success(), "{}", String::from_utf8_lossy(&q.stderr));
        String::from_utf8_lossy(&q.stdout)
            .lines()
            .map(str::to_string)
            .collect()
    };
    let clean = run(&dir.join("clean.db"), true);
    assert!(
        clean.status.success(),
        "{}",
        String::from_utf8_lossy(&clean.stderr)
    );
    let before = |lines: &[String]| -> Vec<String> {
        // frames 0 to 5 (08:00:00.000 to 08:00:00.500), before the bad frame 6; tracks are
        // confirmed from frame 4 on, so the first frames have no records
        let mut v: Vec<String> = lines
            .iter()
            .filter(|l| {
                l.split_once("T08:00:00.")
                    .and_then(|(_, rest)| rest.chars().next())
                    .is_some_and(|d| d < '6')
            })
            .cloned()
            .collect();
        v.sort();
        v
    };
    let clean_records = records(&dir.join("clean.db"));
    assert!(
        !before(&clean_records).is_empty(),
        "the clean run stored no early records"
    );

    let image = scene.join("image_2/000006.png");
    let bytes = std::fs::read(&image).unwrap();
    std::fs::write(&image, &bytes[..bytes.len() / 3]).unwrap();
    let bad = run(&dir.join("bad.db"), true);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    let stdout = String::from_utf8_lossy(&bad.stdout);
    assert_eq!(
        bad.status.code(),
        Some(1),
        "stderr: {stderr}\nstdout: {stdout}"
    );
    assert!(
        stderr.contains("frame 000006 skipped") && stderr.contains("000006.png"),
        "no message naming the frame and the file: {stderr}"
    );
    assert!(
        stdout.contains("1 skipped"),
        "the summary does not count it: {stdout}"
    );
    let bad_records = records(&dir.join("bad.db"));
    assert_eq!(
        before(&bad_records),
        before(&clean_records),
        "the frames before the bad one were not kept as a clean run keeps them"
    );
    assert!(
        bad_records.iter().any(|l| l.contains("T08:00:00.9")),
        "the frames after the bad one were not perceived"
    );
    let recorded = run(&dir.join("recorded.db"), false);
    let stdout = String::from_utf8_lossy(&recorded.stdout);
    assert_eq!(recorded.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("1 skipped"),
        "a recorded run skips more than the bad frame: {stdout}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
