"""Post-training int8 quantization of an exported importance model (`export.py quantize`).

Static quantization with onnxruntime.quantization: every Conv (the I3D, nearly all of the model's
work) gets symmetric 7-bit int8 weights (per output channel; see REDUCE_RANGE) and unsigned 8-bit
activations with a zero point (see ACTIVATIONS; QUANTIZED_OPS for why the MatMul and Gemm stay
float), as QuantizeLinear / DequantizeLinear pairs around the float ops (QDQ). The result is still
an ONNX file under contract v1 (float inputs and outputs), which OpenVINO compiles to int8 kernels
(AMX or VNNI where the CPU has them).

Calibration and the check use synth.py clips (a folder with labels.jsonl): each clip's window as
the CLI packs it, and its labelled boxes as the proposals (the hood box fills the other slots).
The first clips calibrate the activation ranges, the next ones (never seen by the calibration)
are the check: the int8 model's scores against the float model's. Videos given besides
(`--calibration-video`, real dashcam clips for one) add windows spread along each of them, with a
fixed set of boxes over the frame, to the calibration: synth.py clips alone leave real frames'
activations outside the ranges (the demo copy calibrated on them alone differed by 0.36 on
`fixtures/clips/index.mp4` in OpenVINO on an AVX2 CPU).
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

from importance import onnx_export, reference

# Largest |int8 score - float score| over the check clips' boxes before the export is refused
# (the default of --tolerance).
INT8_TOLERANCE = 0.1
# Conv only. With the graph's and the head's MatMul and Gemm quantized too, the demo model calibrated
# on synth.py clips and real clips was 0.111 from float on the held-out clips and 0.132 on
# index.mp4 (ONNX Runtime); with them in float, 0.009 and at most 0.055 on every bundled clip.
QUANTIZED_OPS = ["Conv"]
# 7-bit weights. On a CPU without VNNI (AVX2 only), ONNX Runtime's int8 kernels add pairs of 8-bit
# products into saturating 16-bit sums (VPMADDUBSW), so with full-range weights the check below
# measured the saturation (0.166 on tests/python/test_quantize.py's clips on an AVX2 EPYC; 0.031 with
# 7-bit weights). No pair can saturate with 7-bit weights: the check means the same on every x86 CPU.
REDUCE_RANGE = True
# Unsigned activations with a zero point (uint8, asymmetric). With symmetric int8 activations,
# OpenVINO on a CPU without VNNI (AVX2, or AVX-512 without VNNI; measured with oneDNN's
# ONEDNN_MAX_CPU_ISA=AVX2 on this machine) put the demo model up to 0.27 from float on the bundled
# clips (0.29 for the copy before, on index.mp4), while it agreed to 0.018 with VNNI or AMX;
# with uint8 activations, 0.032 without VNNI and 0.012 with it. On the paper-size model OpenVINO
# still runs them as int8 (see docs/openvino.md#int8 for its speed).
ACTIVATIONS = QuantType.QUInt8
ACTIVATION_SYMMETRIC = False


class QuantizeError(RuntimeError):
    """A bad input or a quantized model too far from the float one."""


def model_metadata(path: Path) -> dict[str, object]:
    """The importance-cli metadata of an ONNX file."""
    model = onnx.load(str(path), load_external_data=False)
    props = {entry.key: entry.value for entry in model.metadata_props}
    if onnx_export.METADATA_KEY not in props:
        raise QuantizeError(f"{path}: no {onnx_export.METADATA_KEY} metadata (not an export.py model)")
    meta = json.loads(props[onnx_export.METADATA_KEY])
    if meta.get("kind") != "importance":
        raise QuantizeError(f"{path}: kind {meta.get('kind')!r}, not an importance model")
    if meta.get("precision") == "int8":
        raise QuantizeError(f"{path}: already quantized")
    return meta


def clip_inputs(folder: Path, meta: dict[str, object], first: int, count: int) -> list[dict[str, np.ndarray]]:
    """Model inputs of `count` clips of a synth.py folder from record `first`: the last window of
    each clip, resized and scaled as the CLI does, with its labelled boxes as proposals."""
    labels = folder / "labels.jsonl"
    if not labels.is_file():
        raise QuantizeError(f"{labels}: not found (a synth.py output folder has it)")
    records = [json.loads(line) for line in labels.read_text().splitlines() if line.strip()]
    if len(records) < first + count:
        raise QuantizeError(f"{labels}: {len(records)} clips, {first + count} needed")
    frames, height, width, slots = (int(meta[k]) for k in ("frames", "height", "width", "proposals"))  # type: ignore[call-overload]
    hood = np.asarray(meta["hood_box"], np.float32)
    inputs = []
    for record in records[first : first + count]:
        window, _ = reference.read_window(folder / record["clip"], frames, None, pad_short=True)
        frame_h, frame_w = window[-1].rgb.shape[:2]
        boxes = np.tile(hood, (1, slots, 1))
        for slot, obj in enumerate(record["objects"][:slots]):
            x1, y1, x2, y2 = obj["box"]
            boxes[0, slot] = np.clip([x1 / frame_w, y1 / frame_h, x2 / frame_w, y2 / frame_h], 0.0, 1.0)
        packed = np.stack([reference.resize_bilinear(f.rgb, height, width) for f in window])
        tensor = (packed / np.float32(127.5) - np.float32(1.0)).transpose(3, 0, 1, 2)[None].astype(np.float32)
        inputs.append({"clip": np.ascontiguousarray(tensor), "boxes": boxes})
    return inputs


def spread_boxes(slots: int, seed: int = 0) -> np.ndarray:
    """`slots` boxes ([1, slots, 4], normalised) of several sizes spread over the frame, fixed by
    `seed`: the proposals of a calibration window that has no labels."""
    rng = np.random.default_rng(seed)
    centres, sizes = rng.uniform(0.08, 0.92, (slots, 2)), rng.uniform(0.04, 0.45, (slots, 2))
    boxes = np.clip(np.concatenate([centres - sizes / 2, centres + sizes / 2], axis=1), 0.0, 1.0)
    return boxes[None].astype(np.float32)


def frame_count(path: Path) -> int:
    """The frames of a video file or frame directory, as the reference pipeline decodes them."""
    if path.is_dir():
        return sum(1 for p in path.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    _, _, times = reference._probe(path)  # noqa: SLF001 (the reference's own frame list)
    return len(times)


def video_inputs(videos: Sequence[Path], meta: dict[str, object], windows: int) -> list[dict[str, np.ndarray]]:
    """Model inputs of `windows` windows spread along each video (its first full window to its
    last), each with the same `spread_boxes`."""
    frames, height, width, slots = (int(meta[k]) for k in ("frames", "height", "width", "proposals"))  # type: ignore[call-overload]
    boxes = spread_boxes(slots)
    inputs = []
    for video in videos:
        if not video.exists():
            raise QuantizeError(f"{video}: not found (a calibration video)")
        total = frame_count(video)
        if total == 0:
            raise QuantizeError(f"{video}: no frames (a calibration video)")
        last = total - 1
        targets = sorted({int(t) for t in np.linspace(min(frames - 1, last), last, max(windows, 1))})
        for target in targets:
            window, _ = reference.read_window(video, frames, target, pad_short=True)
            packed = np.stack([reference.resize_bilinear(f.rgb, height, width) for f in window])
            tensor = (packed / np.float32(127.5) - np.float32(1.0)).transpose(3, 0, 1, 2)[None].astype(np.float32)
            inputs.append({"clip": np.ascontiguousarray(tensor), "boxes": boxes})
    return inputs


class _Reader(CalibrationDataReader):
    def __init__(self, inputs: list[dict[str, np.ndarray]]) -> None:
        self._items: Iterator[dict[str, np.ndarray]] = iter(inputs)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._items, None)


def _session(path: Path) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.log_severity_level = 3
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def score_difference(
    float_model: Path, int8_model: Path, inputs: list[dict[str, np.ndarray]], hood: Sequence[float]
) -> tuple[float, float]:
    """(largest, mean) |int8 - float| over every real box (not the hood padding) of `inputs`."""
    reference_session, quantized = _session(float_model), _session(int8_model)
    differences = []
    for feed in inputs:
        (expected,) = reference_session.run(["scores"], feed)
        (got,) = quantized.run(["scores"], feed)
        real = ~np.all(np.isclose(feed["boxes"][0], np.asarray(hood, np.float32)), axis=1)
        differences.append(np.abs(got - expected)[0][real])
    every = np.concatenate(differences) if differences else np.zeros(0)
    if every.size == 0:
        raise QuantizeError("the check clips have no labelled boxes")
    return float(every.max()), float(every.mean())


def quantize_importance(
    source: Path,
    out: Path,
    clips: Path,
    calibration_clips: int,
    check_clips: int,
    tolerance: float | None = None,
    videos: Sequence[Path] = (),
    windows_per_video: int = 4,
) -> dict[str, object]:
    """Quantize `source` into `out` (written only when the check passes, within `tolerance`,
    default INT8_TOLERANCE); `videos` add `windows_per_video` windows each to the calibration.
    Returns the provenance it records in the metadata."""
    tolerance = INT8_TOLERANCE if tolerance is None else tolerance
    onnx_export.refuse_overwriting(source, out)
    meta = model_metadata(source)
    if calibration_clips < 1 or check_clips < 1:
        raise QuantizeError("--calibration-clips and --check-clips must be at least 1")
    calibration = clip_inputs(clips, meta, 0, calibration_clips) + video_inputs(videos, meta, windows_per_video)
    check = clip_inputs(clips, meta, calibration_clips, check_clips)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        staged = Path(tmp) / "int8.onnx"
        quantize_static(
            str(source), str(staged), _Reader(calibration), quant_format=QuantFormat.QDQ, per_channel=True,
            weight_type=QuantType.QInt8, activation_type=ACTIVATIONS, op_types_to_quantize=QUANTIZED_OPS,
            reduce_range=REDUCE_RANGE,
            extra_options={"ActivationSymmetric": ACTIVATION_SYMMETRIC, "WeightSymmetric": True},
        )  # fmt: skip
        worst, mean = score_difference(source, staged, check, meta["hood_box"])  # type: ignore[arg-type]
        if worst > tolerance:
            raise QuantizeError(f"int8 scores differ from the float model's by up to {worst:.3g} > {tolerance}")
        provenance: dict[str, object] = {
            "from_sha256": onnx_export.sha256_of(source),
            "method": "onnxruntime.quantization static QDQ: symmetric int8 weights per channel (7-bit range), "
            "asymmetric uint8 activations",
            "ops": QUANTIZED_OPS,
            "calibration": {
                "clips": str(clips),
                "first": 0,
                "count": calibration_clips,
                **({"videos": [str(v) for v in videos], "windows_per_video": windows_per_video} if videos else {}),
            },
            "check": {
                "first": calibration_clips,
                "count": check_clips,
                "max_abs_diff": worst,
                "mean_abs_diff": mean,
                "tolerance": tolerance,
            },
            "onnxruntime": ort.__version__,
        }
        metadata = {**meta, "precision": "int8", "quantization": provenance}
        onnx_export.write_with_metadata(Path(staged).read_bytes(), metadata, out)
    return provenance
