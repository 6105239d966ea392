#!/usr/bin/python3
"""Scores roadctx events against SUMO's ground truth for the scenarios of make_traces.sh.

Usage: score.py OUT_DIR [--json SCORE.json] [--tolerance 2.0] [--warmup-s 60]

Ground truth is SUMO's own output, never the rules' inputs:
* lane changes: `--lanechange-output` (`<change id time from to>`; with `--lanechange.duration`
  SUMO logs the change at the middle of the manoeuvre, when the vehicle's lane switches).
  A `lane_crossing` event (its start) matches a change of the same vehicle within
  +-tolerance seconds; each change and each event is matched at most once (greedy, in time
  order). Precision = matched events / events, recall = matched changes / changes.
  `lane_crossing_after_warmup` scores the same from `--warmup-s` on (the changes and the
  events of that time or later; a change just after it whose event started just before
  counts as missed), for a unit that learns its lanes while it runs.
* the blocking stop: `--stop-output` (`<stopinfo id lane pos started ended>`). A
  `stationary_blocker` event is a true blocker when it names the stopped vehicle and starts
  during the stop. Events naming another vehicle are split into `queued` (that vehicle was
  itself standing in the stopped vehicle's lane, upstream of it, during the stop or while
  its queue discharges, up to 60 s after: the rule's documented "b blocks c" case; or it
  was in a queue at a signal's stop line, below) and false. The queue behind the blocker
  (vehicles held up, slower than 5 m/s, in its lane within 20 m of the one ahead, chained
  back from the blocker, by SUMO's lane and position) is listed from the FCD at the event's
  start; the event's `queued` count is compared with SUMO's count of vehicles behind the
  blocker in its lane within `queue_gap` = 15 m (moving or not, as the rule counts them),
  and its `blocked` list with SUMO's list of them, nearest first
  (`blocked_truth_within_gap`). A `queue` event is true when its head stands in the stop's
  lane upstream of the stop during it or its discharge, or is in a queue at a stop line.
* queues at a signalised junction's approach (a network with a `traffic_light` junction):
  the approaches are the lanes coming into such a junction, each ending at its stop line.
  A queue, by SUMO's lane, position and speed at each time step: a vehicle joins the queue
  of its approach lane when it is held up (slower than HELD_MPS = 5 m/s) and either stands
  (below STANDSTILL_MPS = 0.5 m/s) within STOP_LINE_M = 10 m of the stop line with nobody
  between, or is within CHAIN_GAP_M = 20 m (front to front) behind a vehicle of the queue
  with nobody between; it stays in the queue while the queue discharges, until it is no
  longer held up or leaves the lane. A `stationary_blocker` or `queue` event is true when
  the vehicle it names (`blocker`, `head`) is in a queue at the event's start, false
  otherwise (traffic moving between the queues, upstream, or through the junction). The
  vehicles a true `stationary_blocker` lists in `blocked` are counted as in the blocker's
  queue, as coming up to its back (behind the blocker in its lane within `queue_gap` =
  15 m, not yet held up: the rule lists them moving or not), or elsewhere. A queue episode
  is a lane's unbroken run of time steps with a queue; it is to be reported once its first
  vehicle has stood (SUMO's waiting time, by STANDSTILL_MPS) for REPORT_AFTER_S = 12 s (the
  rules' `hold`, 10 s, and 2 s to spare) with a vehicle of the queue behind it; it is found
  when a true event starts during it naming a vehicle of its queue. The lane changes that
  SUMO logs within NEAR_JUNCTION_M = 100 m of a stop line are also scored on their own.
* free flow: every event of every standard rule is a false event.
* wrong-way drivers: the vehicles SUMO drives on an edge named `ghost*` (drawn over a
  carriageway against its direction). A `wrong_way_driver` event is true when it names one of
  them; every other `wrong_way_driver` event, in every scenario, is
  false. `found` counts the drivers with a true event.
"""

import argparse
import json
import os
import sys
import xml.etree.ElementTree as ET
from datetime import datetime, timezone

