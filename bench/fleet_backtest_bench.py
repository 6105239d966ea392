#!/usr/bin/env python3
"""Records per second per core of the fleet backtest on Spark (examples/fleet_backtest.py,
local mode with one core) against `roadctx replay --no-store` (one process per unit, one after
the other), on the same fleet in the same run.

    python bench/fleet_backtest_bench.py --bin target/release/roadctx --units 4 --frames 6000

The fleet: `--units` units of `--frames` frames at 10 Hz with `--objects` objects each
(scripts/gen_workload.py), ingested into one store and exported (`roadctx ingest`,
`roadctx export`). Spark's time is that of `backtest_spark` after a first, untimed run over
the same parts (the session, its Python workers and the JIT warmed up); replay's is the wall
time of the processes. Both give the same events (checked). Needs the `roadctx` package
installed (`maturin build --release -m python/Cargo.toml`).
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "examples"))

import fleet_backtest as fb  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin", default=str(REPO / "target" / "release" / "roadctx"))
    ap.add_argument("--rules", default="rules/")
    ap.add_argument("--units", type=int, default=4)
    ap.add_argument("--frames", type=int, default=6000)
    ap.add_argument("--objects", type=int, default=20)
    a = ap.parse_args()
    d = Path(tempfile.mkdtemp(prefix="roadctx-fleet-bench-"))
    units = {}
    for i in range(a.units):
        unit = f"rsu-{i}"
        out = subprocess.run(
            [sys.executable, str(REPO / "scripts" / "gen_workload.py"), "--frames", str(a.frames),
             "--objects", str(a.objects), "--seed", str(i + 1)],
            capture_output=True, text=True, check=True,
        ).stdout
        lines = []
        for line in out.splitlines():
            r = json.loads(line)
            r["object"] = f"{unit}/{r['object']}"
            r["source"] = unit
            lines.append(json.dumps(r, separators=(",", ":")))
        units[unit] = d / f"{unit}.jsonl"
        units[unit].write_text("\n".join(lines) + "\n")
    subprocess.run([a.bin, "ingest", "--db", d / "db", *units.values()], check=True, capture_output=True)
    subprocess.run([a.bin, "export", "--db", d / "db", "--out", d / "tree"], check=True, capture_output=True)
    records = a.units * a.frames * a.objects

    want = {}
    t0 = time.perf_counter()
    for unit, path in units.items():
        ev = d / f"{unit}.events.jsonl"
        subprocess.run([a.bin, "replay", "--no-store", "--rules", a.rules, "--events", ev, path],
                       check=True, capture_output=True, cwd=REPO)
        want[unit] = ev.read_text().splitlines()
    replay_s = time.perf_counter() - t0

    parts = fb.record_parts(d / "tree")
    spark = fb.spark_session(1)
    try:
        fb.backtest_spark(spark, parts, a.rules)  # warm-up, untimed
        t0 = time.perf_counter()
        got = fb.backtest_spark(spark, parts, a.rules)
        spark_s = time.perf_counter() - t0
    finally:
        spark.stop()
    same = got == want
    events = sum(len(v) for v in want.values())
    print(f"{a.units} units, {records} records, {events} events (Spark's equal replay's: {same})")
    print(f"replay --no-store, 1 process at a time: {replay_s:.2f} s, {records / replay_s:,.0f} records/s per core")
    print(f"Spark local[1] + bindings:              {spark_s:.2f} s, {records / spark_s:,.0f} records/s per core")
    print(f"Spark / replay: {replay_s / spark_s:.2f}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
