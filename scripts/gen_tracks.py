#!/usr/bin/env python3
"""A track file for `roadctx synth --tracks` (docs/scene-layout.md, "Track files"): five
vehicles in the four lanes (lanes 0 and 1 drive away, 2 and 3 come towards the unit), 40 % of
them changing lanes, and a pedestrian on a kerb, all drawn from the seed.

    python3 scripts/gen_tracks.py SEED DURATION_S OUT.jsonl

The scenes of the tracker table in BENCHMARKS.md are seeds 7, 8 and 9 over 12 s.
"""
import json, random, sys
seed = int(sys.argv[1]); dur = float(sys.argv[2]); out = sys.argv[3]
rng = random.Random(seed)
lane = lambda k: -5.25 + 3.5 * k
objs = []
# lanes 0,1 drive away (+x), 2,3 oncoming (-x)
for i in range(5):
    k = rng.randrange(4)
    cls = rng.choice(["car", "car", "van", "truck"])
    v = rng.uniform(5, 11)
    if k < 2:
        x0 = rng.uniform(8, 25); sgn = 1
    else:
        x0 = rng.uniform(40, 70); sgn = -1
    change = rng.random() < 0.4
    tc = rng.uniform(0.5, dur - 2)
    dk = (1 if k in (0, 2) else -1)
    objs.append((f"{cls}-{i+1}", cls, k, x0, sgn * v, change, tc, dk))
peds = [(f"pedestrian-{6+j}", rng.uniform(8, 20), rng.choice([-1, 1]) * rng.uniform(0.8, 1.5), lane(rng.choice([-0.0, 3.0])) + rng.choice([-3.0, 3.0])) for j in range(1)]
with open(out, "w") as f:
    t = 0.0
    while t <= dur + 1e-9:
        for (id_, cls, k, x0, v, change, tc, dk) in objs:
            s = min(max((t - tc) / 1.5, 0.0), 1.0) if change else 0.0
            s = s * s * (3 - 2 * s)
            f.write(json.dumps({"t_s": round(t, 2), "id": id_, "class": cls, "x_m": round(x0 + v * t, 3), "y_m": round(lane(k) + 3.5 * dk * s, 3)}) + "\n")
        for (id_, x0, v, y) in peds:
            f.write(json.dumps({"t_s": round(t, 2), "id": id_, "class": "pedestrian", "x_m": round(x0 + v * t, 3), "y_m": y}) + "\n")
        t += 0.5
