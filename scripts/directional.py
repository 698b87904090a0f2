#!/usr/bin/env python3
"""The directional test on paired scenes: does the model lower a crossing pedestrian's importance
when a lead car stands between it and the ego vehicle, and rank that car above the pedestrian?

  directional.py [--pairs 40] [--seed 3000] [--dir .cache/directional] [--bin target/release/importance-cli]
                 [--importance-model models/importance.onnx ...] [--pairs-dir DIR] [--json OUT.json]

Makes (or reuses) `--pairs` synth.py `lead_and_crossing` clips of `--seed` and the same clips with
the lead car taken away (`--without-lead`), then scores every clip with `importance-cli score
--proposals`, the labelled boxes of its last frame as the proposals (a perfect detector, so that
only the importance model is measured). Per pair: the mean importance of the crossing pedestrians
with and without the car, and whether the car outranks every crossing pedestrian. Prints a
Markdown table and, with --json, the per-pair figures.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import synth

ROOT = Path(__file__).resolve().parent.parent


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=40)
    parser.add_argument("--seed", type=int, default=3000, help="a seed no training or test set uses")
    parser.add_argument("--dir", default=str(ROOT / ".cache/directional"))
    parser.add_argument("--bin", default=str(ROOT / "target/release/importance-cli"))
    parser.add_argument("--importance-model", action="append", default=[],
                        help="model(s) to measure (repeatable; default models/importance.onnx)")  # fmt: skip
    parser.add_argument("--pairs-dir", help="score the pairs in DIR/with_lead and DIR/without_lead instead")
    parser.add_argument("--json", help="also write the per-pair figures here")
    args = parser.parse_args(argv)
    if args.pairs_dir:
        directory = Path(args.pairs_dir)
    else:
        directory = Path(args.dir) / f"seed{args.seed}"
        make_pairs(directory, args.pairs, args.seed)
    models = [Path(m) for m in args.importance_model] or [ROOT / "models/importance.onnx"]
    results = {}
    print("| model | pairs | pedestrian, car there | pedestrian, no car | pedestrian lowered | car outranks | car |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for model in models:
        rows = pair_figures(Path(args.bin), model, directory)
        s = summary(rows)
        results[str(model)] = {"summary": s, "pairs": rows}
        print(f"| {model.name} | {s['pairs']} | {s['pedestrian_with_lead']:.3f} | {s['pedestrian_without_lead']:.3f} "
              f"| {s['lowered']:.0%} | {s['car_outranks']:.0%} | {s['lead_car']:.3f} |")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
