//! Rule names and parameters are unique across the files one `--rules` path loads: `check`
//! and `replay` of a folder where two files define one rule or one parameter fail naming both
//! places, while one file included by two others is one definition.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod scratch;

use std::path::PathBuf;
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn dir(tag: &str, files: &[(&str, &str)]) -> scratch::Scratch {
    let d = scratch::Scratch::new(&format!("names-{tag}"));
    for (name, text) in files {
        std::fs::write(d.join(name), text).unwrap();
    }
    d
}

const QUEUE_A: &str = "param hold: duration = 3 s in [1 s, 10 s]\n\nrule queue {\n  match o: object(vehicle)\n  when for hold { o.speed_mps < 0.5 m/s }\n  emit queue { object: o.object }\n}\n";
const QUEUE_B: &str = "param hold: duration = 5 s\n\nrule queue {\n  match o: object(vehicle)\n  when for hold { o.speed_mps < 1 m/s }\n  emit queue { object: o.object }\n}\n";

fn roadctx(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn two_files_defining_one_rule_and_one_parameter_fail_naming_both_places() {
    let d = dir("clash", &[("a.rules", QUEUE_A), ("b.rules", QUEUE_B)]);
    let (a, b) = (d.join("a.rules"), d.join("b.rules"));
    let (code, err) = roadctx(&["check", d.to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    // The help text wraps at the terminal width: compare with whitespace collapsed.
    let flat = err.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("E0110"), "{err}");
    assert!(
        flat.contains("rule `queue` is defined in two files"),
        "{err}"
    );
    assert!(flat.contains("E0111"), "{err}");
    assert!(
        flat.contains("parameter `hold` is declared in two files"),
        "{err}"
    );
    assert!(
        flat.contains(&format!("{}:3:6", b.display())),
        "second place: {err}"
    );
    assert!(
        flat.contains(&format!("first defined at {}:3:6", a.display())),
        "first place: {err}"
    );
    assert!(
        flat.contains(&format!("first declared at {}:1:7", a.display())),
        "{err}"
    );

    let records = d.join("r.jsonl");
    std::fs::write(
        &records,
        "{\"ts\":\"2026-01-15T08:00:00Z\",\"object\":\"a\",\"class\":\"car\",\"lat\":48.1,\"lon\":11.5}\n",
    )
    .unwrap();
    let db = d.join("db");
    let (code, err) = roadctx(&[
        "replay",
        "--rules",
        d.to_str().unwrap(),
        "--db",
        db.to_str().unwrap(),
        records.to_str().unwrap(),
    ]);
    assert_ne!(code, 0, "{err}");
    assert!(
        err.contains("rule `queue` is defined in two files"),
        "{err}"
    );
}

#[test]
fn one_included_file_reached_from_two_files_is_one_definition() {
    let common = "param hold: duration = 3 s\n";
    let a = "include \"common.rules\"\n\nrule slow_a {\n  match o: object(vehicle)\n  when for hold { o.speed_mps < 0.5 m/s }\n  emit slow_a { object: o.object }\n}\n";
    let b = "include \"common.rules\"\n\nrule slow_b {\n  match o: object(vehicle)\n  when for hold { o.speed_mps < 1 m/s }\n  emit slow_b { object: o.object }\n}\n";
    let d = dir(
        "include",
        &[("common.rules", common), ("a.rules", a), ("b.rules", b)],
    );
    let (code, err) = roadctx(&["check", d.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn the_standard_rules_folder_is_exactly_the_standard_set() {
    // The benchmark's contract rules live in bench/, not in the default rules folder.
    let (code, err) = roadctx(&["check", &format!("{ROOT}/rules")]);
    assert_eq!(code, 0, "{err}");
    assert!(!PathBuf::from(format!("{ROOT}/rules/bench")).exists());
    let (code, err) = roadctx(&["check", &format!("{ROOT}/bench/contract.rules")]);
    assert_eq!(code, 0, "{err}");
}
