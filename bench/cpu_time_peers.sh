#!/bin/bash
# CPU time (user + system, /usr/bin/time) of roadctx's contract peer against the peer kit's
# hand-written Rust baseline, interleaved N times per workload: a ratio that the load of a
# shared machine disturbs less than wall-clock rates.
# usage: bench/cpu_time_peers.sh N [SCRATCH]   (SCRATCH as bench/run_peers.py's, default /tmp/roadctx-peers)
# Ours is built as the baseline is (opt-level 3, one codegen unit, thin LTO: the `bench-rules`
# profile of Cargo.toml); OURS=PATH measures another build (e.g. target/release/roadctx-bench-rules).
set -euo pipefail
n=${1:-10}
scratch=${2:-/tmp/roadctx-peers}
ours=${OURS:-${CARGO_TARGET_DIR:-target}/bench-rules/roadctx-bench-rules}
base=$scratch/target/release/peer-baseline
[ -x "$ours" ] || { echo "build it first: cargo build --profile bench-rules --no-default-features --features bench-peer --bin roadctx-bench-rules" >&2; exit 1; }
[ -x "$base" ] || { echo "run python3 bench/run_peers.py once first (it builds $base and the workloads)" >&2; exit 1; }
cpu() { { /usr/bin/time -f "%U %S" "$@" >/dev/null; } 2>&1 | tail -1 | awk '{print $1 + $2}'; }
for w in w3000x50 w600x200; do
  o=0; b=0
  for _ in $(seq "$n"); do
    o=$(echo "$o + $(cpu "$ours" "$scratch/$w.jsonl")" | bc)
    b=$(echo "$b + $(cpu "$base" "$scratch/$w.jsonl")" | bc)
  done
  echo "$w: roadctx ${o} s, baseline ${b} s CPU over $n runs each; baseline/roadctx = $(echo "scale=3; $b / $o" | bc)"
done
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
