//! `roadctx explain`: an event's conditions and records, and `--why-not` with the first
//! failing condition and its margin, on a lane-crossing rule written by its offset (the
//! distance past the lane boundary, held for a debounce).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn run(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.code().unwrap_or(-1), text)
}

#[test]
fn explain_an_event_and_why_not() {
    let dir = std::env::temp_dir().join(format!("roadctx-explain-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let db = dir.join("db");
    let ev = dir.join("ev.jsonl");
    let rules = dir.join("offset.rules");
    std::fs::write(
        &rules,
        "param hysteresis: length = 0 m in [0 m, 1 m]\n\
         param debounce: duration = 100 ms in [100 ms, 5 s]\n\n\
         rule lane_crossing {\n  \
           match o: object(vehicle)\n  \
           when for debounce { abs(lateral_offset(o)) > lane_half_width(o) + hysteresis }\n  \
           emit lane_crossing { object: o.object, lane: lane_of(o), offset: lateral_offset(o) }\n  \
           until abs(lateral_offset(o)) < lane_half_width(o)\n}\n",
    )
    .unwrap();
    let rules = rules.to_str().unwrap().to_string();
    let (code, text) = run(&[
        "replay",
        "--rules",
        &rules,
        "--db",
        db.to_str().unwrap(),
        "--events",
        ev.to_str().unwrap(),
        &format!("{ROOT}/rules/fixtures/lane_change.jsonl"),
    ]);
    assert_eq!(code, 0, "{text}");
    let first: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(&ev)
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    let id = first["id"].as_str().unwrap();
    let (code, text) = run(&[
        "explain",
        "--db",
        db.to_str().unwrap(),
        "--event",
        id,
        "--records",
    ]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("key [lc-1]: holds"), "{text}");
    assert!(
        text.contains("\nfields: lane: \"est-") && text.contains("\", object: \"lc-1\", offset: "),
        "{text}"
    );
    assert!(text.contains("1. true"), "{text}");
    assert!(text.contains("records behind it:"), "{text}");
    assert!(text.contains("lc-1: {\"ts\""), "{text}");
    // At 21 s lc-1 has only begun to move over: the condition fails with a margin.
    let (code, text) = run(&[
        "explain",
        "--db",
        db.to_str().unwrap(),
        "--rules",
        &rules,
        "--why-not",
        "lane_crossing",
        "--at",
        "2026-01-15T08:00:21Z",
        "--object",
        "lc-1",
    ]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("key [lc-1]: does not hold"), "{text}");
    assert!(text.contains("why not: condition 1"), "{text}");
    assert!(text.contains("is not above"), "{text}");
    assert!(text.contains(" by "), "{text}");
    let (code, text) = run(&["explain", "--db", db.to_str().unwrap(), "--event", "nope"]);
    assert_eq!(code, 1);
    assert!(text.contains("no event `nope`"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Four cars at 10 Hz from 08:00:00 to 08:00:04, close together: `fast` at 60 km/h all along,
/// `dip` at 60 km/h but 40 km/h at 08:00:02.4, `slow` at 47.1 km/h, and `late` at 60 km/h
/// from 08:00:02.5 on.
fn timed_store(dir: &std::path::Path) -> (String, String, String) {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).unwrap();
    let rules = dir.join("timed.rules");
    std::fs::write(
        &rules,
        "rule fast {\n  match o: object(car)\n  when for 2 s { o.speed_mps > 50 km/h }\n  \
         emit fast { object: o.object }\n}\n\n\
         rule mostly_fast {\n  match o: object(car)\n  \
         when for 2 s at least 90 % { o.speed_mps > 50 km/h }\n  \
         emit mostly_fast { object: o.object }\n}\n\n\
         rule braked {\n  match o: object(car)\n  \
         when within 1 s { rising(o.speed_mps < 45 km/h) }\n  \
         emit braked { object: o.object }\n}\n\n\
         rule close {\n  match {a, b}: object(car)\n  when distance(a, b) < 30 m\n  \
         emit close { a: a.object, b: b.object }\n}\n",
    )
    .unwrap();
    let mut records = String::new();
    for i in 0..=40 {
        let ts = format!("2026-01-15T08:00:{:02}.{}Z", i / 10, i % 10);
        for (k, name) in ["fast", "dip", "slow", "late"].iter().enumerate() {
            let kmh = match *name {
                "dip" if i == 24 => 40.0,
                "slow" => 47.1,
                "late" if i < 25 => continue,
                _ => 60.0,
            };
            records.push_str(&format!(
                "{{\"ts\":\"{ts}\",\"object\":\"{name}\",\"class\":\"car\",\"lat\":{},\"lon\":-73.984,\"speed_mps\":{}}}\n",
                40.75 + k as f64 * 0.00005,
                kmh / 3.6
            ));
        }
    }
    let input = dir.join("cars.jsonl");
    std::fs::write(&input, records).unwrap();
    let db = dir.join("db").to_str().unwrap().to_string();
    let ev = dir.join("ev.jsonl").to_str().unwrap().to_string();
    let rules = rules.to_str().unwrap().to_string();
    let (code, text) = run(&[
        "replay",
        "--rules",
        &rules,
        "--db",
        &db,
        "--events",
        &ev,
        input.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{text}");
    (rules, db, ev)
}

fn why_not(rules: &str, db: &str, rule: &str, object: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "explain",
        "--db",
        db,
        "--rules",
        rules,
        "--why-not",
        rule,
        "--at",
        "2026-01-15T08:00:04Z",
        "--object",
        object,
    ];
    args.extend_from_slice(extra);
    let (code, text) = run(&args);
    assert_eq!(code, 0, "{text}");
    text
}

#[test]
fn why_not_says_how_long_a_timed_condition_held_and_by_how_much_it_failed() {
    let dir = std::env::temp_dir().join(format!("roadctx-explain-timed-{}", std::process::id()));
    let (rules, db, _) = timed_store(&dir);
    // Seen for 1.5 s only: the `for 2 s` could not have held yet.
    let text = why_not(&rules, &db, "fast", "late", &[]);
    assert!(text.contains("key [late]: does not hold"), "{text}");
    assert!(
        text.contains("why not: condition 1 `for 2 s { o.speed_mps > 50 km/h }`: held 1.5 s of the 2 s needed (since 08:00:02.500); `late` seen for 1.5 s only"),
        "{text}"
    );
    assert!(text.lines().count() <= 25, "{text}");
    assert!(!text.contains("before that"), "{text}");
    assert!(!text.contains("{\"ts\""), "records only on request: {text}");
    // Seen all along, but the inner condition broke at 08:00:02.4: held 1.5 s of 2 s.
    let text = why_not(&rules, &db, "fast", "dip", &[]);
    assert!(
        text.contains("held 1.5 s of the 2 s needed (since 08:00:02.500)"),
        "{text}"
    );
    assert!(!text.contains("seen for"), "{text}");
    // … and the frame where it last failed, with its margin.
    assert!(
        text.contains("before that, at 08:00:02.400 `o.speed_mps > 50 km/h`: `o.speed_mps` 40 km/h is not above 50 km/h by 10 km/h"),
        "{text}"
    );
    // The margin, in the unit the rule wrote.
    let text = why_not(&rules, &db, "fast", "slow", &[]);
    assert!(
        text.contains("`o.speed_mps` 47.1 km/h is not above 50 km/h by 2.9 km/h"),
        "{text}"
    );
    // `for .. at least`: the share of frames, and the time seen against the time needed.
    let text = why_not(&rules, &db, "mostly_fast", "late", &[]);
    assert!(text.contains("held in 16 of 16 frames (100 %)"), "{text}");
    assert!(
        text.contains("`late` seen for 1.5 s of the 2 s needed"),
        "{text}"
    );
    // `within` and an edge: when the inner condition last held, and why no edge now.
    let text = why_not(&rules, &db, "braked", "dip", &[]);
    assert!(
        text.contains("last held at 08:00:02.400, 1.6 s ago: not within the last 1 s"),
        "{text}"
    );
    assert!(
        text.contains("`o.speed_mps` 60 km/h is not below 45 km/h by 15 km/h"),
        "{text}"
    );
    let text = why_not(&rules, &db, "braked", "slow", &[]);
    assert!(text.contains("did not hold in the last 1 s"), "{text}");
    // Before `late` came, there is no key: it says so.
    let (code, text) = run(&[
        "explain",
        "--db",
        &db,
        "--rules",
        &rules,
        "--why-not",
        "fast",
        "--at",
        "2026-01-15T08:00:02Z",
        "--object",
        "late",
    ]);
    assert_eq!(code, 1, "{text}");
    assert!(
        text.contains("no key of this rule at that frame with object `late`"),
        "{text}"
    );
    assert!(
        text.contains("`late` was not seen since 2026-01-15T07:59:30Z"),
        "{text}"
    );
    // Records on request.
    let text = why_not(&rules, &db, "fast", "late", &["--records"]);
    assert!(text.contains("records behind it:"), "{text}");
    assert!(text.contains(" late: {\"ts\""), "{text}");
    assert!(!text.contains(" dip: {\"ts\""), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn explaining_a_pair_event_shows_its_own_pair_only() {
    let dir = std::env::temp_dir().join(format!("roadctx-explain-pair-{}", std::process::id()));
    let (_, db, ev) = timed_store(&dir);
    let events = std::fs::read_to_string(&ev).unwrap();
    // The last `close` event to start: a pair with `late`, whose partner is in other pairs too.
    let close: serde_json::Value = events
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .rfind(|e| e["rule"] == "close" && e["status"] == "start")
        .unwrap();
    let pair: Vec<String> = close["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o.as_str().unwrap().to_string())
        .collect();
    assert_eq!(pair.len(), 2, "{close}");
    let id = close["id"].as_str().unwrap();
    let (code, text) = run(&["explain", "--db", &db, "--event", id]);
    assert_eq!(code, 0, "{text}");
    // (an unordered pair's objects in the order of the frame's records)
    let is_pair = |l: &str| {
        let mut o: Vec<&str> = l["key [".len()..l.find(']').unwrap()].split(", ").collect();
        o.sort();
        let mut p: Vec<&str> = pair.iter().map(String::as_str).collect();
        p.sort();
        o == p
    };
    let keys: Vec<&str> = text.lines().filter(|l| l.starts_with("key [")).collect();
    assert_eq!(keys.len(), 1, "{text}");
    assert!(is_pair(keys[0]) && keys[0].ends_with(": holds"), "{text}");
    assert!(text.lines().count() <= 25, "{text}");
    // `--all-keys` lists the other pairs with the event's objects too, its own first.
    let (code, text) = run(&["explain", "--db", &db, "--event", id, "--all-keys"]);
    assert_eq!(code, 0, "{text}");
    let keys: Vec<&str> = text.lines().filter(|l| l.starts_with("key [")).collect();
    assert!(keys.len() > 1, "{text}");
    assert!(is_pair(keys[0]), "{text}");
    assert!(keys[1..].iter().all(|k| !is_pair(k)), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn explain_as_json_has_the_timing_and_the_margin() {
    let dir = std::env::temp_dir().join(format!("roadctx-explain-json-{}", std::process::id()));
    let (rules, db, _) = timed_store(&dir);
    let text = why_not(&rules, &db, "fast", "late", &["--format", "json"]);
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(doc["rule"], "fast", "{doc}");
    assert_eq!(doc["frame"], "2026-01-15T08:00:04Z", "{doc}");
    assert_eq!(doc["keys"].as_array().unwrap().len(), 1, "{doc}");
    let key = &doc["keys"][0];
    assert_eq!(key["objects"], serde_json::json!(["late"]), "{doc}");
    assert_eq!(key["holds"], false, "{doc}");
    assert_eq!(
        key["seen_since"]["late"], "2026-01-15T08:00:02.500Z",
        "{doc}"
    );
    assert!(
        key["why_not"]
            .as_str()
            .unwrap()
            .contains("`late` seen for 1.5 s only"),
        "{doc}"
    );
    let cond = &key["conditions"][0];
    assert_eq!(cond["value"], false, "{doc}");
    let timing = &cond["parts"][0]["timing"];
    assert_eq!(timing["kind"], "for", "{doc}");
    assert_eq!(timing["held_s"], 1.5, "{doc}");
    assert_eq!(timing["needed_s"], 2.0, "{doc}");
    assert_eq!(timing["since"], "2026-01-15T08:00:02.500Z", "{doc}");
    let cmp = &cond["parts"][1]["comparison"];
    assert_eq!(cmp["unit"], "km/h", "{doc}");
    assert_eq!(cmp["rhs_value"], 50.0, "{doc}");
    assert_eq!(cmp["lhs_value"], 60.0, "{doc}");
    assert!(doc["records"].is_null(), "{doc}");
    let text = why_not(
        &rules,
        &db,
        "fast",
        "slow",
        &["--format", "json", "--records"],
    );
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cmp = &doc["keys"][0]["conditions"][0]["parts"][1]["comparison"];
    assert_eq!(cmp["margin"], 2.9, "{doc}");
    let records = doc["records"].as_array().unwrap();
    assert!(!records.is_empty(), "{doc}");
    assert!(records.iter().all(|r| r["object"] == "slow"), "{doc}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_failed_rule_test_says_how_long_the_object_was_seen() {
    let dir = std::env::temp_dir().join(format!("roadctx-explain-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let rules = dir.join("held.rules");
    std::fs::write(
        &rules,
        "rule fast {\n  match o: object(car)\n  when for 2 s { o.speed_mps > 50 km/h }\n  \
         emit fast { object: o.object }\n}\n\n\
         test \"a car seen from 500 ms\" {\n  clock start \"2026-01-15T08:00:00Z\" period 100 ms\n  \
         every 100 ms from 500 ms to 2 s {\n    object \"a\" { class: \"car\", speed_mps: 60 km/h }\n  }\n  \
         expect fired fast at 2 s\n}\n",
    )
    .unwrap();
    let (code, text) = run(&["test", rules.to_str().unwrap()]);
    assert_eq!(code, 1, "{text}");
    assert!(
        text.contains("at 2 s [a]: condition 1 `for 2 s { o.speed_mps > 50 km/h }`: held 1.5 s of the 2 s needed (since 08:00:00.500); `a` seen for 1.5 s only"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The standard lane-crossing rule on positions only (no site, no lane fields): `replay`
/// learns the lane map from its input, and `explain` of one of its events learns it from the
/// stored history around the event, so the condition that fired holds again when explained.
#[test]
fn explaining_a_lane_change_on_learned_lanes_finds_it_holding() {
    let dir = std::env::temp_dir().join(format!("roadctx-explain-lanes-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let db = dir.join("db");
    let ev = dir.join("ev.jsonl");
    let rules = format!("{ROOT}/rules/lane_crossing.rules");
    let (code, text) = run(&[
        "replay",
        "--rules",
        &rules,
        "--db",
        db.to_str().unwrap(),
        "--events",
        ev.to_str().unwrap(),
        &format!("{ROOT}/rules/fixtures/lane_change.jsonl"),
    ]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("lanes learned"), "{text}");
    let start: serde_json::Value = std::fs::read_to_string(&ev)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|e| e["rule"] == "lane_crossing" && e["status"] == "start")
        .expect("a lane change");
    let id = start["id"].as_str().unwrap();
    let (code, text) = run(&[
        "explain",
        "--db",
        db.to_str().unwrap(),
        "--rules",
        &rules,
        "--event",
        id,
    ]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("lanes learned from"), "{text}");
    let object = start["objects"][0].as_str().unwrap();
    assert!(text.contains(&format!("key [{object}]: holds")), "{text}");
    assert!(text.contains("true  `lane_change(o)`"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
