//! The evaluation budget through `roadctx replay`: a rule whose cost grows with the square of
//! the frame, over a frame of 10,000 objects, is suspended once it takes more than its
//! budget, the replay finishes by itself and names it, and a cheap rule of the same file still
//! reports its events. `--eval-budget` sets the budget. The standard rules over the peer
//! kit's workload stay far below the default.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod scratch;

use std::io::Write;
use std::path::Path;
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use roadctx::runtime::{load_rules, EngineOptions, Frame, FrameReader, DEFAULT_BUDGET_STEPS};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn tmp(name: &str) -> scratch::Scratch {
    let d = scratch::Scratch::new(&format!("budget-{name}"));
    d
}

/// Runs `roadctx replay ARGS` in `dir`, killed if it runs past `limit`; its exit status (None:
/// killed) and stderr.
fn replay(dir: &Path, args: &[&str], limit: Duration) -> (Option<ExitStatus>, String) {
    let err_path = dir.join("stderr.txt");
    let mut child = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .arg("replay")
        .args(args)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    (status, std::fs::read_to_string(err_path).unwrap())
}

const RULES: &str = r#"
// every unordered pair of vehicles, with a neighbourhood count at each: 50 million pairs
// over 10,000 objects
rule hostile {
  match {a, b}: object(vehicle)
  when count(x: object(vehicle) within 5 m of a where x != b) > 1000000
}

rule fast {
  match o: object(vehicle)
  when o.speed_mps > 20 m/s
  emit fast { object: o.object }
}
"#;

#[test]
fn a_quadratic_rule_over_a_large_frame_is_suspended_and_the_replay_goes_on() {
    let dir = tmp("large");
    let rules = dir.join("hostile.rules");
    std::fs::write(&rules, RULES).unwrap();
    // One frame of 10,000 cars on a 100 x 100 grid 3 m apart; every 1000th drives fast.
    let input = dir.join("frame.jsonl");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&input).unwrap());
    let mut fast = Vec::new();
    for i in 0..10_000 {
        let (row, col) = (i / 100, i % 100);
        let speed = if i % 1000 == 7 {
            fast.push(format!("c{i}"));
            30.0
        } else {
            5.0
        };
        writeln!(
            w,
            r#"{{"ts":"2026-01-15T08:00:00.000Z","frame":1,"object":"c{i}","class":"car","lat":{:.7},"lon":{:.7},"speed_mps":{speed},"heading_deg":0}}"#,
            40.7 + row as f64 * 3.0 / 111_195.0,
            -73.98 + col as f64 * 3.0 / 84_300.0,
        )
        .unwrap();
    }
    w.into_inner().unwrap().sync_all().unwrap();
    let events = dir.join("events.jsonl");
    let db = dir.join("db");
    let (status, stderr) = replay(
        &dir,
        &[
            "--rules",
            rules.to_str().unwrap(),
            "--db",
            db.to_str().unwrap(),
            "--events",
            events.to_str().unwrap(),
            input.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    let status = status.unwrap_or_else(|| panic!("replay still running after 60 s:\n{stderr}"));
    // The suspension is an error naming the rule, its file and line; the replay says so.
    assert_eq!(status.code(), Some(1), "{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.contains("rule `hostile`"))
        .unwrap_or_else(|| panic!("no line names the rule:\n{stderr}"));
    assert!(
        line.starts_with("error: ") && line.contains("suspended"),
        "{line}"
    );
    assert!(line.contains("hostile.rules:4"), "{line}");
    assert!(
        stderr.contains("replayed 10000 records in 1 frames"),
        "{stderr}"
    );
    // The cheap rule of the same file reported every fast car; the hostile one nothing.
    let text = std::fs::read_to_string(&events).unwrap();
    let evs: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut started: Vec<String> = evs
        .iter()
        .filter(|e| e["rule"] == "fast" && e["status"] == "start")
        .map(|e| e["objects"][0].as_str().unwrap().to_string())
        .collect();
    started.sort();
    fast.sort();
    assert_eq!(started, fast);
    assert!(evs.iter().all(|e| e["rule"] == "fast"), "{text}");
}

#[test]
fn the_budget_is_set_on_the_command_line() {
    // 6 cars per frame: the lane-crossing rule takes 6 steps a frame, over a budget of 5.
    let input = format!("{ROOT}/rules/fixtures/lane_change.jsonl");
    let rules = format!("{ROOT}/rules/lane_crossing.rules");
    let run = |budget: &str, tag: &str| {
        let dir = tmp(tag);
        let db = dir.join("db");
        let mut args = vec!["--rules", &rules, "--db", db.to_str().unwrap(), &input];
        args.extend(["--eval-budget", budget]);
        let (status, stderr) = replay(&dir, &args, Duration::from_secs(60));
        (status.unwrap().code(), stderr)
    };
    let (code, stderr) = run("5", "five");
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("error: rule `lane_crossing`")
            && stderr.contains("more than 5 evaluation steps at frame 1"),
        "{stderr}"
    );
    // 0 is no limit
    let (code, stderr) = run("0", "none");
    assert_eq!(code, Some(0), "{stderr}");
    assert!(!stderr.contains("suspended"), "{stderr}");
}

#[test]
fn the_standard_rules_take_a_small_part_of_the_default_budget() {
    // The peer kit's workload (300 frames of 200 objects: queues, lane changes), generated
    // by its script; every rule of rules/ (the contract rules included).
    let dir = tmp("standard");
    let workload = dir.join("workload.jsonl");
    let out = Command::new("python3")
        .arg(format!("{ROOT}/scripts/gen_workload.py"))
        .args(["--frames", "300", "--objects", "200", "-o"])
        .arg(&workload)
        .output()
        .expect("python3 runs scripts/gen_workload.py");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let loaded = load_rules(
        Path::new(&format!("{ROOT}/rules")),
        None,
        &Default::default(),
    )
    .unwrap();
    let names: Vec<String> = loaded.plan.rules.iter().map(|r| r.name.clone()).collect();
    let mut engine = loaded.engine(EngineOptions::default());
    let file = std::io::BufReader::new(std::fs::File::open(&workload).unwrap());
    let mut rd = FrameReader::new(file);
    let mut frame = Frame::default();
    let mut frames = 0;
    while rd.next_frame(&mut engine.syms, &mut frame).unwrap() {
        engine.eval_frame(&mut frame);
        frames += 1;
    }
    assert_eq!(frames, 300);
    assert!(engine.suspended_rules().is_empty());
    let peak = engine.peak_steps();
    assert!(
        names.len() >= 7 && peak.iter().all(|&n| n >= 200),
        "{names:?} {peak:?}"
    );
    // (at most a few thousand steps: the pair join and the sets' neighbourhoods bound them)
    for (name, &n) in names.iter().zip(peak) {
        assert!(
            n * 1000 < DEFAULT_BUDGET_STEPS,
            "`{name}` took {n} steps in one frame"
        );
    }
}
