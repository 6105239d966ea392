//! Acceptance on traffic from a real traffic simulator: SUMO runs eight geo-referenced
//! scenarios (lane changes in moderate traffic, a vehicle stopped in its lane with traffic
//! held up behind it on two lanes, free flow, the same stop on one lane where a standing queue
//! builds, a lane drop over three edges, lane changes on a curved avenue, a two-way road with a
//! wrong-way driver, an on-ramp whose vehicles merge from an acceleration lane) and a ninth, a signalised junction whose red phases queue the traffic
//! on a three-lane approach with turn lanes (`h_junction`, in its own test),
//! `scripts/sumo_scenarios/make_traces.sh` turns the floating-car data into records, replays
//! the standard rules and scores the events against SUMO's lane-change and stop outputs
//! (`score.py`). Two input modes: lat/lon only against the site lanes made from the SUMO
//! network (`MODE=site`), and records carrying SUMO's own lane fields (`MODE=lanes`: `lane`,
//! `lane_index`, and the offset from the lane assigned now, which jumps at a change); exact,
//! and with 0.3 m of position noise and 5 % of the records dropped. The third mode (lat/lon
//! only, no site: `MODE=positions`, replay learning the lane map from the trajectories of
//! the input) is checked with noise and drops too. Fails when `sumo` is missing:
//! `scripts/test.sh` installs it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The scenarios of the lane-change, stop and wrong-way tests (the junction has its own).
const SCENARIOS: &str =
    "a_lane_changes b_stop c_free_flow d_stop_one_lane e_lane_drop f_curve g_wrong_way i_on_ramp";

/// The scenarios with lane changes in them.
const CHANGES: [&str; 5] = [
    "a_lane_changes",
    "b_stop",
    "e_lane_drop",
    "f_curve",
    "i_on_ramp",
];

fn sumo_available() -> bool {
    let ok = |cmd: &mut Command| cmd.output().map(|o| o.status.success()).unwrap_or(false);
    ok(Command::new("sumo").arg("--version"))
        && ok(Command::new("netconvert").arg("--version"))
        && ok(Command::new("/usr/bin/python3").args(["-c", "import libsumo"]))
}

/// Runs the scenarios with `env` into a fresh folder and returns the score.
fn score(tag: &str, env: &[(&str, &str)]) -> (PathBuf, Value) {
    let out = std::env::temp_dir().join(format!("roadctx-sumo-{}-{tag}", std::process::id()));
    let mut cmd = Command::new("bash");
    cmd.arg(format!("{ROOT}/scripts/sumo_scenarios/make_traces.sh"))
        .arg(&out)
        .env("ROADCTX", env!("CARGO_BIN_EXE_roadctx"));
    for (k, v) in env {
        cmd.env(k, v);
    }
    let run = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    eprintln!("{stdout}");
    assert!(
        run.status.success(),
        "make_traces.sh failed: {}\n{stdout}",
        String::from_utf8_lossy(&run.stderr)
    );
    let text = std::fs::read_to_string(out.join("score.json")).unwrap();
    (out, serde_json::from_str(&text).unwrap())
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("score.json has no number at {path:?}: {x}"))
}

fn rule_events(v: &Value, scenario: &str, rule: &str) -> f64 {
    v[scenario]["events_by_rule"][rule].as_f64().unwrap_or(0.0)
}

/// The assertions shared by the clean and the noisy runs; `min_pr` is the floor for the
/// lane-change precision and recall.
fn check(v: &Value, min_pr: f64) {
    // The scenarios are what they claim: lane changes in (a), one stop with traffic held up
    // behind it in (b), nothing in (c).
    assert!(num(v, &["a_lane_changes", "sumo_lane_changes"]) >= 20.0);
    assert!(num(v, &["b_stop", "sumo_lane_changes"]) >= 10.0);
    assert_eq!(num(v, &["b_stop", "sumo_stops"]), 1.0);
    assert_eq!(num(v, &["c_free_flow", "sumo_lane_changes"]), 0.0);
    assert_eq!(num(v, &["c_free_flow", "sumo_stops"]), 0.0);
    assert!(
        num(v, &["c_free_flow", "min_speed_mps"]) > 20.0,
        "free flow is not free"
    );

    check_lane_changes(v, min_pr);
    check_congestion(v);
}

