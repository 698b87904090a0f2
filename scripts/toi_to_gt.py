#!/usr/bin/env python3
"""Turn TOI annotations (KITTI drives) into the ground truth of `importance-cli eval`.

  toi_to_gt.py ANNOTATIONS... --out gt.jsonl [--frames 16]
               [--images-dir DIR --clips-dir OUT [--copy]] [--prefix P]

Each annotation file holds one drive, one object per line, whitespace-separated:
`frame track_id x1 y1 x2 y2 important` (pixels; `important` is 0 or 1; blank lines and lines
starting with `#` are skipped). The drive's name is the file stem. Every annotated frame becomes
one clip, named `<drive>/<frame:06d>`, whose ground truth is the boxes marked important (possibly
none): one JSON line `{"clip": "<drive>/<frame:06d>", "important": [[x1, y1, x2, y2], ...]}`.

With `--images-dir` (the KITTI images: `DIR/<drive>/`, `DIR/<drive>/image_02/data/`, or, for a
single drive, `DIR` itself, holding files named by frame number such as `000042.png` or
`0000000042.png`) each clip is laid out as a frame directory `OUT/<drive>/<frame:06d>/` holding the
annotated frame and the T-1 frames before it, as symlinks (or copies with `--copy`) named
`<frame:06d>.<ext>` so that natural sort gives time order. Frames with fewer than T-1 predecessors,
or whose window lacks an image, are skipped (left out of the ground truth too) and counted on
stderr. Clip names are then prefixed with OUT (so they match `importance-cli batch OUT/*/*`);
`--prefix` overrides that.

Exit codes: 0 success, 2 usage, 3 bad input (a malformed line names file:line).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

EXIT_USAGE = 2
EXIT_BAD_INPUT = 3
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}
FIELDS = "frame track_id x1 y1 x2 y2 important"

Box = tuple[float, float, float, float]


class BadInput(Exception):
    """Bad input: exit 3 with this message."""


@dataclass(frozen=True)
class TOIObject:
    frame: int
    track_id: int
    box: Box
    important: bool


def parse_line(text: str, where: str) -> TOIObject:
    """One annotation line; `where` (file:line) prefixes any error."""
    fields = text.split()
    if len(fields) != 7:
        raise BadInput(f"{where}: expected 7 fields ({FIELDS}), got {len(fields)}")
    try:
        frame, track_id = int(fields[0]), int(fields[1])
    except ValueError:
        raise BadInput(f"{where}: frame and track_id must be integers, got {fields[0]!r} {fields[1]!r}") from None
    if frame < 0:
        raise BadInput(f"{where}: negative frame {frame}")
    try:
        x1, y1, x2, y2 = (float(v) for v in fields[2:6])
    except ValueError:
        raise BadInput(f"{where}: x1 y1 x2 y2 must be numbers, got {' '.join(fields[2:6])}") from None
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
        raise BadInput(f"{where}: box {fields[2:6]} has a non-finite number")
    if x2 < x1 or y2 < y1:
        raise BadInput(f"{where}: box [{x1}, {y1}, {x2}, {y2}] has x2 < x1 or y2 < y1")
    if fields[6] not in ("0", "1"):
        raise BadInput(f"{where}: important must be 0 or 1, got {fields[6]!r}")
    return TOIObject(frame, track_id, (x1, y1, x2, y2), fields[6] == "1")


def read_annotations(path: Path) -> dict[int, list[TOIObject]]:
    """The objects of each annotated frame, frames ascending, objects in file order."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise BadInput(f"{path}: cannot read: {e}") from None
    frames: dict[int, list[TOIObject]] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        obj = parse_line(line, f"{path}:{number}")
        frames.setdefault(obj.frame, []).append(obj)
    if not frames:
        raise BadInput(f"{path}: no annotations")
    return dict(sorted(frames.items()))


def index_images(directory: Path) -> dict[int, Path]:
    """Frame number → image, for files named by a number (`000042.png`)."""
    images: dict[int, Path] = {}
    for entry in sorted(directory.iterdir()):
        if entry.suffix.lower() in IMAGE_SUFFIXES and entry.stem.isdigit() and entry.is_file():
            images.setdefault(int(entry.stem), entry)
    return images


def find_drive_images(images_dir: Path, drive: str, single_drive: bool) -> dict[int, Path]:
    candidates = [images_dir / drive / "image_02" / "data", images_dir / drive]
    if single_drive:
        candidates.append(images_dir)
    for candidate in candidates:
        if candidate.is_dir():
            images = index_images(candidate)
            if images:
                return images
    looked = ", ".join(str(c) for c in candidates)
    raise BadInput(f"no images for drive {drive!r} (looked in {looked})")


