#!/usr/bin/env bash
# Runs every cargo-fuzz target in fuzz/ for TARGET_SECONDS each (default 600), one after
# another under `nice -n 19`, then minimizes each corpus into tests/fixtures/fuzz/<target>/
# (replayed on stable by `cargo test --test fuzz_regressions`; hand-made `crafted-*` and
# `seed-*` files there are kept). A crash is copied there as
# `crash-<target>-<hash>` so it becomes a regression case; the script exits 1 if any target
# crashed.
#
#   scripts/fuzz_all.sh [TARGET_SECONDS] [TARGET...]
#
# Needs cargo-fuzz (`cargo install cargo-fuzz`) and a nightly toolchain, or stable with
# RUSTC_BOOTSTRAP=1 (used automatically when `cargo +nightly` is not there).
# Logs: /tmp/roadctx-fuzz/<target>.log; a summary line per target in summary.txt there.
set -u
cd "$(dirname "$0")/.."
ROOT=$PWD
SECS=${1:-600}
shift || true
TARGETS=("$@")
[ ${#TARGETS[@]} -eq 0 ] && TARGETS=(record_line model_config site_geojson rule_parser nmea kitti_calib kitti_label pcd sealed_index http_api sumo_xml)
LOGS=${FUZZ_LOGS:-/tmp/roadctx-fuzz}
TDIR=${FUZZ_TARGET_DIR:-$ROOT/target-rel-fuzz}
KEEP=${FUZZ_KEEP:-40}
mkdir -p "$LOGS"
if cargo +nightly --version >/dev/null 2>&1; then
  CARGO=(cargo +nightly)
else
  CARGO=(cargo)
  export RUSTC_BOOTSTRAP=1
fi

# seeds: the kept corpus plus the repository's own sample files of each format
seeds() {
  case $1 in
    record_line) ls tests/bad_inputs/files/rec_*.jsonl; ls rules/fixtures/*.jsonl 2>/dev/null | head -3 ;;
    model_config) ls models/*.json fusion/tests/fixtures/onnx/*.json ;;
    site_geojson) ls grammar/tests/ok/support/*.geojson rules/sites/*.geojson 2>/dev/null ;;
    rule_parser) ls rules/*.rules grammar/tests/ok/*.rules grammar/tests/err/*.rules 2>/dev/null | head -40 ;;
    nmea) ls fusion/tests/fixtures/gpsd/*.log tests/bad_inputs/files/nmea_* ;;
    kitti_calib) ls fusion/tests/fixtures/kitti/calib.txt tests/bad_inputs/files/calib_* ;;
    kitti_label) ls tests/bad_inputs/files/label_* ;;
    sealed_index) ls tests/fixtures/fuzz/sealed_index/seed-* ;;
    pcd) ls fusion/tests/fixtures/pcd/*.pcd tests/bad_inputs/files/pcd_* ;;
  esac
}

cd fuzz
for t in "${TARGETS[@]}"; do
  nice -n 19 "${CARGO[@]}" fuzz build -O --target-dir "$TDIR" "$t" >>"$LOGS/build.log" 2>&1 || { echo "build of $t failed: see $LOGS/build.log"; exit 2; }
done
status=0
echo "# $(date -u +%FT%TZ) ${SECS}s each: ${TARGETS[*]}" >>"$LOGS/summary.txt"
for t in "${TARGETS[@]}"; do
  work=corpus-work/$t
  kept=$ROOT/tests/fixtures/fuzz/$t
  # a crash of an earlier run is in $kept already: only this run's are reported
  rm -rf "artifacts/$t"
  mkdir -p "$work" "$kept" "artifacts/$t"
  cp "$kept"/* "$work"/ 2>/dev/null
  (cd "$ROOT" && seeds "$t") | while read -r f; do cp "$ROOT/$f" "$work/seed-$(basename "$f")"; done
  echo "== $t: ${SECS}s" | tee -a "$LOGS/summary.txt"
  nice -n 19 "${CARGO[@]}" fuzz run -O --target-dir "$TDIR" "$t" "$work" -- \
    -max_total_time="$SECS" -rss_limit_mb=2048 -max_len="${FUZZ_MAX_LEN:-8192}" -timeout=10 \
    -print_final_stats=1 -artifact_prefix="artifacts/$t/" >"$LOGS/$t.log" 2>&1
  rc=$?
  grep -E "^stat::number_of_executed_units|^stat::peak_rss_mb|Done [0-9]+ runs" "$LOGS/$t.log" | tee -a "$LOGS/summary.txt"
  for c in artifacts/$t/crash-* artifacts/$t/oom-* artifacts/$t/timeout-*; do
    [ -e "$c" ] || continue
    status=1
    cp "$c" "$kept/$(basename "$c" | cut -c1-20)-$t"
    echo "   FOUND $(basename "$c") (copied to $kept)" | tee -a "$LOGS/summary.txt"
  done
  [ $rc -ne 0 ] && [ $status -eq 0 ] && { echo "   fuzz run exited $rc: see $LOGS/$t.log" | tee -a "$LOGS/summary.txt"; status=1; }
  # minimize (libFuzzer merge: the inputs that add coverage), then keep at most $KEEP of
  # them, the largest under 16 KiB first; crash files stay as they are
  min=corpus-work/$t-min
  rm -rf "$min" && mkdir -p "$min"
  nice -n 19 "${CARGO[@]}" fuzz run -O --target-dir "$TDIR" "$t" "$min" "$work" -- -merge=1 >>"$LOGS/$t.log" 2>&1
  echo "   merged corpus: $(ls "$min" | wc -l) files" | tee -a "$LOGS/summary.txt"
  # hand-made cases (`crafted-*`, `seed-*`) stay whether or not they add coverage
  find "$kept" -maxdepth 1 -type f ! -name 'crash-*' ! -name 'oom-*' ! -name 'timeout-*' \
    ! -name 'crafted-*' ! -name 'seed-*' -delete
  find "$min" -maxdepth 1 -type f -size -16k -printf '%s %p\n' | sort -rn | head -n "$KEEP" |
    while read -r _ f; do cp "$f" "$kept/"; done
  echo "   kept corpus: $(ls "$kept" | wc -l) files, $(du -sk "$kept" | cut -f1) KiB" | tee -a "$LOGS/summary.txt"
done
exit $status
