//! `roadctx retain` from the outside: a store made by `roadctx replay` (records and the
//! events its rules found) loses the events older than `--events-max-age` and keeps its
//! records; bad or missing flags are refused with the flag named.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

use roadctx::store::{Store, StoreConfig};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

#[test]
fn retain_removes_old_events_and_keeps_the_records() {
    let dir = std::env::temp_dir().join(format!("roadctx-cli-retain-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let db = dir.join("db");
    let out = bin()
        .args([
            "replay",
            "--rules",
            &format!("{ROOT}/rules/lane_crossing.rules"),
            "--db",
        ])
        .arg(&db)
        .arg(format!("{ROOT}/rules/fixtures/lane_change.jsonl"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (records, events, newest) = {
        let s = Store::open(&db, &StoreConfig::default()).unwrap();
        (
            s.stats().unwrap().records,
            s.events_between(i64::MIN, i64::MAX).unwrap(),
            s.newest_us().unwrap().unwrap(),
        )
    };
    assert!(
        !events.is_empty(),
        "the fixture's lane change gave no event"
    );
    let run = |args: &[&str]| {
        let out = bin()
            .arg("retain")
            .arg("--db")
            .arg(&db)
            .args(args)
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };

    let (ok, err) = run(&[]);
    assert!(!ok && err.contains("nothing to do"), "{err}");
    let (ok, err) = run(&["--events-max-age", "2 weeks"]);
    assert!(!ok && err.contains("`--events-max-age 2 weeks`"), "{err}");

    // a day ago from the newest record: every event is younger, none goes
    let (ok, err) = run(&["--events-max-age", "1d"]);
    assert!(ok, "{err}");
    assert!(
        err.contains("removed 0 records in 0 blocks and 0 events"),
        "{err}"
    );

    // measured from a minute after the newest record, keep 30 s of events: all go
    let later = chrono::DateTime::from_timestamp_micros(newest + 60_000_000)
        .unwrap()
        .to_rfc3339_opts(chrono::SecondsFormat::Micros, true);
    let (ok, err) = run(&["--events-max-age", "30s", "--now", &later]);
    assert!(ok, "{err}");
    assert!(
        err.contains(&format!(
            "removed 0 records in 0 blocks and {} events",
            events.len()
        )),
        "{err}"
    );
    let s = Store::open(&db, &StoreConfig::default()).unwrap();
    assert!(s.events_between(i64::MIN, i64::MAX).unwrap().is_empty());
    assert!(s.event(&events[0].0).unwrap().is_none());
    assert_eq!(
        s.stats().unwrap().records,
        records,
        "records went with the events"
    );
    drop(s);
    let _ = std::fs::remove_dir_all(&dir);
}
