#!/usr/bin/env python3
"""Train a small detector (importance.detector.build_synthetic) on synthetic frames, and export it.

  train_detector.py train --out-dir DIR [--arch tiny|small|small-fpn] [--images 1500] [--val-images 200] [--seed 0]
                          [--scenario random|mixed|FAMILY] [--device auto|cpu|cuda] [--amp off|bf16|fp16]
  train_detector.py train --resume DIR [--threads N] [--device D]
                          [--epochs 8] [--batch-size 4] [--lr 0.01] [--threads N] [--arch-seed 3]
                          [--init-from CHECKPOINT]
  train_detector.py export --checkpoint DIR/detector.pt --out detector.onnx [--arch tiny|small|small-fpn]
                           [--score-threshold P] [--arch-seed 3]

Training images are the last frames of synth.py clips (seed --seed, scenario --scenario, 640x360),
each passed through the same H.264 encode and ffmpeg decode as the clips the CLI scores, with the
synth labels (every labelled object, important or not) as targets under their COCO ids (person 1,
car 3, truck 8, traffic light 10). The architecture is exactly
`importance.detector.build_synthetic(arch)` (its random weights as the start, the classifier
re-initialised), so the state_dict loads there; only training-time knobs (RPN proposals and RoI
samples per image) are lowered for speed. `small` (a 1/8-resolution backbone with anchors from
12 px) finds pedestrians far better than `tiny`; `small-fpn` adds a 1/4-resolution level for the
objects under 20 px. `--init-from` starts from another run's detector.pt: every weight of the same
name and shape is taken (all of `small`'s in `small-fpn`), the rest keep their initialisation.
Validation: per-class box AP (11-point, IoU > 0.5) on held-out frames, and the recall of the
important objects at the score threshold.

Writes DIR/detector.pt (a state_dict of the box-only model) and DIR/log.jsonl after every epoch,
DIR/detector.state.pt (everything `--resume DIR` needs to continue after that epoch: optimizer,
schedule, RNG states), DIR/run.json (the arguments) and DIR/summary.json at the end. `--device
auto|cpu|cuda` and `--amp off|bf16|fp16` as in train.py.
`export` is `export.py detector --arch ARCH --weights DIR/detector.pt` (verified, `"trained": true`,
with the training command from DIR/summary.json).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from pathlib import Path

import torch

import export
from importance import detector_training, synth, training
from importance.console import log


def cmd_train(args: argparse.Namespace) -> int:
    if args.resume:
        args = training.resumed_arguments(args, Path(args.resume) / "run.json")
    elif not args.out_dir:
        raise SystemExit("train_detector.py train: need --out-dir (or --resume RUN_DIR)")
    if args.init_from and not args.resume:  # before minutes of rendering, and before DIR is made
        try:
            detector_training.load_matching_weights(detector_training.build(args.arch, args.arch_seed),
                                                    Path(args.init_from))  # fmt: skip
        except (OSError, ValueError, RuntimeError, pickle.UnpicklingError) as error:
            raise SystemExit(f"train_detector.py train: --init-from {args.init_from}: {error}") from None
    if args.threads:
        torch.set_num_threads(args.threads)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    training.save_run_arguments(args, out_dir / "run.json")
    started = time.perf_counter()
    items = detector_training.synthetic_frames(args.seed, 0, args.images, scenario=args.scenario)
    val = detector_training.synthetic_frames(args.seed, args.images, args.val_images, scenario=args.scenario)
    log(f"rendered {len(items)} training and {len(val)} validation frames in {time.perf_counter() - started:.0f} s")
    record = detector_training.fit(args, items, val, out_dir)
    summary = {"command": " ".join(sys.argv), "args": {k: v for k, v in vars(args).items() if k != "func"},
               "final": record, "seconds": round(time.perf_counter() - started, 1)}  # fmt: skip
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """The same as `export.py detector --arch ARCH --weights CHECKPOINT` (kept for old commands)."""
    return export.main(["detector", "--arch", args.arch, "--weights", args.checkpoint, "--seed", str(args.arch_seed),
                        "--score-threshold", str(args.score_threshold), "--out", args.out])  # fmt: skip


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    fit = sub.add_parser("train")
    fit.add_argument("--out-dir", help="required unless --resume")
    fit.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR after its last finished epoch "
                     "(arguments from RUN_DIR/run.json; --threads and --device from here)")  # fmt: skip
    fit.add_argument("--device", choices=training.DEVICES, default="auto", help="auto: CUDA when present")
    fit.add_argument("--amp", choices=training.AMP_MODES, default="off", help="mixed precision of the forward pass")
    fit.add_argument("--images", type=int, default=1500)
    fit.add_argument("--val-images", type=int, default=200)
    fit.add_argument("--seed", type=int, default=0, help="synth seed of the frames, torch seed, batch order")
    fit.add_argument(
        "--scenario",
        choices=synth.SCENARIOS,
        default="random",
        help="synth.py scenario of the frames (`mixed`: every family, crossing pedestrians included)",
    )
    fit.add_argument("--epochs", type=int, default=8)
    fit.add_argument("--batch-size", type=int, default=4)
    fit.add_argument("--lr", type=float, default=0.01)
    fit.add_argument("--score-threshold", type=float, default=0.5, help="for the important-recall figure")
    fit.add_argument("--threads", type=int, default=0)
    fit.add_argument("--arch", choices=detector_training.ARCHS, default="tiny")
    fit.add_argument("--arch-seed", type=int, default=detector_training.DEFAULT_ARCH_SEED)
    fit.add_argument("--init-from", metavar="CHECKPOINT", help="start from this detector.pt (see above)")
    fit.set_defaults(func=cmd_train)
    exp = sub.add_parser("export")
    exp.add_argument("--checkpoint", required=True)
    exp.add_argument("--out", required=True)
    exp.add_argument("--score-threshold", type=float, default=0.5)
    exp.add_argument("--arch", choices=detector_training.ARCHS, default="tiny")
    exp.add_argument("--arch-seed", type=int, default=detector_training.DEFAULT_ARCH_SEED)
    exp.set_defaults(func=cmd_export)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
