#!/usr/bin/env bash
# Make the bundled road detector, models/road/detector.onnx: Megvii's YOLOX-Nano (COCO, Apache-2.0,
# models/road/yolox-nano/, unchanged) wrapped under the detector contract by `export.py yolo` with
# its published recipe's thresholds (NMS score 0.3, IoU 0.45) and a cross-class suppression of the
# road classes (IoU 0.7: one box for a vehicle scored as car and truck), verified against the numpy
# reference.
# Deterministic: the same source gives the same graph (tests/python/test_yolo.py checks it).
#
#   scripts/road_models.sh [--out models/road/detector.onnx]
set -euo pipefail
cd "$(dirname "$0")/.."

out=models/road/detector.onnx
while (($#)); do
  case $1 in
    --out) out=$2; shift 2 ;;
    *) echo "road_models.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done

.venv/bin/python scripts/export.py yolo --model models/road/yolox-nano/yolox_nano.onnx \
  --score-threshold 0.3 --nms-iou 0.45 --cross-class-iou 0.7 --rect --licence Apache-2.0 \
  --provenance made_by=scripts/road_models.sh --out "$out"
