#!/usr/bin/env python3
"""Make tiny ONNX models that test the YOLOv5, YOLOv8 and Faster R-CNN decoders, and the
detections they must give (decoded independently here with numpy).

Each model's output is a fixed tensor (plus 0 x the mean of the input, so it depends on the
input and ONNX Runtime cannot fold the input away). Writes fusion/tests/fixtures/onnx/:
  yolov5_tiny.onnx / .json (config), yolov8_tiny.onnx / .json, frcnn_tiny.onnx / .json,
  corrupt.onnx (not a model), wrong_shape.json (yolov5_tiny with an NHWC config),
  expected.json (per model: frame size and the detections roadctx must report).
Run: python3 -m pip install onnx==1.23.2 numpy && python3 scripts/make_tiny_onnx.py
"""
import json
import os

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "fusion", "tests", "fixtures", "onnx")
CLASSES = ["person", "car", "kite"]


def const_plus_zero_mean(inp, const, out_name, nodes, inits):
    inits.append(numpy_helper.from_array(const.astype(np.float32), out_name + "_c"))
    inits.append(numpy_helper.from_array(np.array(0.0, dtype=np.float32), out_name + "_z"))
    nodes.append(helper.make_node("ReduceMean", [inp], [out_name + "_m"], keepdims=0))
    nodes.append(helper.make_node("Mul", [out_name + "_m", out_name + "_z"], [out_name + "_mz"]))
    nodes.append(helper.make_node("Add", [out_name + "_c", out_name + "_mz"], [out_name]))


def save(graph, name):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="roadctx make_tiny_onnx")
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, os.path.join(OUT, name))


def iou(a, b):
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / u if u > 0 else 0.0


def finish(cands, thr, nms_iou, sx, sy, px, py, fw, fh):
    """Score filter, inverse letterbox, per-class NMS (keep IoU <= thr), sort by score."""
    c = [(b, s, k) for (b, s, k) in cands if s >= thr]
    mapped = []
    for b, s, k in c:
        x1, x2 = sorted([min(max((b[0] - px) / sx, 0), fw), min(max((b[2] - px) / sx, 0), fw)])
        y1, y2 = sorted([min(max((b[1] - py) / sy, 0), fh), min(max((b[3] - py) / sy, 0), fh)])
        mapped.append(([x1, y1, x2, y2], s, k))
    keep = []
    for k in sorted(set(m[2] for m in mapped)):
        group = sorted([m for m in mapped if m[2] == k], key=lambda m: -m[1])
        while group:
            best = group.pop(0)
            keep.append(best)
            group = [g for g in group if iou(g[0], best[0]) <= nms_iou]
    keep.sort(key=lambda m: -m[1])
    return [{"bbox": [float(v) for v in b], "score": float(s), "class_index": int(k)} for b, s, k in keep]


