#!/usr/bin/env python3
"""What the road models say about one frame of a real clip: the detector and the boxes-only
importance model run with ONNX Runtime on the frame, the boxes packed as the CLI packs them
(road classes at the detector's score threshold, best first, at most N, normalised, padded with
the hood box). A sanity check of a model trained on KITTI geometry on another camera.

  road_check.py CLIP [CLIP...] [--frame K] [--detector models/road/detector.onnx]
                [--importance models/road/importance-static.onnx]

Prints, per clip, every kept detection (pixels, label, detector score) with its importance, most
important first, and whether it is marked (importance >= the model's importance_threshold).

  road_check.py --labels fixtures/real/labels/detections.json [--detector FILE]

measures the detector against the hand labels instead, with tests/real.rs's rules: the kept
detections (road classes at the score threshold, the best 40, as the CLI reports them) of class
car, truck or bus, matched greedily by detector score to the labelled boxes at IoU >= 0.5, each
label once (a second detection of one object is a false positive); only boxes at least 24 px tall
count, and a tall detection of a smaller labelled object is true. Prints each frame's counts and
the recall and precision.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

from importance.model import HOOD_BOX

ROOT = Path(__file__).resolve().parent.parent
# tests/real.rs's matching rules.
MIN_HEIGHT_PX = 24.0
MATCH_IOU = 0.5
VEHICLES = ("car", "truck", "bus")
CLI_PROPOSALS = 40


def metadata(path: Path) -> dict[str, object]:
    props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    return json.loads(props.get("importance-cli", "{}"))


def decode_frame(clip: Path, frame: int | None) -> np.ndarray:
    """Frame `frame` (default: the last) as RGB [h, w, 3] uint8, decoded by the ffmpeg CLI."""
    probe = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", "stream=width,height",
                            "-of", "csv=p=0", str(clip)], check=True, capture_output=True, text=True)  # fmt: skip
    width, height = map(int, probe.stdout.strip().split(",")[:2])
    command = ["ffmpeg", "-v", "error", "-i", str(clip), "-f", "rawvideo", "-pix_fmt", "rgb24", "-sws_flags", "area",
               "-fps_mode", "passthrough", "-"]  # fmt: skip
    size, kept, index = width * height * 3, b"", 0
    with subprocess.Popen(command, stdout=subprocess.PIPE) as decoder:
        assert decoder.stdout is not None
        while len(chunk := decoder.stdout.read(size)) == size:  # one frame at a time: a clip can be long
            if frame is None or index == frame:
                kept = chunk
            index += 1
    if not kept:
        raise SystemExit(f"{clip}: no frame {frame} (it has {index})")
    return np.frombuffer(kept, np.uint8).reshape(height, width, 3)


def kept(det_meta: dict[str, object], labels: np.ndarray, scores: np.ndarray, limit: int) -> list[int]:
    """The detections the CLI keeps, best first: road classes (`keep`) at the score threshold, at most `limit`."""
    keep = set(det_meta.get("keep", []))  # type: ignore[arg-type]
    threshold = float(det_meta.get("score_threshold", 0.5))  # type: ignore[arg-type]
    chosen = [i for i in np.argsort(-scores, kind="stable") if int(labels[i]) in keep and scores[i] >= threshold]
    return chosen[:limit]


def run_detector(session: ort.InferenceSession, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tensor = (image.astype(np.float32) / 255.0).transpose(2, 0, 1).copy()
    boxes, labels, scores = session.run(["boxes", "labels", "scores"], {"image": tensor})
    return boxes, labels, scores


def check(clip: Path, frame: int | None, detector: Path, importance: Path) -> list[dict[str, object]]:
    image = decode_frame(clip, frame)
    height, width = image.shape[:2]
    det_meta, imp_meta = metadata(detector), metadata(importance)
    session = ort.InferenceSession(str(detector), providers=["CPUExecutionProvider"])
    boxes, labels, scores = run_detector(session, image)
    names = det_meta.get("labels", {})
    proposals = int(imp_meta.get("proposals", CLI_PROPOSALS))  # type: ignore[arg-type]
    chosen = kept(det_meta, labels, scores, proposals)
    slots = np.tile(np.asarray(HOOD_BOX, np.float32), (1, proposals, 1))
    for slot, i in enumerate(chosen):
        slots[0, slot] = np.clip(boxes[i] / [width, height, width, height], 0.0, 1.0)
    (importances,) = ort.InferenceSession(str(importance), providers=["CPUExecutionProvider"]).run(
        ["scores"], {"boxes": slots}
    )
    mark = float(imp_meta.get("importance_threshold", 0.5))  # type: ignore[arg-type]
    rows = [{"box": [round(float(v)) for v in boxes[i]], "label": names.get(str(int(labels[i])), str(labels[i])),  # type: ignore[union-attr]
             "detector_score": round(float(scores[i]), 3), "importance": round(float(importances[0, slot]), 4),
             "important": bool(importances[0, slot] >= mark)} for slot, i in enumerate(chosen)]  # fmt: skip
    return sorted(rows, key=lambda r: -r["importance"])  # type: ignore[operator]


def iou(a: np.ndarray, b: np.ndarray) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def match_frame(labels: list[np.ndarray], detections: list[tuple[np.ndarray, float]]) -> tuple[int, int, int, int]:
    """tests/real.rs's match_frame: (labelled tall objects, of them found, tall detections, of them true)."""

    def tall(box: np.ndarray) -> bool:
        return float(box[3] - box[1]) >= MIN_HEIGHT_PX

    taken = [False] * len(labels)
    found_tall = detected = true_detections = 0
    for box, _ in sorted(detections, key=lambda d: -d[1]):
        overlaps = [(iou(box, labels[j]), j) for j in range(len(labels)) if not taken[j]]
        best = max((o for o in overlaps if o[0] >= MATCH_IOU), default=None)
        if best is not None:
            taken[best[1]] = True
            found_tall += int(tall(labels[best[1]]))
        if tall(box):
            detected += 1
            true_detections += int(best is not None)
    return sum(tall(b) for b in labels), found_tall, detected, true_detections


