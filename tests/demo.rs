//! `roadctx demo` end to end: the bundled scene (rain, then clear; a truck braking to a
//! standstill in the rightmost lane with a car and a van queued behind it; two lane changes)
//! rendered to raw sensor files and run through the whole pipeline. The events it prints are
//! checked against the scene's script through the demo's own `truth:` names (which road user
//! of the track file each object id was, by IoU with the KITTI labels): the congestion event
//! names the truck as the blocker, the lane changes are found, and nothing that moves is
//! called a blocker or a queue; the object ids score MOTA and IDF1 ≥ 0.70 and at most 10 % false positives
//! against the track file.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

/// One printed traffic event: phase, rule, and the scripted road users behind its objects.
#[derive(Debug)]
struct Event {
    phase: String,
    rule: String,
    fields: serde_json::Value,
    truth: Vec<(String, String)>,
}

/// The lines under `traffic events` of the demo's output.
fn events(stdout: &str) -> Vec<Event> {
    stdout
        .lines()
        .skip_while(|l| !l.starts_with("traffic events"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .map(|l| {
            let words: Vec<&str> = l.split_whitespace().collect();
            let (body, truth) = l.rsplit_once(" (truth: ").unwrap_or((l, ""));
            let fields = body
                .rfind(" {")
                .and_then(|k| serde_json::from_str(&body[k + 1..]).ok())
                .unwrap_or(serde_json::Value::Null);
            let truth = truth
                .trim_end_matches(')')
                .split(", ")
                .filter_map(|p| p.split_once('='))
                .map(|(o, g)| (o.to_string(), g.to_string()))
                .collect();
            Event {
                phase: words[1].to_string(),
                rule: words[2].to_string(),
                fields,
                truth,
            }
        })
        .collect()
}

fn names(e: &Event) -> Vec<&str> {
    e.truth.iter().map(|(_, g)| g.as_str()).collect()
}

/// The scripted road user behind the object id in field `key` of the event.
fn truth_of<'a>(e: &'a Event, key: &str) -> Option<&'a str> {
    let id = e.fields.get(key)?.as_str()?;
    e.truth
        .iter()
        .find(|(o, _)| o == id)
        .map(|(_, g)| g.as_str())
}

