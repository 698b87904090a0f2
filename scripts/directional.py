#!/usr/bin/env python3
"""The directional test on paired scenes: does the model lower a crossing pedestrian's importance
when a lead car stands between it and the ego vehicle, and rank that car above the pedestrian?

  directional.py [--pairs 40] [--seed 3000] [--dir .cache/directional] [--bin target/release/importance-cli]
                 [--importance-model models/synth/importance.onnx ...] [--pairs-dir DIR] [--json OUT.json]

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
import sys
from pathlib import Path

from importance.directional import make_pairs, pair_figures, summary

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=40)
    parser.add_argument("--seed", type=int, default=3000, help="a seed no training or test set uses")
    parser.add_argument("--dir", default=str(ROOT / ".cache/directional"))
    parser.add_argument("--bin", default=str(ROOT / "target/release/importance-cli"))
    parser.add_argument("--importance-model", action="append", default=[],
                        help="model(s) to measure (repeatable; default models/synth/importance.onnx)")  # fmt: skip
    parser.add_argument("--pairs-dir", help="score the pairs in DIR/with_lead and DIR/without_lead instead")
    parser.add_argument("--json", help="also write the per-pair figures here")
    args = parser.parse_args(argv)
    if args.pairs_dir:
        directory = Path(args.pairs_dir)
    else:
        directory = Path(args.dir) / f"seed{args.seed}"
        make_pairs(directory, args.pairs, args.seed)
    models = [Path(m) for m in args.importance_model] or [ROOT / "models/synth/importance.onnx"]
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
