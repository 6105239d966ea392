#!/usr/bin/python3
"""Compares a learned lane map with the true lanes of a site file (both GeoJSON, as
`roadctx site learn` and net2site.py write them).

Usage: lane_map_error.py LEARNED.geojson TRUE.geojson [--json OUT.json]

For every vertex of every learned lane (the two end points extended past the data left out)
the distance to the nearest true lane centre line, in metres (local equirectangular plane
about the first true point); and for every true lane the share of its length that has a
learned lane within 1 m of its centre (coverage, sampled every 2 m). Prints median, p95 and
max of the error, the coverage and the lane counts.
"""
import argparse
import json
import math

R = 6371000.0 * math.pi / 180.0


def lines(path):
    d = json.load(open(path))
    return [f["geometry"]["coordinates"] for f in d["features"]
            if f["geometry"]["type"] == "LineString"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("learned")
    ap.add_argument("truth")
    ap.add_argument("--json")
    a = ap.parse_args()
    truth = lines(a.truth)
    learned = lines(a.learned)
    lon0, lat0 = truth[0][0]
    k = math.cos(math.radians(lat0))

    def xy(p):
        return ((p[0] - lon0) * R * k, (p[1] - lat0) * R)

    def seg_dist(p, a, b):
        (px, py), (ax, ay), (bx, by) = p, a, b
        dx, dy = bx - ax, by - ay
        l2 = dx * dx + dy * dy
        t = 0.0 if l2 == 0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / l2))
        return math.hypot(px - (ax + t * dx), py - (ay + t * dy))

    def dist(p, ls):
        return min(seg_dist(p, q[i], q[i + 1]) for q in ls for i in range(len(q) - 1))

    T = [[xy(p) for p in l] for l in truth]
    L = [[xy(p) for p in l] for l in learned]
    errs = sorted(dist(p, T) for l in L for p in l[1:-1])
    covered = total = 0
    for q in T:
        for i in range(len(q) - 1):
            (ax, ay), (bx, by) = q[i], q[i + 1]
            n = max(1, int(math.hypot(bx - ax, by - ay) / 2.0))
            for j in range(n):
                p = (ax + (bx - ax) * j / n, ay + (by - ay) * j / n)
                total += 1
                covered += dist(p, L) <= 1.0 if L else 0
    q = lambda f: errs[min(len(errs) - 1, int(f * len(errs)))] if errs else None
    out = {"learned_lanes": len(L), "true_lanes": len(T), "vertices": len(errs),
           "error_m": {"median": q(0.5), "p95": q(0.95), "max": errs[-1] if errs else None},
           "coverage": covered / total if total else 0.0}
    print(json.dumps(out))
    if a.json:
        json.dump(out, open(a.json, "w"), indent=1)


if __name__ == "__main__":
    main()