START = datetime(2026, 1, 15, 8, 0, 0, tzinfo=timezone.utc).timestamp()
# the scenario folders of OUT_DIR (those with events), in name order
SCENARIOS = []
STANDSTILL_MPS = 0.5
QUEUE_GAP_M = 15.0
# the queue SUMO shows behind a blocker: held up (slower than HELD_MPS) and each vehicle
# within CHAIN_GAP_M (front to front) of the one ahead of it
HELD_MPS = 5.0
CHAIN_GAP_M = 20.0
# how long after a stop its queue may still stand
DISCHARGE_S = 60.0
# a queue at a signalised approach: its head stands within STOP_LINE_M of the stop line; an
# episode is to be reported once its head has stood REPORT_AFTER_S
STOP_LINE_M = 10.0
REPORT_AFTER_S = 12.0
NEAR_JUNCTION_M = 100.0


def load_events(path):
    starts = []
    with open(path) as f:
        for line in f:
            e = json.loads(line)
            if e["status"] == "start":
                e["t"] = e["ts_us"] / 1e6 - START
                starts.append(e)
    return starts


def load_fcd(path):
    """vehicle -> {time: (lane, pos, speed)}"""
    tracks = {}
    for _, el in ET.iterparse(path, events=("end",)):
        if el.tag != "timestep":
            continue
        t = round(float(el.get("time")), 3)
        for v in el.iter("vehicle"):
            tracks.setdefault(v.get("id"), {})[t] = (
                v.get("lane"), float(v.get("pos")), float(v.get("speed")))
        el.clear()
    return tracks


def at(tracks, veh, t):
    tr = tracks.get(veh, {})
    return tr.get(round(t, 3))


