"""The Markdown tables of an ablation run (scripts/ablation.sh) from the reports of `train.py test`
(RUNS/VARIANT/foldK.test.json) and the summaries of `train.py train` (RUNS/VARIANT/foldK.summary.json):
AP per variant, per scene family, and the graph's attention statistics. scripts/ablation_table.py is
the command line over `tables`.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

NAMES = {
    "paper": "paper graph (E = softmax(IS) + I)",
    "pairwise": "pairwise graph (additive attention)",
    "geometric": "geometric graph (pairwise + box geometry)",
    "no-graph": "without the interaction graph",
    "no-global": "without the global descriptor",
    "no-self": "without the self term (E = softmax(IS))",
    "geometric-pos": "geometric graph, nodes with box position",
    "no-graph-pos": "no graph, nodes with box position",
    "pairwise-pos": "pairwise graph, nodes with box position",
    "geometric-pos-roi": "geometric graph, nodes with box position and frame pixels",
    "no-graph-pos-roi": "no graph, nodes with box position and frame pixels",
    "pairwise-pos-roi": "pairwise graph, nodes with box position and frame pixels",
}


def mean_sd(values: list[float]) -> str:
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"


def load(runs: Path, variant: str) -> list[dict[str, object]]:
    """One row per fold with a test report: the report, the fold, its training summary."""
    rows = []
    for report_path in sorted((runs / variant).glob("fold*.test.json")):
        fold = report_path.name.split(".")[0]
        text = report_path.read_text()
        if not text.strip():
            continue
        summary_path = runs / variant / f"{fold}.summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        pairs_path = runs / variant / f"{fold}.pairs.json"
        pairs = json.loads(pairs_path.read_text()) if pairs_path.exists() else None
        rows.append({"variant": variant, "fold": fold, "report": json.loads(text), "summary": summary, "pairs": pairs})
    return rows


def fold_summary(row: dict[str, object]) -> dict[str, object]:
    summary = row["summary"]
    assert isinstance(summary, dict)
    folds = summary.get("folds") or [{}]
    return folds[0]


def pairs_ap11(row: dict[str, object]) -> float:
    """AP11 on the directional pairs (labelled boxes), from the fold's `train.py test` of them."""
    return float(row["pairs"]["labelled"]["all"]["ap11"])  # type: ignore[index]


def tables(runs: Path, variants: list[str]) -> tuple[str, list[dict[str, object]]]:
    lines: list[str] = []
    raw: list[dict[str, object]] = []
    families: list[str] = []
    per_variant = {v: load(runs, v) for v in variants}
    lines += ["| variant | folds | AP11 perfect boxes | AP11 detector boxes | perfect, per fold | AP11 pairs | "
              "best val AP11 | train min/fold |", "|---|---:|---:|---:|---|---:|---:|---:|"]  # fmt: skip
    for variant, rows in per_variant.items():
        if not rows:
            continue
        perfect = [float(r["report"]["labelled"]["all"]["ap11"]) for r in rows]  # type: ignore[index]
        detected = [float(r["report"]["proposals"]["all"]["ap11"]) for r in rows]  # type: ignore[index]
        val = [float(fold_summary(r).get("best_val_ap11", float("nan"))) for r in rows]  # type: ignore[arg-type]
        minutes = [float(fold_summary(r).get("seconds", 0.0)) / 60 for r in rows]  # type: ignore[arg-type]
        pairs = [pairs_ap11(r) for r in rows if r["pairs"]]
        lines.append(f"| {NAMES.get(variant, variant)} | {len(rows)} | {mean_sd(perfect)} | {mean_sd(detected)} | "
                     + " / ".join(f"{a:.3f}" for a in perfect) + f" | {mean_sd(pairs)} | {mean_sd(val)} | "
                     f"{statistics.mean(minutes):.1f} |")  # fmt: skip
        for row in rows:
            report = row["report"]
            assert isinstance(report, dict)
            for name, figures in report["labelled"]["by_scenario"].items():
                if figures.get("important", 1) > 0 and name not in families:
                    families.append(name)
            raw.append({"variant": variant, "fold": row["fold"], "perfect_ap11": report["labelled"]["all"]["ap11"],
                        "detector_ap11": report["proposals"]["all"]["ap11"],
                        # A family without important objects has no AP (it would read 0): left out.
                        "perfect_by_scenario": {k: v["ap11"] for k, v in report["labelled"]["by_scenario"].items()
                                                if v.get("important", 1) > 0},
                        "pairs_ap11": pairs_ap11(row) if row["pairs"] else None,
                        "attention": report.get("labelled_attention")})  # fmt: skip
    families.sort()
    lines += ["", "| variant (perfect boxes) | " + " | ".join(families) + " |",
              "|---|" + "---:|" * len(families)]  # fmt: skip
    for variant in variants:
        rows = [r for r in raw if r["variant"] == variant]
        if not rows:
            continue
        cells = []
        for family in families:
            values = [float(r["perfect_by_scenario"][family]) for r in rows if family in r["perfect_by_scenario"]]  # type: ignore[operator, index]
            cells.append(f"{statistics.mean(values):.3f}" if values else "–")
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    graph_rows = [r for r in raw if r["attention"]]
    if graph_rows:
        lines += ["", "| variant (perfect boxes) | attention on padding, mean | max | spread of the rows (mean) |",
                  "|---|---:|---:|---:|"]  # fmt: skip
        for variant in variants:
            stats = [r["attention"] for r in graph_rows if r["variant"] == variant]
            if stats:
                pad = statistics.mean(float(s["padding_mass_mean"]) for s in stats)  # type: ignore[index]
                top = max(float(s["padding_mass_max"]) for s in stats)  # type: ignore[index]
                spread = statistics.mean(float(s["row_spread_mean"]) for s in stats)  # type: ignore[index]
                lines.append(f"| {variant} | {pad:.3f} | {top:.3f} | {spread:.3g} |")
    lines += curves(runs, variants)
    return "\n".join(lines) + "\n", raw


CURVE_EPOCHS = (1, 5, 10, 15, 20, 30, 40)


def curves(runs: Path, variants: list[str]) -> list[str]:
    """Training curves of fold 0: training loss and validation AP11 (labelled boxes) by epoch."""
    logs = {v: runs / v / "fold0.log.jsonl" for v in variants if (runs / v / "fold0.log.jsonl").exists()}
    if not logs:
        return []
    records = {v: [json.loads(line) for line in p.read_text().splitlines() if line.strip()] for v, p in logs.items()}
    last = max(len(r) for r in records.values())
    epochs = [e for e in CURVE_EPOCHS if e <= last]
    out = ["", "| fold 0: training loss / validation AP11 (labelled boxes), by epoch | "
           + " | ".join(str(e) for e in epochs) + " |", "|---|" + "---:|" * len(epochs)]  # fmt: skip
    for variant, rows in records.items():
        cells = []
        for epoch in epochs:
            row = next((r for r in rows if r.get("epoch") == epoch), None)
            ap = row.get("val_labelled_ap11", row.get("val_ap11")) if row else None
            cells.append(f"{row['loss']:.2f} / {ap:.2f}" if row and ap is not None else "–")
        out.append(f"| {variant} | " + " | ".join(cells) + " |")
    return out
