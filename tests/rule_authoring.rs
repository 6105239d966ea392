//! Rules written from `docs/language.md` alone, run from the outside: what the page promises
//! holds (window aggregates in event fields carry values), and what it forbids is refused by
//! `check` or `replay` with a message that names the place, never silently wrong.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod scratch;

use std::process::Command;

fn dir(tag: &str, files: &[(&str, &str)]) -> scratch::Scratch {
    let d = scratch::Scratch::new(&format!("authoring-{tag}"));
    for (name, text) in files {
        std::fs::write(d.join(name), text).unwrap();
    }
    d
}

/// Exit code, stdout, stderr.
fn roadctx(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// One car `a`, a record every 500 ms from 08:00:00 with the speeds given.
fn records(speeds: &[f64]) -> String {
    let mut s = String::new();
    for (i, v) in speeds.iter().enumerate() {
        let ms = i * 500;
        s += &format!(
            "{{\"ts\":\"2026-01-15T08:00:{:02}.{:03}Z\",\"object\":\"a\",\"class\":\"car\",\"lat\":48.1,\"lon\":11.5,\"speed_mps\":{v}}}\n",
            ms / 1000,
            ms % 1000
        );
    }
    s
}

/// `replay` of `rules` over `recs` in a fresh folder; the events written, parsed.
fn replay(
    tag: &str,
    rules: &str,
    recs: &str,
    extra: &[&str],
) -> (i32, Vec<serde_json::Value>, String) {
    let d = dir(tag, &[("r.rules", rules), ("in.jsonl", recs)]);
    let events = d.join("events.jsonl");
    let mut args = vec![
        "replay".to_string(),
        "--rules".into(),
        d.join("r.rules").display().to_string(),
        "--db".into(),
        d.join("db").display().to_string(),
        "--events".into(),
        events.display().to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    args.push(d.join("in.jsonl").display().to_string());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, _, err) = roadctx(&args);
    let evs = std::fs::read_to_string(&events)
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (code, evs, err)
}

#[test]
fn window_aggregates_in_event_fields_carry_their_values() {
    let rules = "rule peak {\n  match o: object(vehicle)\n  when o.speed_mps > 3.5 m/s\n  emit peak { peak: max(o.speed_mps over 2 s), n: count(o.speed_mps > 1 m/s over 2 s), mean: avg(o.speed_mps over 1 s) }\n}\n";
    let (code, _, err) = roadctx(&[
        "check",
        dir("agg-check", &[("r.rules", rules)])
            .join("r.rules")
            .to_str()
            .unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    // 1, 2, 3, 4 m/s at 0 s .. 1.5 s, then 5 m/s, then 3 m/s (the event ends).
    let (code, evs, err) = replay("agg", rules, &records(&[1.0, 2.0, 3.0, 4.0, 5.0, 3.0]), &[]);
    assert_eq!(code, 0, "{err}");
    let start = evs
        .iter()
        .find(|e| e["status"] == "start")
        .expect("a start event");
    // The window (-0.5 s, 1.5 s] holds 1, 2, 3, 4: the frames before the event count too.
    assert_eq!(start["fields"]["peak"], 4.0, "{start}");
    assert_eq!(start["fields"]["n"], 3.0, "{start}");
    assert_eq!(start["fields"]["mean"], 3.5, "{start}");
    let update = evs
        .iter()
        .find(|e| e["status"] == "update")
        .expect("an update at 2 s");
    assert_eq!(update["fields"]["peak"], 5.0, "{update}");
    assert_eq!(update["fields"]["n"], 4.0, "{update}");
    assert_eq!(update["fields"]["mean"], 4.5, "{update}");
}

const HOLD: &str = "param hold: duration = 2 s in [1 s, 10 s]\nparam limit: speed = 1 m/s\n\nrule slow {\n  match o: object(vehicle)\n  when for hold { o.speed_mps < limit }\n  emit slow { object: o.object }\n}\n";

#[test]
fn replay_params_are_checked_like_a_test_blocks_params() {
    let recs = records(&[0.0; 11]);
    let bad: &[(&str, &str)] = &[
        (
            "hlod=3 s",
            "`hlod` is not a declared parameter; did you mean `hold`?",
        ),
        ("hold=-5", "override of `hold` is outside its range"),
        ("hold=500", "the declared range is [1 s, 10 s]"),
        (
            "hold=3 m",
            "override of `hold` is a length, but a duration is expected",
        ),
        ("hold=soon", "`hold=soon`: unknown parameter `soon`"),
        (
            "hold=3 s }",
            "`hold=3 s }` is not a value of a duration; write it like `3 s`",
        ),
        (
            "limit=true",
            "override of `limit` is a bool, but a speed is expected",
        ),
    ];
    for (i, (p, want)) in bad.iter().enumerate() {
        let (code, evs, err) = replay(&format!("bad{i}"), HOLD, &recs, &["--param", p]);
        assert_eq!(code, 1, "--param {p}: {err}");
        assert!(err.contains(want), "--param {p}: want `{want}` in:\n{err}");
        assert!(err.contains("nothing was evaluated"), "{err}");
        assert!(evs.is_empty(), "--param {p} evaluated: {evs:?}");
    }
    // Units as written: the event starts once the car has been slow for 3 s (default 2 s).
    for (i, p) in ["hold=3 s", "hold=3000 ms", "hold=3"].iter().enumerate() {
        let (code, evs, err) = replay(
            &format!("ok{i}"),
            HOLD,
            &recs,
            &["--param", p, "--param", "limit=50 km/h"],
        );
        assert_eq!(code, 0, "--param {p}: {err}");
        let start = evs
            .iter()
            .find(|e| e["status"] == "start")
            .expect("a start");
        assert_eq!(start["ts"], "2026-01-15T08:00:03Z", "--param {p}: {start}");
    }
}

#[test]
fn a_window_parameter_whose_range_includes_zero_is_refused_by_check() {
    let rules = "param hold: duration = 2 s in [0 s, 10 s]\n\nrule slow {\n  match o: object(vehicle)\n  when for hold { o.speed_mps < 1 m/s }\n}\n";
    let d = dir("zero-window", &[("r.rules", rules)]);
    let (code, _, err) = roadctx(&["check", d.join("r.rules").to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("E0122"), "{err}");
    assert!(
        err.contains("whose range [0 s, 10 s] includes 0 s"),
        "{err}"
    );
    assert!(err.contains("r.rules:5"), "{err}");
}

#[test]
fn a_context_field_compared_with_a_value_it_never_takes_is_refused() {
    let rules = "rule dark {\n  when context.light == \"nigth\"\n  emit dark { weather: context.weather }\n}\n\nrule wet {\n  when context.weather in [\"rain\", \"snow\"] and context.road != \"urban\"\n}\n";
    let d = dir("ctx", &[("r.rules", rules)]);
    let (code, _, err) = roadctx(&["check", d.join("r.rules").to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("E0146"), "{err}");
    assert!(err.contains("`context.light` is never `nigth`"), "{err}");
    assert!(err.contains("did you mean `night`?"), "{err}");
    assert!(err.contains("r.rules:2:"), "{err}");
    assert!(
        err.contains("1 error"),
        "only the misspelt value is refused: {err}"
    );
}

#[test]
fn the_context_schema_names_the_labels_the_context_classifier_writes() {
    use roadctx_fusion::context::{Light, Road, Weather};
    // Exhaustive matches: a new label fails to compile here until the schema lists it.
    let weather = |w: Weather| match w {
        Weather::Clear | Weather::Rain | Weather::Fog | Weather::Snow => w,
    };
    let light = |l: Light| match l {
        Light::Day | Light::Night => l,
    };
    let road = |r: Road| match r {
        Road::Highway | Road::Urban => r,
    };
    let label = |v: serde_json::Value| v.as_str().unwrap().to_string();
    let written: Vec<(&str, Vec<String>)> = vec![
        (
            "weather",
            [Weather::Clear, Weather::Rain, Weather::Fog, Weather::Snow]
                .map(|w| label(serde_json::to_value(weather(w)).unwrap()))
                .to_vec(),
        ),
        (
            "light",
            [Light::Day, Light::Night]
                .map(|l| label(serde_json::to_value(light(l)).unwrap()))
                .to_vec(),
        ),
        (
            "road",
            [Road::Highway, Road::Urban]
                .map(|r| label(serde_json::to_value(road(r)).unwrap()))
                .to_vec(),
        ),
    ];
    for (field, labels) in written {
        let declared = roadctx_grammar::schema::context_values(field).unwrap();
        assert_eq!(declared, labels.as_slice(), "context.{field}");
    }
}

#[test]
fn check_reports_a_missing_test_fixture_at_the_tests_line() {
    let rules = "rule stop {\n  match o: object(vehicle)\n  when o.speed_mps < 0.5 m/s\n}\n\ntest \"from a trace\" {\n  frames \"fixtures/trace.jsonl\"\n  expect fired stop\n}\n";
    let d = dir("fixture", &[("r.rules", rules)]);
    let file = d.join("r.rules");
    let (code, _, err) = roadctx(&["check", file.to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    let flat = err.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("E0147"), "{err}");
    assert!(
        flat.contains("fixture `fixtures/trace.jsonl` of test `from a trace` does not exist"),
        "{err}"
    );
    assert!(err.contains(&format!("{}:7:10", file.display())), "{err}");
    // Once the fixture is there, the file checks and its test runs.
    std::fs::create_dir_all(d.join("fixtures")).unwrap();
    std::fs::write(d.join("fixtures/trace.jsonl"), records(&[0.0, 0.0])).unwrap();
    let (code, _, err) = roadctx(&["check", file.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = roadctx(&["test", file.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("1 passed, 0 failed"), "{out}{err}");
}

#[test]
fn a_number_field_sends_an_update_only_when_it_moves_by_more_than_its_resolution() {
    let rules = "rule slow {\n  match o: object(vehicle)\n  when o.speed_mps < 2 m/s\n  emit slow { speed: o.speed_mps, crawling: o.speed_mps < 0.35 m/s }\n}\n";
    // 0.3 m/s jittering by 1e-5 (no update), drifting (an update once it is more than 5 %
    // from the value sent), a bool that flips (an update), then a real change.
    let speeds = [
        0.3, 0.30001, 0.29999, 0.30002, 0.305, 0.31, 0.314, 0.316, 0.319, 0.36, 1.0, 5.0,
    ];
    let (code, evs, err) = replay("updates", rules, &records(&speeds), &[]);
    assert_eq!(code, 0, "{err}");
    let seq: Vec<(String, String)> = evs
        .iter()
        .map(|e| {
            (
                e["status"].as_str().unwrap().to_string(),
                e["fields"]["speed"].to_string(),
            )
        })
        .collect();
    let want: Vec<(String, String)> = [
        ("start", "0.3"),
        ("update", "0.316"),
        ("update", "0.36"),
        ("update", "1.0"),
        ("end", "1.0"),
    ]
    .iter()
    .map(|(a, b)| (a.to_string(), b.to_string()))
    .collect();
    assert_eq!(seq, want, "{evs:?}");
    assert_eq!(evs[2]["fields"]["crawling"], false, "{:?}", evs[2]);
}

#[test]
fn update_on_change_of_sends_updates_for_the_named_fields_only() {
    let rules = "rule slow {\n  update on change of crawling\n  match o: object(vehicle)\n  when o.speed_mps < 2 m/s\n  emit slow { speed: o.speed_mps, crawling: o.speed_mps < 0.5 m/s }\n}\n";
    let (code, evs, err) = replay(
        "update-on",
        rules,
        &records(&[1.5, 1.0, 0.6, 0.4, 0.3, 0.45, 0.7, 5.0]),
        &[],
    );
    assert_eq!(code, 0, "{err}");
    let seq: Vec<(String, String)> = evs
        .iter()
        .map(|e| {
            (
                e["status"].as_str().unwrap().to_string(),
                e["fields"]["speed"].to_string(),
            )
        })
        .collect();
    let want: Vec<(String, String)> = [
        ("start", "1.5"),
        ("update", "0.4"),
        ("update", "0.7"),
        ("end", "0.7"),
    ]
    .iter()
    .map(|(a, b)| (a.to_string(), b.to_string()))
    .collect();
    assert_eq!(seq, want, "speed changes alone send nothing: {evs:?}");
}

#[test]
fn a_window_parameter_without_a_range_is_not_set_to_zero_by_replay() {
    let rules = "param hold: duration = 2 s\n\nrule slow {\n  match o: object(vehicle)\n  when for hold { o.speed_mps < 1 m/s }\n  emit slow { object: o.object }\n}\n";
    let (code, evs, err) = replay(
        "zero-param",
        rules,
        &records(&[0.0; 4]),
        &["--param", "hold=0 s"],
    );
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("`hold` is a window and must be longer than 0 s"),
        "{err}"
    );
    assert!(evs.is_empty(), "{evs:?}");
}

#[test]
fn a_temporal_until_ends_the_event_once_it_has_held() {
    let rules = "rule slow {\n  match o: object(vehicle)\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n  until for 1 s { o.speed_mps > 3 m/s }\n}\n";
    // Slow for 1.5 s, then fast: `until` holds 1 s after the first fast frame, at 2.5 s.
    let (code, evs, err) = replay(
        "until",
        rules,
        &records(&[0.5, 0.5, 0.5, 5.0, 5.0, 5.0, 5.0, 5.0]),
        &[],
    );
    assert_eq!(code, 0, "{err}");
    let end = evs.iter().find(|e| e["status"] == "end").expect("an end");
    assert_eq!(end["reason"], "until", "{end}");
    assert_eq!(end["ts"], "2026-01-15T08:00:02.500Z", "{end}");
}