def score_lane_changes(events, changes, tol):
    evs = sorted((e for e in events if e["rule"] == "lane_crossing"), key=lambda e: e["t"])
    used = set()
    matched_truth, misses, delays = 0, [], []
    for veh, t, frm, to in sorted(changes, key=lambda c: c[1]):
        best = None
        for i, e in enumerate(evs):
            if i in used or e["objects"][0] != veh or abs(e["t"] - t) > tol:
                continue
            if best is None or abs(e["t"] - t) < abs(evs[best]["t"] - t):
                best = i
        if best is None:
            misses.append({"vehicle": veh, "t": t, "from": frm, "to": to})
        else:
            used.add(best)
            matched_truth += 1
            delays.append(round(evs[best]["t"] - t, 2))
    false = [{"vehicle": e["objects"][0], "t": round(e["t"], 2),
              "offset": e["fields"].get("offset")} for i, e in enumerate(evs) if i not in used]
    delays.sort()
    return {
        "truth": len(changes), "events": len(evs), "matched": matched_truth,
        "precision": len(used) / len(evs) if evs else 1.0,
        "recall": matched_truth / len(changes) if changes else 1.0,
        "misses": misses, "false": false,
        # event start minus SUMO's change time (the middle of the manoeuvre), seconds
        "delay_s": {"min": delays[0], "median": delays[len(delays) // 2],
                    "max": delays[-1]} if delays else None,
    }


def queue_behind(tracks, stop, t):
    """Vehicles held up behind the stopped vehicle in its lane, chained by <= CHAIN_GAP_M."""
    here = []
    for veh, tr in tracks.items():
        s = tr.get(round(t, 3))
        if veh != stop["id"] and s and s[0] == stop["lane"] and s[1] < stop["pos"]:
            here.append((s[1], s[2], veh))
    chain, front = [], stop["pos"]
    for pos, speed, veh in sorted(here, reverse=True):
        if front - pos > CHAIN_GAP_M or speed >= HELD_MPS:
            break
        chain.append(veh)
        front = pos
    # what the rule's `queued` counts and `blocked` lists: any vehicle behind in the lane
    # within the gap, nearest first
    near = [veh for pos, _, veh in sorted(here, reverse=True) if stop["pos"] - pos < QUEUE_GAP_M]
    return chain, near


def in_queue(tracks, stop, veh, t):
    """Whether `veh` stands (SUMO speed below the standstill) in the stop's lane upstream of
    it at `t`, during the stop or the discharge of the queue it left (the back of a queue
    stands on after the blocker leaves, until the start-up wave reaches it)."""
    s = at(tracks, veh, t)
    return bool(s and s[0] == stop["lane"] and s[1] <= stop["pos"] and s[2] < STANDSTILL_MPS
                and stop["started"] <= t <= stop["ended"] + DISCHARGE_S)


def score_stops(events, stops, tracks, at_signal=lambda veh, t: False):
    out = {"stops": len(stops), "found": 0, "blocker_events": 0, "queued_events": 0,
           "false_blocker_events": 0, "queue_events": 0, "queue_true": 0, "found_list": []}
    found = set()
    for e in (e for e in events if e["rule"] == "stationary_blocker"):
        b = e["fields"].get("blocker")
        hit = [s for s in stops if s["id"] == b and s["started"] <= e["t"] <= s["ended"]]
        if hit:
            s = hit[0]
            out["blocker_events"] += 1
            chain, near = queue_behind(tracks, s, e["t"])
            found.add(s["id"])
            out["found_list"].append({
                "blocker": b, "lane": e["fields"].get("lane"), "t": round(e["t"], 2),
                "stop_started": s["started"], "stop_ended": s["ended"],
                "queued_field": e["fields"].get("queued"), "queued_truth_within_gap": len(near),
                "blocked_field": e["fields"].get("blocked"), "blocked_truth_within_gap": near,
                "queue_truth": chain})
        elif any(in_queue(tracks, s, b, e["t"]) for s in stops) or at_signal(b, e["t"]):
            out["queued_events"] += 1
        else:
            out["false_blocker_events"] += 1
    for e in (e for e in events if e["rule"] == "queue"):
        out["queue_events"] += 1
        head = e["fields"].get("head")
        if any(in_queue(tracks, s, head, e["t"]) for s in stops) or at_signal(head, e["t"]):
            out["queue_true"] += 1
    out["found"] = len(found)
    n = out["blocker_events"] + out["queued_events"] + out["false_blocker_events"]
    out["blocker_precision_strict"] = out["blocker_events"] / n if n else 1.0
    out["blocker_precision_stationary"] = (out["blocker_events"] + out["queued_events"]) / n \
        if n else 1.0
    out["recall"] = out["found"] / len(stops) if stops else 1.0
    return out


def signal_approaches(net_path):
    """lane id -> length, for the lanes that end at a traffic light's stop line"""
    root = ET.parse(net_path).getroot()
    lengths = {lane.get("id"): float(lane.get("length"))
               for e in root.iter("edge") if e.get("function") != "internal"
               for lane in e.iter("lane")}
    return {lane: lengths[lane] for j in root.iter("junction")
            if j.get("type") == "traffic_light" for lane in j.get("incLanes", "").split()
            if lane in lengths}


def stop_line_queues(tracks, approaches):
    """time -> {lane: [vehicles of its queue, nearest the stop line first]}, by SUMO's lane,
    position and speed. A vehicle joins the queue of its lane when it is held up (slower than
    HELD_MPS) and either stands (below STANDSTILL_MPS) within STOP_LINE_M of the stop line
    with nobody between, or is within CHAIN_GAP_M (front to front) behind a vehicle of the
    queue with nobody between; it stays in the queue while the queue discharges, until it is
    no longer held up or leaves the lane."""
    by_t = {}
    for veh, tr in tracks.items():
        for t, (lane, pos, speed) in tr.items():
            if lane in approaches:
                by_t.setdefault(t, {}).setdefault(lane, []).append((pos, speed, veh))
    queues, before = {}, set()
    for t in sorted(by_t):
        now = set()
        for lane, here in by_t[t].items():
            here.sort(reverse=True)
            chain, ahead = [], None  # ahead: (pos, in the queue) of the vehicle in front
            for pos, speed, veh in here:
                held = speed < HELD_MPS
                joins = held and (
                    veh in before
                    or (ahead is None and approaches[lane] - pos <= STOP_LINE_M
                        and speed < STANDSTILL_MPS)
                    or (ahead is not None and ahead[1] and ahead[0] - pos <= CHAIN_GAP_M))
                if joins:
                    chain.append(veh)
                    now.add(veh)
                ahead = (pos, joins)
            if chain:
                queues.setdefault(t, {})[lane] = chain
        before = now
    return queues


def standing_since(tracks):
    """vehicle -> {time: when its current standstill began}: SUMO's waiting time, by
    STANDSTILL_MPS"""
    out = {}
    for veh, tr in tracks.items():
        since, w = None, {}
        for t in sorted(tr):
            if tr[t][2] < STANDSTILL_MPS:
                since = t if since is None else since
                w[t] = since
            else:
                since = None
        out[veh] = w
    return out


def score_junction(events, tracks, changes, approaches, queues):
    """Congestion events against the queues at the stop lines (`stop_line_queues`), and the
    lane changes near them."""
    stood = standing_since(tracks)

    def queue_of(veh, t):
        for lane, chain in queues.get(round(t, 3), {}).items():
            if veh in chain:
                return lane, chain
        return None

    # the episodes: a lane's unbroken runs of time steps with a queue
    episodes = []
    for lane in sorted(approaches):
        run = None
        for t in sorted(queues):
            chain = queues[t].get(lane)
            if chain:
                if run is None or t - run["end"] > 0.15:
                    run = {"lane": lane, "start": t, "end": t, "vehicles": set(),
                           "report": False, "max_len": 0}
                    episodes.append(run)
                run["end"] = t
                run["vehicles"].update(chain)
                run["max_len"] = max(run["max_len"], len(chain))
                since = stood.get(chain[0], {}).get(t)
                if len(chain) >= 2 and since is not None and t - since >= REPORT_AFTER_S:
                    # the queue's first vehicle has stood REPORT_AFTER_S with one behind it
                    run["report"] = True
    out = {"approaches": sorted(approaches), "events": 0, "true": 0, "false": [],
           "blocked_in_queue": 0, "blocked_arriving": 0, "blocked_outside_queue": [], "by_rule": {}}
    for e in sorted((e for e in events if e["rule"] in ("stationary_blocker", "queue")),
                    key=lambda e: e["t"]):
        name = e["fields"].get("blocker") or e["fields"].get("head")
        q = queue_of(name, e["t"])
        r = out["by_rule"].setdefault(e["rule"], {"events": 0, "true": 0})
        out["events"] += 1
        r["events"] += 1
        if q is None:
            s = at(tracks, name, e["t"])
            out["false"].append({"rule": e["rule"], "vehicle": name, "t": round(e["t"], 2),
                                 "lane": e["fields"].get("lane"),
                                 "sumo": list(s) if s else None})
            continue
        out["true"] += 1
        r["true"] += 1
        lane, chain = q
        for ep in episodes:
            if ep["lane"] == lane and ep["start"] <= e["t"] <= ep["end"]:
                ep["found"] = True
        me = at(tracks, name, e["t"])
        for b in e["fields"].get("blocked") or []:
            s = at(tracks, b, e["t"])
            if b in chain:
                out["blocked_in_queue"] += 1
            elif s and me and s[0] == me[0] and 0 < me[1] - s[1] < QUEUE_GAP_M:
                # coming up to the back of the queue, not yet held up
                out["blocked_arriving"] += 1
            else:
                out["blocked_outside_queue"].append({"blocker": name, "vehicle": b,
                                                     "t": round(e["t"], 2),
                                                     "sumo": list(s) if s else None})
    report = [ep for ep in episodes if ep["report"]]
    out["episodes"] = len(episodes)
    out["to_report"] = len(report)
    out["found"] = sum(1 for ep in report if ep.get("found"))
    out["missed"] = [{"lane": ep["lane"], "start": ep["start"], "end": ep["end"],
                      "max_len": ep["max_len"]} for ep in report if not ep.get("found")]
    out["queue_recall"] = out["found"] / len(report) if report else 1.0
    out["precision"] = out["true"] / out["events"] if out["events"] else 1.0
    out["false_events"] = len(out["false"])
    # the lane changes within NEAR_JUNCTION_M of a stop line, scored on their own
    near = [c for c in changes if c[2] in approaches
            and approaches[c[2]] - c[4] <= NEAR_JUNCTION_M]
    lc = score_lane_changes(events, [c[:4] for c in near], 2.0)
    out["near_lane_changes"] = {"truth": lc["truth"], "matched": lc["matched"],
                                "recall": lc["recall"], "misses": lc["misses"]}
    return out


def score_wrong_way(events, tracks):
    drivers = sorted(v for v in tracks if v.startswith("ghost"))
    ww = [e for e in events if e["rule"] == "wrong_way_driver"]
    true, false, found = 0, [], set()
    for e in ww:
        veh = (e.get("objects") or [None])[0]
        if veh in drivers:
            true += 1
            found.add(veh)
        else:
            false.append({"vehicle": veh, "t": round(e["t"], 1)})
    return {"drivers": len(drivers), "found": len(found), "events": len(ww),
            "true_events": true, "false_events": len(false), "false": false}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--json")
    ap.add_argument("--tolerance", type=float, default=2.0)
    ap.add_argument("--warmup-s", type=float, default=60.0)
    a = ap.parse_args()
    result = {"tolerance_s": a.tolerance, "warmup_s": a.warmup_s}
    SCENARIOS[:] = sorted(n for n in os.listdir(a.out)
                          if os.path.exists(os.path.join(a.out, n, "events.jsonl")))
    for name in SCENARIOS:
        d = os.path.join(a.out, name)
        events = load_events(os.path.join(d, "events.jsonl"))
        changes = [(c.get("id"), float(c.get("time")), c.get("from"), c.get("to"),
                    float(c.get("pos")))
                   for c in ET.parse(os.path.join(d, "lanechanges.xml")).getroot().iter("change")]
        stops = [{"id": s.get("id"), "lane": s.get("lane"), "pos": float(s.get("pos")),
                  "started": float(s.get("started")), "ended": float(s.get("ended"))}
                 for s in ET.parse(os.path.join(d, "stops.xml")).getroot().iter("stopinfo")]
        tracks = load_fcd(os.path.join(d, "fcd.xml"))
        by_rule = {}
        for e in events:
            by_rule[e["rule"]] = by_rule.get(e["rule"], 0) + 1
        result[name] = {
            "vehicles": len(tracks),
            "records": sum(len(t) for t in tracks.values()),
            "events_by_rule": by_rule,
            "events": len(events),
            "sumo_lane_changes": len(changes),
            "sumo_stops": len(stops),
            "min_speed_mps": min((s[2] for t in tracks.values() for s in t.values()),
                                 default=None),
            "lane_crossing": score_lane_changes(events, [c[:4] for c in changes], a.tolerance),
            # the same from the warm-up's end on: what a unit that learns its lanes while it
            # runs gives once it has seen traffic
            "lane_crossing_after_warmup": score_lane_changes(
                [e for e in events if e["t"] >= a.warmup_s],
                [c[:4] for c in changes if c[1] >= a.warmup_s], a.tolerance),
        }
        approaches = signal_approaches(os.path.join(d, "net.net.xml"))
        at_signal = lambda veh, t: False  # noqa: E731
        if approaches:
            queues = stop_line_queues(tracks, approaches)
            result[name]["junction"] = score_junction(events, tracks, changes, approaches,
                                                      queues)
            at_signal = lambda veh, t: any(  # noqa: E731
                veh in chain for chain in queues.get(round(t, 3), {}).values())
        result[name]["congestion"] = score_stops(events, stops, tracks, at_signal)
        result[name]["wrong_way"] = score_wrong_way(events, tracks)
    print_table(result)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=1, sort_keys=True)
            f.write("\n")


