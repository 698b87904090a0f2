"""export.py yolo: YOLOX and Ultralytics ONNX detectors wrapped under the detector contract, checked
against the independent reference (importance/yolo_reference.py) on real frames, in ONNX Runtime
here and in the CLI's OpenVINO backend (a `--features openvino` release binary, as
test_openvino.py uses it)."""

from __future__ import annotations

import json
import os
import subprocess
import warnings
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import road_check
import torch
import torch.nn.functional as F
from torch import nn

import export
from importance import onnx_export, reference, yolo, yolo_reference

REPO = Path(__file__).resolve().parents[2]
YOLOX = REPO / "models" / "road" / "yolox-nano" / "yolox_nano.onnx"
YOLOX_SHA256 = "695e750a5d5754bb5a8d5325643b59282191a7e7a564e435a415fd3c578eab14"
ROAD_DETECTOR = REPO / "models" / "road" / "detector.onnx"
CLIPS = {
    "fixtures/real/udacity-vehicle-detection/test_video.mp4": range(0, 38, 3),  # 13 frames of 38
    "fixtures/real/udacity-lanelines/solidWhiteRight.mp4": range(0, 221, 18),  # 13 frames of 221
}
BINARY = Path(os.environ.get("IMPORTANCE_CLI_BINARY", REPO / "target" / "release" / "importance-cli"))
IMPORTANCE_MODEL = REPO / "fixtures" / "models" / "importance-tiny.onnx"
HAND_LABELS = REPO / "fixtures" / "real" / "labels" / "detections.json"
# The arguments of scripts/road_models.sh, which makes models/road/detector.onnx.
ROAD_ARGS = ["--cross-class-iou", "0.7", "--rect", "--licence", "Apache-2.0",
             "--provenance", "made_by=scripts/road_models.sh"]  # fmt: skip
# The fake Ultralytics model's input: not square, so that both axes of the centred letterbox count.
FAKE_HEIGHT, FAKE_WIDTH = 96, 128


