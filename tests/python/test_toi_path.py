"""scripts/toi.py end to end on a fake KITTI raw tree: synth.py frames laid out as KITTI raw
drives, TOI-format annotation files written from synth's labels (with a zero-area box), the tiny
preset for one epoch on the CPU, the bundled demo detector standing in for the COCO one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import toi
from PIL import Image

from importance import synth

ROOT = Path(__file__).resolve().parents[2]
CLI = ROOT / "target" / "release" / "importance-cli"
DRIVES = {"0001": "2011_09_26", "0002": "2011_09_26", "0005": "2011_09_28"}
CLIP_FRAMES = 16  # each drive is two synth clips back to back: frames 0-15 and 16-31


def fake_kitti(root: Path, annotations: Path) -> None:
    """KITTI raw drives of synth clips; TOI lines for frames 15 and 31 (the clips' last frames,
    whose labels synth knows) and frame 3 (too early for a 16-frame window)."""
    annotations.mkdir()
    for number, (drive, date) in enumerate(DRIVES.items()):
        data = root / date / f"{date}_drive_{drive}_sync" / "image_02" / "data"
        data.mkdir(parents=True)
        lines = []
        for part in range(2):
            clip = synth.make_clip(61, 2 * number + part, "mixed", 320, 180, CLIP_FRAMES)
            for i, frame in enumerate(synth.render_clip(clip)):
                Image.fromarray(frame).save(data / f"{part * CLIP_FRAMES + i:010d}.png")
            last = part * CLIP_FRAMES + CLIP_FRAMES - 1
            for track, obj in enumerate(clip.objects):
                x1, y1, x2, y2 = obj["box"]  # type: ignore[misc]
                lines.append(f"{last} {track} {x1} {y1} {x2} {y2} {int(bool(obj['important']))}")
        lines.append("3 1 10 10 40 40 1")
        if drive == "0001":
            lines.append("31 99 0 60 0 120 1")  # cut at the image edge: zero width, important
        (annotations / f"{drive}.txt").write_text("\n".join(lines) + "\n")


@pytest.mark.skipif(not CLI.exists(), reason="needs the release binary (cargo build --release)")
def test_the_toi_path_runs_every_step_by_drive_and_resumes(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    fake_kitti(tmp_path / "kitti_raw", tmp_path / "toi")
    work = tmp_path / "work"
    args = ["--annotations", str(tmp_path / "toi"), "--kitti-raw", str(tmp_path / "kitti_raw"), "--work", str(work),
            "--detector", str(ROOT / "models/synth/detector.onnx"), "--cli", str(CLI), "--preset", "tiny",
            "--epochs", "1", "--batch-size", "2", "--lr", "3e-3", "--device", "cpu", "--threads", "1"]  # fmt: skip
    assert toi.main(args) == 0
    err = capfd.readouterr().err

    # clips: two clips a drive (frame 3 has too few predecessors), laid out from the raw tree.
    gt = [json.loads(line) for line in (work / "gt.jsonl").read_text().splitlines()]
    clips = [Path(r["clip"]) for r in gt]
    assert sorted((c.parent.name, c.name) for c in clips) == [(d, f) for d in DRIVES for f in ("000015", "000031")]
    assert all(len(list(c.iterdir())) == CLIP_FRAMES for c in clips)
    assert all("unimportant" in r for r in gt)
    assert "skipped 3 frames with fewer than 15 predecessors" in err
    assert "1 boxes have zero width or height, 1 of them important" in err
    first = clips[0] / "000015.png"
    assert first.resolve() == tmp_path / "kitti_raw/2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000015.png"

    # proposals and dataset: a record per clip, each data line with its drive.
    assert len((work / "proposals.jsonl").read_text().splitlines()) == 6
    data = [json.loads(line) for line in (work / "data.jsonl").read_text().splitlines()]
    assert sorted(d["drive"] for d in data) == sorted([*DRIVES] * 2)

    # train: three folds by drive, one drive each, never on both sides.
    summary = json.loads((work / "train/summary.json").read_text())
    groups = summary["validation_groups"]
    assert sorted(d for fold in groups.values() for d in fold) == sorted(DRIVES)
    assert all(len(fold) == 1 for fold in groups.values())
    assert [f["train_clips"] for f in summary["folds"]] == [4, 4, 4]
    assert summary["args"]["group"] == "drive" and summary["args"]["preset"] == "tiny"

    # export and predict: each fold's model scores its own validation drive's clips only.
    for fold in range(3):
        assert (work / f"models/fold{fold}.onnx").stat().st_size > 0
        listed = (work / f"eval/fold{fold}.txt").read_text().split()
        assert {Path(c).parent.name for c in listed} == set(groups[f"fold{fold}"])
        records = [json.loads(line) for line in (work / f"eval/fold{fold}.jsonl").read_text().splitlines()]
        assert sorted(r["clip"] for r in records) == sorted(listed)
        assert all(r["models"]["importance"]["path"].endswith(f"fold{fold}.onnx") for r in records)
    pooled = [json.loads(line)["clip"] for line in (work / "eval/predictions.jsonl").read_text().splitlines()]
    assert sorted(pooled) == sorted(r["clip"] for r in gt)

    # table: eval's JSON with accuracy, a split per fold, and TOI's layout beside the published rows.
    table = json.loads((work / "table.json").read_text())
    assert {"ap11", "ap_all", "f1", "accuracy", "num_objects"} <= table.keys()
    assert table["accuracy"] is not None and 0 <= table["accuracy"] <= 1
    assert table["num_objects"] == sum(len(r["important"]) + len(r["unimportant"]) for r in gt)
    assert [s["name"] for s in table["splits"]] == ["fold0", "fold1", "fold2"]
    text = (work / "table.txt").read_text()
    assert "published" in text and f"{100 * table['accuracy']:.1f}" in text

    # Again: every step is skipped; --redo table redoes the table only.
    assert toi.main(args) == 0
    assert capfd.readouterr().err.count("done before, skipped") == 7
    assert toi.main([*args, "--redo", "table"]) == 0
    assert capfd.readouterr().err.count("done before, skipped") == 6


def test_bad_paths_are_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "toi").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        toi.main(["--annotations", str(tmp_path / "toi"), "--kitti-raw", str(tmp_path), "--work", str(tmp_path / "w"),
                  "--detector", str(tmp_path / "absent.onnx")])  # fmt: skip
    assert exit_info.value.code == 2
    assert "no annotation files" in capsys.readouterr().err