/// The wrong-way driver of (g) found, and no `wrong_way_driver` event on anyone else in any
/// scenario.
fn check_wrong_way(v: &Value) {
    let g = &v["g_wrong_way"]["wrong_way"];
    assert_eq!(num(g, &["drivers"]), 1.0, "{g}");
    assert_eq!(num(g, &["found"]), 1.0, "{g}");
    // the two-way road fires nothing else: no lane change, no congestion
    assert_eq!(
        num(v, &["g_wrong_way", "events"]),
        1.0,
        "{}",
        v["g_wrong_way"]["events_by_rule"]
    );
    for (name, s) in v.as_object().unwrap() {
        if let Some(w) = s.get("wrong_way") {
            assert_eq!(num(w, &["false_events"]), 0.0, "{name}: {w}");
        }
    }
}

/// Lane changes found in every scenario that has them, nothing on free flow or on the one
/// lane of (d).
fn check_lane_changes(v: &Value, min_pr: f64) {
    assert!(num(v, &["e_lane_drop", "sumo_lane_changes"]) >= 15.0);
    assert!(num(v, &["f_curve", "sumo_lane_changes"]) >= 20.0);
    assert!(num(v, &["i_on_ramp", "sumo_lane_changes"]) >= 30.0);
    for s in CHANGES {
        let p = num(v, &[s, "lane_crossing", "precision"]);
        let r = num(v, &[s, "lane_crossing", "recall"]);
        assert!(p >= min_pr, "{s}: lane_crossing precision {p} < {min_pr}");
        assert!(r >= min_pr, "{s}: lane_crossing recall {r} < {min_pr}");
    }
    assert_eq!(rule_events(v, "c_free_flow", "lane_crossing"), 0.0);
    assert_eq!(rule_events(v, "d_stop_one_lane", "lane_crossing"), 0.0);
}

