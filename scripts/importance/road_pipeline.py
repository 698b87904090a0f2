"""An independent Python road pipeline, as a Python developer would write it around the same models:
OpenCV decodes the clip, the raw YOLOX-Nano runs in onnxruntime with Megvii's demo pre- and
post-processing (OpenCV letterbox in 8 bits, numpy grid decoding and NMS), then the road
importance model scores the kept boxes. It shares no code with the CLI or with the wrapped detector
(importance/yolo.py): the benchmark (scripts/bench.py, rows (g) and (g-batch)) times it against
`importance-cli batch` with the road models, model loading included.

Its detections are not bit for bit the CLI's: the demo resizes the 8-bit frame with OpenCV and
rounds it back to 8 bits, where the contract's detector resizes in float. Its records are checked
against the CLI's in tests/python/test_road_pipeline.py within a stated tolerance.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

# torchvision's 91-id COCO category ids of YOLOX's 80 classes, and the names of the road ones.
COCO80_TO_91 = [
    1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 27, 28, 31, 32, 33, 34,
    35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 46, 47, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 60, 61, 62, 63,
    64, 65, 67, 70, 72, 73, 74, 75, 76, 77, 78, 79, 80, 81, 82, 84, 85, 86, 87, 88, 89, 90,
]  # fmt: skip
ROAD = {1: "person", 2: "bicycle", 3: "car", 4: "motorcycle", 6: "bus", 7: "train", 8: "truck", 10: "traffic light",
        13: "stop sign"}  # fmt: skip


@dataclass(frozen=True)
class Settings:
    """The road set's numbers: the detector's thresholds and cross-class suppression, the slots."""

    score_threshold: float = 0.3
    nms_iou: float = 0.45
    cross_class_iou: float = 0.7  # a road box that a better road box of any class overlaps by IoU > this goes
    top_k: int = 100
    proposals: int = 40
    hood_box: tuple[float, float, float, float] = (0.07, 0.91, 0.97, 1.0)


class RoadPipeline:
    def __init__(self, yolox: Path, importance: Path, settings: Settings = Settings(), threads: int = 2) -> None:
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.log_severity_level = 3
        self.detector = ort.InferenceSession(str(yolox), options, providers=["CPUExecutionProvider"])
        self.importance = ort.InferenceSession(str(importance), options, providers=["CPUExecutionProvider"])
        inp = self.detector.get_inputs()[0]
        self.input_name, (_, _, self.height, self.width) = inp.name, inp.shape
        grids, strides = [], []
        for s in (8, 16, 32):
            xv, yv = np.meshgrid(np.arange(self.width // s), np.arange(self.height // s))
            grids.append(np.stack((xv, yv), 2).reshape(-1, 2))
            strides.append(np.full((grids[-1].shape[0], 1), s))
        self.grid, self.stride = np.concatenate(grids), np.concatenate(strides)
        self.settings = settings
        meta = json.loads(self.importance.get_modelmeta().custom_metadata_map.get("importance-cli", "{}"))
        self.threshold = float(meta.get("importance_threshold", 0.5))

    def last_frame(self, clip: Path) -> tuple[np.ndarray, int]:
        """The clip's last frame (BGR uint8) and its index. OpenCV seeks to the frame the container
        says is last (it decodes from the keyframe before it, as the CLI does); any frame after it is
        read too, in case the container's count is short."""
        capture = cv2.VideoCapture(str(clip))
        if not capture.isOpened():
            raise ValueError(f"{clip}: OpenCV cannot open it")
        index = max(int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) - 1, 0)
        capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, frame = capture.read()
        if not ok:
            raise ValueError(f"{clip}: no frame {index}")
        while True:
            ok, following = capture.read()
            if not ok:
                break
            index, frame = index + 1, following
        capture.release()
        return frame, index

    def detect(self, bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Megvii's demo: letterbox top-left (pad 114), network, grid decoding, class-aware NMS."""
        h, w = bgr.shape[:2]
        r = min(self.height / h, self.width / w)
        canvas = np.full((self.height, self.width, 3), 114, np.uint8)
        canvas[: int(h * r), : int(w * r)] = cv2.resize(bgr, (int(w * r), int(h * r)), interpolation=cv2.INTER_LINEAR)
        tensor = canvas.transpose(2, 0, 1)[None].astype(np.float32)
        (raw,) = self.detector.run(None, {self.input_name: tensor})
        rows = raw[0]
        centre = (rows[:, :2] + self.grid) * self.stride
        size = np.exp(rows[:, 2:4]) * self.stride
        boxes = np.concatenate([centre - size / 2, centre + size / 2], axis=1) / r
        scores = rows[:, 4:5] * rows[:, 5:]
        s = self.settings
        anchor, cls = np.nonzero(scores > s.score_threshold)
        cand_boxes, cand_scores = boxes[anchor], scores[anchor, cls]
        kept = []
        for c in np.unique(cls):
            index = np.flatnonzero(cls == c)
            kept += [index[i] for i in nms(cand_boxes[index], cand_scores[index], s.nms_iou, s.top_k)]
        kept = sorted(kept, key=lambda i: -cand_scores[i])[: s.top_k]
        out_boxes = np.clip(cand_boxes[kept], 0, [w, h, w, h]).astype(np.float32)
        labels = np.asarray(COCO80_TO_91, np.int64)[cls[kept]]
        return out_boxes, labels, cand_scores[kept].astype(np.float32)

    def score(self, clip: Path) -> dict[str, object]:
        """One clip's record: the last frame's road objects, their importance, most important first."""
        bgr, index = self.last_frame(clip)
        h, w = bgr.shape[:2]
        boxes, labels, scores = self.detect(bgr)
        road = np.isin(labels, list(ROAD))
        boxes, labels, scores = boxes[road], labels[road], scores[road]
        keep = nms_across(boxes, scores, self.settings.cross_class_iou)
        boxes, labels, scores = boxes[keep], labels[keep], scores[keep]
        order = np.argsort(-scores, kind="stable")[: self.settings.proposals]
        boxes, labels, scores = boxes[order], labels[order], scores[order]
        slots = np.tile(np.asarray(self.settings.hood_box, np.float32), (1, self.settings.proposals, 1))
        slots[0, : len(boxes)] = boxes / np.array([w, h, w, h], np.float32)
        (importance,) = self.importance.run(None, {"boxes": slots})
        objects = [
            {"box": [round(float(v), 3) for v in b], "label": ROAD[int(lab)], "detector_score": float(sc),
             "importance": float(imp), "important": bool(imp >= self.threshold)}
            for b, lab, sc, imp in zip(boxes, labels, scores, importance[0, : len(boxes)], strict=True)
        ]  # fmt: skip
        objects.sort(key=lambda o: -o["importance"])  # type: ignore[operator]
        return {"clip": str(clip), "frame": {"index": index, "width": w, "height": h}, "objects": objects}


def iou(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    lo, hi = np.maximum(box[:2], others[:, :2]), np.minimum(box[2:], others[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    area = np.prod(box[2:] - box[:2])
    return inter / (area + np.prod(others[:, 2:] - others[:, :2], axis=1) - inter)


def nms(boxes: np.ndarray, scores: np.ndarray, threshold: float, limit: int) -> list[int]:
    """Greedy NMS: indices kept, best first; IoU > threshold suppresses."""
    order = np.argsort(-scores, kind="stable")
    kept: list[int] = []
    while len(order) and len(kept) < limit:
        best, order = order[0], order[1:]
        kept.append(int(best))
        order = order[iou(boxes[best], boxes[order]) <= threshold]
    return kept


def nms_across(boxes: np.ndarray, scores: np.ndarray, threshold: float) -> np.ndarray:
    """Cross-class suppression: a box whose IoU with a better box of any road class is > threshold
    goes (the same vehicle found as a car and as a truck). Kept indices, in their order."""
    order = np.argsort(-scores, kind="stable")
    kept: list[int] = []
    for i in order:
        if not kept or (iou(boxes[i], boxes[kept]) <= threshold).all():
            kept.append(int(i))
    return np.asarray(sorted(kept), np.int64)
