#!/usr/bin/env python3
"""Train the importance model with the paper's recipe (model.tex, "Other implementation and
training details"), with k-fold cross-validation.

  train.py dataset --labels DIR/labels.jsonl [--labels ...] --out DATA.jsonl [--jitter 0.03] [--miss 0.1] [--seed 0]
                   [--predictions BATCH.jsonl]
  train.py train --data DATA.jsonl --out-dir DIR [--preset tiny|paper] [--epochs 10] [--batch-size 8]
                 [--folds 3] [--fold K] [--val DATA.jsonl] [--lr 3e-4] [--momentum 0.9] [--decay 1e-4]
                 [--l2 5e-4] [--init-seed S] [--i3d-weights rgb_imagenet.pt]
                 [--no-graph] [--no-global] [--no-self] [--threads N] [--workers 2]
                 [--cache-dir .cache/train/frames] [--seed 0] [--group drive|FIELD]
                 [--device auto|cpu|cuda] [--amp off|bf16|fp16]
  train.py train --resume RUN_DIR [--fold K] [--threads N] [--workers N] [--device D]
  train.py speed [--preset paper] [--device auto] [--amp off,bf16] [--batch-size 8] [--steps 5]
  train.py toi-boxes --annotations fixtures/toi --out-dir DIR [--folds 3] [--fold K] [--epochs 30]
                 [--graph geometric --mask-padding --graph-residual] [--no-graph] [--box-context]
                 [--baseline lr|gb] [--no-augment] [--threads 1] [--seed 0]
  train.py toi-boxes --resume RUN_DIR [--fold K]
  train.py toi-table RUN_DIR... [--out table.md]
  train.py toi-motion --annotations fixtures/toi --out-dir DIR [--method net|lr|gb|static-road]
                 [--features static motion|raw] [--head mlp|linear|mlp+linear] [--steps 10] [--epochs 20]
                 [--seeds 0 1 2] [--drives D ...] [--all-drives]       (leave one drive out)
  train.py toi-motion --resume RUN_DIR
  train.py toi-motion-table RUN_DIR... [--out table.md]
  train.py toi-motion-blend --annotations fixtures/toi --out-dir DIR [--steps 10] [--seed 0] [--jobs 2]

`toi-boxes` trains the boxes-only model (--boxes-only is implied) on TOI's annotation files, folds by
drive, or with --baseline a scikit-learn baseline on the same per-box features; `toi-table` gives
their pooled and per-fold AP/F1/accuracy beside TOI's published rows (importance/toi_boxes.py).
`toi-motion` trains the motion-aware model (the boxes and their tracks' past boxes) or a baseline
leaving one drive out; `toi-motion-table` scores every run by one metric code (importance/toi_motion.py);
`toi-motion-blend` blends gradient boosting with motion and the static logistic regression, the weight
chosen by a leave-one-drive-out inside each fold's training drives.

Data set (JSON lines, one clip per line; `train.py dataset` makes one from synth.py's labels, the
proposals being the true boxes jittered and some dropped, or, with --predictions, the boxes that
`importance-cli batch` reported with a real detector):

  {"clip": "clips/clip_00000.mp4", "frame": 29,
   "proposals": [{"box": [x1, y1, x2, y2], "label_id": 3, "score": 0.97}, ...],
   "important": [[x1, y1, x2, y2], ...]}

- `clip`: a video file or a frame directory, as `importance-cli score` takes it; a relative path is
  relative to the directory of the data-set file. `frame` (optional): the target frame, 0-based
  (default: the last frame); the model sees the T frames ending there.
- `proposals`: the detector's boxes on the target frame (pixels), in the detector's order
  (descending score); the first N (40) are used, the others dropped, as the CLI does. `label_id`
  and `score` are informational.
- `important`: the ground-truth important boxes of the target frame (pixels), detected or not.

A slot is positive when its box has IoU > 0.5 with an important box. At test (validation) time
the slots are the proposals padded with the hood box (0.07, 0.91, 0.97, 1.0) to N, as the CLI
packs them. For TRAINING the paper's "missing detections" rule applies: the hood (padding) slots
are first filled with the important boxes that no proposal covers (IoU <= 0.5 with every
proposal), which are positives; the remaining hood slots are negatives like every other node.

Loss: per-node binary cross entropy with hard negative mining over the batch: all positive nodes
plus the N_neg = max(5 N_pos, 10) negatives with the highest loss, summed and divided by N_pos
(by 1 when the batch has no positive). Optimiser: SGD, learning rate 3e-4, momentum 0.9, Keras
decay 1e-4 (lr_t = lr_0 / (1 + 1e-4 t), t = iteration), L2 5e-4 on the kernels (conv and linear
weights; Keras adds 5e-4 * sum(w^2) to the loss, i.e. weight_decay 1e-3 on those parameters, no
decay on biases and BatchNorm); BatchNorm momentum 0.2 (Keras 0.8). Validation: the 11-point AP of
`importance-cli eval` over the proposals' scores (hood slots are not predictions).

Initialisation: PyTorch's default (seeded by --seed), the backbone optionally from the I3D port's
checkpoint (--i3d-weights). `--init-seed S` starts from importance.model.random_init(S) instead,
but that initialisation (He init through the deep backbone and the graph layers, the last layer
rescaled) gives gradient norms in the hundreds or thousands and SGD diverges at the paper's rate;
the default init trains stably. The paper's rate was for a pretrained backbone: the tiny preset
from scratch on synth.py clips learned about twice as fast at --lr 3e-3 (and unstably at 1e-2).

Cross-validation: fold K validates on the K-th contiguous block of the data set (in file order)
and trains on the rest; `--fold K` trains that fold only, else all folds in turn. With `--group
FIELD` the folds are by group instead: the records' FIELD (`--group drive`: the `drive` field, else
the clip's parent directory, as TOI clips are laid out), each group in one fold only (largest
groups first, each to the smallest fold), so that near-duplicate frames of one drive never sit
on both sides. The summary lists each fold's validation groups.

Device and precision: `--device auto` trains on CUDA when present, else on the CPU; `--amp bf16`
or `fp16` runs the forward pass under torch.autocast (weights, optimizer and loss stay float32;
fp16 with a gradient scaler). Batches are assembled in a background thread ahead of the step
(pinned and copied asynchronously on CUDA); clips are decoded in parallel (--workers) and cached.

Resume: after every epoch `foldK.state.pt` (`model.state.pt`) holds the weights, the optimizer,
the schedule, the gradient scaler, the RNG states, the epoch and the history, written through a
rename so that a kill never leaves it half-written. `train.py train --resume RUN_DIR` reads the
run's arguments from RUN_DIR/run.json (`foldK.run.json` for a `--fold K` run) and continues each
fold after its last saved epoch (a finished fold is not trained again); on the same device and
thread count the result is the weights of an uninterrupted run.

Clips are decoded with the ffmpeg CLI and preprocessed exactly as the CLI does (the last T frames,
half-pixel bilinear resize to H x W, pixel/127.5 - 1), through scripts/importance/reference.py; the
packed tensors are kept in memory (float16) and cached on disk under --cache-dir.

Writes to --out-dir: `fold{K}.pt` (the state_dict after the last epoch; `model.pt` with
--folds 1), `fold{K}.best.pt` (the epoch with the best validation AP), `fold{K}.log.jsonl` (one
line per epoch) and `summary.json` (`fold{K}.summary.json` with --fold K, so folds can be trained
in parallel into one directory). Export a checkpoint with
`scripts/export.py importance --preset tiny --checkpoint DIR/fold0.pt --out model.onnx`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from importance import model as importance_model
from importance import toi_boxes, toi_motion, training
from importance.console import log
from importance.dataset import dataset_from_predictions, group_folds, group_of, make_dataset, pack_dataset, read_dataset


def cmd_dataset(args: argparse.Namespace) -> int:
    labels = [Path(p) for p in args.labels]
    if args.predictions:
        if len(labels) > 1:
            raise SystemExit("train.py dataset: --predictions takes one --labels file")
        count = dataset_from_predictions(Path(args.predictions), labels[0], Path(args.out))
    else:
        count = make_dataset(labels, Path(args.out), args.jitter, args.miss, args.seed)
    log(f"{args.out}: {count} clips")
    return 0


def run_file(out_dir: Path, fold: int | None) -> Path:
    """Where a run's arguments are kept for --resume (one per --fold, so folds can run in parallel)."""
    return out_dir / ("run.json" if fold is None else f"fold{fold}.run.json")


