#!/usr/bin/env python3
"""Make the evaluation fixtures and their reference results.

For each case under fusion/tests/fixtures/eval/ this writes <case>_gt.json, <case>_dets.json
(seeded synthetic data: score ties, crowd boxes, GT `area` fields that differ from w*h, all
three COCO area ranges, a category without GT, detections on images without GT) and
<case>_expected.json with:
  - "coco": pycocotools 2.0.11 COCOeval(iouType='bbox') stats (12 numbers) and the per-class
    AP at IoU 0.5 read from eval.precision;
  - "voc07" / "voc": AP per category by py-faster-rcnn's voc_eval logic (transcribed below from
    lib/datasets/voc_eval.py @45e0da9, in memory instead of XML files), with the detections
    sorted stably (kind='mergesort', as the MATLAB devkit's sort); `iscrowd` or `difficult`
    marks a GT difficult; boxes are the corners [x, y, x+w, y+h] with the devkit's +1 areas.
The copied toy_gt.json / toy_dets.json (from the project's reference notes) get expected
results too.

Run: python3 -m pip install pycocotools==2.0.11 numpy && python3 scripts/eval_reference.py
"""
import contextlib
import io
import json
import os
import sys

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "fusion", "tests", "fixtures", "eval")


def make_case(seed, n_img, n_cat, per_img, tie_decimals):
    rng = np.random.default_rng(seed)
    images = [{"id": i + 1, "width": 640, "height": 480} for i in range(n_img)]
    cats = [{"id": c + 1, "name": "class%d" % (c + 1)} for c in range(n_cat + 1)]  # last: no GT
    anns, dets = [], []
    aid = 1
    for img in images:
        for _ in range(int(rng.integers(0, per_img + 1))):
            c = int(rng.integers(1, n_cat + 1))
            w = float(rng.choice([rng.uniform(4, 30), rng.uniform(33, 90), rng.uniform(100, 250)]))
            h = float(w * rng.uniform(0.5, 1.5))
            x, y = float(rng.uniform(0, 640 - w)), float(rng.uniform(0, 480 - min(h, 470)))
            crowd = int(rng.uniform() < 0.08)
            area = w * h * (rng.uniform(0.6, 1.0) if rng.uniform() < 0.3 else 1.0)
            ann = {"id": aid, "image_id": img["id"], "category_id": c, "bbox": [x, y, w, h],
                   "area": area, "iscrowd": crowd}
            if rng.uniform() < 0.05:
                ann["difficult"] = 1
            anns.append(ann)
            aid += 1
            # detections near this GT: hits, poor hits, duplicates
            for _ in range(int(rng.integers(0, 3))):
                j = rng.normal(0, 0.12, 4) * [w, h, w, h]
                s = float(np.round(rng.uniform(0.05, 1.0), tie_decimals))
                dets.append({"image_id": img["id"], "category_id": c,
                             "bbox": [x + j[0], y + j[1], max(1.0, w + j[2]), max(1.0, h + j[3])],
                             "score": s})
        for _ in range(int(rng.integers(0, 3))):  # background false positives
            w, h = float(rng.uniform(5, 150)), float(rng.uniform(5, 150))
            dets.append({"image_id": img["id"], "category_id": int(rng.integers(1, n_cat + 2)),
                         "bbox": [float(rng.uniform(0, 500)), float(rng.uniform(0, 350)), w, h],
                         "score": float(np.round(rng.uniform(0.01, 0.9), tie_decimals))})
    return {"images": images, "categories": cats, "annotations": anns}, dets


def coco_reference(gt_path, dt_path):
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(gt_path)
        dt = gt.loadRes(dt_path)
        e = COCOeval(gt, dt, "bbox")
        e.evaluate()
        e.accumulate()
        e.summarize()
    per_class = {}
    for k, cat in enumerate(e.params.catIds):
        p = e.eval["precision"][0, :, k, 0, -1]
        per_class[str(cat)] = float(np.mean(p[p > -1])) if (p > -1).any() else -1.0
    ap_iou = []
    for t in range(len(e.params.iouThrs)):
        p = e.eval["precision"][t, :, :, 0, -1]
        ap_iou.append(float(np.mean(p[p > -1])) if (p > -1).any() else -1.0)
    return {"stats": [float(x) for x in e.stats], "ap50_per_class": per_class, "ap_vs_iou": ap_iou}


def voc_ap(rec, prec, use_07_metric):
    # py-faster-rcnn lib/datasets/voc_eval.py voc_ap
    if use_07_metric:
        ap = 0.0
        for t in np.arange(0.0, 1.1, 0.1):
            if np.sum(rec >= t) == 0:
                p = 0
            else:
                p = np.max(prec[rec >= t])
            ap = ap + p / 11.0
    else:
        mrec = np.concatenate(([0.0], rec, [1.0]))
        mpre = np.concatenate(([0.0], prec, [0.0]))
        for i in range(mpre.size - 1, 0, -1):
            mpre[i - 1] = np.maximum(mpre[i - 1], mpre[i])
        i = np.where(mrec[1:] != mrec[:-1])[0]
        ap = np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1])
    return ap


