"""An independent reference for YOLO-family detectors: numpy + onnxruntime on the ORIGINAL file,
with the letterbox, decoding and NMS written from each family's published description, sharing no
code with importance/yolo.py (the wrap it checks).

YOLOX (Megvii's demo, as published with YOLOX-Nano): r = min(H/h, W/w), the frame resized to
int(w*r) x int(h*r) and placed top-left in an HxW canvas of 114, BGR, 0-255; the output
[1, A, 5+C] holds (x, y, log w, log h, objectness, C class scores) per cell of the stride 8, 16,
32 grids: centre = (x + cell x, y + cell y) * stride, size = exp(log w, log h) * stride, score =
objectness * class score, every class a candidate (class-aware NMS); boxes / r.

Ultralytics (YOLOv8/YOLO11 `yolo export format=onnx`): r as above, resized to round(w*r) x
round(h*r), centred (top = round(dh - 0.1), left = round(dw - 0.1) of the half paddings dh, dw),
pad 114, RGB, /255; the output [1, 4+C, A] holds decoded (cx, cy, w, h) in input pixels and C class
scores; each anchor is a candidate in its best class only; per-class NMS; boxes minus the pad, / r.

Rectangular inference (YOLOv5's `rect`, the wrap's --rect): the canvas is not H x W but the resized
frame padded on each side to the next multiple of 32 (the largest stride), placed as above; the
network runs at that size (its file's fixed input size relaxed) and the grids are that size's.

Both: per-class greedy NMS (a box above the score threshold is kept unless one of its class with a
higher score overlaps it by IoU > the threshold; IoU without the old "+1" pixel convention), at most
top_k per class, then the top_k best overall; then, best first, a detection of a road class (person,
bicycle, car, motorcycle, bus, train, truck, traffic light, stop sign) is dropped when an already
kept road detection, of whichever road class, overlaps it by IoU > the cross-class threshold (0.7;
0 turns it off), on the network-pixel boxes (a car and a truck on one vehicle: this project's
addition, not the demos'); boxes clipped to the frame.

One deliberate difference from the demos: they resize 8-bit images with OpenCV and round the result
back to 8 bits. The contract's detector input is float (pixel/255), so the wrapped graph resizes in
float; this reference resizes the same way, half-pixel-centre bilinear without antialiasing in
float64, not rounded (OpenCV INTER_LINEAR's and ONNX Resize's formula), so that the two can agree to
1e-4 in score rather than to the noise of an 8-bit rounding.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

# torchvision's 91-id COCO category ids of the 80 contiguous classes (the usual coco80-to-91 table).
COCO80_TO_91 = [
    1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 27, 28, 31, 32, 33, 34,
    35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 46, 47, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 60, 61, 62, 63,
    64, 65, 67, 70, 72, 73, 74, 75, 76, 77, 78, 79, 80, 81, 82, 84, 85, 86, 87, 88, 89, 90,
]  # fmt: skip

Detections = tuple[np.ndarray, np.ndarray, np.ndarray]

# torchvision's ids of the road classes: person, bicycle, car, motorcycle, bus, train, truck, traffic light,
# stop sign (the paper's list).
ROAD_IDS = frozenset({1, 2, 3, 4, 6, 7, 8, 10, 13})


def any_size(path: Path) -> onnx.ModelProto:
    """The network of `path` with its input's height and width left free and no inner shape annotations."""
    model = onnx.load(str(path))
    for dim in model.graph.input[0].type.tensor_type.shape.dim[2:]:
        dim.ClearField("dim_value")
    for dim in model.graph.output[0].type.tensor_type.shape.dim:
        dim.ClearField("dim_value")
    del model.graph.value_info[:]
    return model


