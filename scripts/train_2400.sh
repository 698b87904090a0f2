#!/usr/bin/env bash
# The more-data experiment of docs/graph.md ("Round three") and the demo importance model's run:
# fold 2's 400 training clips of the 600 (.cache/train/synth600, scripts/ablation.sh makes them)
# plus 1,800 more from the same generator (synth.py --seed 1000 from index 600), validated on fold
# 2's 200 validation clips, so that its validation AP compares with the 600-clip runs'.
#
#   scripts/train_2400.sh [--epochs 12] [--threads 1]
#
# Resumable: finished steps (clips, data sets) are kept; the clips are made by three synth.py
# processes side by side (clip i depends only on the seed and i). Then scripts/demo_models.sh --run
# .cache/ablation/tiny-2400/geometric-pos-roi --fold 2 --name model --final exports it.
set -euo pipefail
cd "$(dirname "$0")/.."

epochs=12
threads=1
while (($#)); do
  case $1 in
    --epochs) epochs=$2; shift 2 ;;
    --threads) threads=$2; shift 2 ;;
    *) echo "train_2400: unknown option $1" >&2; exit 2 ;;
  esac
done
py=.venv/bin/python
T=.cache/train
[[ -s $T/synth600/data.jsonl ]] ||
  { echo "train_2400: $T/synth600/data.jsonl is missing: run scripts/ablation.sh first" >&2; exit 2; }

# 1,800 clips (600-2399) in the three chunks the demo model's run used (the data sets' jitter is
# seeded per chunk, so the same chunks give the same training data), made side by side.
chunks=()
for spec in a:600:335 b:935:733 c:1668:732; do
  IFS=: read -r name first count <<<"$spec"
  dir=$T/extra-$name
  chunks+=("$dir")
  [[ -s $dir/labels.jsonl ]] || $py scripts/synth.py --out-dir "$dir" --count "$count" --seed 1000 --first-index "$first" &
done
wait
for dir in "${chunks[@]}"; do
  [[ -s $dir/labels.jsonl ]] || { echo "train_2400: $dir: synth.py failed" >&2; exit 1; }
  [[ -s $dir/data.jsonl ]] || $py scripts/train.py dataset --labels "$dir/labels.jsonl" --out "$dir/data.jsonl" --seed 1
done

# One data file for training, one for validation, their clip paths relative to .cache/train.
$py - "$T" "${chunks[@]}" <<'EOF'
import json
import sys
from pathlib import Path

root, chunks = Path(sys.argv[1]), [Path(c) for c in sys.argv[2:]]


def moved(line: str, folder: Path) -> str:
    record = json.loads(line)
    record["clip"] = f"{folder.relative_to(root)}/{record['clip']}"
    return json.dumps(record)


lines = (root / "synth600" / "data.jsonl").read_text().splitlines()
train = [moved(line, root / "synth600") for line in lines[:400]]  # fold 2 of 3 trains on the first two thirds
val = [moved(line, root / "synth600") for line in lines[400:600]]
for chunk in chunks:
    train += [moved(line, chunk) for line in (chunk / "data.jsonl").read_text().splitlines()]
(root / "data2200.jsonl").write_text("\n".join(train) + "\n")
(root / "val200.jsonl").write_text("\n".join(val) + "\n")
print(f"train_2400: {len(train)} training clips, {len(val)} validation clips", file=sys.stderr)
EOF

$py scripts/train.py train --data $T/data2200.jsonl --val $T/val200.jsonl --folds 1 \
  --out-dir .cache/ablation/tiny-2400/geometric-pos-roi --preset tiny --epochs "$epochs" --lr 3e-3 \
  --threads "$threads" --workers 1 --graph geometric --mask-padding --graph-residual --box-position --frame-roi
