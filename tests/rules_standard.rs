//! The standard rules pass their own test blocks through `roadctx test`, and the runner can
//! fail: a wrong expectation gives expected vs actual with the margin and exit code 1.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

#[test]
fn the_standard_rules_pass_their_tests() {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["test", "--coverage", &format!("{ROOT}/rules")])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    let last = text.lines().last().unwrap();
    assert!(last.ends_with("passed, 0 failed"), "{last}");
    let passed: usize = last.split(' ').next().unwrap().parse().unwrap();
    assert!(passed >= 10, "{text}");
    assert!(text.contains("coverage: "), "{text}");
}

#[test]
fn a_wrong_expectation_fails_with_expected_actual_and_margin() {
    let dir = std::env::temp_dir().join(format!("roadctx-rules-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("fixtures")).unwrap();
    std::fs::copy(
        format!("{ROOT}/rules/fixtures/lane_change.jsonl"),
        dir.join("fixtures/lane_change.jsonl"),
    )
    .unwrap();
    for f in ["free_flow.jsonl", "lane_change_lanes.jsonl"] {
        std::fs::copy(
            format!("{ROOT}/rules/fixtures/{f}"),
            dir.join("fixtures").join(f),
        )
        .unwrap();
    }
    let src = std::fs::read_to_string(format!("{ROOT}/rules/lane_crossing.rules"))
        .unwrap()
        .replace("at 22.5 s ± 500 ms", "at 21 s ± 200 ms");
    std::fs::write(dir.join("lc.rules"), src).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .arg("test")
        .arg(dir.join("lc.rules"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(text.contains("FAIL "), "{text}");
    assert!(text.contains("expected `lane_crossing` to start at 21 s ± 0.2 s with { object: \"lc-1\", direction: \"right\" }; 0 matching starts"), "{text}");
    assert!(text.contains("actual: 1 start:"), "{text}");
    assert!(text.contains("at 21 s [lc-1]: condition 1"), "{text}");
    assert!(
        text.lines().last().unwrap() == "2 passed, 1 failed",
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
