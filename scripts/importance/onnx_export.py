"""ONNX export of the importance model and the detector under the importance-cli model contract v1.

The graph is traced from PyTorch, rewritten (graph_passes), given its metadata, written atomically,
and verified against PyTorch with ONNX Runtime; a mismatch raises ExportError and leaves no file.
scripts/export.py is the command line over it.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from importance import detector as detector_model
from importance import graph_passes
from importance import model as importance_model

EXPORTER_VERSION = "2"
OPSET = 17
MIN_OPSET = 16  # RoIAlign's half_pixel mode (aligned=True) arrived in opset 16; 15 computes it wrong
IMPORTANCE_TOLERANCE = 1e-4
DETECTOR_BOX_TOLERANCE_PX = 0.5
DETECTOR_SCORE_MARGIN = 1e-3
METADATA_KEY = "importance-cli"

# Fixed seeds of the committed fixture models (fixtures/models/*-tiny.onnx). The importance
# model's (random init version 2): of seeds 1-8, 6 keeps the scores apart across the boxes of
# every clip checked (standard deviation >= 0.012; seed 7, before, gave 0.0065 on smooth clips
# with version 2 and 1e-4 on uniform noise with version 1).
FIXTURE_IMPORTANCE_SEED = 6
FIXTURE_DETECTOR_SEED = 3
# Chosen so that every fixture clip gets between 3 and 40 road-class detections (see README).
FIXTURE_DETECTOR_THRESHOLD = 0.95
FIXTURE_BOXES_SEED = 11
# The boxes-only fixture's variant: the road model's graph (geometric, padding masked, residual).
FIXTURE_BOXES_ABLATION = importance_model.Ablation(graph="geometric", mask_padding=True, residual=True,
                                                   boxes_only=True)  # fmt: skip


class ExportError(RuntimeError):
    """The export or its verification failed."""


def sha256_of(path: str | os.PathLike[str]) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _onnx_bytes(module: torch.nn.Module, args: tuple[torch.Tensor, ...], **kwargs: object) -> bytes:
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # Tracing warns about Python ints taken from static shapes; those are intended constants.
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, buffer, dynamo=False, opset_version=kwargs.pop("opset", OPSET), **kwargs)
    return buffer.getvalue()


def write_with_metadata(model_bytes: bytes, metadata: dict[str, object], out: Path) -> None:
    model = onnx.load_from_string(model_bytes)
    del model.metadata_props[:]
    entry = model.metadata_props.add()
    entry.key = METADATA_KEY
    entry.value = json.dumps(metadata, sort_keys=True)
    onnx.checker.check_model(model)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Write to a temporary name first so a failed export never leaves a half file behind.
    with tempfile.NamedTemporaryFile(dir=out.parent, prefix=out.name, suffix=".tmp", delete=False) as tmp:
        tmp.write(model.SerializeToString())
    os.chmod(tmp.name, 0o644)
    os.replace(tmp.name, out)


def _session(path: Path) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.log_severity_level = 3
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def export_importance(
    model: importance_model.ImportanceModel,
    out: Path,
    provenance: dict[str, object],
    opset: int = OPSET,
    verify_seed: int = 1234,
) -> float:
    """Export, attach metadata, verify against PyTorch at batch 1, 2 and 3 (padded); returns max |delta score|.
    A boxes-only model goes to export_boxes_importance."""
    if isinstance(model, importance_model.BoxesImportanceModel):
        return export_boxes_importance(model, out, provenance, opset, verify_seed)
    if opset < MIN_OPSET:
        raise ExportError(f"opset {opset} < {MIN_OPSET}: RoIAlign aligned=True needs opset 16 or later")
    preset = model.preset
    model = model.eval()
    clip, boxes = importance_model.synthetic_inputs(preset, batch=1, seed=verify_seed)
    data = _onnx_bytes(
        model,
        (clip, boxes),
        input_names=["clip", "boxes"],
        output_names=["scores"],
        dynamic_axes={"clip": {0: "batch"}, "boxes": {0: "batch"}, "scores": {0: "batch"}},
        opset=opset,
    )
    graph = onnx.load_from_string(data)
    folded_pads = graph_passes.fold_same_pads(graph)
    data = graph.SerializeToString()
    metadata: dict[str, object] = {
        "contract": 1,
        "kind": "importance",
        "frames": preset.frames,
        "height": preset.height,
        "width": preset.width,
        "proposals": preset.proposals,
        "hood_box": list(importance_model.HOOD_BOX),
        "resize": "bilinear",
        "preset": preset.name,
        "channels": model.channels,
        "ablation": model.describe()["ablation"],
        "folded_pads": folded_pads,
        "exporter_version": EXPORTER_VERSION,
        "opset": opset,
        "torch": torch.__version__,
        **provenance,
    }
    write_with_metadata(data, metadata, out)
    session = _session(out)
    worst = 0.0
    for batch in (1, 2, 3):
        clip, boxes = importance_model.synthetic_inputs(preset, batch=batch, seed=verify_seed + batch)
        if batch == 3:
            # Padded as the CLI packs a clip with few detections: exercises the padding mask.
            boxes[:, preset.proposals // 4 :] = torch.tensor(importance_model.HOOD_BOX)
        with torch.no_grad():
            expected = model(clip, boxes).numpy()
        (got,) = session.run(["scores"], {"clip": clip.numpy(), "boxes": boxes.numpy()})
        worst = max(worst, float(np.abs(got - expected).max()))
    if worst > IMPORTANCE_TOLERANCE:
        out.unlink(missing_ok=True)
        raise ExportError(f"ONNX Runtime differs from PyTorch by {worst:.3g} > {IMPORTANCE_TOLERANCE}")
    return worst


def boxes_metadata(model: importance_model.BoxesImportanceModel, opset: int) -> dict[str, object]:
    """The clip-free contract's metadata: `inputs` names the one input, and there is no `frames`,
    `height` or `width`, so the CLI decodes only the detector's frame."""
    return {
        "contract": 1,
        "kind": "importance",
        "inputs": ["boxes"],
        "proposals": model.preset.proposals,
        "hood_box": list(importance_model.HOOD_BOX),
        "channels": model.channels,
        "ablation": model.describe()["ablation"],
        "exporter_version": EXPORTER_VERSION,
        "opset": opset,
        "torch": torch.__version__,
    }


