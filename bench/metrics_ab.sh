#!/bin/bash
# Alternates two builds of the fusion `image_fusion` bench on the metric rows only (the
# `ROADCTX_CPU_TIME=1` loops: wall and CPU per iteration), so a change to the metric report
# is compared with its baseline in the same minutes of a shared machine.
#
#   bench/metrics_ab.sh OLD_BENCH_BINARY NEW_BENCH_BINARY [ROUNDS]
#
# Build each with `cargo bench -p roadctx-fusion --bench image_fusion --no-run` (the baseline
# in a worktree of the old commit with its own CARGO_TARGET_DIR); the binary is the
# `image_fusion-*` file under `TARGET/release/deps/` that the build prints.
set -euo pipefail
old=${1:?old bench binary}
new=${2:?new bench binary}
rounds=${3:-5}
for i in $(seq 1 "$rounds"); do
  for b in old new; do
    bin=$old; [ "$b" = new ] && bin=$new
    ROADCTX_CPU_TIME=1 "$bin" --bench --profile-time 1 nothing_matches 2>&1 \
      | grep -E "all_metric|ssim_two|paper_five" | sed "s/^/$b round $i: /"
  done
done
