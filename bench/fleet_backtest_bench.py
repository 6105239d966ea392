#!/usr/bin/env python3
"""Records per second per core of the fleet backtest on Spark (examples/fleet_backtest.py,
local mode with one core) against `roadctx replay --no-store` (one process per unit, one after
the other, each writing its events file), on the same fleet in the same run.

    python bench/fleet_backtest_bench.py --bin target/release/roadctx --units 8 --frames 6000

The fleet: `--units` units of `--frames` frames at 10 Hz with `--objects` objects each
(scripts/gen_workload.py), ingested into one store and exported (`roadctx ingest`,
`roadctx export`). Spark's time runs from reading the tree to every unit's events written
to Parquet (`backtest_spark`), on a session warmed by a first, untimed run; replay's is the
wall time of its processes. The two alternate `--runs` times; each pair gives a ratio. Both
sides' CPU time is counted too (replay's processes; Spark's driver, JVM and Python workers).
The fixed cost of a Spark job on the warm session is measured apart: the same job over the
same parts with nothing done per unit. Both sides give the same events (checked). Needs the
`roadctx` package installed (`maturin build --release -m python/Cargo.toml`).
"""

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "examples"))

import fleet_backtest as fb  # noqa: E402


def make_fleet(d: Path, exe: str, units: int, frames: int, objects: int) -> dict:
    """Each unit's JSONL (its objects and `source` named for the unit) and the export tree
    of a store holding them all (`d/tree`)."""
    paths = {}
    for i in range(units):
        unit = f"rsu-{i}"
        out = subprocess.run(
            [sys.executable, str(REPO / "scripts" / "gen_workload.py"), "--frames", str(frames),
             "--objects", str(objects), "--seed", str(i + 1)],
            capture_output=True, text=True, check=True,
        ).stdout
        lines = []
        for line in out.splitlines():
            r = json.loads(line)
            r["object"] = f"{unit}/{r['object']}"
            r["source"] = unit
            lines.append(json.dumps(r, separators=(",", ":")))
        paths[unit] = d / f"{unit}.jsonl"
        paths[unit].write_text("\n".join(lines) + "\n")
    subprocess.run([exe, "ingest", "--db", d / "db", *paths.values()], check=True, capture_output=True)
    subprocess.run([exe, "export", "--db", d / "db", "--out", d / "tree"], check=True, capture_output=True)
    shutil.rmtree(d / "db")
    return paths


def children_cpu_s() -> float:
    u = resource.getrusage(resource.RUSAGE_CHILDREN)
    return u.ru_utime + u.ru_stime


def tree_cpu_s(root: int) -> float:
    """CPU seconds of this process and of `root` with its descendants (the JVM, its Python
    daemon and workers), from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    parent, cpu = {}, {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            f = (p / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent[int(p.name)] = int(f[1])
        cpu[int(p.name)] = (int(f[11]) + int(f[12])) / tick
    total = cpu.get(os.getpid(), 0.0)
    for pid in cpu:
        q = pid
        while q > 1 and q != root:
            q = parent.get(q, 0)
        if q == root:
            total += cpu[pid]
    return total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin", default=str(REPO / "target" / "release" / "roadctx"))
    ap.add_argument("--rules", default="rules/")
    ap.add_argument("--units", type=int, default=8)
    ap.add_argument("--frames", type=int, default=6000)
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    d = Path(tempfile.mkdtemp(prefix="roadctx-fleet-bench-"))
    try:
        return bench(a, d)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def bench(a, d: Path) -> int:
    units = make_fleet(d, a.bin, a.units, a.frames, a.objects)
    records = a.units * a.frames * a.objects
    parts = fb.record_parts(d / "tree")

    def replay():
        want = {}
        for unit, path in units.items():
            ev = d / f"{unit}.events.jsonl"
            subprocess.run([a.bin, "replay", "--no-store", "--rules", a.rules, "--events", ev, path],
                           check=True, capture_output=True, cwd=REPO)
            want[unit] = ev
        return want

    print(f"{a.units} units, {records} records; load {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    spark = fb.spark_session(1)
    jvm = spark.sparkContext._jvm.java.lang.ProcessHandle.current().pid()
    try:
        fb.backtest_spark(spark, parts, a.rules, d / "warm")  # warm-up, untimed
        fixed = []
        for _ in range(a.runs):
            t0 = time.perf_counter()
            fb.per_unit_job(spark, parts, lambda unit, paths: 0)
            fixed.append(time.perf_counter() - t0)
        rows = []
        for run in range(a.runs):
            c0, t0 = children_cpu_s(), time.perf_counter()
            want = replay()
            replay_s, replay_cpu = time.perf_counter() - t0, children_cpu_s() - c0
            out = d / f"events-{run}"
            c0, t0 = tree_cpu_s(jvm), time.perf_counter()
            counts = fb.backtest_spark(spark, parts, a.rules, out)
            spark_s, spark_cpu = time.perf_counter() - t0, tree_cpu_s(jvm) - c0
            got = fb.read_events(out)
            same = got == {u: p.read_text().splitlines() for u, p in want.items()}
            rows.append((replay_s, replay_cpu, spark_s, spark_cpu, same, sum(counts.values())))
            shutil.rmtree(out)
    finally:
        spark.stop()
    print(f"events {rows[0][5]}; Spark's equal replay's in every run: {all(r[4] for r in rows)}")
    print(f"fixed cost of a Spark job over the parts, nothing per unit: "
          f"{' '.join(f'{t:.2f}' for t in fixed)} s")
    print("run  replay s (cpu)   Spark s (cpu)    replay rec/s  Spark rec/s  ratio (cpu ratio)")
    for i, (rs, rc, ss, sc, _, _) in enumerate(rows):
        print(f"{i + 1:3d}  {rs:6.2f} ({rc:5.2f})  {ss:6.2f} ({sc:5.2f})  "
              f"{records / rs:12,.0f}  {records / ss:11,.0f}  {rs / ss:5.2f} ({rc / sc:.2f})")
    med = statistics.median(r[0] / r[2] for r in rows)
    print(f"median ratio Spark / replay, records/s per core: {med:.2f}; "
          f"load {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    return 0 if all(r[4] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
