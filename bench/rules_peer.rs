//! `roadctx-bench-rules`: the roadctx peer of the rule-engine benchmark kit
//! (`shared/bench/peers/README.md`). Loads the contract rules (`bench/contract.rules`
//! by default) through the real checker and compiler, streams the workload one frame at a
//! time through the engine, and prints the kit's JSON line:
//! `{"peer","version","records","frames","r1","r2","r3","engine_s","total_s","engine_rps","e2e_rps"}`.
//!
//! Usage: `roadctx-bench-rules WORKLOAD.jsonl [--rules PATH] [--events]`. `--events` also runs
//! the event lifecycle (start / update / end), which the contract does not count.

use std::collections::BTreeMap;
use std::io::BufReader;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use roadctx::runtime::{load_rules, EngineOptions, Frame, FrameReader};

fn main() -> ExitCode {
    let t0 = Instant::now();
    let mut args = std::env::args().skip(1);
    let mut workload = None;
    let mut rules = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/bench/contract.rules"));
    let mut events = false;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--rules" => match args.next() {
                Some(p) => rules = PathBuf::from(p),
                None => return usage(),
            },
            "--events" => events = true,
            _ if workload.is_none() => workload = Some(a),
            _ => return usage(),
        }
    }
    let Some(workload) = workload else {
        return usage();
    };
    let loaded = match load_rules(&rules, None, &BTreeMap::new()) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let names: Vec<String> = loaded.plan.rules.iter().map(|r| r.name.clone()).collect();
    let opts = EngineOptions {
        events,
        ..EngineOptions::default()
    };
    let proj = loaded.plan.projection(events);
    let mut engine = loaded.engine(opts);
    let file = match std::fs::File::open(&workload) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("error: cannot read `{workload}`: {e}");
            return ExitCode::FAILURE;
        }
    };
    let mut reader = FrameReader::new(BufReader::with_capacity(1 << 16, file)).projection(proj);
    let mut frame = Frame::default();
    let (mut engine_s, mut n_events) = (0f64, 0u64);
    loop {
        match reader.next_frame(&mut engine.syms, &mut frame) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => {
                eprintln!("error: reading `{workload}`: {e}");
                return ExitCode::FAILURE;
            }
        }
        let t = Instant::now();
        n_events += engine.eval_frame(&mut frame).len() as u64;
        engine_s += t.elapsed().as_secs_f64();
    }
    for b in reader.bad.iter().take(10) {
        eprintln!("{workload}:{}: {}", b.line, b.reason);
    }
    let count = |name: &str| {
        names
            .iter()
            .position(|n| n == name)
            .map_or(0, |i| engine.matches[i])
    };
    let records = reader.records;
    let total_s = t0.elapsed().as_secs_f64();
    println!(
        "{{\"peer\":\"roadctx\",\"version\":\"roadctx {} (compiled plan)\",\"records\":{records},\"frames\":{},\"r1\":{},\"r2\":{},\"r3\":{},\"events\":{n_events},\"engine_s\":{engine_s:.6},\"total_s\":{total_s:.6},\"engine_rps\":{:.1},\"e2e_rps\":{:.1}}}",
        env!("CARGO_PKG_VERSION"),
        engine.frames(),
        count("lane_crossing"),
        count("congestion"),
        count("hypothesis"),
        records as f64 / engine_s.max(1e-12),
        records as f64 / total_s
    );
    ExitCode::SUCCESS
}

fn usage() -> ExitCode {
    eprintln!("usage: roadctx-bench-rules WORKLOAD.jsonl [--rules PATH] [--events]");
    ExitCode::from(2)
}
