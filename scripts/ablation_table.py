#!/usr/bin/env python3
"""Markdown tables of an ablation run (scripts/ablation.sh): RUNS/VARIANT/foldK.test.json, the
reports of `train.py test`, and RUNS/VARIANT/foldK.summary.json, those of `train.py train`.

  ablation_table.py --runs .cache/ablation/tiny [--variants "paper pairwise ..."] [--json OUT.jsonl]

Table 1: per variant, 11-point AP on the test clips with the labelled boxes as proposals (a perfect
detector) and with the detector's boxes, mean ± sd over the folds found, each fold's figure, AP11
on the directional pairs (foldK.pairs.json: lead_and_crossing clips with and without their lead
car, labelled boxes), the best validation AP11 and the training minutes. Table 2: per scene family (perfect boxes), the
mean over folds; a family with no important objects (parked, oncoming) has no AP and is left
out. Table 3: the graph's attention on padding slots and how much its rows differ. Table 4: the
training curves of fold 0.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from importance.ablation import NAMES, tables


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", required=True)
    parser.add_argument("--variants", default=" ".join(NAMES))
    parser.add_argument("--json", help="also write one JSON line per variant and fold here")
    args = parser.parse_args(argv)
    text, raw = tables(Path(args.runs), args.variants.split())
    if not raw:
        print(f"ablation_table.py: {args.runs}: no test reports (foldK.test.json)", file=sys.stderr)
        return 1
    sys.stdout.write(text)
    if args.json:
        Path(args.json).write_text("".join(json.dumps(r) + "\n" for r in raw))
    return 0


if __name__ == "__main__":
    sys.exit(main())