def print_table(r):
    print(f"| scenario | vehicles | SUMO lane changes | lane_crossing events | precision | "
          f"recall (+-{r['tolerance_s']} s) | SUMO stops | blocker found | blocker events "
          f"(true / queued / false) | queue events (true) | wrong-way drivers found "
          f"(false events) | events, all rules |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|---|---|---:|")
    for name in SCENARIOS:
        s = r[name]
        lc, cg = s["lane_crossing"], s["congestion"]
        print(f"| {name} | {s['vehicles']} | {s['sumo_lane_changes']} | {lc['events']} | "
              f"{lc['precision']:.3f} | {lc['recall']:.3f} | {s['sumo_stops']} | "
              f"{cg['found']}/{cg['stops']} | {cg['blocker_events']} / {cg['queued_events']} / "
              f"{cg['false_blocker_events']} | {cg['queue_events']} ({cg['queue_true']}) | "
              f"{s['wrong_way']['found']}/{s['wrong_way']['drivers']} "
              f"({s['wrong_way']['false_events']}) | {s['events']} |")
    for name in SCENARIOS:
        for f in r[name]["congestion"]["found_list"]:
            print(f"{name}: `{f['blocker']}` stopped {f['stop_started']}-{f['stop_ended']} s, "
                  f"event at {f['t']} s in lane {f['lane']}, queued {f['queued_field']} "
                  f"(SUMO: {f['queued_truth_within_gap']} within 15 m); "
                  f"blocked {', '.join(f['blocked_field'] or []) or 'none'} "
                  f"(SUMO: {', '.join(f['blocked_truth_within_gap']) or 'none'}); "
                  f"queue behind it (SUMO): {', '.join(f['queue_truth']) or 'none'}")
        lc = r[name]["lane_crossing"]
        if lc["delay_s"]:
            d = lc["delay_s"]
            print(f"{name}: lane_crossing events start {d['min']} / {d['median']} / "
                  f"{d['max']} s (min / median / max) after SUMO's lane change")
        for m in lc["misses"]:
            print(f"{name}: missed lane change of `{m['vehicle']}` at {m['t']} s "
                  f"({m['from']} -> {m['to']})")
        for m in lc["false"]:
            print(f"{name}: lane_crossing of `{m['vehicle']}` at {m['t']} s matches no change "
                  f"(offset {m['offset']})")
        for m in r[name]["wrong_way"]["false"]:
            print(f"{name}: wrong_way_driver of `{m['vehicle']}` at {m['t']} s is no wrong-way "
                  f"driver")
        j = r[name].get("junction")
        if j:
            n = j["near_lane_changes"]
            print(f"{name}: queues at the stop lines: {j['found']}/{j['to_report']} found "
                  f"({j['episodes']} episodes); congestion events {j['true']}/{j['events']} "
                  f"name a vehicle in a queue ({json.dumps(j['by_rule'], sort_keys=True)}); "
                  f"`blocked` in the blocker's queue {j['blocked_in_queue']}, coming up behind "
                  f"it {j['blocked_arriving']}, elsewhere {len(j['blocked_outside_queue'])}; "
                  f"lane changes within "
                  f"{NEAR_JUNCTION_M:.0f} m of a stop line {n['matched']}/{n['truth']}")
            for m in j["missed"]:
                print(f"{name}: queue in {m['lane']} {m['start']}-{m['end']} s "
                      f"(up to {m['max_len']} vehicles) has no event")
            for f in j["false"]:
                print(f"{name}: {f['rule']} of `{f['vehicle']}` at {f['t']} s in lane "
                      f"{f['lane']} names no vehicle of a queue (SUMO lane, pos, speed: "
                      f"{f['sumo']})")
            for b in j["blocked_outside_queue"]:
                print(f"{name}: `{b['blocker']}` at {b['t']} s lists `{b['vehicle']}` "
                      f"blocked, not in its queue (SUMO lane, pos, speed: {b['sumo']})")
        other = {k: v for k, v in r[name]["events_by_rule"].items()}
        print(f"{name}: event starts by rule: {json.dumps(other, sort_keys=True)}")


if __name__ == "__main__":
    sys.exit(main())