/// The stops and queues of (b) and (d), and nothing congesting elsewhere.
fn check_congestion(v: &Value) {
    // The blocking stop: found, naming the stopped vehicle and its lane, while it stood.
    let c = &v["b_stop"]["congestion"];
    assert_eq!(
        num(c, &["found"]),
        1.0,
        "the stopped vehicle was not reported: {c}"
    );
    assert_eq!(num(c, &["false_blocker_events"]), 0.0, "{c}");
    let found = &c["found_list"][0];
    assert_eq!(found["blocker"], "blocker");
    assert_eq!(found["lane"], "e0_0");
    let t = num(found, &["t"]);
    let (t0, t1) = (num(found, &["stop_started"]), num(found, &["stop_ended"]));
    // `hold` is 10 s at least 90 %: 9 s of standstill (SUMO's `started` is when the stop
    // begins; the speed falls below 0.5 m/s a few tenths earlier) and at most a few more.
    assert!(
        t >= t0 + 8.0 && t <= t0 + 12.0 && t < t1,
        "blocker event at {t} s, stop {t0}..{t1} s"
    );
    // SUMO holds traffic up behind it, and the event counts the vehicles behind within
    // `queue_gap` as SUMO places them (lanes from the site may differ by one mid-change).
    assert!(
        !found["queue_truth"].as_array().unwrap().is_empty(),
        "{found}"
    );
    let queued = num(found, &["queued_field"]);
    let truth = num(found, &["queued_truth_within_gap"]);
    assert!(queued >= 1.0 && (queued - truth).abs() <= 1.0, "{found}");
    // ... and names them: the vehicles behind it, nearest first, as SUMO places them (one
    // may differ while it changes lanes), led by the first of SUMO's queue.
    let ids = |k: &str| -> Vec<String> {
        found[k]
            .as_array()
            .unwrap_or_else(|| panic!("no `{k}` list: {found}"))
            .iter()
            .map(|x| x.as_str().unwrap().to_string())
            .collect()
    };
    let blocked = ids("blocked_field");
    let blocked_truth = ids("blocked_truth_within_gap");
    assert_eq!(blocked.len() as f64, queued, "{found}");
    let differ = blocked
        .iter()
        .filter(|b| !blocked_truth.contains(b))
        .count()
        + blocked_truth
            .iter()
            .filter(|b| !blocked.contains(b))
            .count();
    assert!(differ <= 1, "{found}");
    assert_eq!(blocked[0], found["queue_truth"][0], "{found}");

    // On one lane nobody gets round: a standing queue. The blocker is found, every other
    // vehicle reported as standing with vehicles behind it does stand in that queue (the
    // rule's "b blocks c"), and every `queue` event's head stands in it.
    let d = &v["d_stop_one_lane"]["congestion"];
    assert_eq!(num(d, &["found"]), 1.0, "{d}");
    assert_eq!(d["found_list"][0]["blocker"], "blocker");
    // One lane, no lane changes: the blocked are exactly the vehicles SUMO stands behind it
    // within `queue_gap`, nearest first.
    let f = &d["found_list"][0];
    assert!(!f["blocked_field"].as_array().unwrap().is_empty(), "{f}");
    assert_eq!(f["blocked_field"], f["blocked_truth_within_gap"], "{f}");
    assert_eq!(num(d, &["false_blocker_events"]), 0.0, "{d}");
    assert!(num(d, &["queued_events"]) >= 3.0, "{d}");
    assert!(num(d, &["queue_events"]) >= 3.0, "{d}");
    assert_eq!(num(d, &["queue_true"]), num(d, &["queue_events"]), "{d}");
    assert_eq!(num(v, &["d_stop_one_lane", "sumo_lane_changes"]), 0.0);
    assert_eq!(rule_events(v, "d_stop_one_lane", "lane_crossing"), 0.0);

    // Nothing congests in (a), (c) and at the on-ramp (its merging traffic slows, nobody
    // stands), and free flow fires nothing at all.
    for s in ["a_lane_changes", "c_free_flow", "i_on_ramp"] {
        for r in ["stationary_blocker", "queue"] {
            assert_eq!(rule_events(v, s, r), 0.0, "{s}: {r} fired");
        }
    }
    assert_eq!(
        num(v, &["c_free_flow", "events"]),
        0.0,
        "events on free flow: {}",
        v["c_free_flow"]["events_by_rule"]
    );
}

#[test]
fn standard_rules_on_sumo_traces() {
    assert!(
        sumo_available(),
        "sumo, netconvert and libsumo are needed (apt-get install sumo sumo-tools; scripts/test.sh installs them)"
    );
    // SUMO's positions are exact: precision and recall of the lane changes measure 1.0
    // (0.96 recall on the lane drop, whose one miss is a change SUMO logs inside the taper).
    let (out, v) = score("clean", &[("SCENARIOS", SCENARIOS)]);
    check(&v, 0.95);
    check_wrong_way(&v);
    let _ = std::fs::remove_dir_all(Path::new(&out));
    // With 0.3 m of Gaussian position noise (a tracker's scatter) they measure the same.
    let (out, v) = score("noisy", &[("NOISE_M", "0.3"), ("SCENARIOS", SCENARIOS)]);
    check(&v, 0.95);
    check_wrong_way(&v);
    let _ = std::fs::remove_dir_all(Path::new(&out));
}

#[test]
fn lane_changes_hold_with_noise_and_dropped_records_in_both_lane_modes() {
    assert!(
        sumo_available(),
        "sumo is needed (apt-get install sumo sumo-tools)"
    );
    for mode in ["site", "lanes"] {
        let (out, v) = score(
            &format!("{mode}-drop"),
            &[
                ("MODE", mode),
                ("NOISE_M", "0.3"),
                ("DROP", "0.05"),
                ("SCENARIOS", SCENARIOS),
            ],
        );
        check_lane_changes(&v, 0.95);
        check_wrong_way(&v);
        let _ = std::fs::remove_dir_all(Path::new(&out));
    }
}