def measure(labels_file: Path, detect: object) -> dict[str, object]:
    """Recall and precision of `detect` (RGB frame -> boxes, labels, scores, as the contract's outputs; with the
    detector's metadata) on the hand-labelled frames."""
    data = json.loads(labels_file.read_text())
    frames, totals = [], np.zeros(4, np.int64)
    for entry in data["frames"]:
        image = decode_frame(labels_file.parent.parent / entry["clip"], int(entry["frame"]))
        boxes, ids, scores, det_meta = detect(image)  # type: ignore[operator]
        names = det_meta.get("labels", {})
        chosen = [i for i in kept(det_meta, ids, scores, CLI_PROPOSALS) if names.get(str(int(ids[i]))) in VEHICLES]
        truth = [np.asarray(o["box"], np.float64) for o in entry["objects"]]
        counts = match_frame(truth, [(boxes[i].astype(np.float64), float(scores[i])) for i in chosen])
        frames.append({"clip": entry["clip"], "frame": entry["frame"], "counts": counts})
        totals += counts
    labelled, found, detected, true_detections = (int(v) for v in totals)
    return {"frames": frames, "labelled": labelled, "found": found, "detected": detected, "true": true_detections,
            "recall": found / labelled, "precision": true_detections / detected}  # fmt: skip


def onnx_detector(path: Path) -> object:
    """An RGB frame -> (boxes, labels, scores, metadata) function of a contract detector in ONNX Runtime."""
    session, det_meta = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]), metadata(path)
    return lambda image: (*run_detector(session, image), det_meta)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("clips", nargs="*", type=Path)
    parser.add_argument("--labels", type=Path, help="hand labels (fixtures/real/labels/detections.json): measure")
    parser.add_argument("--frame", type=int, default=None, help="0-based frame (default: the last)")
    parser.add_argument("--detector", type=Path, default=ROOT / "models" / "road" / "detector.onnx")
    parser.add_argument("--importance", type=Path, default=ROOT / "models" / "road" / "importance-static.onnx")
    args = parser.parse_args(argv)
    if args.labels:
        result = measure(args.labels, onnx_detector(args.detector))
        for frame in result["frames"]:  # type: ignore[attr-defined]
            labelled, found, detected, true_detections = frame["counts"]
            print(f"{frame['clip']} frame {frame['frame']}: {found} of {labelled} labelled found, "
                  f"{true_detections} of {detected} detections true")  # fmt: skip
        print(f"recall {result['found']}/{result['labelled']} = {result['recall']:.3f}, "
              f"precision {result['true']}/{result['detected']} = {result['precision']:.3f}")  # fmt: skip
        return 0
    if not args.clips:
        parser.error("give CLIP... or --labels FILE")
    for clip in args.clips:
        print(f"{clip} (frame {'last' if args.frame is None else args.frame}):")
        for row in check(clip, args.frame, args.detector, args.importance):
            print(f"  {row['label']:<6} {str(row['box']):<22} det {row['detector_score']:.2f}  "
                  f"importance {row['importance']:.4f}{'  important' if row['important'] else ''}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
