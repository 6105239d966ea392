//! `roadctx serve` without a site and without lane fields learns its lane map from the
//! traffic; started again on its store it learns the map from the stored history first, so
//! the lane built-ins work from the first record instead of after 600 new moving positions.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::path::Path;
use std::process::Command;

use serve_support::*;

/// The standard lane-change rule, without its tests (their fixtures are not copied).
fn lane_rule() -> String {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("rules/lane_crossing.rules"),
    )
    .unwrap();
    text[..text.find("\ntest ").unwrap()].to_string()
}

/// The fixture's lines before (`before`) or from 21 s on: six vehicles, `lc-1` changing
/// lanes at about 22 s.
fn fixture(before: bool) -> String {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("rules/fixtures/lane_change.jsonl"),
    )
    .unwrap();
    let mut out = String::new();
    for l in text.lines() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        let s: f64 = v["ts"].as_str().unwrap()[17..23].parse().unwrap();
        if (s < 21.0) == before {
            out.push_str(l);
            out.push('\n');
        }
    }
    out
}

/// The objects of the daemon's `lane_crossing` events.
fn lane_changes(http: u16) -> Vec<String> {
    let (status, body) = get(http, "/api/v1/events?rule=lane_crossing").unwrap();
    assert_eq!(status, 200, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    let list = v["events"]
        .as_array()
        .or(v.as_array())
        .cloned()
        .unwrap_or_default();
    list.iter()
        .flat_map(|e| e["objects"].as_array().cloned().unwrap_or_default())
        .filter_map(|o| o.as_str().map(str::to_string))
        .collect()
}

/// Runs a daemon on `dir/db`, sends the fixture from 21 s on and returns the lane changes
/// it reports, with its log.
fn changes_after_start(dir: &Path) -> (Vec<String>, String) {
    let (daemon, tcp, http) = api_daemon(dir, &lane_rule());
    send_with_acks(tcp, &fixture(false));
    // the change is confirmed at about 22.4 s of data; the last frame is held until the
    // source has been silent for 3 s
    let mut found = Vec::new();
    wait_until(8, || {
        found = lane_changes(http);
        !found.is_empty()
    });
    drop(daemon);
    let log = std::fs::read_to_string(dir.join("serve.log")).unwrap_or_default();
    (found, log)
}

#[test]
fn a_daemon_started_again_learns_its_lanes_from_the_stored_history() {
    let dir = tempdir("serve-lanes-history");
    let before = dir.join("before.jsonl");
    std::fs::write(&before, fixture(true)).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["ingest", "--db"])
        .arg(dir.join("db"))
        .arg(&before)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (found, log) = changes_after_start(&dir);
    assert!(
        log.contains("lane maps learned from"),
        "the daemon did not say it learned lanes from the store: {log}"
    );
    assert_eq!(found, vec!["lc-1".to_string()], "{log}");
}

#[test]
fn without_history_the_first_seconds_have_no_lane_map() {
    // the control: the same records on an empty store; the map needs 600 moving positions
    // (10 s of this traffic), so the change 1.4 s in is not seen
    let dir = tempdir("serve-lanes-fresh");
    let (found, log) = changes_after_start(&dir);
    assert!(found.is_empty(), "{found:?}: {log}");
    assert!(!log.contains("lane maps learned from"), "{log}");
}