#[test]
fn the_demo_finds_the_blocking_truck_and_the_lane_changes() {
    let dir = std::env::temp_dir().join(format!("roadctx-demo-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let rules = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("rules");
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["demo", "--dir"])
        .arg(&dir)
        .arg("--rules")
        .arg(&rules)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ev = events(&stdout);
    let starts: Vec<&Event> = ev.iter().filter(|e| e.phase == "start").collect();
    assert!(!starts.is_empty(), "{stdout}");

    // the story first: frames, contexts, the gate's choices, tracks, events per rule; then
    // the traffic events; the decision-fusion hypotheses only counted
    let at = |prefix: &str| {
        stdout
            .lines()
            .position(|l| l.starts_with(prefix))
            .unwrap_or_else(|| panic!("no line `{prefix}…`:\n{stdout}"))
    };
    let order = [
        at("roadctx demo: 160 frames"),
        at("contexts: rain in frames 0-79"),
        at("gate: "),
        at("tracks: "),
        at("events started, per rule: "),
        at("traffic events"),
        at("hypothesis events"),
    ];
    assert!(order.windows(2).all(|w| w[0] < w[1]), "{stdout}");
    assert!(
        stdout.lines().any(|l| l.contains("clear in frames 80-159")),
        "{stdout}"
    );
    assert!(
        ev.iter().all(|e| !e.rule.starts_with("hypothesis")),
        "hypotheses are counted, not listed: {stdout}"
    );
    let per_rule = &stdout.lines().nth(order[4]).unwrap_or_default();
    let hyp_started: usize = per_rule
        .split(", ")
        .filter(|p| p.contains("hypothesis"))
        .filter_map(|p| p.rsplit(' ').next()?.parse::<usize>().ok())
        .sum();
    let hyp_line = stdout.lines().nth(order[6]).unwrap_or_default();
    assert!(
        hyp_started > 0 && hyp_line.contains(&format!(": {hyp_started} started")),
        "the hypothesis count agrees with the per-rule counts: {per_rule} / {hyp_line}"
    );
    // hypotheses are on confirmed tracks, so on road users that exist: at least 80 % of the
    // starts are on an object id matched to a scripted road user (measured 44 of 49; the rest
    // are on a track whose box never overlaps its label by half, or clutter by the kerb)
    let on_truth: usize = hyp_line
        .split_once(" started (")
        .and_then(|(_, r)| r.split(' ').next()?.parse().ok())
        .unwrap_or_else(|| panic!("no count of starts on road users: {hyp_line}"));
    assert!(
        on_truth as f64 >= 0.8 * hyp_started as f64,
        "hypotheses on objects that do not exist: {hyp_line}"
    );
    assert!(
        !String::from_utf8_lossy(&out.stderr).contains(" hypothesis"),
        "without --verbose no transition is listed as it happens"
    );

    // the congestion event: the truck stands still for the rule's 10 s with the queue behind
    // it, and the event names its track as the blocker
    let blocker = starts
        .iter()
        .find(|e| e.rule == "stationary_blocker" && truth_of(e, "blocker") == Some("truck-1"))
        .unwrap_or_else(|| panic!("no stationary_blocker naming truck-1:\n{stdout}"));
    assert!(
        blocker.fields["queued"].as_f64().unwrap() >= 1.0,
        "{stdout}"
    );
    assert_eq!(blocker.fields["lane"], "L1", "{stdout}");

    // only road users that stand still are blockers or queue heads
    let stopped = ["truck-1", "car-2", "van-3"];
    for e in starts
        .iter()
        .filter(|e| e.rule == "stationary_blocker" || e.rule == "queue")
    {
        let who = truth_of(e, "blocker").or_else(|| truth_of(e, "head"));
        assert!(
            who.is_some_and(|n| stopped.contains(&n)),
            "congestion on a moving or unknown object: {e:?}\n{stdout}"
        );
    }

    // the lane changes: car-5 (lane 3 to 4, oncoming) and car-4 (cuts in ahead of the truck)
    let crossings: Vec<&str> = starts
        .iter()
        .filter(|e| e.rule == "lane_crossing")
        .flat_map(|e| names(e))
        .collect();
    assert!(crossings.contains(&"car-5"), "{stdout}");
    assert!(crossings.contains(&"car-4"), "{stdout}");
    // and no lane crossing by a vehicle of the queue, which never leaves its lane
    assert!(
        crossings.iter().all(|n| !stopped.contains(n)),
        "{crossings:?}\n{stdout}"
    );
    // the ids are worth their events: MOTA and IDF1 against the track file at the targets
    // (a box cut by occlusion takes its vehicle's whole LiDAR extent, flat marks are no
    // road users)
    let tracks = stdout
        .lines()
        .find(|l| l.starts_with("tracks:") && l.contains("MOTA"))
        .unwrap_or_else(|| panic!("no tracks line\n{stdout}"));
    let figure = |name: &str| -> f64 {
        let rest = &tracks[tracks.find(name).unwrap() + name.len()..];
        rest.trim_start()
            .split(|c: char| c == ',' || c.is_whitespace())
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(figure("MOTA") >= 0.70, "{tracks}");
    assert!(figure("IDF1") >= 0.70, "{tracks}");
    // and at most 10 % of the ground truth false positives (a road user that stood in the
    // seed frames and left is no ghost box)
    let count = |after: &str| -> f64 {
        let head = &tracks[..tracks.find(after).unwrap()];
        head.rsplit(|c: char| !c.is_ascii_digit())
            .find(|w| !w.is_empty())
            .unwrap()
            .parse()
            .unwrap()
    };
    let (fp, gt) = (count(" false positives"), count(" ground-truth objects"));
    assert!(fp <= 0.10 * gt, "{tracks}");
    let _ = std::fs::remove_dir_all(&dir);
}
