#!/usr/bin/env python3
"""Fleet scale figures (BENCHMARKS.md, "Fleet export and queries"): a store holding UNITS
simulated units for HOURS hours (OBJECTS vehicles per unit at 10 Hz, each unit's records
carrying its `source`), exported to Parquet by `roadctx export`, then one fleet query
(records per unit and class) over the tree in DuckDB and in DataFusion.

Prints, all measured in this run:
  * export throughput (records/s) against the same-run baseline `roadctx query --format json`
    (every record read and printed), whole processes;
  * the DuckDB and DataFusion query times (medians of RUNS), and checks both give exactly the
    per-(unit, class) counts the generator wrote (an independent count, not the store's);
  * the tree's size per record, for storage projections.

Usage: bench/fleet_scale.py [--roadctx target/release/roadctx] [--units 20] [--hours 1]
       [--objects 20] [--runs 3] [--scratch DIR]
Needs pyarrow, duckdb and datafusion (scripts/test.sh pins them).
"""

import argparse
import collections
import datetime as dt
import json
import os
import shutil
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "examples"))
import fleet_backtest  # noqa: E402  (the tree reader and the two fleet queries)

CLASSES = ["car", "car", "car", "truck", "bus", "motorcycle", "bicycle"]


def generate(out, units, hours, objects):
    """Writes the fleet's records to `out` (a binary pipe); returns {(unit, class): n}."""
    counts = collections.Counter()
    base = dt.datetime(2026, 1, 15, 8, 0, tzinfo=dt.timezone.utc)
    frames = int(hours * 3600 * 10)
    for f in range(frames):
        t = base + dt.timedelta(milliseconds=100 * f)
        ts = t.strftime("%Y-%m-%dT%H:%M:%S.") + "%03dZ" % (t.microsecond // 1000)
        lines = []
        for u in range(units):
            unit = "rsu-%02d" % u
            for o in range(objects):
                cls = CLASSES[o % len(CLASSES)]
                speed = 1.0 + (o % 15)
                along = (f * speed / 10.0 + o * 13.0) % 600.0
                lines.append(
                    '{"ts":"%s","object":"%s-v%03d","class":"%s","lat":%.7f,"lon":%.7f,'
                    '"speed_mps":%.2f,"lane":"L%d","source":"%s"}\n'
                    % (ts, unit, o, cls, 48.1 + u * 0.01 + along * 8.98e-6,
                       11.5 + (o % 4) * 4.7e-5, speed, o % 4, unit))
                counts[(unit, cls)] += 1
        out.write("".join(lines).encode())
    return counts


def timed(cmd, **kw):
    t = time.perf_counter()
    p = subprocess.run(cmd, **kw)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {p.stderr[-2000:] if p.stderr else ''}")
    return time.perf_counter() - t, p


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--roadctx", default="target/release/roadctx")
    ap.add_argument("--units", type=int, default=20)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--scratch", default=os.path.join(os.environ.get("TMPDIR", "/tmp"), "roadctx-fleet"))
    a = ap.parse_args()
    shutil.rmtree(a.scratch, ignore_errors=True)
    os.makedirs(a.scratch)
    db, tree = os.path.join(a.scratch, "db"), os.path.join(a.scratch, "tree")

    t = time.perf_counter()
    ing = subprocess.Popen([a.roadctx, "ingest", "--db", db, "-"], stdin=subprocess.PIPE,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    truth = generate(ing.stdin, a.units, a.hours, a.objects)
    ing.stdin.close()
    err = ing.stderr.read().decode()
    if ing.wait() != 0:
        raise SystemExit(f"ingest failed: {err[-2000:]}")
    total = sum(truth.values())
    print(f"generated and ingested {total} records in {time.perf_counter() - t:.1f} s", flush=True)

    exp, base = [], []
    for i in range(a.runs):
        shutil.rmtree(tree, ignore_errors=True)
        s, _ = timed([a.roadctx, "export", "--db", db, "--out", tree],
                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        exp.append(s)
        s, _ = timed([a.roadctx, "query", "--format", "json", "--db", db],
                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        base.append(s)
    tree_bytes = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(tree) for f in fs)

    parts = fleet_backtest.record_parts(tree)
    duck, fusion = [], []
    for i in range(a.runs):
        t = time.perf_counter()
        got_duck = fleet_backtest.counts_duckdb(parts)
        duck.append(time.perf_counter() - t)
        t = time.perf_counter()
        got_df = fleet_backtest.counts_datafusion(parts)
        fusion.append(time.perf_counter() - t)
    want = dict(truth)
    ok = got_duck == want and got_df == want
    r = {
        "records": total,
        "units": a.units,
        "hours": a.hours,
        "objects_per_unit": a.objects,
        "parts": len(parts),
        "export_s": statistics.median(exp),
        "export_rec_per_s": total / statistics.median(exp),
        "query_json_s": statistics.median(base),
        "export_vs_query_json": statistics.median(base) / statistics.median(exp),
        "duckdb_s": statistics.median(duck),
        "datafusion_s": statistics.median(fusion),
        "tree_bytes_per_record": tree_bytes / total,
        "counts_equal_generator": ok,
        "load": open("/proc/loadavg").read().split()[:3],
    }
    print(json.dumps(r, indent=1))
    if not ok:
        raise SystemExit("the fleet queries' counts differ from what was generated")


if __name__ == "__main__":
    main()
