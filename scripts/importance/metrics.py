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
    num_gt = sum(len(gt) for _, _, gt in clips)
    tp = 0
    precision, recall = [], []
    for rank, (_, _, _, is_tp) in enumerate(ranking(clips, iou_threshold), start=1):
        tp += is_tp
        precision.append(tp / rank)
        recall.append(tp / num_gt if num_gt else 0.0)
    return precision, recall


def ranking(
    clips: Sequence[tuple[np.ndarray, np.ndarray, Sequence[Box]]], iou_threshold: float = IOU_THRESHOLD
) -> list[tuple[int, int, float, bool]]:
    """precision_recall's ranking: (clip, index in the clip, score, true positive) per prediction,
    highest score first (stable)."""
    preds = [(float(s), c, k) for c, (_, scores, _) in enumerate(clips) for k, s in enumerate(scores)]
    order = sorted(range(len(preds)), key=lambda i: -preds[i][0])  # sorted() is stable
    taken = [[False] * len(gt) for _, _, gt in clips]
    ranked = []
    for i in order:
        score, c, k = preds[i]
        box, gt = clips[c][0][k], clips[c][2]
        best, best_iou = -1, -1.0
        for j, g in enumerate(gt):
            if not taken[c][j]:
                overlap = iou(box, g)
                if overlap > best_iou:
                    best, best_iou = j, overlap
        matched = best >= 0 and best_iou > iou_threshold
        if matched:
            taken[c][best] = True
        ranked.append((c, k, score, matched))
    return ranked


def f1_at(
    clips: Sequence[tuple[np.ndarray, np.ndarray, Sequence[Box]]], thresholds: Sequence[float],
    iou_threshold: float = IOU_THRESHOLD,
) -> dict[str, float]:  # fmt: skip
    """Precision, recall and F1 of the predictions scoring at or above their clip's threshold
    (`thresholds[clip]`, a record's own `threshold` in eval), as `importance-cli eval` takes them."""
    num_gt = sum(len(gt) for _, _, gt in clips)
    taken = [is_tp for c, _, score, is_tp in ranking(clips, iou_threshold) if score >= thresholds[c]]
    tp = sum(taken)
    precision = tp / len(taken) if taken else 0.0
    recall = tp / num_gt if num_gt else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "f1": f1}


def accuracy(
    clips: Sequence[tuple[np.ndarray, np.ndarray, Sequence[Box], Sequence[Box]]], thresholds: Sequence[float],
    iou_threshold: float = IOU_THRESHOLD,
) -> tuple[int, int]:  # fmt: skip
    """TOI's accuracy as `importance-cli eval` takes it: per clip (boxes, scores, important,
    unimportant), the objects (important, then unimportant) matched one to one to the clip's
    predictions by IoU alone (pairs above the threshold, highest IoU first; ties: lower object,
    then lower prediction index); an object is predicted important when its prediction scores at
    or above the clip's threshold. Returns (correct, objects)."""
    correct = objects = 0
    for (boxes, scores, important, unimportant), threshold in zip(clips, thresholds, strict=True):
        gt = [(g, True) for g in important] + [(g, False) for g in unimportant]
        pairs = [(iou(g, b), o, p) for o, (g, _) in enumerate(gt) for p, b in enumerate(boxes)]
        pairs = sorted((pair for pair in pairs if pair[0] > iou_threshold), key=lambda x: (-x[0], x[1], x[2]))
        of_object: dict[int, int] = {}
        used: set[int] = set()
        for _, o, p in pairs:
            if o not in of_object and p not in used:
                of_object[o] = p
                used.add(p)
        for o, (_, label) in enumerate(gt):
            predicted = o in of_object and float(scores[of_object[o]]) >= threshold
            correct += predicted == label
        objects += len(gt)
    return correct, objects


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
