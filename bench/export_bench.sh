#!/usr/bin/env bash
# Parquet export throughput (BENCHMARKS.md, "Parquet export"): fills a store with 1,000,000
# records (20,000 frames at 10 Hz x 50 objects, two units, across a UTC midnight), then
# times `roadctx export` into a new tree RUNS times against the same-run baseline
# `roadctx query --format json` (every record read and printed).
# Usage: bash bench/export_bench.sh [path/to/roadctx] [RUNS]
set -euo pipefail
bin="${1:-target/release/roadctx}"
runs="${2:-3}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 - "$work/w1m.jsonl" <<'PY'
import datetime, sys
base = datetime.datetime(2026, 1, 15, 23, 30, tzinfo=datetime.timezone.utc)
with open(sys.argv[1], "w") as f:
    for fr in range(20000):
        t = base + datetime.timedelta(milliseconds=100 * fr)
        ts = t.strftime("%Y-%m-%dT%H:%M:%S.") + "%03dZ" % (t.microsecond // 1000)
        for o in range(50):
            f.write('{"ts":"%s","object":"v%02d","class":"car","lat":%.6f,"lon":11.5755,'
                    '"speed_mps":%.2f,"source":"rsu-%d"}\n'
                    % (ts, o, 48.137 + o * 0.00004 + fr * 1e-7, 10 + o % 7, o % 2))
PY
"$bin" ingest --db "$work/db" "$work/w1m.jsonl" >/dev/null
for i in $(seq 1 "$runs"); do
  /usr/bin/time -f "export: %e s wall, %U+%S s cpu, %M KB" \
    "$bin" export --db "$work/db" --out "$work/tree$i" 2>&1 >/dev/null | tail -1
  /usr/bin/time -f "query:  %e s wall, %U+%S s cpu" \
    "$bin" query --format json --db "$work/db" 2>&1 >/dev/null | tail -1
  uptime
done
du -sh "$work/w1m.jsonl" "$work/tree1" 2>/dev/null || true