def resumed_args(args: argparse.Namespace) -> argparse.Namespace:
    """The arguments of the run in --resume DIR (with --fold K: that fold's run), but for
    training.RESUME_KEEPS, which come from this command line."""
    out_dir = Path(args.resume)
    path = run_file(out_dir, args.fold)
    if not path.exists() and args.fold is None:
        folds = sorted(out_dir.glob("fold*.run.json"))
        if len(folds) == 1:
            path = folds[0]
        elif folds:
            names = ", ".join(p.name for p in folds)
            raise SystemExit(f"train.py: --resume {out_dir}: several fold runs ({names}): say which with --fold K")
    return training.resumed_arguments(args, path)


def cmd_train(args: argparse.Namespace) -> int:
    if args.resume:
        args = resumed_args(args)
    elif not (args.data and args.out_dir):
        raise SystemExit("train.py train: need --data and --out-dir (or --resume RUN_DIR)")
    if args.threads:
        torch.set_num_threads(args.threads)
    preset = importance_model.PRESETS[args.preset]
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.folds < 1 or (args.fold is not None and not 0 <= args.fold < args.folds):
        raise SystemExit("train.py: need --folds >= 1 and 0 <= --fold < --folds")
    if args.amp == "fp16" and training.resolve_device(args.device).type == "cpu":
        log("note: fp16 autocast on the CPU is slow and rarely useful; bf16 is the CPU's format")
    training.save_run_arguments(args, run_file(out_dir, args.fold))
    cache_dir = Path(args.cache_dir) if args.cache_dir else None
    samples = read_dataset(Path(args.data))
    groups = [group_of(s, args.group) for s in samples] if args.group else None
    items = pack_dataset(samples, preset, cache_dir, args.workers, "training")
    extra_val = (
        pack_dataset(read_dataset(Path(args.val)), preset, cache_dir, args.workers, "validation") if args.val else []
    )
    started = time.perf_counter()
    results = training.cross_validate(args, items, extra_val, out_dir, groups)
    aps = [float(r["final"]["val_ap11"]) for r in results if r["final"] and "val_ap11" in r["final"]]  # type: ignore[index, operator]
    summary = {"command": " ".join(sys.argv), "args": vars(args) | {"func": None}, "folds": results,
               "mean_final_val_ap11": sum(aps) / len(aps) if aps else None,
               "seconds": round(time.perf_counter() - started, 1), "torch": torch.__version__,
               "device": str(training.resolve_device(args.device)), "amp": args.amp}  # fmt: skip
    if groups is not None:
        folds = [args.fold] if args.fold is not None else range(args.folds)
        assignment = group_folds(groups, args.folds)
        summary["validation_groups"] = {f"fold{k}": sorted(g for g, f in assignment.items() if f == k) for k in folds}
    summary_name = "summary.json" if args.fold is None else f"fold{args.fold}.summary.json"
    (out_dir / summary_name).write_text(json.dumps(summary, indent=2, default=str) + "\n")
    if aps:
        log(f"mean final validation AP11 over {len(aps)} fold(s): {summary['mean_final_val_ap11']:.4f}")
    return 0


