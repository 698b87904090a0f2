"""The OpenVINO backend of the CLI (cargo feature `openvino`) against ONNX Runtime on the
paper-size importance model (16x200x320, C = 1024, random weights), on fixture clips.

Needs a release binary built with `--features openvino` and the libraries of
scripts/fetch_openvino.sh. scripts/test.sh builds both and sets IMPORTANCE_CLI_REQUIRE_OPENVINO=1,
so that in CI a binary without the backend fails these tests instead of skipping them.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BINARY = REPO / "target" / "release" / "importance-cli"
CLIPS = ["fixtures/clips/textured.mp4", "fixtures/clips/frames", "fixtures/synth/lead_and_crossing/clip_00000.mp4"]
IMPORTANCE_TOLERANCE = 1e-4
# Boxes spread over the frame, inside the smallest fixture frame (320x180), of several sizes.
BOXES = [
    {"box": [5.0 + 25 * i, 60.0 + 5 * (i % 4), 35.0 + 25 * i + 3 * (i % 3), 120.0 + 6 * (i % 5)], "label": "car",
     "score": 0.9 - 0.01 * i}
    for i in range(12)
]  # fmt: skip


def score(clip: str, model: Path, proposals: Path, *backend: str) -> dict[str, object]:
    cmd = [str(BINARY), "score", clip, "--importance-model", str(model), "--proposals", str(proposals), *backend]
    result = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if result.returncode == 4 and "built without OpenVINO" in result.stderr:
        if os.environ.get("IMPORTANCE_CLI_REQUIRE_OPENVINO") == "1":
            pytest.fail(f"{BINARY} was built without the openvino feature: {result.stderr.strip()}")
        pytest.skip("the release binary was built without the openvino feature")
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


@pytest.mark.parametrize("clip", CLIPS)
def test_openvino_fp32_equals_onnx_runtime_on_the_paper_size_model(paper_importance: Path, tmp_path: Path,
                                                                    clip: str) -> None:  # fmt: skip
    proposals = tmp_path / "boxes.json"
    proposals.write_text(json.dumps(BOXES))
    ours = score(clip, paper_importance, proposals)
    theirs = score(clip, paper_importance, proposals, "--backend", "openvino", "--precision", "fp32")
    assert theirs["models"]["importance"]["backend"] == "openvino"  # type: ignore[index]
    assert theirs["models"]["importance"]["precision"] == "fp32"  # type: ignore[index]
    # Objects are listed by importance: near-ties may swap, so pair them by box.
    a = sorted(ours["objects"], key=lambda o: o["box"])  # type: ignore[arg-type, index]
    b = sorted(theirs["objects"], key=lambda o: o["box"])  # type: ignore[arg-type, index]
    assert len(a) == len(BOXES)
    assert [o["box"] for o in a] == [o["box"] for o in b]
    worst = max(abs(x["importance"] - y["importance"]) for x, y in zip(a, b, strict=True))  # type: ignore[arg-type]
    assert worst <= IMPORTANCE_TOLERANCE, f"{clip}: OpenVINO fp32 differs from ONNX Runtime by {worst:.3g}"
