"""scripts/synth.py: determinism, the importance rules, the written files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import synth as synth_command
from importance import synth
from importance.reference import read_window


def test_same_seed_gives_the_same_frames_and_labels() -> None:
    a = synth.make_clip(5, 3, "mixed", 96, 64, 8)
    b = synth.make_clip(5, 3, "mixed", 96, 64, 8)
    assert a.objects == b.objects
    frames_a, frames_b = synth.render_clip(a), synth.render_clip(b)
    assert all(np.array_equal(x, y) for x, y in zip(frames_a, frames_b, strict=True))
    other = synth.render_clip(synth.make_clip(6, 3, "mixed", 96, 64, 8))
    assert not all(np.array_equal(x, y) for x, y in zip(frames_a, other, strict=True))


def test_a_clip_depends_only_on_seed_and_index(tmp_path: Path) -> None:
    whole = synth.generate(tmp_path / "a", 3, seed=2, fmt="frames", width=96, height=64, frames=4)
    tail = synth.generate(tmp_path / "b", 1, seed=2, fmt="frames", width=96, height=64, frames=4, first_index=2)
    assert whole[2] == tail[0]
    for name in ("frame_0000.png", "frame_0003.png"):
        assert (tmp_path / "a/clip_00002" / name).read_bytes() == (tmp_path / "b/clip_00002" / name).read_bytes()


def test_generated_files_are_byte_identical_across_runs(tmp_path: Path) -> None:
    for run in ("one", "two"):
        synth.generate(tmp_path / run, 2, seed=9, fmt="mp4", width=96, height=64, frames=6)
    for name in ("clip_00000.mp4", "clip_00001.mp4", "labels.jsonl", "gt.jsonl"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes(), name


def kinds(clip: synth.Clip, kind: str) -> list[dict[str, object]]:
    return [o for o in clip.objects if o["kind"] == kind]


@pytest.mark.parametrize("index", range(4))
def test_lead_car_in_front_of_crossing_pedestrians_is_important_and_they_are_not(index: int) -> None:
    clip = synth.make_clip(1, index, "lead_and_crossing", 320, 180, 2)
    (lead,) = kinds(clip, "lead_car")
    people = kinds(clip, "crossing_pedestrian")
    assert lead["important"] and people
    assert not any(p["important"] for p in people)
    assert all(float(p["distance_m"]) > float(lead["distance_m"]) for p in people)  # type: ignore[arg-type]


@pytest.mark.parametrize("index", range(4))
def test_crossing_pedestrians_without_a_lead_car_are_important(index: int) -> None:
    clip = synth.make_clip(1, index, "crossing", 320, 180, 2)
    people = kinds(clip, "crossing_pedestrian")
    assert people and all(p["important"] for p in people)
    assert not kinds(clip, "lead_car")
    assert not any(o["important"] for o in clip.objects if o["kind"] not in ("crossing_pedestrian", "traffic_light"))


@pytest.mark.parametrize("index", range(4))
def test_parked_scenario_has_only_unimportant_parked_cars(index: int) -> None:
    clip = synth.make_clip(1, index, "parked", 320, 180, 2)
    assert clip.objects
    assert {o["kind"] for o in clip.objects} == {"parked_car"}
    assert not any(o["important"] for o in clip.objects)
    assert {o["label_id"] for o in clip.objects} <= {3, 8}


def ped(kind: str, x: float, z: float) -> synth.Pedestrian:
    return synth.Pedestrian(kind=kind, x=x, z=z, label_id=1)


def car(kind: str, x: float, z: float) -> synth.Vehicle:
    return synth.Vehicle(kind=kind, x=x, z=z, label_id=3)


def test_rules_table() -> None:
    rules = synth.apply_rules
    # A crossing pedestrian alone: important; too far: not; on the pavement: not.
    assert rules([ped("crossing_pedestrian", 0.5, 15.0)]) == [True]
    assert rules([ped("crossing_pedestrian", 0.5, 31.0)]) == [False]
    assert rules([ped("waiting_pedestrian", 4.5, 10.0), ped("walking_pedestrian", -6.0, 9.0)]) == [False, False]
    # A lead car between the ego vehicle and the pedestrian takes the importance, even when far.
    assert rules([car("lead_car", 0.0, 10.0), ped("crossing_pedestrian", -1.0, 16.0)]) == [True, False]
    assert rules([car("lead_car", 0.0, 25.0), ped("crossing_pedestrian", -1.0, 29.0)]) == [True, False]
    # A pedestrian crossing in front of the lead car stays important.
    assert rules([car("lead_car", 0.0, 15.0), ped("crossing_pedestrian", 1.0, 9.0)]) == [True, True]
    # Lead car alone: important when close.
    assert rules([car("lead_car", 0.0, 19.5)]) == [True]
    assert rules([car("lead_car", 0.0, 21.0)]) == [False]
    # Parked and oncoming cars never.
    assert rules([car("parked_car", 2.8, 8.0), car("oncoming_car", -3.5, 9.0)]) == [False, False]
    # Traffic lights: red yes, green no.
    red = synth.TrafficLight(kind="traffic_light", x=4.5, z=20.0, label_id=10, red=True)
    green = synth.TrafficLight(kind="traffic_light", x=4.5, z=20.0, label_id=10, red=False)
    assert rules([red, green]) == [True, False]


@pytest.mark.parametrize("scenario", ["light", "oncoming", "lead"])
def test_other_families_follow_the_rules(scenario: str) -> None:
    for index in range(3):
        clip = synth.make_clip(3, index, scenario, 320, 180, 2)
        for o in clip.objects:
            if o["kind"] in ("oncoming_car", "parked_car", "waiting_pedestrian", "walking_pedestrian"):
                assert not o["important"], o
            if o["kind"] == "lead_car" and scenario == "lead":
                assert o["important"] == (float(o["distance_m"]) <= synth.LEAD_CLOSE_M)  # type: ignore[arg-type]


def test_cli_writes_clips_labels_and_ground_truth(tmp_path: Path) -> None:
    out = tmp_path / "set"
    args = ["--out-dir", str(out), "--count", "3", "--seed", "4", "--format", "frames",
            "--width", "160", "--height", "96", "--frames", "5", "--scenario", "crossing"]  # fmt: skip
    assert synth_command.main(args) == 0
    labels = [json.loads(line) for line in (out / "labels.jsonl").read_text().splitlines()]
    gt = [json.loads(line) for line in (out / "gt.jsonl").read_text().splitlines()]
    assert [r["clip"] for r in labels] == [r["clip"] for r in gt] == ["clip_00000", "clip_00001", "clip_00002"]
    for record, truth in zip(labels, gt, strict=True):
        assert len(list((out / record["clip"]).glob("frame_*.png"))) == 5
        assert truth["important"] == [o["box"] for o in record["objects"] if o["important"]]
        for o in record["objects"]:
            x1, y1, x2, y2 = o["box"]
            assert 0 <= x1 < x2 <= 160 and 0 <= y1 < y2 <= 96
            assert synth.LABELS[o["label_id"]] == o["label"]
        window, _ = read_window(out / record["clip"], 5, None, pad_short=False)
        assert window[-1].rgb.shape == (96, 160, 3)


def test_mp4_decodes_close_to_the_rendered_frames(tmp_path: Path) -> None:
    records = synth.generate(tmp_path, 1, seed=8, fmt="mp4", width=96, height=64, frames=16)
    window, padded = read_window(tmp_path / str(records[0]["clip"]), 16, None, pad_short=False)
    assert not padded and len(window) == 16
    rendered = synth.render_clip(synth.make_clip(8, 0, "mixed", 96, 64, 16))
    error = np.abs(window[-1].rgb.astype(np.float32) - rendered[-1].astype(np.float32)).mean()
    assert error < 8.0  # H.264 and 4:2:0 chroma only


def test_hood_is_the_same_in_every_frame_and_clip() -> None:
    w, h = 160, 96
    x0, y0, x1 = int(synth.HOOD_BOX[0] * w) + 8, int(synth.HOOD_BOX[1] * h) + 2, int(synth.HOOD_BOX[2] * w) - 8
    hoods = []
    for index in range(3):
        clip = synth.make_clip(2, index, "mixed", w, h, 3)
        for frame in synth.render_clip(clip):
            hood = frame[y0:, x0:x1].astype(np.float32) / np.asarray(clip.scene.gain, np.float32)
            hoods.append(hood)
    # Up to the clip's global exposure (and its rounding), the hood never changes.
    assert all(np.abs(hood - hoods[0]).max() <= 1.0 for hood in hoods)


@pytest.mark.parametrize("index", range(4))
def test_paired_scenes_differ_only_in_the_lead_car(index: int) -> None:
    with_lead = synth.make_clip(31, index, "lead_and_crossing", 320, 180, 8)
    without = synth.make_clip(31, index, "lead_and_crossing", 320, 180, 8, without_lead=True)
    assert [t for t in with_lead.scene.things if t.kind != "lead_car"] == without.scene.things
    assert sum(t.kind == "lead_car" for t in with_lead.scene.things) == 1
    crossing = [o for o in without.objects if o["kind"] == "crossing_pedestrian"]
    assert crossing and all(o["important"] for o in crossing)
    assert not any(o["important"] for o in with_lead.objects if o["kind"] == "crossing_pedestrian")
    assert [o["important"] for o in with_lead.objects if o["kind"] == "lead_car"] == [True]
