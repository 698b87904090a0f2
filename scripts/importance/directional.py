"""The directional measurement on paired scenes: synth.py `lead_and_crossing` clips with and without
their lead car, each scored by `importance-cli score --proposals` with its labelled boxes as the
proposals; per pair the crossing pedestrians' importance with and without the car and the car's,
and a summary over the pairs. scripts/directional.py is the command line over it.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import tempfile
from pathlib import Path

from importance import synth


def labels_of(directory: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in (directory / "labels.jsonl").read_text().splitlines() if line.strip()]


def make_pairs(directory: Path, pairs: int, seed: int) -> None:
    for half, without in (("with_lead", False), ("without_lead", True)):
        out = directory / half
        if (out / "labels.jsonl").exists() and len(labels_of(out)) == pairs:
            continue
        synth.generate(out, pairs, seed, scenario="lead_and_crossing", without_lead=without)


def score_with_labelled_boxes(binary: Path, model: Path, clip: Path, objects: list[dict[str, object]]) -> list[float]:
    """The importance of each labelled object, in the labels' order."""
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as handle:
        json.dump([{"box": o["box"], "label": o["label"], "score": 1.0} for o in objects], handle)
    try:
        done = subprocess.run([str(binary), "score", str(clip), "--proposals", handle.name, "--importance-model",
                               str(model)], capture_output=True, text=True, check=False)  # fmt: skip
    finally:
        Path(handle.name).unlink()
    if done.returncode != 0:
        raise SystemExit(f"directional.py: {clip}: importance-cli failed: {done.stderr.strip()}")
    scored = json.loads(done.stdout)["objects"]
    by_box = {tuple(round(v, 1) for v in o["box"]): float(o["importance"]) for o in scored}
    return [by_box[tuple(round(float(v), 1) for v in o["box"])] for o in objects]  # type: ignore[union-attr]


def pair_figures(binary: Path, model: Path, directory: Path) -> list[dict[str, object]]:
    rows = []
    for with_record, without_record in zip(labels_of(directory / "with_lead"), labels_of(directory / "without_lead"),
                                           strict=True):  # fmt: skip
        figures: dict[str, object] = {"clip": with_record["clip"]}
        for half, record in (("with_lead", with_record), ("without_lead", without_record)):
            objects = record["objects"]
            assert isinstance(objects, list)
            scores = score_with_labelled_boxes(binary, model, directory / half / str(record["clip"]), objects)
            figures[f"pedestrians_{half}"] = [s for o, s in zip(objects, scores, strict=True)
                                              if o["kind"] == "crossing_pedestrian"]  # fmt: skip
            if half == "with_lead":
                figures["lead_car"] = max((s for o, s in zip(objects, scores, strict=True) if o["kind"] == "lead_car"),
                                          default=None)  # fmt: skip
        rows.append(figures)
    return rows


def summary(rows: list[dict[str, object]]) -> dict[str, float]:
    usable = [r for r in rows if r["pedestrians_with_lead"] and r["pedestrians_without_lead"] and r["lead_car"]]
    with_lead = [statistics.mean(r["pedestrians_with_lead"]) for r in usable]  # type: ignore[arg-type]
    without = [statistics.mean(r["pedestrians_without_lead"]) for r in usable]  # type: ignore[arg-type]
    lowered = sum(a < b for a, b in zip(with_lead, without, strict=True))
    outranks = sum(float(r["lead_car"]) > max(r["pedestrians_with_lead"]) for r in usable)  # type: ignore[arg-type]
    return {"pairs": len(usable), "pedestrian_with_lead": statistics.mean(with_lead),
            "pedestrian_without_lead": statistics.mean(without), "lowered": lowered / len(usable),
            "car_outranks": outranks / len(usable),
            "lead_car": statistics.mean(float(r["lead_car"]) for r in usable)}  # type: ignore[arg-type]  # fmt: skip
