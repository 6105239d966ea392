#!/usr/bin/python3
"""Prints the acceptance tables of BENCHMARKS.md from the runs of make_table.sh.

Usage: table.py OUT_DIR

OUT_DIR holds `RUN-exact/score.json` and `RUN-noisy/score.json` for RUN in lanes, site,
positions, online (score.py's output). Every figure is marked against its target (a miss in
bold with a cross): lane changes recall >= 0.95 and precision >= 0.90 with lane fields or a
site, recall >= 0.90 and precision >= 0.85 from trajectories only (for the online runs also
from the warm-up's end on, score.py's `lane_crossing_after_warmup`); every stopped blocker found within 30 s of its stop; every congestion
event naming a vehicle of a real queue; free flow silent; the wrong-way driver found, no
other vehicle named.
"""

import json
import os
import sys

RUNS = [("lanes", "lanes"), ("site", "site"), ("positions", "positions"),
        ("online", "positions online")]
NOISE = [("exact", "exact"), ("noisy", "noise + drop")]
FOUND_WITHIN_S = 30.0


def miss(ok, text):
    return text if ok else f"**{text}** ✗"


def lane_cell(s, trajectories):
    lc = s["lane_crossing"]
    if lc["truth"] == 0:
        n = lc["events"]
        return miss(n == 0, "no events" if n == 0 else f"{n} false")
    r_min, p_min = (0.90, 0.85) if trajectories else (0.95, 0.90)
    ok = lc["precision"] >= p_min and lc["recall"] >= r_min
    return miss(ok, f"{lc['precision']:.3f} / {lc['recall']:.3f} ({lc['events']})")


def blocker_cell(s):
    c = s["congestion"]
    firsts = {}
    for f in c["found_list"]:
        firsts.setdefault(f["blocker"], f["t"] - f["stop_started"])
    ok = c["found"] == c["stops"] and all(d <= FOUND_WITHIN_S for d in firsts.values()) \
        and c["false_blocker_events"] == 0
    delay = ", ".join(f"{d:.1f} s" for d in firsts.values()) or "-"
    return miss(ok, f"{c['found']}/{c['stops']} after {delay}; "
                    f"{c['queued_events']} queued, {c['false_blocker_events']} false")


def queue_cell(s):
    c = s["congestion"]
    ok = c["queue_true"] == c["queue_events"]
    return miss(ok, f"{c['queue_true']}/{c['queue_events']}")


def junction_cell(s):
    j = s["junction"]
    ok = j["found"] == j["to_report"] and j["false_events"] == 0
    n = j["near_lane_changes"]
    return miss(ok, f"{j['found']}/{j['to_report']} queues; {j['true']}/{j['events']} events "
                    f"true; `blocked` {j['blocked_in_queue']} in / {j['blocked_arriving']} "
                    f"coming / {len(j['blocked_outside_queue'])} else; near changes "
                    f"{n['matched']}/{n['truth']}")


def main(out):
    scores = {}
    for run, _ in RUNS:
        for noise, _ in NOISE:
            path = os.path.join(out, f"{run}-{noise}", "score.json")
            if os.path.exists(path):
                with open(path) as f:
                    scores[(run, noise)] = json.load(f)
    cols = [(r, n) for r, _ in RUNS for n, _ in NOISE if (r, n) in scores]
    heads = [f"{dict(RUNS)[r]}, {dict(NOISE)[n]}" for r, n in cols]
    names = sorted({k for v in scores.values() for k in v if isinstance(v[k], dict)})

    print("Lane changes, precision / recall (events):\n")
    print("| scenario (SUMO changes) | " + " | ".join(heads) + " |")
    print("|---|" + "---|" * len(cols))
    for name in names:
        truth = scores[cols[0]][name]["sumo_lane_changes"]
        print(f"| {name} ({truth}) | " + " | ".join(
            lane_cell(scores[c][name], c[0] in ("positions", "online")) for c in cols) + " |")
    online = [c for c in cols if c[0] == "online"
              and "lane_crossing_after_warmup" in scores[c][names[0]]]
    if online:
        warm = scores[online[0]].get("warmup_s", 60.0)
        print(f"\nLane changes from {warm:.0f} s of data on (the online map has seen traffic), "
              "precision / recall (events):\n")
        print("| scenario (SUMO changes then) | " + " | ".join(
            f"{dict(RUNS)[r]}, {dict(NOISE)[n]}" for r, n in online) + " |")
        print("|---|" + "---|" * len(online))
        for name in names:
            after = [dict(scores[c][name], lane_crossing=scores[c][name]
                          ["lane_crossing_after_warmup"]) for c in online]
            truth = after[0]["lane_crossing"]["truth"]
            print(f"| {name} ({truth}) | "
                  + " | ".join(lane_cell(s, True) for s in after) + " |")
    print("\nCongestion and wrong way:\n")
    print("| scenario: measure | " + " | ".join(heads) + " |")
    print("|---|" + "---|" * len(cols))
    for name in names:
        s0 = scores[cols[0]][name]
        if s0["sumo_stops"]:
            print(f"| {name}: blocker found, first event after its stop | " + " | ".join(
                blocker_cell(scores[c][name]) for c in cols) + " |")
            print(f"| {name}: `queue` events true | " + " | ".join(
                queue_cell(scores[c][name]) for c in cols) + " |")
        if "junction" in s0:
            print(f"| {name}: queues found, events naming a queued vehicle | " + " | ".join(
                junction_cell(scores[c][name]) for c in cols) + " |")
        if s0["wrong_way"]["drivers"]:
            def ww(s):
                w = s["wrong_way"]
                ok = w["found"] == w["drivers"] and w["false_events"] == 0
                return miss(ok, f"{w['found']}/{w['drivers']} ({w['events']} events)")
            print(f"| {name}: wrong-way driver found | " + " | ".join(
                ww(scores[c][name]) for c in cols) + " |")
        if not s0["sumo_stops"] and "junction" not in s0:
            def quiet(s, name=name):
                n = sum(s["events_by_rule"].get(r, 0) for r in ("stationary_blocker", "queue"))
                if name.startswith("c_"):
                    n = s["events"]
                    return miss(n == 0, f"{n} events" if n else "silent")
                return miss(n == 0, f"{n} congestion" if n else "no congestion")
            print(f"| {name}: {'all events' if name.startswith('c_') else 'congestion events'} | "
                  + " | ".join(quiet(scores[c][name]) for c in cols) + " |")

    def ww_false(s):
        n = sum(v["wrong_way"]["false_events"] for v in s.values() if isinstance(v, dict))
        return miss(n == 0, f"{n}")
    print("| all: `wrong_way_driver` on another vehicle | " + " | ".join(
        ww_false(scores[c]) for c in cols) + " |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: table.py OUT_DIR")
    main(sys.argv[1])
