//! The contract rules R1–R3 (`bench/contract.rules`) give exactly the counts of the peer
//! kit's independent reference checker (`reference.py`) on a fixed workload, and every
//! frame's R2 count equals an all-pairs count done here without the engine's pruned join.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::Path;

use roadctx::ingest::open_source;
use roadctx::runtime::{load_rules, EngineOptions, Frame, FrameReader};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn haversine(a: (f64, f64), b: (f64, f64)) -> f64 {
    let r = 6_371_000.0f64;
    let (p1, p2) = (a.0.to_radians(), b.0.to_radians());
    let (dp, dl) = ((b.0 - a.0).to_radians(), (b.1 - a.1).to_radians());
    let h = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
    2.0 * r * h.sqrt().asin()
}

#[test]
fn contract_counts_equal_the_reference_checker() {
    let expected: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!(
            "{ROOT}/tests/fixtures/contract_small.expected.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let loaded = load_rules(
        Path::new(&format!("{ROOT}/bench/contract.rules")),
        None,
        &BTreeMap::new(),
    )
    .unwrap();
    let names: Vec<String> = loaded.plan.rules.iter().map(|r| r.name.clone()).collect();
    assert_eq!(names, ["lane_crossing", "congestion", "hypothesis"]);
    for events in [false, true] {
        let mut engine = loaded_engine(events);
        let src = open_source(&format!("{ROOT}/tests/fixtures/contract_small.jsonl.gz")).unwrap();
        let mut rd = FrameReader::new(src);
        let mut frame = Frame::default();
        let mut r2_naive_total = 0u64;
        while rd.next_frame(&mut engine.syms, &mut frame).unwrap() {
            // All pairs, no index: the engine's pruned join must agree frame by frame.
            let before = engine.matches[1];
            let o = &frame.objs;
            let mut naive = 0u64;
            for i in 0..o.len() {
                for j in i + 1..o.len() {
                    let (a, b) = (&o[i], &o[j]);
                    naive += (a.lane == b.lane
                        && a.speed_mps < 0.5
                        && b.speed_mps < 0.5
                        && haversine((a.lat, a.lon), (b.lat, b.lon)) < 15.0)
                        as u64;
                }
            }
            engine.eval_frame(&mut frame);
            assert_eq!(
                engine.matches[1] - before,
                naive,
                "R2 in frame {}",
                engine.frames()
            );
            r2_naive_total += naive;
        }
        assert!(rd.bad.is_empty(), "{:?}", rd.bad);
        assert_eq!(rd.records, expected["records"].as_u64().unwrap());
        assert_eq!(engine.frames(), expected["frames"].as_u64().unwrap());
        assert_eq!(engine.matches[0], expected["r1"].as_u64().unwrap(), "R1");
        assert_eq!(engine.matches[1], expected["r2"].as_u64().unwrap(), "R2");
        assert_eq!(r2_naive_total, expected["r2"].as_u64().unwrap());
        assert_eq!(engine.matches[2], expected["r3"].as_u64().unwrap(), "R3");
    }

    fn loaded_engine(events: bool) -> roadctx::runtime::Engine {
        let l = load_rules(
            Path::new(&format!("{ROOT}/bench/contract.rules")),
            None,
            &BTreeMap::new(),
        )
        .unwrap();
        l.engine(EngineOptions {
            events,
            ..EngineOptions::default()
        })
    }
}

/// The full peer workloads, when the kit's generator output is at hand
/// (`ROADCTX_PEER_WORKLOADS=DIR` holding `w3000x50.jsonl` and `w600x200.jsonl`).
#[test]
#[ignore = "needs the generated peer workloads (40 MB each); run with --ignored"]
fn full_workloads_match_the_published_reference_counts() {
    let dir =
        std::env::var("ROADCTX_PEER_WORKLOADS").unwrap_or_else(|_| "/tmp/roadctx-peers".into());
    for (name, want) in [
        ("w3000x50.jsonl", [3143, 14157, 69502]),
        ("w600x200.jsonl", [3737, 22353, 46176]),
    ] {
        let l = load_rules(
            Path::new(&format!("{ROOT}/bench/contract.rules")),
            None,
            &BTreeMap::new(),
        )
        .unwrap();
        let mut engine = l.engine(EngineOptions {
            events: false,
            ..EngineOptions::default()
        });
        let mut rd = FrameReader::new(open_source(&format!("{dir}/{name}")).unwrap());
        let mut frame = Frame::default();
        while rd.next_frame(&mut engine.syms, &mut frame).unwrap() {
            engine.eval_frame(&mut frame);
        }
        assert_eq!(engine.matches, want, "{name}");
    }
}
