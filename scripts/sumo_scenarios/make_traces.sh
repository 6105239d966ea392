#!/usr/bin/env bash
# Acceptance on SUMO traffic: builds nine geo-referenced SUMO scenarios (lane changes, a
# stop with traffic held up on two lanes, free flow, a stop on one lane with a standing
# queue, a lane drop over three edges, lane changes on a curved avenue, a two-way road with
# a wrong-way driver, queues at a signalised junction, an on-ramp whose vehicles merge from
# an acceleration lane), runs them, turns the
# floating-car data into roadctx records and the network's lanes into a site file, replays
# the standard rules over them and scores the events against SUMO's own lane-change and stop
# outputs (and the junction's queues against SUMO's positions and speeds).
#
#   scripts/sumo_scenarios/make_traces.sh [OUT_DIR]
#
# OUT_DIR (default /tmp/roadctx-sumo) gets one folder per scenario with the network, the
# SUMO outputs, records.jsonl, site.geojson, events.jsonl, and OUT_DIR/score.json (what
# tests/sumo_acceptance.rs asserts on). The table is printed on stdout.
#
# Environment: ROADCTX (the roadctx binary; default target/debug/roadctx, built if missing),
# HZ (frames per second, default 10), LC_DURATION (seconds a lane change takes, default 4),
# SEED (SUMO's random seed, default 1), NOISE_M (Gaussian position noise in metres added to
# the records, default 0: SUMO's positions are exact), DROP (fraction of records left out at
# random, default 0), PARAMS (extra `--param name=value` for replay), MODE (what the records
# carry and what the rules get, default `site`: `lanes` = SUMO's own lane fields in every
# record (lane, lane_index, lateral_offset_m), no site; `site` = lat/lon only, with the site
# file made from the network; `positions` = lat/lon only, no site: lanes estimated from the
# trajectories), SCENARIOS (the scenario names to run, default all).
# Needs the Debian packages `sumo` and `sumo-tools` (netconvert, sumo, and libsumo for
# /usr/bin/python3). Nothing is fetched; the same inputs give the same traces.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
out="${1:-/tmp/roadctx-sumo}"
hz="${HZ:-10}"
lc_duration="${LC_DURATION:-4}"
seed="${SEED:-1}"
py=/usr/bin/python3   # Debian's python: libsumo is installed for it
export SUMO_HOME="${SUMO_HOME:-/usr/share/sumo}"
for tool in netconvert sumo; do
  command -v "$tool" >/dev/null || { echo "error: \`$tool\` not found (apt-get install sumo sumo-tools)" >&2; exit 2; }
done
roadctx="${ROADCTX:-$root/target/debug/roadctx}"
if [ ! -x "$roadctx" ]; then
  (cd "$root" && cargo build --quiet --bin roadctx)
fi
step=$("$py" -c "print(1 / $hz)")
# UTM zone 32 (Munich) with the network's own offset: FCD's geo output is real WGS84.
proj="+proj=utm +zone=32 +ellps=WGS84 +datum=WGS84 +units=m +no_defs"

# The standard rules.
# OUT_DIR is emptied first, so it must be new, empty, or one this script made.
if [ -e "$out" ] && [ -n "$(ls -A "$out" 2>/dev/null)" ] && [ ! -e "$out/.roadctx-sumo" ]; then
  echo "error: \`$out\` is not empty and was not made by make_traces.sh; give a new folder" >&2
  exit 2
fi
rm -rf "$out" && mkdir -p "$out/rules" && touch "$out/.roadctx-sumo"
for f in lane_crossing congestion hypothesis wrong_way; do cp "$root/rules/$f.rules" "$out/rules/"; done
ln -s "$root/rules/fixtures" "$out/rules/fixtures"

mode="${MODE:-site}"
case "$mode" in
  lanes) fcd_flags=(--lanes) ;;
  site | positions) fcd_flags=() ;;
  *) echo "error: MODE is \`$mode\`, expected lanes, site or positions" >&2; exit 2 ;;
esac
only=" ${SCENARIOS:-a_lane_changes b_stop c_free_flow d_stop_one_lane e_lane_drop f_curve g_wrong_way h_junction i_on_ramp} "

run_scenario() {  # name nodes-file edges-file routes-file end-time [connections-file]
  local name=$1 nodes=$2 edges=$3 routes=$4 end=$5 cons=${6:-} d="$out/$1"
  case "$only" in *" $name "*) ;; *) return 0 ;; esac
  mkdir -p "$d"
  local con_flags=()
  [ -n "$cons" ] && con_flags=(--connection-files "$here/$cons")
  netconvert --node-files "$here/$nodes" --edge-files "$here/$edges" "${con_flags[@]}" \
    --proj "$proj" --output-file "$d/net.net.xml" --no-warnings >/dev/null
  sumo --net-file "$d/net.net.xml" --route-files "$here/$routes" --begin 0 --end "$end" \
    --step-length "$step" --lanechange.duration "$lc_duration" --seed "$seed" \
    --fcd-output "$d/fcd.xml" --fcd-output.geo --precision.geo 8 \
    --fcd-output.attributes x,y,angle,type,speed,pos,lane,posLat,waitingTime \
    --lanechange-output "$d/lanechanges.xml" --stop-output "$d/stops.xml" \
    --no-step-log --no-warnings --duration-log.disable >/dev/null
  "$py" "$here/net2site.py" "$d/net.net.xml" "$d/site.geojson"
  "$py" "$here/fcd2records.py" "$d/fcd.xml" "$d/records.jsonl" "${fcd_flags[@]}" \
    --noise-m "${NOISE_M:-0}" --drop "${DROP:-0}" --seed "$seed" >/dev/null
  local site_flags=()
  [ "$mode" = site ] && site_flags=(--site "$d/site.geojson")
  # shellcheck disable=SC2086
  "$roadctx" replay --rules "$out/rules" "${site_flags[@]}" --db "$d/db" \
    --events "$d/events.jsonl" ${PARAMS:-} "$d/records.jsonl" 2>"$d/replay.log"
}

run_scenario a_lane_changes road.nod.xml road3.edg.xml a_lane_changes.rou.xml 200
run_scenario b_stop road.nod.xml road2.edg.xml b_stop.rou.xml 180
run_scenario c_free_flow road.nod.xml road3.edg.xml c_free_flow.rou.xml 200
run_scenario d_stop_one_lane road.nod.xml road1.edg.xml d_stop_one_lane.rou.xml 180
run_scenario e_lane_drop drop.nod.xml drop.edg.xml e_lane_drop.rou.xml 200 drop.con.xml
run_scenario f_curve curve.nod.xml curve.edg.xml f_curve.rou.xml 200
run_scenario g_wrong_way twoway.nod.xml twoway.edg.xml g_wrong_way.rou.xml 150
run_scenario h_junction junction.nod.xml junction.edg.xml h_junction.rou.xml 320 junction.con.xml
run_scenario i_on_ramp ramp.nod.xml ramp.edg.xml i_on_ramp.rou.xml 200 ramp.con.xml
"$py" "$here/score.py" "$out" --json "$out/score.json"
