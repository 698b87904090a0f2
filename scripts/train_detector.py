#!/usr/bin/env python3
"""Train a small detector (detector_model.build_tiny or build_small) on synthetic frames, and export it.

  train_detector.py train --out-dir DIR [--arch tiny|small] [--images 1500] [--val-images 200] [--seed 0]
                          [--epochs 8] [--batch-size 4] [--lr 0.01] [--threads N] [--arch-seed 3]
  train_detector.py export --checkpoint DIR/detector.pt --out detector.onnx [--arch tiny|small]
                           [--score-threshold P] [--arch-seed 3]

Training images are the last frames of synth.py clips (seed --seed, scenario `random`, 640x360),
each passed through the same H.264 encode and ffmpeg decode as the clips the CLI scores, with the
synth labels (every labelled object, important or not) as targets under their COCO ids (person 1,
car 3, truck 8, traffic light 10). The architecture is exactly `detector_model.build_synthetic(arch)`
(its random weights as the start, the classifier re-initialised), so the state_dict loads there;
only training-time knobs (RPN proposals and RoI samples per image) are lowered for speed. `small`
(a 1/8-resolution backbone with anchors from 12 px) finds pedestrians far better than `tiny`.
Validation: per-class box AP (11-point, IoU > 0.5) on held-out frames, and the recall of the
important objects at the score threshold.

Writes DIR/detector.pt (a state_dict of the box-only model), DIR/log.jsonl, DIR/summary.json.
`export` is `export.py detector --arch ARCH --weights DIR/detector.pt` (verified, `"trained": true`,
with the training command from DIR/summary.json).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torchvision.models.detection import FasterRCNN

import detector_model
import export
import reference
import synth
import train

ROAD_LABELS = (1, 3, 8, 10)
DEFAULT_ARCH_SEED = 3  # export.FIXTURE_DETECTOR_SEED: the same start as the fixture detector


def encode_roundtrip(frames: list[np.ndarray], fps: float = 30.0) -> list[np.ndarray]:
    """The frames after the H.264 yuv420p encode of synth.py and the ffmpeg decode of the CLI."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frames.mp4"
        synth.write_mp4(frames, fps, path)
        height, width = frames[0].shape[:2]
        raw = subprocess.run(
            ["ffmpeg", "-v", "error", "-i", str(path), *reference.FFMPEG_RGB_ARGS, "-"], capture_output=True, check=True
        ).stdout
    return list(np.frombuffer(raw, np.uint8).reshape(-1, height, width, 3))


def synthetic_frames(seed: int, first: int, count: int, width: int = 640, height: int = 360) -> list[dict[str, object]]:
    """Last frames of synth clips first..first+count-1 with their objects."""
    items = []
    pictures = []
    for index in range(first, first + count):
        clip = synth.make_clip(seed, index, "random", width, height, 30)
        pictures.append(synth.render_frame(clip.scene, clip.scene.frames - 1)[0])
        items.append({"objects": clip.objects})
    for start in range(0, count, 60):  # encode in chunks: one mp4 per 60 frames, all intra-coded
        for offset, frame in enumerate(encode_roundtrip(pictures[start : start + 60])):
            items[start + offset]["image"] = frame
    return items