def layout_clip(window: Sequence[Path], clip_dir: Path, frames: Sequence[int], copy: bool) -> None:
    """Fill `clip_dir` with the window's images, named by frame number so that sort = time."""
    clip_dir.mkdir(parents=True, exist_ok=True)
    for frame, source in zip(frames, window, strict=True):
        target = clip_dir / f"{frame:06d}{source.suffix.lower()}"
        if target.is_symlink() or target.exists():
            target.unlink()
        if copy:
            shutil.copyfile(source, target)
        else:
            target.symlink_to(source.resolve())


def gt_line(clip: str, objects: Sequence[TOIObject]) -> str:
    boxes = [list(o.box) for o in objects if o.important]
    return json.dumps({"clip": clip, "important": boxes}, separators=(",", ":"))


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Turn TOI annotations (KITTI drives) into importance-cli eval ground truth (JSON lines)."
    )
    parser.add_argument("annotations", nargs="+", type=Path, help=f"one file per drive: {FIELDS}")
    parser.add_argument("--out", required=True, help="ground-truth JSON lines to write ('-' for stdout)")
    parser.add_argument("--frames", type=int, default=16, help="frames per clip, T (default 16)")
    parser.add_argument("--images-dir", type=Path, help="KITTI images, to lay out the clips as frame directories")
    parser.add_argument("--clips-dir", type=Path, help="where to lay out the clips (with --images-dir)")
    parser.add_argument("--copy", action="store_true", help="copy the images instead of symlinking them")
    parser.add_argument(
        "--prefix", help="prepended to clip names, joined with '/' (default: --clips-dir when given, else none)"
    )
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error("--frames must be at least 1")
    if (args.images_dir is None) != (args.clips_dir is None):
        parser.error("--images-dir and --clips-dir go together")
    if args.copy and args.clips_dir is None:
        parser.error("--copy needs --images-dir and --clips-dir")
    drives = [p.stem for p in args.annotations]
    duplicates = sorted({d for d in drives if drives.count(d) > 1})
    if duplicates:
        parser.error(f"annotation files with the same drive name (file stem): {', '.join(duplicates)}")
    return args


def clip_name(prefix: str | None, drive: str, frame: int) -> str:
    name = PurePosixPath(drive, f"{frame:06d}")
    return str(PurePosixPath(prefix) / name) if prefix else str(name)


def convert(args: argparse.Namespace) -> tuple[list[str], dict[str, int]]:
    """The ground-truth lines, and counts for the summary."""
    prefix = args.prefix if args.prefix is not None else (str(args.clips_dir) if args.clips_dir else None)
    before = args.frames - 1
    lines: list[str] = []
    counts = {"drives": 0, "boxes": 0, "too_early": 0, "missing": 0}
    for path in args.annotations:
        drive = path.stem
        frames = read_annotations(path)
        images = find_drive_images(args.images_dir, drive, len(args.annotations) == 1) if args.images_dir else None
        counts["drives"] += 1
        for frame, objects in frames.items():
            if images is not None:
                if frame < before:
                    counts["too_early"] += 1
                    continue
                window_frames = list(range(frame - before, frame + 1))
                if any(f not in images for f in window_frames):
                    counts["missing"] += 1
                    continue
                clip_dir = args.clips_dir / drive / f"{frame:06d}"
                layout_clip([images[f] for f in window_frames], clip_dir, window_frames, args.copy)
            lines.append(gt_line(clip_name(prefix, drive, frame), objects))
            counts["boxes"] += sum(o.important for o in objects)
    return lines, counts


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        lines, counts = convert(args)
    except BadInput as e:
        print(f"toi_to_gt: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as e:
        print(f"toi_to_gt: {e}", file=sys.stderr)
        return 1
    text = "".join(line + "\n" for line in lines)
    if args.out == "-":
        sys.stdout.write(text)
    else:
        try:
            Path(args.out).write_text(text, encoding="utf-8")
        except OSError as e:
            print(f"toi_to_gt: {args.out}: cannot write: {e}", file=sys.stderr)
            return 1
    summary = f"toi_to_gt: {len(lines)} clips, {counts['boxes']} important boxes, {counts['drives']} drives"
    if args.images_dir is not None:
        summary += (
            f"; skipped {counts['too_early']} frames with fewer than {args.frames - 1} predecessors"
            f" and {counts['missing']} with a missing image in their window"
        )
    print(summary, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
