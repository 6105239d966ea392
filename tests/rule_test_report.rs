//! `roadctx test` from the outside: its JUnit XML (read back by Python's `xml.etree`, an
//! independent parser) and JSON reports of a passing and a failing test block, and coverage
//! of the conditions nested inside temporal operators and object sets.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod scratch;

use std::io::Write;

use std::process::{Command, Stdio};

fn dir(tag: &str, files: &[(&str, &str)]) -> scratch::Scratch {
    let d = scratch::Scratch::new(&format!("test-report-{tag}"));
    for (name, text) in files {
        std::fs::write(d.join(name), text).unwrap();
    }
    d
}

/// Exit code and stdout of `roadctx ARGS`.
fn roadctx(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8(out.stdout).unwrap(),
    )
}

const SLOW: &str = r#"rule slow {
  match o: object(vehicle)
  when o.speed_mps < 1 m/s
  emit slow { object: o.object }
}

test "a slow car <fires> & \"starts\"" {
  at 0 s {
    object "a" { class: "car", lat: 48.1, lon: 11.5, speed_mps: 0.5 }
  }
  expect fired slow with { object: "a" }
}

test "a fast car fires" {
  at 0 s {
    object "a" { class: "car", lat: 48.1, lon: 11.5, speed_mps: 5 }
  }
  expect fired slow
  expect not fired slow
}
"#;

const FAST: &str = r#"rule fast {
  match o: object(vehicle)
  when o.speed_mps > 10 m/s
}

test "a fast car" {
  at 0 s {
    object "b" { class: "car", lat: 48.1, lon: 11.5, speed_mps: 20 }
  }
  expect fired fast
}
"#;

