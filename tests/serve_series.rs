//! The dashboard's data routes from the outside: `/api/v1/series` counts the distinct objects
//! per lane, the mean speed and the events each rule started per step, as computed here
//! from the records sent; bad steps are refused naming the parameter; and
//! `/api/v1/events/{id}/explain` answers what `roadctx explain --url … --event ID --format
//! json` prints.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

use serde_json::Value;
use serve_support::{api_daemon, get_full, send_with_acks, tempdir, wait_until};

const RULES: &str = r#"site "site.geojson"
rule slow {
  severity warning
  match o: object
  when o.speed_mps < 1 m/s
  emit slow { object: o.object }
}
"#;

/// (second, object, lane, speed): 3 minutes at 1 Hz from 08:00:00; `a` is slow in seconds
/// 70..80 and 150..160 (two events), `c` leaves after the first minute.
fn input() -> Vec<(u32, &'static str, &'static str, f64)> {
    let mut v = Vec::new();
    for s in 0..180u32 {
        let slow = (70..80).contains(&s) || (150..160).contains(&s);
        v.push((s, "a", "L0", if slow { 0.5 } else { 12.0 }));
        v.push((
            s,
            "b",
            if s < 90 { "L0" } else { "L1" },
            8.0 + f64::from(s % 7),
        ));
        if s < 60 {
            v.push((s, "c", "L1", 10.0));
        }
    }
    v
}

fn line(s: u32, o: &str, lane: &str, speed: f64) -> String {
    format!(
        r#"{{"ts":"2026-01-15T08:{:02}:{:02}.000Z","object":"{o}","class":"car","lat":48.1375,"lon":11.5755,"lane":"{lane}","speed_mps":{speed},"source":"rsu-1"}}"#,
        s / 60,
        s % 60
    )
}

/// The records as JSON lines.
fn lines(recs: &[(u32, &str, &str, f64)]) -> String {
    recs.iter()
        .map(|r| line(r.0, r.1, r.2, r.3) + "\n")
        .collect()
}

#[test]
fn series_count_what_was_stored_and_explain_answers_as_the_cli() {
    let dir = tempdir("series");
    let (_d, tcp, http) = api_daemon(&dir, RULES);
    let recs = input();
    send_with_acks(tcp, &lines(&recs));
    let events = || {
        let (_, _, b) = get_full(http, "/api/v1/events?status=end");
        serde_json::from_str::<Value>(&b).unwrap()["events"]
            .as_array()
            .unwrap()
            .len()
    };
    assert!(
        wait_until(20, || events() == 2),
        "the two events did not end"
    );

    let (status, _, b) = get_full(
        http,
        "/api/v1/series?to=2026-01-15T08:03:00Z&window_s=180&step_s=60",
    );
    assert_eq!(status, 200, "{b}");
    let got: Value = serde_json::from_str(&b).unwrap();
    // what the series must say, from the input
    let mut lanes: BTreeMap<&str, Vec<BTreeSet<&str>>> = BTreeMap::new();
    let mut speed = [(0.0f64, 0u32); 3];
    for &(s, o, lane, v) in &recs {
        let i = (s / 60) as usize;
        lanes
            .entry(lane)
            .or_insert_with(|| vec![BTreeSet::new(); 3])[i]
            .insert(o);
        speed[i].0 += v;
        speed[i].1 += 1;
    }
    for (lane, per) in &lanes {
        let want: Vec<usize> = per.iter().map(BTreeSet::len).collect();
        let have: Vec<usize> = got["objects_per_lane"][lane]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(have, want, "{lane}: {b}");
    }
    for (i, (sum, n)) in speed.iter().enumerate() {
        let have = got["mean_speed_mps"][i].as_f64().unwrap();
        assert!((have - sum / f64::from(*n)).abs() < 1e-9, "step {i}: {b}");
    }
    // `a` stopped in the second minute and in the third
    assert_eq!(
        got["events_per_rule"]["slow"],
        serde_json::json!([0, 1, 1]),
        "{b}"
    );
    assert_eq!(got["t"][1], "2026-01-15T08:01:00Z", "{b}");

    for (q, param) in [
        ("window_s=180&step_s=7", "step_s"),
        ("window_s=0", "window_s"),
        ("to=yesterday", "to"),
        ("step=60", "step"),
    ] {
        let (status, _, b) = get_full(http, &format!("/api/v1/series?{q}"));
        assert_eq!(status, 400, "{q}: {b}");
        let v: Value = serde_json::from_str(&b).unwrap();
        assert_eq!(v["error"]["parameter"], param, "{q}: {b}");
    }

    // the explain of an event: the CLI's, computed by the daemon
    let (_, _, b) = get_full(http, "/api/v1/events?status=end&limit=1");
    let id = serde_json::from_str::<Value>(&b).unwrap()["events"][0]["id"]
        .as_str()
        .unwrap()
        .to_string();
    let (status, _, b) = get_full(http, &format!("/api/v1/events/{id}/explain"));
    assert_eq!(status, 200, "{b}");
    let api: Value = serde_json::from_str(&b).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["explain", "--format", "json", "--event", &id, "--url"])
        .arg(format!("http://127.0.0.1:{http}"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cli: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(api, cli);
    assert_eq!(api["keys"][0]["holds"], true, "{b}");
    assert_eq!(
        api["keys"][0]["conditions"][0]["text"], "o.speed_mps < 1 m/s",
        "{b}"
    );
    let (status, _, b) = get_full(http, "/api/v1/events/no-such-event/explain");
    assert_eq!(status, 404, "{b}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The lanes' counts of a series answer, step by step.
fn lane_counts(b: &str, lane: &str) -> Vec<u64> {
    let v: Value = serde_json::from_str(b).unwrap();
    v["objects_per_lane"][lane]
        .as_array()
        .unwrap_or(&Vec::new())
        .iter()
        .map(|c| c.as_u64().unwrap())
        .collect()
}

#[test]
fn a_final_step_is_summed_once_and_the_newest_steps_every_time() {
    let dir = tempdir("series-kept");
    let (_d, tcp, http) = api_daemon(&dir, RULES);
    let recs = input();
    send_with_acks(tcp, &lines(&recs));
    let ask = || {
        let (status, _, b) = get_full(
            http,
            "/api/v1/series?to=2026-01-15T08:03:00Z&window_s=180&step_s=60",
        );
        assert_eq!(status, 200, "{b}");
        b
    };
    // newest record 08:02:59: the first minute ended more than a minute before it
    let first = ask();
    assert_eq!(lane_counts(&first, "L0"), vec![2, 2, 1], "{first}");
    assert_eq!(lane_counts(&first, "L1"), vec![1, 1, 1], "{first}");
    // a late record for the first minute, one for the second, and a newer frame
    let more = [
        line(30, "z", "L0", 9.0),
        line(90, "y", "L1", 9.0),
        line(300, "a", "L0", 12.0),
    ]
    .join("\n")
        + "\n";
    send_with_acks(tcp, &more);
    let second = ask();
    // the first minute was final and kept: `z` came after it was summed
    assert_eq!(lane_counts(&second, "L0"), vec![2, 2, 1], "{second}");
    // the second minute was not final at the first answer: summed again, with `y`
    assert_eq!(lane_counts(&second, "L1"), vec![1, 2, 1], "{second}");
}