class FakeUltralytics(nn.Module):
    """A detector of the Ultralytics layout ([1, 4+C, A], decoded cx, cy, w, h in input pixels, sigmoid class
    scores, no objectness) whose outputs depend on the input's pixels: each cell of the stride 8/16/32 grids
    averages its pixels, moves and sizes its box by them and scores the classes by a fixed random mix of the
    channels. No weights to train: it checks the letterbox (size, centring, pad, RGB, /255) and the decoding."""

    def __init__(self, classes: int = 80, seed: int = 0) -> None:
        super().__init__()
        generator = torch.Generator().manual_seed(seed)
        # Logits mostly within +-10: a float32 sigmoid saturates to a tie at 1.0 from about 17, and the order of
        # tied boxes in NMS is each implementation's own.
        self.mix = nn.Parameter(torch.randn(classes, 3, generator=generator) * 1.5, requires_grad=False)
        self.bias = nn.Parameter(torch.randn(classes, generator=generator) - 3, requires_grad=False)

    def cell_indices(self, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each cell's (row, column) [1, h, w], as ops on `f` itself: the exported graph takes any size."""
        ones = f[:, 0] * 0 + 1  # not ones_like: the exporter would fold that into a constant of this size
        return ones.cumsum(1) - 1, ones.cumsum(2) - 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rows = []
        for s in yolo.STRIDES:
            f = F.avg_pool2d(x, s)
            ys, xs = self.cell_indices(f)
            cx = (xs + 0.5 + f[:, 0] - 0.5) * s
            cy = (ys + 0.5 + f[:, 1] - 0.5) * s
            size_w, size_h = s * (1 + 3 * f[:, 2]), s * (1 + 2 * f[:, 0])
            scores = torch.sigmoid(torch.einsum("kc,bchw->bkhw", self.mix, f) + self.bias[None, :, None, None])
            boxes = torch.stack([cx, cy, size_w, size_h], 1)
            rows.append(torch.cat([boxes, scores], 1).flatten(2))
        return torch.cat(rows, 2)


class FixedSizeUltralytics(FakeUltralytics):
    """The same with the grid sizes traced as constants: its graph runs at its own input size only."""

    def cell_indices(self, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, _, h, w = f.shape
        ys = torch.arange(h, dtype=torch.float32).view(1, h, 1).expand(1, h, w)
        return ys, torch.arange(w, dtype=torch.float32).view(1, 1, w).expand(1, h, w)


class DecodedYolox(FakeUltralytics):
    """The YOLOX layout [1, A, 5+C] with boxes already decoded to pixels (YOLOX's decode_in_inference export)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rows = super().forward(x)
        objectness = rows[:, 4:5]
        return torch.cat([rows[:, :4], objectness, rows[:, 4:]], 1).transpose(1, 2)


class NeitherLayout(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.flatten(2)[:, :, :50]


def save(module: nn.Module, path: Path, dynamic: bool = False, width: int = FAKE_WIDTH) -> Path:
    image = torch.rand(1, 3, FAKE_HEIGHT, width)
    axes = {"images": {2: "height", 3: "width"}} if dynamic else None
    with warnings.catch_warnings():  # the TorchScript exporter's deprecation notices
        warnings.simplefilter("ignore")
        torch.onnx.export(module.eval(), (image,), str(path), input_names=["images"], output_names=["output0"],
                          dynamic_axes=axes, opset_version=17, dynamo=False)  # fmt: skip
    return path


def metadata_of(path: Path) -> dict[str, object]:
    return json.loads({p.key: p.value for p in onnx.load(str(path)).metadata_props}["importance-cli"])


def session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def decode_frames(clip: str, wanted: Iterable[int]) -> dict[int, np.ndarray]:
    """The frames `wanted` of a clip as RGB uint8, decoded with the ffmpeg CLI as the CLI's decoder converts them."""
    width, height, _ = reference._probe(REPO / clip)
    cmd = ["ffmpeg", "-v", "error", "-i", str(REPO / clip), *reference.FFMPEG_RGB_ARGS, "-"]
    size, frames, wanted = width * height * 3, {}, set(wanted)
    with subprocess.Popen(cmd, stdout=subprocess.PIPE) as proc:
        assert proc.stdout is not None
        for index in range(max(wanted) + 1):
            data = proc.stdout.read(size)
            assert len(data) == size, f"{clip}: only {index} frames"
            if index in wanted:
                frames[index] = np.frombuffer(data, np.uint8).reshape(height, width, 3)
        proc.kill()
    return frames


@pytest.fixture(scope="module")
def wrapped_yolox(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("yolox") / "detector.onnx"
    # The arguments of scripts/road_models.sh, which makes models/road/detector.onnx.
    assert export.main(["yolo", "--model", str(YOLOX), *ROAD_ARGS, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def square_yolox(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The road detector without --rect: the letterbox padded to the network's 416 x 416."""
    out = tmp_path_factory.mktemp("yolox-square") / "detector.onnx"
    args = [a for a in ROAD_ARGS if a != "--rect"]
    assert export.main(["yolo", "--model", str(YOLOX), *args, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def real_frames() -> list[tuple[str, int, np.ndarray]]:
    return [(clip, i, frame) for clip, wanted in CLIPS.items() for i, frame in decode_frames(clip, wanted).items()]


def test_yolox_wraps_under_the_detector_contract(wrapped_yolox: Path) -> None:
    model = onnx.load(str(wrapped_yolox))
    dims = {v.name: [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]
            for v in [*model.graph.input, *model.graph.output]}  # fmt: skip
    assert dims == {"image": [3, "height", "width"], "boxes": ["detections", 4], "labels": ["detections"],
                    "scores": ["detections"]}  # fmt: skip
    assert model.opset_import[0].version >= onnx_export.MIN_OPSET
    meta = metadata_of(wrapped_yolox)
    assert (meta["contract"], meta["kind"], meta["family"]) == (1, "detector", "yolox")
    assert meta["keep"] == [1, 2, 3, 4, 6, 7, 8, 10, 13]
    assert meta["labels"]["3"] == "car" and meta["labels"]["13"] == "stop sign" and len(meta["labels"]) == 80  # type: ignore[index, arg-type]
    assert (meta["score_threshold"], meta["nms_iou"], meta["input_size"]) == (0.3, 0.45, [416, 416])
    assert (meta["source_sha256"], meta["licence"], meta["source_opset"]) == (YOLOX_SHA256, "Apache-2.0", 11)
    assert (meta["cross_class_nms"], meta["wrap_version"]) == ({"iou": 0.7, "labels": meta["keep"]}, "2")
    assert meta["working_size"] == {"longest": 416}
    assert (meta["letterbox_multiple"], meta["letterbox"]) == (32, "top-left, pad 114 to a multiple of 32, BGR 0-255")


def test_the_two_coco_tables_agree() -> None:
    """torchvision's ids of the 80 classes (yolo.py) and the published coco80-to-91 table (the reference);
    YOLOX's own class list, VOC spellings and all, maps to the same ids."""
    assert yolo.coco80_ids() == yolo_reference.COCO80_TO_91
    ids, labels = yolo.class_ids(80, YOLOX.parent / "coco_classes.txt")
    assert ids == yolo_reference.COCO80_TO_91
    assert labels["4"] == "motorcycle" and labels["62"] == "chair"


def test_yolox_matches_the_reference_on_real_frames(wrapped_yolox: Path, real_frames: list) -> None:
    """At least 20 real frames of both clips: every box within 1 px, same labels, scores within 1e-4."""
    ours, theirs = session(wrapped_yolox), yolo_reference.Reference(YOLOX, 0.3, 0.45, 100, rect=True)
    assert len(real_frames) >= 20 and len({clip for clip, _, _ in real_frames}) == 2
    pairs, worst_box, worst_score = 0, 0.0, 0.0
    for clip, index, frame in real_frames:
        expected = theirs(frame)
        problem, matched, box_diff, score_diff = yolo.compare(yolo.run_wrapped(ours, frame), expected, 0.3, 100)
        assert problem is None, f"{clip} frame {index}: {problem}"
        assert matched == len(expected[0])
        pairs, worst_box, worst_score = pairs + matched, max(worst_box, box_diff), max(worst_score, score_diff)
    assert pairs >= 2 * len(real_frames)  # the clips have cars in every frame
    print(f"{len(real_frames)} frames, {pairs} detections: boxes within {worst_box:.3g} px, scores {worst_score:.3g}")


def test_yolox_finds_the_two_cars_of_the_vehicle_clip(wrapped_yolox: Path, real_frames: list) -> None:
    frame = next(f for clip, i, f in real_frames if "vehicle" in clip and i == 36)
    boxes, labels, scores = yolo.run_wrapped(session(wrapped_yolox), frame)
    cars = boxes[(labels == 3) & (scores > 0.7)]
    assert len(cars) == 2, (boxes, labels, scores)
    # Ahead in the lanes to the right: both in the right half, around the horizon line (y ~ 400-510 of 720).
    assert (cars[:, 0] > 640).all() and (cars[:, 1] > 380).all() and (cars[:, 3] < 530).all()


def road_doubles(detections: tuple[np.ndarray, np.ndarray, np.ndarray], iou: float = 0.7) -> list[tuple]:
    """Pairs of road-class detections overlapping by IoU > `iou`, by label."""
    boxes, labels, _ = detections
    road = [i for i in range(len(labels)) if labels[i] in yolo_reference.ROAD_IDS]
    return [(int(labels[i]), int(labels[j])) for n, i in enumerate(road) for j in road[n + 1 :]
            if road_check.iou(boxes[i], boxes[j]) > iou]  # fmt: skip


def test_one_vehicle_scored_as_car_and_truck_gives_one_box(wrapped_yolox: Path, real_frames: list) -> None:
    """Per-class NMS alone keeps a car and a truck box on the white car of solidWhiteRight's frame 100 (IoU 0.94);
    the cross-class suppression keeps the better one (the car, 0.71 against 0.42) and leaves no such pair on any
    of the real frames."""
    per_class = yolo_reference.Reference(YOLOX, 0.3, 0.45, 100, cross_class_iou=0.0, rect=True)
    ours = session(wrapped_yolox)
    labelled = road_check.decode_frame(REPO / "fixtures/real/udacity-lanelines/solidWhiteRight.mp4", 100)
    assert road_doubles(per_class(labelled)) == [(3, 8)]
    boxes, labels, scores = yolo.run_wrapped(ours, labelled)
    assert road_doubles((boxes, labels, scores)) == []
    near = [i for i in range(len(labels)) if road_check.iou(boxes[i], np.array([154.0, 293.0, 229.0, 342.0])) > 0.7]
    assert [(int(labels[i]), round(float(scores[i]), 2)) for i in near] == [(3, 0.71)]
    for clip, index, image in real_frames:
        assert road_doubles(yolo.run_wrapped(ours, image)) == [], f"{clip} frame {index}"


def test_the_cross_class_suppression_raises_precision_on_the_hand_labels(wrapped_yolox: Path) -> None:
    """scripts/road_check.py --labels (tests/real.rs's rules) on fixtures/real/labels/: precision rises, recall
    does not fall, against the same detector with per-class NMS only (the reference without the suppression)."""
    meta = metadata_of(wrapped_yolox)
    per_class = yolo_reference.Reference(YOLOX, 0.3, 0.45, 100, cross_class_iou=0.0, rect=True)
    before = road_check.measure(HAND_LABELS, lambda image: (*per_class(image), meta))
    after = road_check.measure(HAND_LABELS, road_check.onnx_detector(wrapped_yolox))
    print(f"per-class NMS: recall {before['found']}/{before['labelled']}, precision {before['true']}/"
          f"{before['detected']}; with the cross-class suppression: recall {after['found']}/{after['labelled']}, "
          f"precision {after['true']}/{after['detected']}")  # fmt: skip
    assert after["labelled"] == before["labelled"] >= 15
    assert after["recall"] >= before["recall"] >= 0.9  # type: ignore[operator]
    assert after["precision"] > before["precision"]  # type: ignore[operator]


def test_a_frame_scaled_to_the_working_size_gives_the_full_frames_boxes(wrapped_yolox: Path, real_frames: list) -> None:
    """The metadata's working_size as the CLI uses it: the frame scaled to round(w*s) x round(h*s), s = 416 /
    max(h, w), with the graph's own resize (half-pixel bilinear, in float), fed, and the boxes multiplied by
    (w / w', h / h'): the full frame's detections, boxes within 0.05 px (the letterbox inside is an identity).
    The CLI's own resize decides the rest (docs/architecture.md: swscale's filters move boxes by up to 12 px)."""
    ours = session(wrapped_yolox)
    longest = metadata_of(wrapped_yolox)["working_size"]["longest"]  # type: ignore[index]
    assert longest == 416
    worst = 0.0
    for clip, index, frame in real_frames:
        h, w = frame.shape[:2]
        scale = longest / max(h, w)
        small_w, small_h = round(w * scale), round(h * scale)
        small = yolo_reference.bilinear(frame.astype(np.float64), small_h, small_w) / 255.0
        boxes, labels, scores = ours.run(["boxes", "labels", "scores"],
                                         {"image": small.astype(np.float32).transpose(2, 0, 1).copy()})  # fmt: skip
        mapped = boxes * np.array([w / small_w, h / small_h] * 2, np.float32)
        problem, matched, box_diff, _ = yolo.compare((mapped, labels, scores), yolo.run_wrapped(ours, frame), 0.3, 100)
        assert problem is None and matched == len(labels) >= 1, f"{clip} frame {index}: {problem}"
        worst = max(worst, box_diff)
    assert worst <= 0.05, worst
    print(f"{len(real_frames)} frames at the working size: boxes within {worst:.3g} px of the full frame's")


# --rect against the full letterbox on the real frames: what the smaller canvas may move (its border
# lies nearer the image's bottom rows, so the deepest layers' context there changes). Measured
# 2026-12-22 on the 26 frames: boxes median 0.1 px, worst 1.3 px, scores within 0.13.
RECT_BOX_PX, RECT_SCORE, RECT_COMPARED_ABOVE = 2.0, 0.15, 0.45


def test_the_rect_letterbox_keeps_the_hand_labels_and_the_boxes(wrapped_yolox: Path, square_yolox: Path,
                                                                 real_frames: list) -> None:  # fmt: skip
    """The road detector's --rect against the same wrap padded to 416 x 416: the hand-label recall and precision
    (scripts/road_check.py --labels, tests/real.rs's rules) are the same, and on the real frames every road
    detection that the full letterbox scores >= 0.45 is found by --rect with its label, its box within 2 px and its
    score within 0.15 (nearer the 0.3 threshold a detection may fall either side of it)."""
    rect, square = road_check.onnx_detector(wrapped_yolox), road_check.onnx_detector(square_yolox)
    with_rect, without = road_check.measure(HAND_LABELS, rect), road_check.measure(HAND_LABELS, square)
    counts = [(m["found"], m["labelled"], m["true"], m["detected"]) for m in (with_rect, without)]
    print(f"hand labels, found/labelled, true/detected: --rect {counts[0]}, 416 x 416 {counts[1]}")
    assert counts[0] == counts[1] and counts[0][1] >= 15
    ours, full = session(wrapped_yolox), session(square_yolox)
    compared, worst_box, worst_score = 0, 0.0, 0.0
    for clip, index, frame in real_frames:
        boxes, labels, scores = yolo.run_wrapped(ours, frame)
        for box, label, score in zip(*yolo.run_wrapped(full, frame), strict=True):
            if label not in yolo_reference.ROAD_IDS or score < RECT_COMPARED_ABOVE:
                continue
            same = [i for i in range(len(labels)) if labels[i] == label]
            assert same, f"{clip} frame {index}: no label {label} with --rect"
            best = min(same, key=lambda i: float(np.abs(boxes[i] - box).max()))
            box_diff, score_diff = float(np.abs(boxes[best] - box).max()), abs(float(scores[best] - score))
            assert box_diff <= RECT_BOX_PX and score_diff <= RECT_SCORE, f"{clip} frame {index}: {box}, {score}"
            compared, worst_box, worst_score = compared + 1, max(worst_box, box_diff), max(worst_score, score_diff)
    assert compared >= 2 * len(real_frames)
    print(f"{compared} road detections: --rect boxes within {worst_box:.3g} px, scores within {worst_score:.3g}")


@pytest.mark.parametrize("rect", [False, True], ids=["letterbox", "rect"])
def test_ultralytics_layout_wraps_and_matches_the_reference(tmp_path: Path, real_frames: list, rect: bool) -> None:
    """Both letterboxes of the centred layout. With --rect a 16:9 frame still fills the 96 x 128 network's width
    and runs at 96 x 128, but a 500 x 300 one runs at 96 x 64 and a square one at 96 x 96, so the centring pads
    differ from the full letterbox's."""
    source = save(FakeUltralytics(), tmp_path / "yolov8-fake.onnx")
    out = tmp_path / "detector.onnx"
    assert export.main(["yolo", "--model", str(source), *(["--rect"] if rect else []), "--out", str(out)]) == 0
    meta = metadata_of(out)
    assert (meta["family"], meta["input_size"], meta["classes"]) == ("ultralytics", [FAKE_HEIGHT, FAKE_WIDTH], 80)
    assert "working_size" not in meta  # not square: no one longest side gives r = 1 for every frame
    assert meta.get("letterbox_multiple") == (32 if rect else None)
    ours, theirs = session(out), yolo_reference.Reference(source, 0.3, 0.45, 100, rect=rect)
    assert theirs.family == "ultralytics"
    images = [f for _, _, f in real_frames[::4]] + yolo.verification_images(seed=11)
    pairs = 0
    for image in images:
        expected = theirs(image)
        problem, matched, _, _ = yolo.compare(yolo.run_wrapped(ours, image), expected, 0.3, 100)
        assert problem is None, f"{image.shape}: {problem}"
        pairs += matched
    assert pairs >= 5 * len(images)  # NMS and the top-K cut are exercised, not an empty set


def test_other_class_counts_need_labels(tmp_path: Path) -> None:
    source = save(FakeUltralytics(classes=3), tmp_path / "three.onnx")
    labels = tmp_path / "labels.txt"
    labels.write_text("car\nperson\nzebra crossing\n")
    out = tmp_path / "detector.onnx"
    assert export.main(["yolo", "--model", str(source), "--labels", str(labels), "--out", str(out)]) == 0
    meta = metadata_of(out)
    assert meta["labels"] == {"3": "car", "1": "person", "92": "zebra crossing"} and meta["keep"] == [1, 3]
    boxes, ids, scores = yolo.run_wrapped(session(out), yolo.verification_images()[0])
    expected = yolo_reference.Reference(source, 0.3, 0.45, 100, ids=[3, 1, 92])(yolo.verification_images()[0])
    assert yolo.compare((boxes, ids, scores), expected, 0.3, 100)[0] is None


REFUSALS = {
    "neither layout": (lambda d: ["--model", str(save(NeitherLayout(), d / "m.onnx"))], "neither YOLOX"),
    "not one output": (lambda d: ["--model", str(REPO / "fixtures/models/detector-tiny.onnx")], "one output"),
    "80 classes without labels": (lambda d: ["--model", str(save(FakeUltralytics(classes=3), d / "m.onnx"))],
                                  "not COCO's 80: pass --labels"),
    "non-static input": (lambda d: ["--model", str(save(FakeUltralytics(), d / "m.onnx", dynamic=True))],
                         "non-static size"),
    "forced other layout": (lambda d: ["--model", str(YOLOX), "--layout", "ultralytics"], "not ultralytics"),
    "labels of another count": (lambda d: ["--model", str(YOLOX), "--labels", str(YOLOX.parent / "LICENSE")],
                                "the model has 80 classes"),
    "--rect on a fixed-size network": (lambda d: ["--model", str(save(FixedSizeUltralytics(), d / "m.onnx")),
                                                  "--rect"], "--rect: the network does not run at"),
    "--rect off the stride": (lambda d: ["--model", str(save(FakeUltralytics(), d / "m.onnx", width=120)), "--rect"],
                              "--rect needs an input size in multiples of 32, not 96x120"),
    "YOLOX decoded already": (lambda d: ["--model", str(save(DecodedYolox(), d / "m.onnx"))], "look decoded already"),
    "not an ONNX file": (lambda d: ["--model", str(YOLOX.parent / "coco_classes.txt")], "not an ONNX model"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_refusals_give_one_line_and_write_nothing(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                                  case: str) -> None:  # fmt: skip
    make, expected = REFUSALS[case]
    sources = tmp_path / "sources"
    sources.mkdir()
    args = make(sources)
    capfd.readouterr()
    outputs = tmp_path / "out"
    outputs.mkdir()
    assert export.main(["yolo", *args, "--out", str(outputs / "detector.onnx")]) == 1
    err = capfd.readouterr().err
    assert err.startswith("export.py: yolo: ") and err.count("\n") == 1, err
    assert expected in err, err
    assert list(outputs.iterdir()) == []


def test_bundled_road_detector_is_the_wrapped_yolox_nano(wrapped_yolox: Path) -> None:
    """models/road/detector.onnx is what scripts/road_models.sh makes: the same graph and metadata."""
    bundled, fresh = onnx.load(str(ROAD_DETECTOR)), onnx.load(str(wrapped_yolox))
    assert metadata_of(ROAD_DETECTOR) == metadata_of(wrapped_yolox)
    assert bundled.graph.SerializeToString() == fresh.graph.SerializeToString()
    assert onnx_export.sha256_of(YOLOX) == YOLOX_SHA256


def stream_records(clip: str, detector: Path, stride: int, *backend: str) -> list[dict[str, object]]:
    cmd = [str(BINARY), "stream", clip, "--stride", str(stride), "--detector-model", str(detector),
           "--importance-model", str(IMPORTANCE_MODEL), *backend]  # fmt: skip
    env = {**os.environ, "ORT_DYLIB_PATH": os.environ.get("ORT_DYLIB_PATH", str(REPO / ".ort/lib/libonnxruntime.so"))}
    result = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=env)
    if result.returncode == 4 and "built without OpenVINO" in result.stderr:
        if os.environ.get("IMPORTANCE_CLI_REQUIRE_OPENVINO") == "1":
            pytest.fail(f"{BINARY} was built without the openvino feature: {result.stderr.strip()}")
        pytest.skip("the release binary was built without the openvino feature")
    assert result.returncode == 0, result.stderr
    return [json.loads(line) for line in result.stdout.splitlines()]


@pytest.mark.parametrize("backend", [("--backend", "ort"), ("--backend", "openvino", "--precision", "fp32")],
                         ids=["onnx-runtime", "openvino"])  # fmt: skip
def test_the_cli_matches_the_reference_on_real_frames(wrapped_yolox: Path, backend: tuple[str, ...]) -> None:
    """The CLI's detections (its road classes, score >= 0.3, the best 40) against the reference on the same
    decoded frames, through `stream` on both clips: boxes within 1 px, same labels, scores within 1e-4."""
    if not BINARY.exists():
        pytest.skip(f"no {BINARY}")
    theirs = yolo_reference.Reference(YOLOX, 0.3, 0.45, 100, rect=True)
    keep = set(metadata_of(wrapped_yolox)["keep"])  # type: ignore[arg-type]
    frames, pairs, worst_box, worst_score = 0, 0, 0.0, 0.0
    for clip, stride in (("fixtures/real/udacity-vehicle-detection/test_video.mp4", 2),
                         ("fixtures/real/udacity-lanelines/solidWhiteRight.mp4", 20)):  # fmt: skip
        records = stream_records(clip, wrapped_yolox, stride, *backend)
        assert records[0]["models"]["detector"]["backend"] == backend[1]  # type: ignore[index]
        decoded = decode_frames(clip, [r["frame"]["index"] for r in records])  # type: ignore[index, misc]
        for record in records:
            boxes, labels, scores = theirs(decoded[record["frame"]["index"]])  # type: ignore[index]
            kept = np.array([label in keep for label in labels], bool) & (scores >= 0.3)
            expected = (boxes[kept][:40], labels[kept][:40], scores[kept][:40])
            objects = record["objects"]
            got = (np.array([o["box"] for o in objects], np.float32).reshape(-1, 4),  # type: ignore[union-attr]
                   np.array([o["label_id"] for o in objects], np.int64),  # type: ignore[union-attr]
                   np.array([o["detector_score"] for o in objects], np.float32))  # type: ignore[union-attr]  # fmt: skip
            problem, matched, box_diff, score_diff = yolo.compare(got, expected, 0.3, 40)
            assert problem is None, f"{clip} frame {record['frame']['index']}: {problem}"  # type: ignore[index]
            frames, pairs = frames + 1, pairs + matched
            worst_box, worst_score = max(worst_box, box_diff), max(worst_score, score_diff)
    assert frames >= 20 and pairs >= 2 * frames
    print(f"{backend}: {frames} frames, {pairs} detections: boxes within {worst_box:.3g} px, scores {worst_score:.3g}")
