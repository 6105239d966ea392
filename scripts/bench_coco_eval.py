#!/usr/bin/env python3
"""Side-by-side baseline for fusion/benches/eval_coco.rs: make 5,000 images x 100 detections
(seeded; 80 categories, ~7 GT per image) as COCO JSON in DIR, time pycocotools 2.0.11
(evaluate + accumulate + summarize, best of --repeat) and write DIR/pycocotools.json with the
12 stats and the seconds. Run: python3 scripts/bench_coco_eval.py /tmp/cocobench
"""
import contextlib
import io
import json
import os
import sys
import time

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "/tmp/cocobench"
    repeat = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(5000)
    n_img, n_cat, n_det = 5000, 80, 100
    images = [{"id": i + 1, "width": 640, "height": 480} for i in range(n_img)]
    cats = [{"id": c + 1, "name": "c%d" % (c + 1)} for c in range(n_cat)]
    anns, dets = [], []
    for img in images:
        k = int(rng.integers(1, 15))
        xs, ys = rng.uniform(0, 500, k), rng.uniform(0, 350, k)
        ws, hs = rng.uniform(8, 140, k), rng.uniform(8, 130, k)
        cs = rng.integers(1, n_cat + 1, k)
        crowd = rng.uniform(size=k) < 0.02
        for j in range(k):
            anns.append({"id": len(anns) + 1, "image_id": img["id"], "category_id": int(cs[j]),
                         "bbox": [float(xs[j]), float(ys[j]), float(ws[j]), float(hs[j])],
                         "area": float(ws[j] * hs[j]), "iscrowd": int(crowd[j])})
        src = rng.integers(0, k, n_det)
        noise = rng.normal(0, 0.15, (n_det, 4))
        far = rng.uniform(size=n_det) < 0.5
        sc = np.round(rng.uniform(0.01, 1.0, n_det), 3)
        for d in range(n_det):
            j = int(src[d])
            if far[d]:
                b = [float(rng.uniform(0, 500)), float(rng.uniform(0, 350)), float(rng.uniform(8, 140)), float(rng.uniform(8, 130))]
                c = int(rng.integers(1, n_cat + 1))
            else:
                b = [float(xs[j] + noise[d, 0] * ws[j]), float(ys[j] + noise[d, 1] * hs[j]),
                     float(ws[j] * (1 + noise[d, 2])), float(hs[j] * (1 + noise[d, 3]))]
                b[2], b[3] = max(b[2], 1.0), max(b[3], 1.0)
                c = int(cs[j])
            dets.append({"image_id": img["id"], "category_id": c, "bbox": b, "score": float(sc[d])})
    json.dump({"images": images, "categories": cats, "annotations": anns}, open(os.path.join(out, "gt.json"), "w"))
    json.dump(dets, open(os.path.join(out, "dets.json"), "w"))
    best = None
    for _ in range(repeat):
        with contextlib.redirect_stdout(io.StringIO()):
            gt = COCO(os.path.join(out, "gt.json"))
            dt = gt.loadRes(os.path.join(out, "dets.json"))
            e = COCOeval(gt, dt, "bbox")
            t0 = time.perf_counter()
            e.evaluate()
            e.accumulate()
            e.summarize()
            t = time.perf_counter() - t0
        best = t if best is None else min(best, t)
    json.dump({"stats": [float(x) for x in e.stats], "seconds_evaluate_accumulate_summarize": best},
              open(os.path.join(out, "pycocotools.json"), "w"), indent=1)
    print("pycocotools: %.2f s (evaluate+accumulate+summarize), %d images, %d detections" % (best, n_img, len(dets)))
    print("stats", [round(float(x), 6) for x in e.stats])


if __name__ == "__main__":
    main()