def voc_eval(gt, dets, cat, ovthresh=0.5, use_07_metric=False):
    # voc_eval's matching loop on in-memory records
    class_recs = {}
    npos = 0
    for img in gt["images"]:
        R = [a for a in gt["annotations"] if a["image_id"] == img["id"] and a["category_id"] == cat]
        bbox = np.array([[a["bbox"][0], a["bbox"][1], a["bbox"][0] + a["bbox"][2], a["bbox"][1] + a["bbox"][3]]
                         for a in R]).reshape(-1, 4)
        difficult = np.array([bool(a.get("iscrowd", 0)) or bool(a.get("difficult", 0)) for a in R]).astype(bool)
        npos = npos + sum(~difficult)
        class_recs[img["id"]] = {"bbox": bbox, "difficult": difficult, "det": [False] * len(R)}
    D = [d for d in dets if d["category_id"] == cat]
    image_ids = [d["image_id"] for d in D]
    confidence = np.array([d["score"] for d in D])
    BB = np.array([[d["bbox"][0], d["bbox"][1], d["bbox"][0] + d["bbox"][2], d["bbox"][1] + d["bbox"][3]]
                   for d in D]).reshape(-1, 4)
    sorted_ind = np.argsort(-confidence, kind="mergesort")
    BB = BB[sorted_ind, :]
    image_ids = [image_ids[x] for x in sorted_ind]
    nd = len(image_ids)
    tp = np.zeros(nd)
    fp = np.zeros(nd)
    for d in range(nd):
        R = class_recs[image_ids[d]]
        bb = BB[d, :].astype(float)
        ovmax = -np.inf
        BBGT = R["bbox"].astype(float)
        if BBGT.size > 0:
            ixmin = np.maximum(BBGT[:, 0], bb[0])
            iymin = np.maximum(BBGT[:, 1], bb[1])
            ixmax = np.minimum(BBGT[:, 2], bb[2])
            iymax = np.minimum(BBGT[:, 3], bb[3])
            iw = np.maximum(ixmax - ixmin + 1.0, 0.0)
            ih = np.maximum(iymax - iymin + 1.0, 0.0)
            inters = iw * ih
            uni = ((bb[2] - bb[0] + 1.0) * (bb[3] - bb[1] + 1.0)
                   + (BBGT[:, 2] - BBGT[:, 0] + 1.0) * (BBGT[:, 3] - BBGT[:, 1] + 1.0) - inters)
            overlaps = inters / uni
            ovmax = np.max(overlaps)
            jmax = np.argmax(overlaps)
        if ovmax > ovthresh:
            if not R["difficult"][jmax]:
                if not R["det"][jmax]:
                    tp[d] = 1.0
                    R["det"][jmax] = 1
                else:
                    fp[d] = 1.0
        else:
            fp[d] = 1.0
    if npos == 0:
        return None
    fp = np.cumsum(fp)
    tp = np.cumsum(tp)
    rec = tp / float(npos)
    prec = tp / np.maximum(tp + fp, np.finfo(np.float64).eps)
    return float(voc_ap(rec, prec, use_07_metric))


def reference(name):
    gt_path = os.path.join(OUT, name + "_gt.json")
    dt_path = os.path.join(OUT, name + "_dets.json")
    gt = json.load(open(gt_path))
    dets = json.load(open(dt_path))
    exp = {"coco": coco_reference(gt_path, dt_path)}
    for key, m07 in (("voc07", True), ("voc", False)):
        exp[key] = {str(c["id"]): voc_eval(gt, dets, c["id"], 0.5, m07) for c in gt["categories"]}
    with open(os.path.join(OUT, name + "_expected.json"), "w") as f:
        json.dump(exp, f, indent=1)
        f.write("\n")


def main():
    cases = {"ties": (1, 40, 3, 6, 1), "mixed": (2, 80, 4, 8, 2), "dense": (3, 25, 2, 20, 1)}
    for name, (seed, n_img, n_cat, per_img, dec) in cases.items():
        gt, dets = make_case(seed, n_img, n_cat, per_img, dec)
        json.dump(gt, open(os.path.join(OUT, name + "_gt.json"), "w"))
        json.dump(dets, open(os.path.join(OUT, name + "_dets.json"), "w"))
    for name in list(cases) + ["toy"]:
        reference(name)
        print("wrote", name + "_expected.json", file=sys.stderr)


if __name__ == "__main__":
    main()
