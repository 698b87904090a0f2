#!/usr/bin/env python3
"""The TOI benchmark (KITTI raw + TOI's importance annotations) end to end, resumable.

  toi.py --annotations TOI/annotations --kitti-raw KITTI_RAW --work WORK --detector coco.onnx
         [--preset paper] [--i3d-weights rgb_imagenet.pt] [--epochs 10] [--folds 3]
         [--device auto|cpu|cuda] [--amp off|bf16|fp16] [--batch-size 8] [--lr 3e-4]
         [--variant "--graph geometric ..."] [--frames 16] [--threads N] [--cli importance-cli]
         [--proposal-importance models/synth/importance.onnx] [--redo STEP ...]

Steps (each skipped when done before with the same parameters; a changed one redoes it and every
later step; `--redo STEP` forces it):

1. clips: `toi_to_gt.py` lays out each annotated frame with its 15 predecessors as a frame
   directory, WORK/clips/<drive>/<frame>/, and writes WORK/gt.jsonl (important and unimportant
   boxes) and WORK/labels.jsonl.
2. proposals: `importance-cli batch WORK/clips --detector-model DETECTOR` (a COCO Mask R-CNN,
   `export.py detector --weights coco`) gives every clip's proposals, WORK/proposals.jsonl.
   The importance model of this step (`--proposal-importance`) plays no part: only the boxes are kept.
3. dataset: `train.py dataset --predictions` makes WORK/data.jsonl, each line with its drive.
4. train: `train.py train --folds K --group drive` into WORK/train: no drive in both training and
   validation; an interrupted training resumes.
5. export: each fold's best checkpoint (by validation AP) to WORK/models/foldK.onnx.
6. predict: fold K's model scores the clips of fold K's validation drives (WORK/eval/foldK.jsonl),
   so every clip is scored once, by a model that never saw its drive; pooled in
   WORK/eval/predictions.jsonl.
7. table: `importance-cli eval --toi-table` with one split per fold: WORK/table.json (eval's JSON)
   and WORK/table.txt (the tables, TOI's published rows beside ours).

Exit codes: 0 success, 1 a step failed (its command and exit code on stderr), 2 usage.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from importance import model as importance_model
from importance import toi_path, training

ROOT = Path(__file__).resolve().parents[1]


def annotation_files(paths: Sequence[Path]) -> list[Path]:
    """TOI's files: those given, and every `*.txt` in a directory given."""
    files: list[Path] = []
    for path in paths:
        files += sorted(path.glob("*.txt")) if path.is_dir() else [path]
    return files


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--annotations", type=Path, nargs="+", required=True,
                        help="TOI annotation files (0001.txt, ...) or folders of them")  # fmt: skip
    parser.add_argument("--kitti-raw", type=Path, required=True, help="the KITTI raw root (2011_09_26/...)")
    parser.add_argument("--work", type=Path, required=True, help="where every step's outputs go")
    parser.add_argument("--detector", type=Path, required=True, help="the detector (ONNX, contract v1)")
    parser.add_argument("--proposal-importance", type=Path, default=ROOT / "models" / "synth" / "importance.onnx",
                        help="any importance model, for the proposals step's `batch` (scores unused)")  # fmt: skip
    parser.add_argument("--cli", type=Path, default=ROOT / "target" / "release" / "importance-cli")
    parser.add_argument("--frames", type=int, default=16, help="frames per clip, T")
    parser.add_argument("--preset", choices=sorted(importance_model.PRESETS), default="paper")
    parser.add_argument("--i3d-weights", type=Path, help="backbone init (rgb_imagenet.pt), as the paper")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--folds", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--device", choices=training.DEVICES, default="auto")
    parser.add_argument("--amp", choices=training.AMP_MODES, default="off")
    parser.add_argument("--variant", default="", help="model variant flags for train and export, e.g. '--no-graph'")
    parser.add_argument("--threads", type=int, default=0, help="threads of training and of the CLI (0: default)")
    parser.add_argument("--redo", nargs="+", choices=toi_path.STEPS, default=[], help="steps to redo")
    args = parser.parse_args(argv)
    args.annotations = annotation_files(args.annotations)
    if not args.annotations:
        parser.error("--annotations: no annotation files (*.txt)")
    for option, path in (("--cli", args.cli), ("--detector", args.detector), ("--kitti-raw", args.kitti_raw),
                         ("--proposal-importance", args.proposal_importance)):  # fmt: skip
        if not path.exists():
            parser.error(f"{option} {path}: no such file or directory")
    if args.i3d_weights is not None and not args.i3d_weights.is_file():
        parser.error(f"--i3d-weights {args.i3d_weights}: no such file")
    if args.folds < 2:
        parser.error("--folds must be at least 2 (each clip is scored by a model that never saw its drive)")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        toi_path.run(args)
    except toi_path.StepFailed as error:
        print(f"toi.py: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
