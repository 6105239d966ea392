#!/usr/bin/env bash
# The acceptance table of BENCHMARKS.md: every scenario of make_traces.sh in every input mode
# (`lanes`, `site`, `positions`, and `positions` with the lane map learned online), exact and
# with 0.3 m of position noise and 5 % of the records dropped; then table.py prints the
# tables from the eight score.json files.
#
#   scripts/sumo_scenarios/make_table.sh [OUT_DIR]
#
# OUT_DIR (default /tmp/roadctx-sumo-table) gets one make_traces.sh folder per run, named
# MODE-exact or MODE-noisy (`online` for positions learned online). ROADCTX as for
# make_traces.sh.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${1:-/tmp/roadctx-sumo-table}"
if [ -e "$out" ] && [ -n "$(ls -A "$out" 2>/dev/null)" ] && [ ! -e "$out/.roadctx-sumo-table" ]; then
  echo "error: \`$out\` is not empty and was not made by make_table.sh; give a new folder" >&2
  exit 2
fi
rm -rf "$out" && mkdir -p "$out" && touch "$out/.roadctx-sumo-table"
for run in lanes site positions online; do
  mode=$run params=""
  [ "$run" = online ] && mode=positions params="--online-lanes"
  for noise in exact noisy; do
    extra=()
    [ "$noise" = noisy ] && extra=(NOISE_M=0.3 DROP=0.05)
    env "${extra[@]}" MODE="$mode" PARAMS="$params" \
      bash "$here/make_traces.sh" "$out/$run-$noise" >"$out/$run-$noise.txt"
  done
done
/usr/bin/python3 "$here/table.py" "$out"
