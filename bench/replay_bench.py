#!/usr/bin/env python3
"""Times `roadctx replay` against its two baselines on the peer kit's workloads, interleaved,
in one run: `replay --no-store` against the kit's hand-written Rust baseline (the same three
contract rules, `bench/contract.rules`), and `replay --db` against `roadctx ingest` of
the same file into a fresh store. Prints wall-clock medians (whole processes) and the ratios.

Usage: bench/replay_bench.py [--repeat N] [--roadctx BIN] [--before BIN] [--scratch DIR] [--rules PATH]
(--before: also time `replay --db` of another build, e.g. the previous commit's, in the same run)
Needs what bench/run_peers.py leaves in the scratch folder (the workloads and
target/release/peer-baseline). Build roadctx as the baseline is built:
  cargo build --profile bench-rules --no-default-features --bin roadctx
"""
import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
WORKLOADS = ["w3000x50.jsonl", "w600x200.jsonl"]


def timed(cmd):
    t = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {out.stderr[-1000:]}")
    return dt, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--roadctx", default=os.path.join(REPO, "target", "bench-rules", "roadctx"))
    ap.add_argument("--scratch", default=os.path.join(os.environ.get("TMPDIR", "/tmp"), "roadctx-peers"))
    ap.add_argument("--before", default=None)
    ap.add_argument("--rules", default=os.path.join(REPO, "bench", "contract.rules"))
    a = ap.parse_args()
    base = os.path.join(a.scratch, "target", "release", "peer-baseline")
    dbs = os.path.join(a.scratch, "replay-bench")
    times = {}
    for _ in range(a.repeat):
        for w in WORKLOADS:
            path = os.path.join(a.scratch, w)
            shutil.rmtree(dbs, ignore_errors=True)
            os.makedirs(dbs)
            runs = {
                "baseline": [base, path],
                "replay --no-store": [a.roadctx, "replay", "--no-store", "--rules", a.rules, path],
                "ingest": [a.roadctx, "ingest", "--db", os.path.join(dbs, "ingest"), path],
                "replay --db": [a.roadctx, "replay", "--db", os.path.join(dbs, "replay"), "--rules", a.rules, path],
            }
            if a.before:
                runs["replay --db, before"] = [a.before, "replay", "--db", os.path.join(dbs, "before"), "--rules", a.rules, path]
            for name, cmd in runs.items():
                dt, _ = timed(cmd)
                times.setdefault((w, name), []).append(dt)
    shutil.rmtree(dbs, ignore_errors=True)
    print(f"medians of {a.repeat}, load average {open('/proc/loadavg').read().split()[:3]}")
    print("| workload | baseline | replay --no-store | speed vs baseline | ingest | replay --db | time vs ingest |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for w in WORKLOADS:
        m = {n: statistics.median(times[(w, n)]) for n in ["baseline", "replay --no-store", "ingest", "replay --db"]}
        print(f"| {w} | {m['baseline']:.3f} s | {m['replay --no-store']:.3f} s | {m['baseline'] / m['replay --no-store']:.2f}× "
              f"| {m['ingest']:.3f} s | {m['replay --db']:.3f} s | {m['replay --db'] / m['ingest']:.2f}× |")
        if a.before:
            b = statistics.median(times[(w, "replay --db, before")])
            print(f"| {w}, before | | | | | {b:.3f} s | {b / m['ingest']:.2f}× |")


if __name__ == "__main__":
    sys.exit(main())
