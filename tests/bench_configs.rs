//! `roadctx bench configs` from the outside: the configuration study trains the learned gates,
//! searches a branch set per context, and the set gate runs exactly the searched sets; with
//! `--train-scene` the gates are trained on another scene.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn roadctx() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-bcfg-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn synth(dir: &Path, seed: &str) {
    let o = roadctx()
        .args([
            "synth",
            "--context",
            "clear,snow",
            "--frames",
            "8",
            "--scale",
            "0.5",
        ])
        .args(["--seed", seed, "-o"])
        .arg(dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn study(scene: &Path, out: &Path, train: Option<&Path>) -> (Value, Value, String) {
    let mut c = roadctx();
    c.args(["bench", "configs", "--in-process", "--scene"])
        .arg(scene)
        .arg("-o")
        .arg(out);
    if let Some(t) = train {
        c.arg("--train-scene").arg(t);
    }
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let read = |f: &str| -> Value {
        serde_json::from_str(&std::fs::read_to_string(out.join(f)).unwrap()).unwrap()
    };
    (
        read("training.json"),
        read("configs.json"),
        String::from_utf8(o.stdout).unwrap(),
    )
}

/// The set each context's search chose, checked against its own scores: within the
/// tolerance of the best, and no cheaper set within it.
fn check_sets(training: &Value) -> Vec<(String, usize)> {
    let sets = training["table"]["sets"].as_object().unwrap();
    let scores = training["sets"].as_object().unwrap();
    assert!(!sets.is_empty());
    let mut out = Vec::new();
    for (ctx, chosen) in sets {
        let v = scores[ctx].as_array().unwrap();
        assert_eq!(
            v.len(),
            63,
            "{ctx}: every non-empty set of the six branches"
        );
        let map = |s: &Value| s["map"].as_f64().unwrap();
        let cost = |s: &Value| s["cost_ms"].as_f64().unwrap();
        let best = v.iter().map(map).fold(f64::MIN, f64::max);
        assert_eq!(map(&v[0]), best, "{ctx}: scores come best first");
        let c = v.iter().find(|s| s["branches"] == *chosen).unwrap();
        assert!(map(c) >= best - 0.005, "{ctx}: {c} against best {best}");
        for s in v {
            if map(s) >= best - 0.005 {
                assert!(
                    cost(s) >= cost(c),
                    "{ctx}: {s} is cheaper than the chosen {c}"
                );
            }
        }
        out.push((ctx.clone(), chosen.as_array().unwrap().len()));
    }
    out
}

/// What the set gate's row must show: per evaluation frame, the size of the set of the
/// context γ gave it (3 for a context the training never saw).
fn expected_branches(configs: &Value, sets: &[(String, usize)]) -> (f64, f64) {
    let rows = configs.as_array().unwrap();
    let row = rows
        .iter()
        .find(|r| r["name"] == "selective: learned set")
        .expect("the set gate's row");
    let pairs = row["context_pairs"].as_array().unwrap();
    let n: usize = pairs
        .iter()
        .map(|p| {
            let label = p[1].as_str().unwrap();
            sets.iter().find(|s| s.0 == label).map_or(3, |s| s.1)
        })
        .sum();
    (
        row["branches_per_frame"].as_f64().unwrap(),
        n as f64 / pairs.len() as f64,
    )
}

/// How many frames the learned table was trained on, over all contexts.
fn trained_frames(training: &Value) -> u64 {
    training["table"]["frames"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum()
}

#[test]
fn the_set_gate_runs_the_sets_its_training_chose() {
    let scene = tmp("scene");
    synth(&scene, "5");
    let out = tmp("out");
    let (training, configs, md) = study(&scene, &out, None);
    assert!(md.contains("| selective: learned set |"), "{md}");
    assert!(md.contains("| late: all 6 branches |"), "{md}");
    let sets = check_sets(&training);
    // trained on the even frames: 4 of the 8
    let frames = trained_frames(&training);
    assert_eq!(frames, 4);
    let (got, want) = expected_branches(&configs, &sets);
    assert!(
        (got - want).abs() < 1e-12,
        "branches/frame {got}, sets say {want}"
    );
    // the gate file the child processes read holds the sets too
    let gate: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("gate.json")).unwrap()).unwrap();
    assert_eq!(gate["sets"], training["table"]["sets"]);

    // held out: trained on every frame of another scene
    let other = tmp("other");
    synth(&other, "6");
    let out2 = tmp("out2");
    let (training, configs, _) = study(&scene, &out2, Some(&other));
    let frames = trained_frames(&training);
    assert_eq!(frames, 8);
    let sets = check_sets(&training);
    let (got, want) = expected_branches(&configs, &sets);
    assert!(
        (got - want).abs() < 1e-12,
        "branches/frame {got}, sets say {want}"
    );
    for d in [scene, out, other, out2] {
        let _ = std::fs::remove_dir_all(d);
    }
}