/// The structure of a JUnit document as `xml.etree` reads it, as JSON.
fn parse_junit(xml: &str) -> serde_json::Value {
    let script = r#"
import json, sys
import xml.etree.ElementTree as ET
root = ET.fromstring(sys.stdin.buffer.read())
def counts(e):
    return {k: int(e.get(k)) for k in ("tests", "failures", "errors")}
out = {"tag": root.tag, **counts(root), "suites": []}
for s in root:
    cases = []
    for c in s:
        cases.append({
            "tag": c.tag,
            "name": c.get("name"),
            "classname": c.get("classname"),
            "failures": [{"message": f.get("message"), "text": f.text} for f in c.findall("failure")],
            "errors": [f.get("message") for f in c.findall("error")],
        })
    out["suites"].append({"tag": s.tag, "name": s.get("name"), **counts(s), "cases": cases})
print(json.dumps(out))
"#;
    let mut child = Command::new("python3")
        .args(["-c", script])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 is needed to read the JUnit XML back (apt-get install python3)");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(xml.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "not well-formed XML:\n{xml}");
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn junit_has_a_testsuite_per_file_and_a_testcase_per_test_block() {
    let d = dir("junit", &[("a_slow.rules", SLOW), ("b_fast.rules", FAST)]);
    let (code, xml) = roadctx(&["test", "--format", "junit", d.to_str().unwrap()]);
    assert_eq!(code, 1, "{xml}");
    assert!(xml.starts_with("<?xml"), "{xml}");
    let doc = parse_junit(&xml);
    assert_eq!(doc["tag"], "testsuites");
    assert_eq!(
        (&doc["tests"], &doc["failures"], &doc["errors"]),
        (&3.into(), &1.into(), &0.into()),
        "{doc}"
    );
    let suites = doc["suites"].as_array().unwrap();
    assert_eq!(suites.len(), 2, "{doc}");
    let slow = &suites[0];
    assert!(
        slow["name"].as_str().unwrap().ends_with("a_slow.rules"),
        "{slow}"
    );
    assert_eq!((&slow["tests"], &slow["failures"]), (&2.into(), &1.into()));
    let cases = slow["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 2);
    assert_eq!(cases[0]["tag"], "testcase");
    assert_eq!(cases[0]["name"], "a slow car <fires> & \"starts\"");
    assert_eq!(cases[0]["failures"].as_array().unwrap().len(), 0);
    assert_eq!(cases[1]["name"], "a fast car fires");
    let f = cases[1]["failures"].as_array().unwrap();
    assert_eq!(f.len(), 1, "{cases:?}");
    assert_eq!(
        f[0]["message"], "expected `slow` to start; 0 matching starts",
        "{f:?}"
    );
    assert!(
        f[0]["text"]
            .as_str()
            .unwrap()
            .contains("actual: no event of this rule started"),
        "{f:?}"
    );
    let fast = &suites[1];
    assert!(fast["name"].as_str().unwrap().ends_with("b_fast.rules"));
    assert_eq!((&fast["tests"], &fast["failures"]), (&1.into(), &0.into()));
}

#[test]
fn junit_reports_a_rule_file_that_does_not_check_as_an_error() {
    let d = dir(
        "junit-err",
        &[("bad.rules", "rule r { when o.speed_mps < 1 }\n")],
    );
    let (code, xml) = roadctx(&["test", "--format", "junit", d.to_str().unwrap()]);
    assert_eq!(code, 1, "{xml}");
    let doc = parse_junit(&xml);
    assert_eq!(
        (&doc["tests"], &doc["errors"]),
        (&1.into(), &1.into()),
        "{doc}"
    );
    let case = &doc["suites"][0]["cases"][0];
    assert_eq!(case["errors"][0], "the rule file has errors", "{doc}");
}

#[test]
fn json_lists_every_file_test_and_failure() {
    let d = dir("json", &[("a_slow.rules", SLOW), ("b_fast.rules", FAST)]);
    let (code, out) = roadctx(&[
        "test",
        "--format",
        "json",
        "--coverage",
        d.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{out}");
    let doc: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(
        (&doc["passed"], &doc["failed"]),
        (&2.into(), &1.into()),
        "{doc}"
    );
    let files = doc["files"].as_array().unwrap();
    assert_eq!(files.len(), 2);
    assert!(files[0]["error"].is_null());
    let tests = files[0]["tests"].as_array().unwrap();
    assert_eq!(tests[0]["passed"], true);
    assert_eq!(tests[0]["expectations"], 1);
    assert_eq!(tests[1]["passed"], false);
    assert_eq!(tests[1]["expectations"], 2);
    let failures = tests[1]["failures"].as_array().unwrap();
    assert_eq!(failures.len(), 1, "{doc}");
    assert!(failures[0]
        .as_str()
        .unwrap()
        .starts_with("expected `slow` to start;"));
    // `fast` is never false in its one test
    let gaps = doc["coverage"]["gaps"].as_array().unwrap();
    assert!(
        gaps.iter().any(|g| g["rule"] == "fast"
            && g["gap"] == "never_false"
            && g["condition"] == "o.speed_mps > 10 m/s"
            && g["line"] == 3
            && g["column"] == 8),
        "{gaps:?}"
    );
}

#[test]
fn the_default_output_is_the_human_text() {
    let d = dir("human", &[("b_fast.rules", FAST)]);
    let (code, out) = roadctx(&["test", d.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}");
    assert!(out.starts_with("ok   "), "{out}");
    assert_eq!(out.lines().last(), Some("1 passed, 0 failed"), "{out}");
}

/// `for 1 s { a and b }` where `b` (the lane test) holds in every frame of the tests while
/// the speed test is seen both ways; and a quantifier whose inner comparison never fails.
const NESTED: &str = r#"rule held {
  match o: object(vehicle)
  when for 1 s { o.speed_mps < 1 m/s and o.lane == "L1" }
    and exists(x: object where x != o and x.speed_mps > 5 m/s) // a fast car beside
}

test "slow in L1 with a fast car beside" {
  every 100 ms from 0 s to 2 s {
    object "a" { class: "car", lat: 48.1, lon: 11.5, lane: "L1", speed_mps: 0.5 }
    object "b" { class: "car", lat: 48.1, lon: 11.5, lane: "L1", speed_mps: 9 }
  }
  expect fired held
}
"#;

#[test]
fn coverage_sees_the_comparisons_inside_temporal_operators_and_sets() {
    let d = dir("nested", &[("held.rules", NESTED)]);
    let (code, out) = roadctx(&["test", "--coverage", d.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}");
    let file = d.join("held.rules").display().to_string();
    let gap = |at: &str, text: &str, what: &str| {
        format!("  not exercised: {file}:{at}: rule `held`: `{text}` was never {what}")
    };
    let lines: Vec<&str> = out.lines().collect();
    // the inner `b` of `for { a and b }`
    assert!(
        lines.contains(&gap("3:42", "o.lane == \"L1\"", "false").as_str()),
        "{out}"
    );
    // the comparison inside the quantifier, evaluated per object of the set
    assert!(
        lines.contains(&gap("4:43", "x.speed_mps > 5 m/s", "false").as_str()),
        "{out}"
    );
    // `a` of `for { a and b }` was seen both ways (car `b` at 9 m/s): no gap for it
    assert!(!out.contains("`o.speed_mps < 1 m/s`"), "{out}");
    assert!(!out.contains("`x != o`"), "{out}");
    // a condition's text leaves out the comment after it
    assert!(
        lines.contains(
            &gap(
                "4:9",
                "exists(x: object where x != o and x.speed_mps > 5 m/s)",
                "false"
            )
            .as_str()
        ),
        "{out}"
    );
    assert!(
        out.contains("coverage: 1 rules, 6 conditions; 3 gaps"),
        "{out}"
    );
}