def to_target(item: dict[str, object]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    image = torch.from_numpy(np.array(item["image"])).permute(2, 0, 1).float() / 255.0
    objects = item["objects"]
    boxes = torch.tensor([o["box"] for o in objects], dtype=torch.float32).reshape(-1, 4)  # type: ignore[union-attr]
    labels = torch.tensor([o["label_id"] for o in objects], dtype=torch.int64)  # type: ignore[union-attr]
    return image, {"boxes": boxes, "labels": labels}


def build(arch: str, arch_seed: int) -> FasterRCNN:
    """`tiny`: detector_model.build_tiny (its state_dict loads there); `small`: build_small."""
    return detector_model.build_synthetic(arch, arch_seed)


def prepare_for_training(model: FasterRCNN) -> None:
    """Re-initialise the calibrated classifier and the box regressor; lower the training-time
    proposal and RoI-sample counts (they do not change the exported test-time graph)."""
    predictor = model.roi_heads.box_predictor
    nn.init.normal_(predictor.cls_score.weight, std=0.01)
    nn.init.zeros_(predictor.cls_score.bias)
    nn.init.normal_(predictor.bbox_pred.weight, std=0.001)
    nn.init.zeros_(predictor.bbox_pred.bias)
    model.rpn._pre_nms_top_n["training"] = 600
    model.rpn._post_nms_top_n["training"] = 300
    model.roi_heads.fg_bg_sampler.batch_size_per_image = 128


def evaluate(model: FasterRCNN, items: list[dict[str, object]], threshold: float) -> dict[str, object]:
    model.eval()
    per_class: dict[int, list[tuple[np.ndarray, np.ndarray, list[list[float]]]]] = {c: [] for c in ROAD_LABELS}
    important_found = important_total = 0
    with torch.no_grad():
        for item in items:
            image, target = to_target(item)
            out = model([image])[0]
            boxes, labels, scores = out["boxes"].numpy(), out["labels"].numpy(), out["scores"].numpy()
            for c in ROAD_LABELS:
                keep = labels == c
                gt = [o["box"] for o in item["objects"] if o["label_id"] == c]  # type: ignore[union-attr, index]
                per_class[c].append((boxes[keep].astype(np.float64), scores[keep], gt))
            confident = boxes[scores >= threshold]
            for o in item["objects"]:  # type: ignore[union-attr]
                if o["important"]:
                    important_total += 1
                    important_found += any(train.iou(b, o["box"]) > 0.5 for b in confident)
    ap = {}
    for c, clips in per_class.items():
        if any(gt for _, _, gt in clips):
            ap[detector_model.COCO_LABELS[c]] = train.ap11(*train.precision_recall(clips))
    return {"ap11": ap, "mean_ap11": float(np.mean(list(ap.values()))) if ap else 0.0,
            "important_recall": important_found / max(important_total, 1)}  # fmt: skip


def cmd_train(args: argparse.Namespace) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    items = synthetic_frames(args.seed, 0, args.images)
    val = synthetic_frames(args.seed, args.images, args.val_images)
    train.log(
        f"rendered {len(items)} training and {len(val)} validation frames in {time.perf_counter() - started:.0f} s"
    )
    torch.manual_seed(args.seed)
    model = build(args.arch, args.arch_seed)
    prepare_for_training(model)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.SGD(params, lr=args.lr, momentum=0.9, weight_decay=1e-4)
    steps = args.epochs * ((len(items) + args.batch_size - 1) // args.batch_size)
    warmup = min(200, steps // 10)

    def factor(step: int) -> float:  # linear warm-up, then cosine to 0
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1 + np.cos(np.pi * (step - warmup) / max(steps - warmup, 1)))

    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    rng = np.random.default_rng(args.seed)
    log_path = out_dir / "log.jsonl"
    log_path.unlink(missing_ok=True)
    for epoch in range(1, args.epochs + 1):
        epoch_start = time.perf_counter()
        model.train()
        order = rng.permutation(len(items))
        totals: dict[str, float] = {}
        batches = 0
        for start in range(0, len(order), args.batch_size):
            chunk = [to_target(items[i]) for i in order[start : start + args.batch_size]]
            losses = model([c[0] for c in chunk], [c[1] for c in chunk])
            loss = sum(losses.values())
            optimizer.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[union-attr]
            optimizer.step()
            schedule.step()
            batches += 1
            for k, v in losses.items():
                totals[k] = totals.get(k, 0.0) + float(v.detach())
            train.progress(f"epoch {epoch} loss {sum(totals.values()) / batches:.3f}", start + len(chunk), len(order))
        metrics = evaluate(model, val, args.score_threshold)
        record = {"epoch": epoch, **{k: v / batches for k, v in totals.items()}, **metrics,
                  "seconds": round(time.perf_counter() - epoch_start, 1)}  # fmt: skip
        with open(log_path, "a") as handle:
            handle.write(json.dumps(record) + "\n")
        aps = " ".join(f"{k} {v:.3f}" for k, v in metrics["ap11"].items())  # type: ignore[union-attr]
        recall = f"important recall@{args.score_threshold} {metrics['important_recall']:.3f}"
        train.log(f"epoch {epoch}/{args.epochs}  loss {sum(totals.values()) / batches:.3f}  AP11 {aps}  {recall}  "
                  f"{record['seconds']} s")  # fmt: skip
        torch.save(model.state_dict(), out_dir / "detector.pt")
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
    fit.add_argument("--out-dir", required=True)
    fit.add_argument("--images", type=int, default=1500)
    fit.add_argument("--val-images", type=int, default=200)
    fit.add_argument("--seed", type=int, default=0, help="synth seed of the frames, torch seed, batch order")
    fit.add_argument("--epochs", type=int, default=8)
    fit.add_argument("--batch-size", type=int, default=4)
    fit.add_argument("--lr", type=float, default=0.01)
    fit.add_argument("--score-threshold", type=float, default=0.5, help="for the important-recall figure")
    fit.add_argument("--threads", type=int, default=0)
    fit.add_argument("--arch", choices=["tiny", "small"], default="tiny")
    fit.add_argument("--arch-seed", type=int, default=DEFAULT_ARCH_SEED)
    fit.set_defaults(func=cmd_train)
    exp = sub.add_parser("export")
    exp.add_argument("--checkpoint", required=True)
    exp.add_argument("--out", required=True)
    exp.add_argument("--score-threshold", type=float, default=0.5)
    exp.add_argument("--arch", choices=["tiny", "small"], default="tiny")
    exp.add_argument("--arch-seed", type=int, default=DEFAULT_ARCH_SEED)
    exp.set_defaults(func=cmd_export)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