def export_boxes_importance(
    model: importance_model.BoxesImportanceModel, out: Path, provenance: dict[str, object], opset: int = OPSET,
    verify_seed: int = 1234,
) -> float:  # fmt: skip
    """The boxes-only model under the clip-free contract: one input `boxes` [B, N, 4], output
    `scores` [B, N]; verified against PyTorch at batch 1, 2 (random road-like boxes) and 3 (a third
    of the slots real, the rest hood-box padding, and one item all padding); returns max |delta|."""
    model = model.eval()
    proposals = model.preset.proposals
    boxes = importance_model.random_boxes(1, proposals, verify_seed)
    data = _onnx_bytes(model, (boxes,), input_names=["boxes"], output_names=["scores"],
                       dynamic_axes={"boxes": {0: "batch"}, "scores": {0: "batch"}}, opset=opset)  # fmt: skip
    metadata = boxes_metadata(model, opset) | provenance
    write_with_metadata(data, metadata, out)
    session = _session(out)
    worst = 0.0
    for batch in (1, 2, 3):
        boxes = importance_model.random_boxes(batch, proposals, verify_seed + batch,
                                              real=proposals // 3 if batch == 3 else None)  # fmt: skip
        if batch == 3:
            boxes[2] = torch.tensor(importance_model.HOOD_BOX)  # a frame without detections
        with torch.no_grad():
            expected = model(boxes).numpy()
        (got,) = session.run(["scores"], {"boxes": boxes.numpy()})
        worst = max(worst, float(np.abs(got - expected).max()))
        if not np.isfinite(got).all():
            worst = float("inf")
    if worst > IMPORTANCE_TOLERANCE:
        out.unlink(missing_ok=True)
        raise ExportError(f"ONNX Runtime differs from PyTorch by {worst:.3g} > {IMPORTANCE_TOLERANCE}")
    return worst


def boxes_fixture_args(out_dir: Path) -> argparse.Namespace:
    """export.py importance's options for fixtures/models/importance-boxes-tiny.onnx: a clip-free
    model (random init, FIXTURE_BOXES_SEED) for the CLI's tests of that contract."""
    return argparse.Namespace(
        preset="tiny", checkpoint=None, random_init=FIXTURE_BOXES_SEED, i3d_weights=None,
        **importance_model.variant_arguments(FIXTURE_BOXES_ABLATION),
        opset=OPSET, provenance=[], importance_threshold=None, out=str(out_dir / "importance-boxes-tiny.onnx"),
    )  # fmt: skip


def training_data(checkpoint: Path) -> dict[str, object] | None:
    """What a checkpoint was trained on (`trained_on` in train.py toi-boxes' summary beside it)."""
    trained_on = _summary_value(checkpoint, "trained_on", dict)
    return trained_on if isinstance(trained_on, dict) else None


def _summary_value(checkpoint: Path, key: str, kind: type) -> object | None:
    """`key` of the first summary beside a checkpoint (`foldK.summary.json`, then `summary.json`) that
    holds it as a `kind`; None when none does."""
    fold = checkpoint.name.split(".")[0]
    for name in (f"{fold}.summary.json", "summary.json"):
        try:
            summary = json.loads((checkpoint.parent / name).read_text())
        except (OSError, ValueError):
            continue
        value = summary.get(key) if isinstance(summary, dict) else None
        if isinstance(value, kind):
            return value
    return None


def _unmatched(
    source: tuple[np.ndarray, np.ndarray, np.ndarray], target: tuple[np.ndarray, np.ndarray], above: float
) -> str | None:
    """First detection of `source` scoring above `above` with no same-label `target` box within
    tolerance, paired greedily one to one (best score first)."""
    boxes_a, labels_a, scores_a = source
    boxes_b, labels_b = target
    free = list(range(len(boxes_b)))
    for i in np.argsort(-scores_a, kind="stable"):
        candidates = [j for j in free if labels_b[j] == labels_a[i]]
        distances = [float(np.abs(boxes_b[j] - boxes_a[i]).max()) for j in candidates]
        if distances and min(distances) <= DETECTOR_BOX_TOLERANCE_PX:
            free.remove(candidates[int(np.argmin(distances))])
        elif scores_a[i] > above:
            return f"detection {i} (label {labels_a[i]}, box {boxes_a[i].round(2).tolist()}, score {scores_a[i]:.4f})"
    return None


def _match_detections(
    ours: tuple[np.ndarray, np.ndarray, np.ndarray], theirs: tuple[np.ndarray, np.ndarray, np.ndarray], cap: int
) -> str | None:
    """Both detection sets must pair up one to one: same label, boxes within 0.5 px. None if so.

    When a set is cut at the detector's cap (`cap` detections), detections scoring within
    DETECTOR_SCORE_MARGIN of the cut may fall on either side of it in either runtime, so only those
    above the cut plus the margin must find a partner.
    """

    def cut(kept: tuple[np.ndarray, ...]) -> float:
        # A set cut at the cap kept everything scoring above its lowest; otherwise everything.
        return float(kept[2].min()) + DETECTOR_SCORE_MARGIN if len(kept[0]) >= cap else -np.inf

    if len(ours[0]) < cap and len(theirs[0]) < cap and len(ours[0]) != len(theirs[0]):
        return f"{len(ours[0])} detections in PyTorch, {len(theirs[0])} in ONNX Runtime"
    problem = _unmatched(ours, theirs[:2], cut(theirs))
    if problem:
        return f"PyTorch {problem} has no match in ONNX Runtime"
    problem = _unmatched(theirs, ours[:2], cut(ours))
    if problem:
        return f"ONNX Runtime {problem} has no match in PyTorch"
    return None


def export_detector(
    model: torch.nn.Module, out: Path, provenance: dict[str, object], score_threshold: float, verify_seed: int = 99
) -> int:
    """Export box-only, attach metadata, verify detections as sets; returns detections compared."""
    wrapper = detector_model.BoxOnlyDetector(model).eval()
    images = detector_model.synthetic_images(torch.Generator().manual_seed(verify_seed))
    with detector_model.export_friendly_roi_merge():
        data = _onnx_bytes(
            wrapper,
            (images[0],),
            input_names=["image"],
            output_names=["boxes", "labels", "scores"],
            dynamic_axes={"image": {1: "height", 2: "width"}, "boxes": {0: "detections"},
                          "labels": {0: "detections"}, "scores": {0: "detections"}},
        )  # fmt: skip
    metadata: dict[str, object] = {
        "contract": 1,
        "kind": "detector",
        "labels": {str(i): name for i, name in enumerate(detector_model.COCO_LABELS) if name not in ("N/A",)},
        "keep": detector_model.ROAD_CLASSES,
        "score_threshold": score_threshold,
        "box_score_thresh": detector_model.BOX_SCORE_THRESH,
        "exporter_version": EXPORTER_VERSION,
        "opset": OPSET,
        "torch": torch.__version__,
        **provenance,
    }
    write_with_metadata(data, metadata, out)
    session = _session(out)
    compared = 0
    for image in images:
        with torch.no_grad():
            expected = tuple(t.numpy() for t in wrapper(image))
        got = tuple(session.run(["boxes", "labels", "scores"], {"image": image.numpy()}))
        problem = _match_detections(expected, got, model.roi_heads.detections_per_img)  # type: ignore[arg-type]
        if problem:
            out.unlink(missing_ok=True)
            raise ExportError(f"detector verification failed: {problem}")
        compared += len(expected[0])
    return compared


def _rpn_cut(model: onnx.ModelProto) -> tuple[onnx.NodeProto, int]:
    """The Slice that keeps the RPN's first K proposals after NMS (torchvision's `keep[:post_nms_top_n]`),
    and K: the one Slice of the RPN scope over axis 0 from 0 to a constant."""
    producers = {output: node for node in model.graph.node for output in node.output}

    def constant(node: onnx.NodeProto, index: int) -> list[int] | None:
        name = node.input[index] if len(node.input) > index else ""
        value = graph_passes.constant_value(model, name, producers) if name else None
        return value.ravel().tolist() if value is not None and value.size == 1 else None

    cuts = [
        (node, ends[0])
        for node in model.graph.node
        if node.op_type == "Slice" and node.name.startswith("/model/rpn/")
        and constant(node, 1) == [0] and (ends := constant(node, 2)) is not None and constant(node, 3) == [0]
    ]  # fmt: skip
    if len(cuts) != 1:
        raise ExportError(f"found {len(cuts)} candidates for the RPN's post-NMS cut, not 1 "
                          "(a torchvision detector exported by export.py has one)")  # fmt: skip
    return cuts[0]


def refuse_overwriting(source: Path, out: Path) -> None:
    """A copy made from `source` must not replace it: the user would lose the original."""
    if out.exists() and out.resolve() == source.resolve():
        raise ExportError(f"--out {out} is the --model file: write the copy elsewhere")


def check_proposal_count(proposals: int) -> int:
    if proposals < 1:
        raise ExportError(f"--rpn-proposals {proposals}: must be at least 1")
    return proposals


def limit_rpn_proposals(source: Path, out: Path, proposals: int) -> int:
    """Copy the detector `source` to `out` with its RPN keeping `proposals` boxes after NMS (what
    `export.py detector --rpn-proposals` exports, for a model whose checkpoint is not at hand);
    returns the count it had. The box head then runs on that many RoIs: fewer is faster, and
    changes the detections."""
    check_proposal_count(proposals)
    refuse_overwriting(source, out)
    model = onnx.load(str(source))
    props = {entry.key: entry.value for entry in model.metadata_props}
    metadata = json.loads(props.get(METADATA_KEY, "{}"))
    if metadata.get("kind") != "detector":
        raise ExportError(f"{source}: not an export.py detector (metadata kind {metadata.get('kind')!r})")
    node, before = _rpn_cut(model)
    old_ends, ends = node.input[2], f"{node.name}/rpn_proposals"
    model.graph.initializer.append(onnx.numpy_helper.from_array(np.array([proposals], np.int64), ends))
    node.input[2] = ends
    if not any(old_ends in other.input for other in model.graph.node):  # else ONNX Runtime warns of it
        kept = [t for t in model.graph.initializer if t.name != old_ends]
        del model.graph.initializer[:]
        model.graph.initializer.extend(kept)
        for constant in [n for n in model.graph.node if n.op_type == "Constant" and old_ends in n.output]:
            model.graph.node.remove(constant)
    metadata |= {"rpn_proposals": proposals, "rpn_proposals_from": {"count": before, "sha256": sha256_of(source)}}
    write_with_metadata(model.SerializeToString(), metadata, out)
    return before


def training_command(checkpoint: Path) -> str | None:
    """The command that trained a checkpoint (train.py's `foldK*.pt` or `model*.pt`, train_detector.py's
    `detector.pt`), from the summary the script wrote beside it; None when there is none."""
    command = _summary_value(checkpoint, "command", str)
    return command if isinstance(command, str) else None


def extra_provenance(pairs: list[str]) -> dict[str, object]:
    """`--provenance KEY=VALUE` options, e.g. the data set a model was trained on."""
    extra: dict[str, object] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ExportError(f"--provenance {pair!r}: expected KEY=VALUE")
        extra[key] = value
    return extra


def build_importance(args: argparse.Namespace) -> tuple[importance_model.ImportanceModel, dict[str, object]]:
    ablation = importance_model.ablation_from_args(args)
    model = importance_model.build(args.preset, ablation)
    if ablation.boxes_only and args.checkpoint:  # its width C is the checkpoint's (toi-boxes --channels)
        weight = importance_model._read_state_dict(args.checkpoint).get("encoder.0.weight")
        if weight is not None:
            preset = importance_model.PRESETS[args.preset]
            model = importance_model.BoxesImportanceModel(preset, ablation, int(weight.shape[0])).eval()
    provenance: dict[str, object] = {}
    if args.checkpoint:
        importance_model.load_checkpoint(model, args.checkpoint)
        provenance.update(
            trained=True, checkpoint=Path(args.checkpoint).name, checkpoint_sha256=sha256_of(args.checkpoint)
        )
        command = training_command(Path(args.checkpoint))
        if command:
            provenance["training_command"] = command
        trained_on = training_data(Path(args.checkpoint))
        if trained_on:
            provenance["trained_on"] = trained_on
    elif isinstance(model, importance_model.BoxesImportanceModel):
        importance_model.random_init_boxes(model, args.random_init)
        provenance.update(trained=False, random_init_seed=args.random_init)
    else:
        version = getattr(args, "random_init_version", importance_model.RANDOM_INIT_VERSION)
        importance_model.random_init(model, args.random_init, version)
        provenance.update(trained=False, random_init_seed=args.random_init)
        if version != 1:  # no key: version 1, as in the exports from before version 2
            provenance["random_init_version"] = version
    if args.i3d_weights and isinstance(model, importance_model.BoxesImportanceModel):
        raise ExportError("--i3d-weights: a --boxes-only model has no backbone")
    if args.i3d_weights:
        importance_model.load_i3d_backbone(model, args.i3d_weights)
        provenance.update(i3d_weights=Path(args.i3d_weights).name, i3d_weights_sha256=sha256_of(args.i3d_weights))
    return model.eval(), provenance


def build_detector(args: argparse.Namespace) -> tuple[torch.nn.Module, dict[str, object]]:
    """The detector of `export.py detector`'s options (--arch, --weights, --seed, --min-size) and its provenance."""
    if args.arch in detector_model.SYNTHETIC_ARCHS:
        if args.min_size is not None:
            raise ExportError(f"--min-size does not apply to --arch {args.arch} (its input size is fixed)")
        model = detector_model.build_synthetic(args.arch, args.seed)
        provenance: dict[str, object] = {"arch": args.arch, "seed": args.seed}
        if args.weights in ("random", "coco"):
            if args.weights == "coco":
                raise ExportError(f"--arch {args.arch} has no COCO weights: pass --weights random or a state_dict")
            provenance |= {"weights": "random", "trained": False}
        else:
            importance_model.load_strict(model, args.weights)
            provenance |= {"weights": Path(args.weights).name, "checkpoint_sha256": sha256_of(args.weights),
                           "trained": True}  # fmt: skip
            command = training_command(Path(args.weights))
            if command:
                provenance["training_command"] = command
        model.eval()
    else:
        model = detector_model.build_torchvision(args.arch, args.weights, args.min_size or 800)
        named = args.weights in ("coco", "random")
        min_size, max_size = args.min_size or 800, int(model.transform.max_size)  # type: ignore[arg-type]
        provenance = {
            "arch": args.arch,
            "weights": args.weights if named else Path(args.weights).name,
            "trained": args.weights != "random",
            "min_size": min_size,
            # The size GeneralizedRCNNTransform resizes a frame to (scale = min(min_size / short side,
            # max_size / long side)): a frame the CLI scales there first is resized at scale 1 inside.
            "working_size": {"shortest": min_size, "longest": max_size},
        }
    if args.rpn_proposals is not None:
        proposals = check_proposal_count(args.rpn_proposals)
        model.rpn._post_nms_top_n["testing"] = proposals  # type: ignore[union-attr]
        provenance["rpn_proposals"] = proposals
    return model, provenance