def cmd_test(args: argparse.Namespace) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    preset = importance_model.PRESETS[args.preset]
    model = importance_model.build(args.preset, importance_model.ablation_from_args(args))
    try:
        importance_model.load_checkpoint(model, args.checkpoint)
    except importance_model.CheckpointError as error:
        message = f"train.py: {args.checkpoint}: {error} (are the variant flags those of the training?)"
        raise SystemExit(message) from error
    cache_dir = Path(args.cache_dir) if args.cache_dir else None
    items = pack_dataset(read_dataset(Path(args.data)), preset, cache_dir, args.workers, "test")
    variant = importance_model.variant_flags(model.ablation)
    report = {"checkpoint": args.checkpoint, "data": args.data, "variant": variant}
    report |= training.test_report(model, items, args.batch_size)
    text = json.dumps(report, indent=2) + "\n"
    if args.out:
        Path(args.out).write_text(text)
    sys.stdout.write(text)
    return 0


def cmd_speed(args: argparse.Namespace) -> int:
    """Training speed per precision, measured in turn in one run: a table on stdout."""
    if args.threads:
        torch.set_num_threads(args.threads)
    device = training.resolve_device(args.device)
    modes = args.amp.split(",")
    for mode in modes:
        if mode not in training.AMP_MODES:
            raise SystemExit(f"train.py speed: unknown --amp {mode!r}; choose from {', '.join(training.AMP_MODES)}")
    rates = {mode: training.training_speed(args.preset, device, mode, args.batch_size, args.steps) for mode in modes}
    threads = f", {torch.get_num_threads()} threads" if device.type == "cpu" else ""
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"training speed: preset {args.preset}, batch {args.batch_size}, {args.steps} steps, {name}{threads}")
    print("| precision | clips/s | against the first |")
    print("|---|---:|---:|")
    first = rates[modes[0]]
    for mode, rate in rates.items():
        print(f"| {mode} | {rate:.3g} | {rate / first:.2f}x |")
    return 0


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    data = sub.add_parser("dataset", help="a data set from synth.py's labels.jsonl (true boxes as detections)")
    data.add_argument("--labels", required=True, action="append",
                      help="synth.py's labels.jsonl; repeat it for the clips of several folders in turn")  # fmt: skip
    data.add_argument("--out", required=True)
    data.add_argument("--jitter", type=float, default=0.03, help="box corner noise, fraction of the box size")
    data.add_argument("--miss", type=float, default=0.1, help="probability that an object is not detected")
    data.add_argument("--seed", type=int, default=0)
    data.add_argument("--predictions", help="take the proposals from `importance-cli score`/`batch` JSON lines "
                      "(a real detector's boxes) instead of jittered true boxes")  # fmt: skip
    data.set_defaults(func=cmd_dataset)

    train = sub.add_parser("train", help="train the importance model")
    train.add_argument("--data", help="data set (JSON lines, see above); required unless --resume")
    train.add_argument("--out-dir", help="where checkpoints and logs go; required unless --resume")
    train.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue the run in RUN_DIR where it stopped (its arguments are read from "
        "RUN_DIR/run.json or foldK.run.json; --threads, --workers and --device from here)",
    )
    train.add_argument("--device", choices=training.DEVICES, default="auto", help="auto: CUDA when present")
    train.add_argument(
        "--amp",
        choices=training.AMP_MODES,
        default="off",
        help="mixed precision of the forward pass (bf16: no loss scaling; fp16: with it)",
    )
    train.add_argument(
        "--group",
        metavar="FIELD",
        help="folds by group: the records' FIELD (`drive`: that field, else the clip's parent "
        "directory), no group on both sides of a fold",
    )
    train.add_argument("--val", help="an extra validation data set (the only one with --folds 1)")
    train.add_argument("--preset", choices=sorted(importance_model.PRESETS), default="tiny")
    train.add_argument("--epochs", type=int, default=10)
    train.add_argument("--batch-size", type=int, default=8)
    train.add_argument("--folds", type=int, default=3, help="k-fold cross-validation (1: train on everything)")
    train.add_argument("--fold", type=int, default=None, help="train only this fold (0-based)")
    train.add_argument("--lr", type=float, default=3e-4)
    train.add_argument("--momentum", type=float, default=0.9)
    train.add_argument("--decay", type=float, default=1e-4, help="Keras learning-rate decay per iteration")
    train.add_argument("--l2", type=float, default=5e-4, help="Keras L2 factor on conv/linear kernels")
    train.add_argument("--init-seed", type=int, default=None,
                       help="start from importance.model.random_init(SEED) instead of PyTorch's default init "
                       "(seeded by --seed); its gradients are far larger, see the module docstring")  # fmt: skip
    train.add_argument("--i3d-weights", help="backbone init from the PyTorch I3D port (rgb_imagenet.pt)")
    importance_model.add_variant_arguments(train)
    train.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    train.add_argument("--workers", type=int, default=2, help="clips decoded in parallel")
    train.add_argument("--cache-dir", default=".cache/train/frames", help="preprocessed clips ('' for none)")
    train.add_argument("--seed", type=int, default=0, help="torch seed and batch order")
    train.set_defaults(func=cmd_train)

    test = sub.add_parser("test", help="AP of a checkpoint on a data set, per box source and scenario family")
    test.add_argument("--data", required=True, help="data set (JSON lines, see above)")
    test.add_argument("--checkpoint", required=True, help="a state_dict saved by train.py")
    test.add_argument("--preset", choices=sorted(importance_model.PRESETS), default="tiny")
    importance_model.add_variant_arguments(test)
    test.add_argument("--batch-size", type=int, default=8)
    test.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    test.add_argument("--workers", type=int, default=2, help="clips decoded in parallel")
    test.add_argument("--cache-dir", default=".cache/train/frames", help="preprocessed clips ('' for none)")
    test.add_argument("--out", help="also write the report (JSON) here")
    test.set_defaults(func=cmd_test)

    speed = sub.add_parser("speed", help="training steps per second per precision, side by side (a benchmark)")
    speed.add_argument("--preset", choices=sorted(importance_model.PRESETS), default="paper")
    speed.add_argument("--device", choices=training.DEVICES, default="auto")
    speed.add_argument("--amp", default="off,bf16", help="comma-separated precisions, measured in this order")
    speed.add_argument("--batch-size", type=int, default=8)
    speed.add_argument("--steps", type=int, default=5, help="timed steps per precision (after one warm-up)")
    speed.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    speed.set_defaults(func=cmd_speed)

    boxes = sub.add_parser("toi-boxes", help="the boxes-only model (or a baseline) trained on TOI annotations")
    toi_boxes.add_arguments(boxes)
    boxes.set_defaults(func=toi_boxes.main)
    table = sub.add_parser("toi-table", help="the table of toi-boxes runs: pooled and per-fold AP, F1, accuracy")
    table.add_argument("runs", nargs="+", help="toi-boxes output folders (each with fold*.summary.json)")
    table.add_argument("--out", help="also write the table (markdown) here")
    table.set_defaults(func=toi_boxes.table_command)
    motion = sub.add_parser("toi-motion", help="the motion-aware boxes-only model (or a baseline), leave one drive out")
    toi_motion.add_arguments(motion)
    motion.set_defaults(func=toi_motion.main)
    motion_table = sub.add_parser("toi-motion-table", help="the leave-one-drive-out table of toi-motion runs")
    motion_table.add_argument("runs", nargs="+", help="toi-motion output folders")
    motion_table.add_argument("--out", help="also write the table (markdown) here")
    motion_table.set_defaults(func=toi_motion.table_command)
    blend = sub.add_parser("toi-motion-blend", help="a blend of two baselines, its weight chosen inside the training "
                           "drives (nested leave one drive out)")  # fmt: skip
    blend.add_argument("--annotations", nargs="+", required=True, metavar="PATH",
                       help="TOI annotation files or folders")  # fmt: skip
    blend.add_argument("--out-dir", required=True, help="where the eval files and blend.json go")
    blend.add_argument("--steps", type=int, default=toi_motion.DEFAULT_STEPS, help="history steps H (0.1 s each)")
    blend.add_argument("--seed", type=int, default=0)
    blend.add_argument("--jobs", type=int, default=1, help="inner folds fitted in parallel (processes)")
    blend.add_argument("--max-frames", type=int, default=None, help="first frames of each drive only (tests)")
    blend.add_argument("--out", help="also write the table (markdown) here")
    blend.set_defaults(func=toi_motion.blend_command)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
