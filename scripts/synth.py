#!/usr/bin/env python3
"""Procedural forward-camera driving clips with ground-truth object importance.

  synth.py --out-dir DIR --count N --seed S [--format mp4|frames] [--width 640] [--height 360]
           [--frames 30] [--fps 30] [--scenario mixed|random|crossing|lead_and_crossing|parked|
           lead|light|oncoming] [--first-index 0] [--without-lead]

Paired scenes: `--scenario lead_and_crossing --seed S` and the same with `--without-lead` give
clips that differ only in whether the lead car stands between the ego vehicle and the crossing
pedestrians (its labels record `"lead_removed": true`); by the rules below the pedestrians are
important exactly when the car is not there.

Writes `DIR/clip_00000.mp4` ... (H.264 yuv420p through the ffmpeg CLI, bit-exact settings) or
`DIR/clip_00000/frame_0000.png` ... (`--format frames`), and two JSON-lines files whose `clip`
paths are relative to DIR:

- `DIR/labels.jsonl`, one line per clip: `{"clip": "clip_00000.mp4", "scenario": ..., "seed": S,
  "index": i, "width": W, "height": H, "frames": F, "objects": [{"box": [x1, y1, x2, y2],
  "label_id": 3, "label": "car", "important": true, "kind": "lead_car", "distance_m": 12.3}, ...]}`
  with every labelled object of the LAST frame; boxes in pixels of that frame, the tight box of
  the object's visible pixels (x2, y2 exclusive pixel edges).
- `DIR/gt.jsonl`, the ground-truth format of `importance-cli eval`:
  `{"clip": "clip_00000.mp4", "important": [[x1, y1, x2, y2], ...]}`. Evaluate from inside DIR,
  or with `--key stem`, so that these relative paths match the clips that `score`/`batch` report.

Clip i depends only on (S, i, the size and scenario options): `--count 10 --first-index 5` writes
the same clips 5..14 as a larger run. The picture: sky, buildings and poles along the pavements, a
two-lane road (the ego lane on the right, the oncoming lane on the left, a parking strip at the
right kerb) with lane markings converging to a vanishing point and moving towards the camera with
the ego motion, an optional zebra crossing, and the ego vehicle's hood filling the hood box
(0.07, 0.91, 0.97, 1.0) of the frame. Objects are drawn with perspective: cars and trucks (body,
cabin with windows, wheels, tail or head lights, brake lights), pedestrians (legs that swing when
walking, torso, arms, head), traffic lights (dark housing with a lit red or green lamp, on a pole
or an overhead arm). An object is labelled when at least 35 % of its pixels are unoccluded, at
least 40 % of its projected box lies inside the frame and its visible box is a few pixels wide.

Importance rules (decided on the labelled objects of the last frame; "ahead" = in front of the
ego vehicle; the carriageway = both lanes and the parking strip):

| object (kind)                                  | important when                                   |
|------------------------------------------------|--------------------------------------------------|
| pedestrian crossing the carriageway ahead,     | always, UNLESS a lead car stands between the ego |
| within 30 m (`crossing_pedestrian`)            | vehicle and the pedestrian (nearer than it)      |
| lead car/truck in the ego lane (`lead_car`)    | it is within 20 m, OR it stands between the ego  |
|                                                | vehicle and a crossing pedestrian (any distance) |
| parked car/truck at the kerb (`parked_car`)    | never                                            |
| oncoming car/truck in its own lane             | never                                            |
| (`oncoming_car`)                               |                                                  |
| pedestrian waiting at the kerb or walking      | never                                            |
| along the pavement (`waiting_pedestrian`,      |                                                  |
| `walking_pedestrian`)                          |                                                  |
| traffic light ahead (`traffic_light`)          | its red lamp is lit (green: never)               |

Deciding a pedestrian or a lead car needs the other object: the paper's own example (a lead car
in front of crossing pedestrians makes the lead car important and the pedestrians not). Deciding
crossing from waiting needs motion (crossing pedestrians walk; waiting ones stand on the pavement).
Scenario families: `crossing` (pedestrians crossing, no lead car), `lead_and_crossing` (a braking
lead car in front of crossing pedestrians), `parked` (only parked cars), `lead` (a lead car near or
far), `light` (red or green lights), `oncoming` (oncoming traffic); the three with others around
them as distractors except `parked`; `mixed` picks one of these or `random` (any combination) per
clip. Deterministic: numpy Generators seeded from (seed, clip index); no global RNG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from importance.synth import SCENARIOS, generate


def _progress(done: int, total: int) -> None:
    if sys.stderr.isatty():
        bar = "#" * (30 * done // total)
        sys.stderr.write(f"\rsynth.py [{bar:<30}] {done}/{total}")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out-dir", required=True)
    parser.add_argument("--count", type=int, required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--format", choices=["mp4", "frames"], default="mp4")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--scenario", choices=SCENARIOS, default="mixed")
    parser.add_argument("--first-index", type=int, default=0, help="index of the first clip (default 0)")
    parser.add_argument("--without-lead", action="store_true",
                        help="the same clips without their lead car (the other half of paired scenes)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.count < 1 or args.frames < 1 or args.width < 16 or args.height < 16:
        parser.error("--count and --frames must be >= 1, --width and --height >= 16")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    records = generate(Path(args.out_dir), args.count, args.seed, args.scenario, args.format, args.width,
                       args.height, args.frames, args.fps, args.first_index, _progress, args.without_lead)  # fmt: skip
    objects = sum(len(r["objects"]) for r in records)  # type: ignore[arg-type, misc]
    important = sum(sum(bool(o["important"]) for o in r["objects"]) for r in records)  # type: ignore[attr-defined, misc]
    print(f"synth.py: {len(records)} clips, {objects} objects ({important} important) in {args.out_dir}",
          file=sys.stderr)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