#[test]
fn lane_changes_hold_on_positions_alone_with_noise_and_dropped_records() {
    assert!(
        sumo_available(),
        "sumo is needed (apt-get install sumo sumo-tools)"
    );
    // lat/lon only, no site: the lanes are learned from the input's own trajectories
    let (out, v) = score(
        "positions-drop",
        &[
            ("MODE", "positions"),
            ("NOISE_M", "0.3"),
            ("DROP", "0.05"),
            ("SCENARIOS", SCENARIOS),
        ],
    );
    for s in CHANGES {
        let p = num(&v, &[s, "lane_crossing", "precision"]);
        let r = num(&v, &[s, "lane_crossing", "recall"]);
        assert!(p >= 0.95, "{s}: lane_crossing precision {p} < 0.95");
        // the lane drop's left lane is driven past 150 m by a few vehicles only, all leaving
        // it: the learned lane is continued there, and only the change SUMO logs in the
        // road's last metres is missed (0.962, as with a site); everywhere else 1.0
        assert!(r >= 0.95, "{s}: lane_crossing recall {r} < 0.95");
    }
    assert_eq!(rule_events(&v, "c_free_flow", "lane_crossing"), 0.0);
    assert_eq!(rule_events(&v, "d_stop_one_lane", "lane_crossing"), 0.0);
    check_wrong_way(&v);
    let _ = std::fs::remove_dir_all(Path::new(&out));
}

#[test]
fn a_lane_drop_learned_from_positions_holds_under_another_seed() {
    assert!(
        sumo_available(),
        "sumo is needed (apt-get install sumo sumo-tools)"
    );
    // Another draw of the same demand: the through lanes' jog at each end of the drop (the
    // lanes shift a lane across over 9 m) falls where no lane centre is learned inside it; the
    // learned lanes follow the traffic through the jog instead of reporting every vehicle in
    // them as changing lanes there (precision 0.62 before).
    let (out, v) = score(
        "positions-seed2",
        &[
            ("MODE", "positions"),
            ("SEED", "2"),
            ("SCENARIOS", "e_lane_drop"),
        ],
    );
    assert!(num(&v, &["e_lane_drop", "sumo_lane_changes"]) >= 15.0);
    let p = num(&v, &["e_lane_drop", "lane_crossing", "precision"]);
    let r = num(&v, &["e_lane_drop", "lane_crossing", "recall"]);
    assert!(p >= 0.95, "lane_crossing precision {p} < 0.95");
    // the two changes missed go into the lane gained past the drop, too little driven in
    // this draw for a lane of its own
    assert!(r >= 0.90, "lane_crossing recall {r} < 0.90");
    let _ = std::fs::remove_dir_all(Path::new(&out));
}

#[test]
fn lane_changes_hold_at_one_record_a_second_with_lane_fields_or_a_site() {
    assert!(
        sumo_available(),
        "sumo is needed (apt-get install sumo sumo-tools)"
    );
    // SUMO's default step is 1 s: at one record a second a vehicle off the ramp is seen once
    // in the acceleration lane before the lane beside it (lane fields), and a change spans
    // two or three records
    for mode in ["lanes", "site"] {
        let (out, v) = score(
            &format!("hz1-{mode}"),
            &[
                ("MODE", mode),
                ("HZ", "1"),
                ("SCENARIOS", "a_lane_changes e_lane_drop i_on_ramp"),
            ],
        );
        for s in ["a_lane_changes", "e_lane_drop", "i_on_ramp"] {
            let p = num(&v, &[s, "lane_crossing", "precision"]);
            let r = num(&v, &[s, "lane_crossing", "recall"]);
            assert!(p >= 0.95, "{mode} {s}: lane_crossing precision {p} < 0.95");
            assert!(r >= 0.95, "{mode} {s}: lane_crossing recall {r} < 0.95");
        }
        let _ = std::fs::remove_dir_all(Path::new(&out));
    }
}

