"""The ranking metric of `importance-cli eval`, in Python: box IoU, precision and recall over
predictions ranked by score, 11-point and all-point AP."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

IOU_THRESHOLD = 0.5

Box = Sequence[float]


def iou(a: Box, b: Box) -> float:
    """Intersection over union of two pixel boxes, as `importance-cli eval` computes it."""
    iw = max(min(a[2], b[2]) - max(a[0], b[0]), 0.0)
    ih = max(min(a[3], b[3]) - max(a[1], b[1]), 0.0)
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def precision_recall(
    clips: Sequence[tuple[np.ndarray, np.ndarray, Sequence[Box]]], iou_threshold: float = IOU_THRESHOLD
) -> tuple[list[float], list[float]]:
    """The ranking of `importance-cli eval`: all (boxes [K,4], scores [K], gt boxes) predictions
    ranked by score (stable), each a TP when the best-IoU still-unmatched GT box of its clip has
    IoU > threshold (first such box on a tie). Returns precision and recall after each rank."""
    preds = [(float(s), c, k) for c, (_, scores, _) in enumerate(clips) for k, s in enumerate(scores)]
    order = sorted(range(len(preds)), key=lambda i: -preds[i][0])  # sorted() is stable
    taken = [[False] * len(gt) for _, _, gt in clips]
    num_gt = sum(len(gt) for _, _, gt in clips)
    tp = 0
    precision, recall = [], []
    for rank, i in enumerate(order, start=1):
        _, c, k = preds[i]
        box, gt = clips[c][0][k], clips[c][2]
        best, best_iou = -1, -1.0
        for j, g in enumerate(gt):
            if not taken[c][j]:
                overlap = iou(box, g)
                if overlap > best_iou:
                    best, best_iou = j, overlap
        if best >= 0 and best_iou > iou_threshold:
            taken[c][best] = True
            tp += 1
        precision.append(tp / rank)
        recall.append(tp / num_gt if num_gt else 0.0)
    return precision, recall


def ap11(precision: Sequence[float], recall: Sequence[float]) -> float:
    """PASCAL VOC 2007 11-point AP: mean over t in {0, 0.1, ..., 1} of the best precision at recall >= t."""
    total = 0.0
    for i in range(11):
        t = i / 10.0
        total += max((p for p, r in zip(precision, recall, strict=True) if r >= t), default=0.0)
    return total / 11.0


def ap_all(precision: Sequence[float], recall: Sequence[float]) -> float:
    """All-point AP: the area under the precision envelope."""
    envelope = list(precision)
    for i in range(len(envelope) - 2, -1, -1):
        envelope[i] = max(envelope[i], envelope[i + 1])
    area, last = 0.0, 0.0
    for p, r in zip(envelope, recall, strict=True):
        area += (r - last) * p
        last = r
    return area


def average_precision(clips: Sequence[tuple[np.ndarray, np.ndarray, Sequence[Box]]]) -> dict[str, float]:
    precision, recall = precision_recall(clips)
    return {"ap11": ap11(precision, recall), "ap_all": ap_all(precision, recall)}
