#!/usr/bin/python3
"""Converts SUMO floating-car data (written with `--fcd-output.geo`) into roadctx records.

Usage: fcd2records.py FCD.xml OUT.jsonl [--start 2026-01-15T08:00:00Z] [--noise-m SIGMA]
                      [--lanes] [--drop FRACTION] [--utm-zone 32]

One JSON line per vehicle and time step, in the schema of engine/record.rs: `ts` (RFC 3339,
the simulation time added to a fixed start so the output is reproducible), `frame` (the step
number), `object` (the SUMO vehicle id), `class` (from the vehicle type's name: car, truck,
bus, motorbike), `lat`, `lon` (WGS84 degrees), `speed_mps`, `heading_deg` (degrees clockwise
from true north: SUMO's angle is measured from the network's grid north, which in the UTM
zone `--utm-zone` (default 32, as make_traces.sh projects) lies the meridian convergence
gamma = atan(tan(lon - lon0) * sin(lat)) east of true north, lon0 the zone's central meridian;
the heading is SUMO's angle plus gamma, about 1.9 degrees at Munich). By default no `lane` and
no `lateral_offset_m`: the rules must find them from lat/lon (against the site file's lanes,
or estimated). With `--lanes` every record also carries SUMO's own lane fields, as a tracker with an HD map gives them:
`lane` (SUMO's lane id, `e0_1`), `lane_index` (its index, 0 the rightmost) and
`lateral_offset_m` (SUMO's `posLat` with its sign turned: roadctx counts + to the right; the
FCD must be written with `--fcd-output.attributes ...,posLat`). The offset is measured from
the lane the vehicle is assigned to now, so it jumps at a lane change. A vehicle on a
`ghost*` edge (a wrong-way driver's path drawn over a carriageway against its direction) gets
the lane it drives in, as a tracker with the map would assign it: the lane `GHOST_LANES`
below names for it, its offset's sign turned again (measured
against that lane's direction).

`--drop FRACTION` leaves out that fraction of the records at random (seeded), as a tracker
loses detections.

SUMO's positions are exact; `--noise-m SIGMA` adds independent Gaussian noise of SIGMA
metres east and north to every position (seeded by `--seed`, so reproducible), the way a
tracker's positions scatter.
"""

import argparse
import json
import math
import random
import xml.etree.ElementTree as ET
from datetime import datetime, timedelta, timezone

CLASSES = ("car", "truck", "bus", "motorbike", "bicycle", "pedestrian", "van")


def class_of(vtype):
    for c in CLASSES:
        if vtype.startswith(c):
            return c
    return "car"


# The lane of the road each ghost lane lies on (the scenario's edge file says where).
GHOST_LANES = {"ghost_0": "east_1"}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("fcd")
    ap.add_argument("out")
    ap.add_argument("--start", default="2026-01-15T08:00:00Z")
    ap.add_argument("--noise-m", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--lanes", action="store_true")
    ap.add_argument("--drop", type=float, default=0.0)
    ap.add_argument("--utm-zone", type=int, default=32)
    a = ap.parse_args()
    lon0 = 6.0 * a.utm_zone - 183.0
    rng = random.Random(a.seed)
    m_per_deg = 6_371_000.0 * math.pi / 180.0
    start = datetime.fromisoformat(a.start.replace("Z", "+00:00")).astimezone(timezone.utc)
    n = 0
    step = 0
    with open(a.out, "w") as out:
        for _, el in ET.iterparse(a.fcd, events=("end",)):
            if el.tag != "timestep":
                continue
            t = float(el.get("time"))
            ts = start + timedelta(milliseconds=round(t * 1000))
            stamp = ts.strftime("%Y-%m-%dT%H:%M:%S.") + f"{ts.microsecond // 1000:03d}Z"
            for v in el.iter("vehicle"):
                if a.drop > 0 and rng.random() < a.drop:
                    continue
                lat, lon = float(v.get("y")), float(v.get("x"))
                gamma = math.degrees(math.atan(math.tan(math.radians(lon - lon0))
                                               * math.sin(math.radians(lat))))
                if a.noise_m > 0:
                    lat += rng.gauss(0.0, a.noise_m) / m_per_deg
                    lon += rng.gauss(0.0, a.noise_m) / (m_per_deg * math.cos(math.radians(lat)))
                rec = {
                    "ts": stamp,
                    "frame": step,
                    "object": v.get("id"),
                    "class": class_of(v.get("type", "car")),
                    "lat": round(lat, 8),
                    "lon": round(lon, 8),
                    "speed_mps": float(v.get("speed")),
                    "heading_deg": round((float(v.get("angle")) + gamma) % 360.0, 3),
                }
                if a.lanes:
                    lane = v.get("lane")
                    off = -float(v.get("posLat", "0"))
                    if lane in GHOST_LANES:
                        lane, off = GHOST_LANES[lane], -off
                    rec["lane"] = lane
                    rec["lane_index"] = int(lane.rsplit("_", 1)[1])
                    rec["lateral_offset_m"] = round(off, 3)
                out.write(json.dumps(rec, separators=(",", ":")) + "\n")
                n += 1
            step += 1
            el.clear()
    print(f"{a.out}: {n} records in {step} frames")


if __name__ == "__main__":
    main()
