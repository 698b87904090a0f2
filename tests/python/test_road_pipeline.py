"""The independent Python road pipeline (importance/road_pipeline.py, which scripts/bench.py times the
CLI against) finds what `importance-cli score` finds on the real clips with the static road model
(models/road/importance-static.onnx; the default motion model needs the tracker's histories, which this
pipeline does not have): the same objects, boxes within 2 px, importance within 0.01. It resizes in 8
bits as Megvii's demo does (the CLI's detector resizes in float) and OpenCV converts YUV to BGR its own
way, which is why it is not bit for bit the same; on the 770x432 crop of fixtures/real/derived/ that is
enough to lose a car at detector score 0.34 (the threshold is 0.3), so the comparison is on the two
original 1280x720 clips. About 5 s."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from importance import road_pipeline

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "importance-cli"
ORT_LIB = ROOT / ".ort" / "lib" / "libonnxruntime.so"
ROAD = ROOT / "models" / "road"
CLIPS = [
    ROOT / "fixtures/real/udacity-vehicle-detection/test_video.mp4",
    ROOT / "fixtures/real/udacity-lanelines/solidWhiteRight.mp4",
]
BOX_TOLERANCE_PX = 2.0
IMPORTANCE_TOLERANCE = 0.01


@pytest.fixture(scope="module")
def pipeline() -> road_pipeline.RoadPipeline:
    return road_pipeline.RoadPipeline(ROAD / "yolox-nano" / "yolox_nano.onnx", ROAD / "importance-static.onnx")


def cli_record(clip: Path) -> dict:
    if not BINARY.exists():
        pytest.skip("the release binary is built by scripts/setup.sh")
    env = {**os.environ, "ORT_DYLIB_PATH": str(ORT_LIB)}
    cmd = [str(BINARY), "score", str(clip), "--importance-model", str(ROAD / "importance-static.onnx")]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.name)
def test_the_python_road_pipeline_finds_what_the_cli_finds(pipeline: road_pipeline.RoadPipeline, clip: Path) -> None:
    ours, theirs = pipeline.score(clip), cli_record(clip)
    assert ours["frame"]["index"] == theirs["frame"]["index"]
    assert len(ours["objects"]) == len(theirs["objects"]) > 0, (ours, theirs)
    for expected in theirs["objects"]:
        gaps = [np.abs(np.subtract(o["box"], expected["box"])).max() for o in ours["objects"]]
        match = ours["objects"][int(np.argmin(gaps))]
        assert min(gaps) <= BOX_TOLERANCE_PX and match["label"] == expected["label"], (expected, ours)
        assert abs(match["importance"] - expected["importance"]) <= IMPORTANCE_TOLERANCE
        assert match["important"] == expected["important"]


def test_cross_class_suppression_keeps_the_better_of_two_boxes_on_one_vehicle() -> None:
    boxes = np.array([[0, 0, 100, 50], [2, 1, 101, 50], [200, 0, 260, 40]], np.float32)
    scores = np.array([0.6, 0.8, 0.5], np.float32)
    assert road_pipeline.nms_across(boxes, scores, 0.7).tolist() == [1, 2]
    assert road_pipeline.nms_across(boxes, scores, 0.99).tolist() == [0, 1, 2]
