"""A small detector (detector.build_tiny or build_small) trained on synthetic frames: the last frames
of synth clips through the H.264 round trip of the clips the CLI scores, their labels as targets,
SGD with warm-up and cosine decay, and per-class box AP and important-object recall for validation.
scripts/train_detector.py is the command line over it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torchvision.models.detection import FasterRCNN

from importance import detector as detector_model
from importance import reference, synth, training
from importance.console import log, progress
from importance.metrics import ap11, iou, precision_recall

ROAD_LABELS = (1, 3, 8, 10)
DEFAULT_ARCH_SEED = 3  # onnx_export.FIXTURE_DETECTOR_SEED: the same start as the fixture detector
ARCHS = detector_model.SYNTHETIC_ARCHS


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


def synthetic_frames(
    seed: int, first: int, count: int, width: int = 640, height: int = 360, scenario: str = "random"
) -> list[dict[str, object]]:
    """Last frames of synth clips first..first+count-1 of `scenario` with their objects."""
    items = []
    pictures = []
    for index in range(first, first + count):
        clip = synth.make_clip(seed, index, scenario, width, height, 30)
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


def load_matching_weights(model: FasterRCNN, checkpoint: Path) -> list[str]:
    """Copy every weight of `checkpoint` (a detector.pt) whose name and shape `model` has; returns
    the names of the model's weights left as they were."""
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    own = model.state_dict()
    matching = {name: value for name, value in state.items() if name in own and own[name].shape == value.shape}
    if not matching:
        raise ValueError(f"{checkpoint}: no weight matches the detector's names and shapes")
    model.load_state_dict(matching, strict=False)
    return [name for name in own if name not in matching]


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
    device = next(model.parameters()).device
    per_class: dict[int, list[tuple[np.ndarray, np.ndarray, list[list[float]]]]] = {c: [] for c in ROAD_LABELS}
    important_found = important_total = 0
    with torch.no_grad():
        for item in items:
            image, target = to_target(item)
            out = {
                k: v.float().cpu() if v.is_floating_point() else v.cpu()
                for k, v in model([image.to(device)])[0].items()
            }
            boxes, labels, scores = out["boxes"].numpy(), out["labels"].numpy(), out["scores"].numpy()
            for c in ROAD_LABELS:
                keep = labels == c
                gt = [o["box"] for o in item["objects"] if o["label_id"] == c]  # type: ignore[union-attr, index]
                per_class[c].append((boxes[keep].astype(np.float64), scores[keep], gt))
            confident = boxes[scores >= threshold]
            for o in item["objects"]:  # type: ignore[union-attr]
                if o["important"]:
                    important_total += 1
                    important_found += any(iou(b, o["box"]) > 0.5 for b in confident)
    ap = {}
    for c, clips in per_class.items():
        if any(gt for _, _, gt in clips):
            ap[detector_model.COCO_LABELS[c]] = ap11(*precision_recall(clips))
    return {"ap11": ap, "mean_ap11": float(np.mean(list(ap.values()))) if ap else 0.0,
            "important_recall": important_found / max(important_total, 1)}  # fmt: skip


def fit(
    args: argparse.Namespace, items: list[dict[str, object]], val: list[dict[str, object]], out_dir: Path
) -> dict[str, object]:
    """SGD (momentum 0.9, weight decay 1e-4; linear warm-up, then cosine to 0) on `items`, evaluated
    on `val` after each epoch; writes OUT_DIR/log.jsonl and OUT_DIR/detector.pt after each epoch
    and returns the last epoch's record. OUT_DIR/detector.state.pt (weights, optimizer, schedule,
    RNG states, epoch, log) is written after each epoch too; with `args.resume` training continues
    after its epoch. `args.device` and `args.amp` as in training.resolve_device / autocast."""
    device = training.resolve_device(getattr(args, "device", "cpu"))
    amp = getattr(args, "amp", "off")
    torch.manual_seed(args.seed)
    model = build(args.arch, args.arch_seed)
    prepare_for_training(model)
    if getattr(args, "init_from", None):
        kept = load_matching_weights(model, Path(args.init_from))
        log(f"started from {args.init_from}; initialised afresh: {', '.join(kept) or 'nothing'}")
    model.to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.SGD(params, lr=args.lr, momentum=0.9, weight_decay=1e-4)
    steps = args.epochs * ((len(items) + args.batch_size - 1) // args.batch_size)
    warmup = min(200, steps // 10)

    def factor(step: int) -> float:  # linear warm-up, then cosine to 0
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1 + np.cos(np.pi * (step - warmup) / max(steps - warmup, 1)))

    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    scaler = torch.amp.GradScaler(device.type, enabled=amp == "fp16")
    rng = np.random.default_rng(args.seed)
    log_path = out_dir / "log.jsonl"
    state_file = out_dir / "detector.state.pt"
    records: list[dict[str, object]] = []
    first_epoch = 1
    if getattr(args, "resume", None) and state_file.exists():
        state = torch.load(state_file, map_location=device, weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        scaler.load_state_dict(state["scaler"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        records, first_epoch = list(state["records"]), int(state["epoch"]) + 1
        log(f"resuming after epoch {state['epoch']} of {args.epochs} ({state_file})")
    log_path.write_text("".join(json.dumps(r) + "\n" for r in records))
    record = records[-1] if records else {}
    for epoch in range(first_epoch, args.epochs + 1):
        epoch_start = time.perf_counter()
        model.train()
        order = rng.permutation(len(items))
        totals: dict[str, float] = {}
        batches = 0
        for start in range(0, len(order), args.batch_size):
            chunk = [to_target(items[i]) for i in order[start : start + args.batch_size]]
            images = [c[0].to(device) for c in chunk]
            targets = [{k: v.to(device) for k, v in c[1].items()} for c in chunk]
            with training.autocast(device, amp):
                losses = model(images, targets)
            loss = sum(v.float() for v in losses.values())
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()  # type: ignore[union-attr]
            scaler.step(optimizer)
            scaler.update()
            schedule.step()
            batches += 1
            for k, v in losses.items():
                totals[k] = totals.get(k, 0.0) + float(v.detach())
            progress(f"epoch {epoch} loss {sum(totals.values()) / batches:.3f}", start + len(chunk), len(order))
        metrics = evaluate(model, val, args.score_threshold)
        record = {"epoch": epoch, **{k: v / batches for k, v in totals.items()}, **metrics,
                  "seconds": round(time.perf_counter() - epoch_start, 1)}  # fmt: skip
        records.append(record)
        with open(log_path, "a") as handle:
            handle.write(json.dumps(record) + "\n")
        aps = " ".join(f"{k} {v:.3f}" for k, v in metrics["ap11"].items())  # type: ignore[union-attr]
        recall = f"important recall@{args.score_threshold} {metrics['important_recall']:.3f}"
        log(f"epoch {epoch}/{args.epochs}  loss {sum(totals.values()) / batches:.3f}  AP11 {aps}  {recall}  "
                  f"{record['seconds']} s")  # fmt: skip
        training.save_atomically(model.state_dict(), out_dir / "detector.pt")
        training.save_atomically({"epoch": epoch, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                                  "schedule": schedule.state_dict(), "scaler": scaler.state_dict(),
                                  "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                                  "records": records}, state_file)  # fmt: skip
    return record