def main():
    os.makedirs(OUT, exist_ok=True)
    expected = {}
    # rows: cx, cy, w, h (input pixels, 64x32 input), objectness, 3 class scores
    rows = np.array([
        [24, 16, 8, 16, 0.9, 0.95, 0.03, 0.02],   # person
        [25, 16, 8, 15, 0.8, 0.90, 0.05, 0.05],   # duplicate person: suppressed by NMS
        [40, 20, 12, 8, 0.7, 0.10, 0.85, 0.05],   # car
        [50, 10, 6, 6, 0.9, 0.05, 0.05, 0.90],    # kite: kept, not one of our classes
        [30, 8, 4, 4, 0.2, 0.50, 0.30, 0.20],     # below the score threshold
    ], dtype=np.float32)
    fw, fh = 100, 100  # frame; letterbox into 64x32: scale 0.32 -> 32x32, pad x 16, y 0
    s = min(64 / fw, 32 / fh)
    nw, nh = round(fw * s), round(fh * s)
    px, py = (64 - nw) // 2, (32 - nh) // 2
    sx, sy = nw / fw, nh / fh

    def yolo_cands(r, v8):
        out = []
        for row in r:
            cls = int(np.argmax(row[5:])) if not v8 else int(np.argmax(row[4:]))
            score = float(row[4]) * float(row[5 + cls]) if not v8 else float(row[4 + cls])
            b = [float(row[0] - row[2] / 2), float(row[1] - row[3] / 2), float(row[0] + row[2] / 2), float(row[1] + row[3] / 2)]
            out.append((b, score, cls))
        return out

    for version in ("yolov5", "yolov8"):
        nodes, inits = [], []
        if version == "yolov5":
            const = rows[None]                      # [1, 5, 8]
        else:
            r8 = np.concatenate([rows[:, :4], rows[:, 5:] * rows[:, 4:5]], axis=1)
            const = r8.T[None]                      # [1, 7, 5]
        const_plus_zero_mean("images", const, "output0", nodes, inits)
        g = helper.make_graph(nodes, version + "_tiny",
                              [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 32, 64])],
                              [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(const.shape))], inits)
        save(g, version + "_tiny.onnx")
        cfg = {"model": version + "_tiny.onnx",
               "input": {"layout": "nchw", "width": 64, "height": 32, "resize": "letterbox", "scale": 1 / 255},
               "output": {"format": version}, "classes": CLASSES, "score_threshold": 0.25, "nms_iou": 0.45}
        json.dump(cfg, open(os.path.join(OUT, version + "_tiny.json"), "w"), indent=1)
        if version == "yolov5":
            cands = yolo_cands(rows, False)
        else:
            cands = yolo_cands(np.concatenate([rows[:, :4], rows[:, 5:] * rows[:, 4:5]], axis=1), True)
        expected[version] = {"frame": [fw, fh], "detections": finish(cands, 0.25, 0.45, sx, sy, px, py, fw, fh)}

    # Faster R-CNN style: image [3, H, W] (dynamic), boxes [N, 4], labels [N] int64, scores [N]
    boxes = np.array([[5, 6, 30, 50], [40, 10, 70, 40], [41, 11, 69, 41], [10, 10, 20, 20]], dtype=np.float32)
    labels = np.array([1, 3, 3, 2], dtype=np.int64)  # torchvision COCO ids: 1 person, 3 car, 2 bicycle
    scores = np.array([0.92, 0.81, 0.40, 0.10], dtype=np.float32)
    nodes, inits = [], []
    const_plus_zero_mean("image", boxes, "boxes", nodes, inits)
    const_plus_zero_mean("image", scores, "scores", nodes, inits)
    inits.append(numpy_helper.from_array(labels, "labels_c"))
    nodes.append(helper.make_node("Identity", ["labels_c"], ["labels"]))
    g = helper.make_graph(nodes, "frcnn_tiny",
                          [helper.make_tensor_value_info("image", TensorProto.FLOAT, [3, "height", "width"])],
                          [helper.make_tensor_value_info("boxes", TensorProto.FLOAT, [4, 4]),
                           helper.make_tensor_value_info("labels", TensorProto.INT64, [4]),
                           helper.make_tensor_value_info("scores", TensorProto.FLOAT, [4])], inits)
    save(g, "frcnn_tiny.onnx")
    tv = ["__background__", "person", "bicycle", "car"]
    cfg = {"model": "frcnn_tiny.onnx", "input": {"layout": "chw", "resize": "none", "scale": 1 / 255},
           "output": {"format": "faster_rcnn", "boxes": "boxes", "labels": "labels", "scores": "scores"},
           "classes": tv, "score_threshold": 0.3, "nms_iou": 0.5}
    json.dump(cfg, open(os.path.join(OUT, "frcnn_tiny.json"), "w"), indent=1)
    fw2, fh2 = 80, 60
    cands = [(list(map(float, b)), float(sc), int(l)) for b, sc, l in zip(boxes, scores, labels)]
    expected["frcnn"] = {"frame": [fw2, fh2], "detections": finish(cands, 0.3, 0.5, 1, 1, 0, 0, fw2, fh2)}

    open(os.path.join(OUT, "corrupt.onnx"), "wb").write(b"this is not an onnx model\x00\x01\x02")
    cfg = json.load(open(os.path.join(OUT, "yolov5_tiny.json")))
    cfg["input"]["layout"] = "nhwc"
    json.dump(cfg, open(os.path.join(OUT, "wrong_shape.json"), "w"), indent=1)
    cfg = json.load(open(os.path.join(OUT, "yolov5_tiny.json")))
    cfg["model"] = "corrupt.onnx"
    json.dump(cfg, open(os.path.join(OUT, "corrupt.json"), "w"), indent=1)
    cfg = json.load(open(os.path.join(OUT, "yolov5_tiny.json")))
    cfg["classes"] = ["person", "car"]
    json.dump(cfg, open(os.path.join(OUT, "wrong_classes.json"), "w"), indent=1)
    json.dump(expected, open(os.path.join(OUT, "expected.json"), "w"), indent=1)


if __name__ == "__main__":
    main()