#[test]
fn lane_changes_hold_at_one_record_a_second_from_positions_alone() {
    assert!(
        sumo_available(),
        "sumo is needed (apt-get install sumo sumo-tools)"
    );
    // A record a second from lat/lon only: a vehicle lands in every other 30 m tile, so the
    // learned lanes must run through pieces the traffic skipped, and an on-ramp's merging
    // traffic must not join the acceleration lane to the main lane. The targets of learned
    // lanes: precision >= 0.90, recall >= 0.85.
    let scenarios = ["b_stop", "e_lane_drop", "f_curve", "i_on_ramp"];
    let (out, v) = score(
        "hz1-positions",
        &[
            ("MODE", "positions"),
            ("HZ", "1"),
            ("SCENARIOS", &scenarios.join(" ")),
        ],
    );
    for s in scenarios {
        let p = num(&v, &[s, "lane_crossing", "precision"]);
        let r = num(&v, &[s, "lane_crossing", "recall"]);
        assert!(p >= 0.90, "{s}: lane_crossing precision {p} < 0.90");
        assert!(r >= 0.85, "{s}: lane_crossing recall {r} < 0.85");
    }
    let _ = std::fs::remove_dir_all(Path::new(&out));
}

/// The queues at the junction's stop lines (score.py's truth from SUMO's lanes, positions and
/// speeds): every queue whose first vehicle stood for the rules' `hold` with another behind it
/// is reported, every `stationary_blocker` and `queue` event names a vehicle standing in a
/// queue (none on the traffic moving between the queues), the vehicles a blocker lists are
/// those behind it, and the lane changes into the turn lanes are found.
fn check_junction(v: &Value, mode: &str) {
    let s = &v["h_junction"];
    let j = &s["junction"];
    // the scenario is what it claims: queues at the stop lines, lane changes near them
    assert!(num(j, &["to_report"]) >= 10.0, "{mode}: {j}");
    assert!(num(s, &["sumo_lane_changes"]) >= 50.0, "{mode}");
    assert!(
        num(j, &["near_lane_changes", "truth"]) >= 5.0,
        "{mode}: {j}"
    );
    assert_eq!(num(s, &["sumo_stops"]), 0.0, "{mode}");

    assert_eq!(
        num(j, &["found"]),
        num(j, &["to_report"]),
        "{mode}: {}",
        j["missed"]
    );
    assert!(num(j, &["events"]) >= num(j, &["to_report"]), "{mode}: {j}");
    assert_eq!(num(j, &["false_events"]), 0.0, "{mode}: {}", j["false"]);
    assert_eq!(
        num(s, &["congestion", "false_blocker_events"]),
        0.0,
        "{mode}"
    );
    assert_eq!(
        num(s, &["congestion", "queue_true"]),
        num(s, &["congestion", "queue_events"]),
        "{mode}"
    );
    // `blocked`: in the blocker's queue or coming up to its back, as SUMO places them; a few
    // just beyond `queue_gap` by SUMO's positions
    let near = num(j, &["blocked_in_queue"]) + num(j, &["blocked_arriving"]);
    let other = j["blocked_outside_queue"].as_array().unwrap().len() as f64;
    assert!(
        near >= 20.0 && other <= 0.15 * (near + other),
        "{mode}: {j}"
    );

    let p = num(s, &["lane_crossing", "precision"]);
    let r = num(s, &["lane_crossing", "recall"]);
    assert!(p >= 0.95 && r >= 0.95, "{mode}: lane_crossing {p} / {r}");
    let near_r = num(j, &["near_lane_changes", "recall"]);
    assert!(
        near_r >= 0.9,
        "{mode}: lane changes near the stop line {near_r}"
    );
    assert_eq!(num(s, &["wrong_way", "events"]), 0.0, "{mode}");
}

#[test]
fn queues_at_a_signalised_junction_in_every_mode_with_noise_and_drops() {
    assert!(
        sumo_available(),
        "sumo is needed (apt-get install sumo sumo-tools)"
    );
    // lanes from the records, from the site, and learned from the trajectories (where a turn
    // onto the cross street is no lane change)
    for mode in ["lanes", "site", "positions"] {
        let (out, v) = score(
            &format!("junction-{mode}"),
            &[
                ("MODE", mode),
                ("NOISE_M", "0.3"),
                ("DROP", "0.05"),
                ("SCENARIOS", "h_junction"),
            ],
        );
        check_junction(&v, mode);
        let _ = std::fs::remove_dir_all(Path::new(&out));
    }
}
