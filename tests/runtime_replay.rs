//! `roadctx replay` end to end: events into the store and a JSONL file, byte-identical on a
//! second run, a malformed record reported with file:line and skipped without disturbing the
//! other objects, bad rules refused with the checker's diagnostics before anything is
//! evaluated, and the store's history re-evaluated without input files.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-replay-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn replay(dir: &std::path::Path, input: &str, tag: &str) -> (String, String) {
    let ev = dir.join(format!("{tag}.jsonl"));
    let out = bin()
        .args([
            "replay",
            "--rules",
            &format!("{ROOT}/rules/lane_crossing.rules"),
            "--db",
        ])
        .arg(dir.join(format!("db-{tag}")))
        .arg("--events")
        .arg(&ev)
        .arg(input)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (
        std::fs::read_to_string(ev).unwrap(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn replay_finds_the_lane_change_deterministically_and_stores_it() {
    let dir = tmp("det");
    let input = format!("{ROOT}/rules/fixtures/lane_change.jsonl");
    let (a, summary) = replay(&dir, &input, "a");
    let (b, _) = replay(&dir, &input, "b");
    assert_eq!(
        a, b,
        "two replays of the same input give byte-identical events"
    );
    let events: Vec<serde_json::Value> = a
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let starts: Vec<_> = events.iter().filter(|e| e["status"] == "start").collect();
    assert_eq!(starts.len(), 1, "{a}");
    assert_eq!(starts[0]["objects"][0], "lc-1");
    let id = starts[0]["id"].as_str().unwrap().to_string();
    let end = events
        .iter()
        .find(|e| e["status"] == "end")
        .expect("the event ends");
    assert_eq!(end["id"], id.as_str());
    assert!(
        summary.contains("2400 records in 400 frames (0 rejected)"),
        "{summary}"
    );
    // The store holds the event's latest state and links to its records.
    let store = roadctx::store::Store::open(dir.join("db-a"), &Default::default()).unwrap();
    let body: serde_json::Value =
        serde_json::from_slice(&store.event(&id).unwrap().unwrap()).unwrap();
    assert_eq!(body["status"], "end");
    // Ordered by its latest message's time, as the daemon and `roadctx run` store it, so the
    // same history gives the same `/api/v1/events` and export whichever verb wrote it.
    let rows = store.events_between(i64::MIN, i64::MAX).unwrap();
    let row = rows.iter().find(|r| r.0 == id).expect("one row per event");
    assert_eq!(row.1, end["ts_us"].as_i64().unwrap(), "{row:?}");
    assert_ne!(row.1, end["start_us"].as_i64().unwrap());
    let link = &body["records"][0];
    let q = roadctx::store::Query {
        from_us: link["ts_us"].as_i64(),
        to_us: link["ts_us"].as_i64().map(|t| t + 1),
        object: link["object"].as_str().map(str::to_string),
        ..Default::default()
    };
    assert_eq!(
        store.query(&q).unwrap().count(),
        1,
        "the linked record is in the store"
    );
    drop(store);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_malformed_line_is_reported_and_the_others_are_undisturbed() {
    let dir = tmp("bad");
    let good = std::fs::read_to_string(format!("{ROOT}/rules/fixtures/lane_change.jsonl")).unwrap();
    let mut lines: Vec<&str> = good.lines().collect();
    // Line 1201 becomes garbage, line 1498 loses its `lat`; both belong to other cars.
    assert!(!lines[1200].contains("lc-1") && !lines[1497].contains("lc-1"));
    lines[1200] = "{\"ts\": \"2026-01-15T08:00:20Z\", \"object\": ";
    let broken = lines[1497].replace("\"lat\"", "\"lat_typo\"");
    lines[1497] = &broken;
    let input = dir.join("input-bad.jsonl");
    std::fs::write(&input, lines.join("\n") + "\n").unwrap();
    let (bad, summary) = replay(&dir, input.to_str().unwrap(), "bad");
    assert!(summary.contains("input-bad.jsonl:1201: "), "{summary}");
    assert!(
        summary.contains("input-bad.jsonl:1498: missing required field `lat`"),
        "{summary}"
    );
    assert!(summary.contains("(2 rejected)"), "{summary}");
    let (good_ev, _) = replay(
        &dir,
        &format!("{ROOT}/rules/fixtures/lane_change.jsonl"),
        "good",
    );
    assert_eq!(
        bad, good_ev,
        "lc-1's lane change is found exactly as without the bad lines"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_file_of_many_bad_lines_shows_the_first_hundred_and_counts_the_rest() {
    let dir = tmp("many-bad");
    let good = std::fs::read_to_string(format!("{ROOT}/rules/fixtures/lane_change.jsonl")).unwrap();
    // 5,000 lines with a numeric `ts` before the good ones (a feed of epoch seconds)
    let mut text = String::new();
    for i in 0..5000 {
        text.push_str(&format!(
            "{{\"ts\": {}, \"object\": \"x\", \"lat\": 48.1, \"lon\": 11.5}}\n",
            1_768_464_000 + i
        ));
    }
    text.push_str(&good);
    let input = dir.join("many-bad.jsonl");
    std::fs::write(&input, text).unwrap();
    let (events, summary) = replay(&dir, input.to_str().unwrap(), "many");
    let shown = summary
        .lines()
        .filter(|l| l.contains("many-bad.jsonl:"))
        .count();
    assert_eq!(shown, 100, "{summary}");
    assert!(summary.contains("many-bad.jsonl:1: "), "{summary}");
    assert!(
        summary.contains("4900 more rejected line(s) not shown"),
        "{summary}"
    );
    assert!(summary.contains("(5000 rejected)"), "{summary}");
    let (good_ev, _) = replay(
        &dir,
        &format!("{ROOT}/rules/fixtures/lane_change.jsonl"),
        "good",
    );
    assert_eq!(events, good_ev, "the good lines give their events");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_rules_are_refused_before_evaluating() {
    let dir = tmp("rules");
    let rules = dir.join("bad.rules");
    std::fs::write(&rules, "rule r { match o: object when o.sped > 1 m/s }\n").unwrap();
    let ev = dir.join("ev.jsonl");
    let out = bin()
        .args(["replay", "--rules"])
        .arg(&rules)
        .arg("--db")
        .arg(dir.join("db"))
        .arg("--events")
        .arg(&ev)
        .arg(format!("{ROOT}/rules/fixtures/free_flow.jsonl"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("sped"), "{err}");
    assert!(err.contains("nothing was evaluated"), "{err}");
    assert!(!ev.exists(), "no events file is written");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn history_in_the_store_is_replayed_with_new_rules() {
    let dir = tmp("hist");
    let db = dir.join("db");
    let ok = bin()
        .args(["ingest", "--db"])
        .arg(&db)
        .arg(format!("{ROOT}/rules/fixtures/lane_change.jsonl"))
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let ev = dir.join("ev.jsonl");
    let out = bin()
        .args([
            "replay",
            "--rules",
            &format!("{ROOT}/rules/lane_crossing.rules"),
            "--db",
        ])
        .arg(&db)
        .arg("--events")
        .arg(&ev)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (from_files, _) = replay(
        &dir,
        &format!("{ROOT}/rules/fixtures/lane_change.jsonl"),
        "files",
    );
    assert_eq!(
        std::fs::read_to_string(ev).unwrap(),
        from_files,
        "history gives the same events as the files"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_site_file_gives_lanes_and_offsets_to_records_without_them() {
    let dir = tmp("site");
    let site = format!("{ROOT}/rules/sites/fixture_road.geojson");
    let mut starts = Vec::new();
    for f in ["lane_change", "free_flow"] {
        let ev = dir.join(format!("{f}.jsonl"));
        let out = bin()
            .args([
                "replay",
                "--rules",
                &format!("{ROOT}/rules/lane_crossing.rules"),
                "--site",
                &site,
                "--db",
            ])
            .arg(dir.join(format!("db-{f}")))
            .arg("--events")
            .arg(&ev)
            .arg(format!("{ROOT}/rules/fixtures/{f}.jsonl"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = std::fs::read_to_string(ev).unwrap();
        let s: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter(|e| e["status"] == "start")
            .collect();
        starts.push(s);
    }
    assert_eq!(starts[0].len(), 1, "{:?}", starts[0]);
    let e = &starts[0][0];
    assert_eq!(e["objects"][0], "lc-1");
    assert_eq!(
        e["fields"]["from_lane"], "L1",
        "the lane it left, from the site"
    );
    assert_eq!(e["fields"]["to_lane"], "L2", "the lane it entered");
    assert_eq!(e["fields"]["direction"], "right");
    // Confirmed 400 ms after the crossing: left of the new lane's centre, not yet at it.
    let off = e["fields"]["offset"].as_f64().unwrap();
    assert!(
        off > -1.75 && off < 0.0,
        "offset {off} m from L2's centre line"
    );
    let t = e["ts_us"].as_i64().unwrap() - 1_768_464_000_000_000;
    assert!((22_200_000..=23_000_000).contains(&t), "fired at {t} µs");
    assert!(
        starts[1].is_empty(),
        "free flow fires nothing: {:?}",
        starts[1]
    );
    let _ = std::fs::remove_dir_all(&dir);
}