def bilinear(image: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """Half-pixel-centre bilinear resize of [h, w, c] float64, no antialiasing, edges clamped."""
    h, w = image.shape[:2]

    def taps(n_out: int, n_in: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        src = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
        src = np.clip(src, 0.0, n_in - 1)
        lo = np.floor(src).astype(np.int64)
        hi = np.minimum(lo + 1, n_in - 1)
        return lo, hi, src - lo

    y0, y1, fy = taps(out_h, h)
    x0, x1, fx = taps(out_w, w)
    fy, fx = fy[:, None, None], fx[None, :, None]
    top = image[y0][:, x0] * (1 - fx) + image[y0][:, x1] * fx
    bottom = image[y1][:, x0] * (1 - fx) + image[y1][:, x1] * fx
    return top * (1 - fy) + bottom * fy


def iou_one_to_many(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    x1 = np.maximum(box[0], others[:, 0])
    y1 = np.maximum(box[1], others[:, 1])
    x2 = np.minimum(box[2], others[:, 2])
    y2 = np.minimum(box[3], others[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (others[:, 2] - others[:, 0]) * (others[:, 3] - others[:, 1])
    return inter / (area + areas - inter)


def greedy_nms(boxes: np.ndarray, scores: np.ndarray, iou: float, limit: int) -> list[int]:
    """Indices kept, best first."""
    order = list(np.argsort(-scores, kind="stable"))
    kept: list[int] = []
    while order and len(kept) < limit:
        best = order.pop(0)
        kept.append(int(best))
        if order:
            overlap = iou_one_to_many(boxes[best], boxes[order])
            order = [j for j, o in zip(order, overlap, strict=True) if o <= iou]
    return kept


class Reference:
    """The family's recipe around the original ONNX file; call it on an RGB uint8 [h, w, 3] frame."""

    def __init__(self, path: Path, score_threshold: float = 0.3, nms_iou: float = 0.45, top_k: int = 100,
                 ids: list[int] | None = None, cross_class_iou: float = 0.7, rect: bool = False) -> None:  # fmt: skip
        options = ort.SessionOptions()
        options.log_severity_level = 3
        self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        (inp,) = self.session.get_inputs()
        self.input_name = inp.name
        _, _, self.height, self.width = inp.shape
        self.rect = rect
        self.score_threshold, self.nms_iou, self.top_k = score_threshold, nms_iou, top_k
        self.cross_class_iou = cross_class_iou
        anchors = sum((self.height // s) * (self.width // s) for s in (8, 16, 32))
        probe = self.session.run(None, {inp.name: np.zeros((1, 3, self.height, self.width), np.float32)})[0]
        if probe.shape[1] == anchors:
            self.family, classes = "yolox", probe.shape[2] - 5
        elif probe.shape[2] == anchors:
            self.family, classes = "ultralytics", probe.shape[1] - 4
        else:
            raise ValueError(f"{path}: output {probe.shape} is neither layout")
        if rect:
            self.session = ort.InferenceSession(any_size(path).SerializeToString(), options,
                                                providers=["CPUExecutionProvider"])  # fmt: skip
        self.ids = np.asarray(ids if ids is not None else COCO80_TO_91, np.int64)
        if len(self.ids) != classes:
            raise ValueError(f"{len(self.ids)} label ids for {classes} classes")

    def letterbox(self, rgb: np.ndarray) -> tuple[np.ndarray, float, float, float]:
        """The network input [1, 3, H, W] float32 (H x W the canvas), the scale r, and the pad (left, top)."""
        h, w = rgb.shape[:2]
        r = min(self.height / h, self.width / w)
        if self.family == "yolox":
            nh, nw = int(h * r), int(w * r)
        else:
            nh, nw = int(round(h * r)), int(round(w * r))
        canvas_h, canvas_w = self.height, self.width
        if self.rect:
            canvas_h, canvas_w = math.ceil(nh / 32) * 32, math.ceil(nw / 32) * 32
        canvas = np.full((canvas_h, canvas_w, 3), 114.0)
        if self.family == "yolox":
            canvas[:nh, :nw] = bilinear(rgb[:, :, ::-1].astype(np.float64), nh, nw)
            left = top = 0.0
        else:
            dh, dw = (canvas_h - nh) / 2, (canvas_w - nw) / 2
            top, left = int(round(dh - 0.1)), int(round(dw - 0.1))
            canvas[top : top + nh, left : left + nw] = bilinear(rgb.astype(np.float64), nh, nw)
            canvas /= 255.0
        return canvas.transpose(2, 0, 1)[None].astype(np.float32), r, float(left), float(top)

    def decode(self, raw: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
        """Boxes [A, 4] x1y1x2y2 in network pixels and candidate scores [A, C] (0 where not a candidate), for a
        network input of height x width."""
        if self.family == "yolox":
            rows = raw[0].astype(np.float64)
            grids, strides = [], []
            for s in (8, 16, 32):
                gh, gw = height // s, width // s
                xv, yv = np.meshgrid(np.arange(gw), np.arange(gh))
                grids.append(np.stack((xv, yv), 2).reshape(-1, 2))
                strides.append(np.full((gh * gw, 1), s))
            grid, stride = np.concatenate(grids), np.concatenate(strides)
            centre = (rows[:, :2] + grid) * stride
            size = np.exp(rows[:, 2:4]) * stride
            scores = rows[:, 4:5] * rows[:, 5:]
        else:
            rows = raw[0].T.astype(np.float64)
            centre, size = rows[:, :2], rows[:, 2:4]
            classes = rows[:, 4:]
            best = classes.argmax(1)
            scores = np.zeros_like(classes)
            scores[np.arange(len(rows)), best] = classes[np.arange(len(rows)), best]
        return np.concatenate([centre - size / 2, centre + size / 2], axis=1), scores

    def cross_class(self, found: list[tuple[float, int, int]], boxes: np.ndarray) -> list[tuple[float, int, int]]:
        """`found` (best first) without the road detections that a kept better road detection overlaps."""
        kept: list[tuple[float, int, int]] = []
        for score, c, anchor in found:
            if self.ids[c] in ROAD_IDS:
                rivals = [a for _, k, a in kept if self.ids[k] in ROAD_IDS]
                if rivals and iou_one_to_many(boxes[anchor], boxes[rivals]).max() > self.cross_class_iou:
                    continue
            kept.append((score, c, anchor))
        return kept

    def __call__(self, rgb: np.ndarray) -> Detections:
        h, w = rgb.shape[:2]
        tensor, r, left, top = self.letterbox(rgb)
        (raw,) = self.session.run(None, {self.input_name: tensor})
        boxes, scores = self.decode(raw, *tensor.shape[2:])
        found: list[tuple[float, int, int]] = []  # (score, class, anchor)
        for c in range(scores.shape[1]):
            candidates = np.nonzero(scores[:, c] > self.score_threshold)[0]
            if len(candidates):
                for j in greedy_nms(boxes[candidates], scores[candidates, c], self.nms_iou, self.top_k):
                    found.append((float(scores[candidates[j], c]), c, int(candidates[j])))
        found.sort(key=lambda f: -f[0])
        found = found[: self.top_k]
        if self.cross_class_iou > 0.0:
            found = self.cross_class(found, boxes)
        if not found:
            return np.zeros((0, 4), np.float32), np.zeros(0, np.int64), np.zeros(0, np.float32)
        picked = boxes[[f[2] for f in found]]
        picked = (picked - np.array([left, top, left, top])) / r
        picked = np.clip(picked, 0.0, np.array([w, h, w, h], np.float64))
        labels = self.ids[[f[1] for f in found]]
        return picked.astype(np.float32), labels, np.array([f[0] for f in found], np.float32)
