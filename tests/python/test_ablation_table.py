"""scripts/ablation_table.py: the tables of an ablation run, from train.py's reports."""

from __future__ import annotations

import json
from pathlib import Path

import ablation_table
from importance import ablation


def family(ap11: float, important: int) -> dict[str, float]:
    return {"ap11": ap11, "ap_all": ap11, "clips": 10, "important": important}


def write_fold(runs: Path, variant: str, fold: int, perfect: float, detected: float, val: float) -> None:
    directory = runs / variant
    directory.mkdir(parents=True, exist_ok=True)
    report = {
        "labelled": {
            "all": {"ap11": perfect},
            "by_scenario": {"crossing": family(perfect, 5), "parked": family(0.0, 0)},
        },
        "proposals": {"all": {"ap11": detected}, "by_scenario": {}},
    }
    (directory / f"fold{fold}.test.json").write_text(json.dumps(report))
    summary = {"folds": [{"best_val_ap11": val, "seconds": 600.0}]}
    (directory / f"fold{fold}.summary.json").write_text(json.dumps(summary))
    log = [{"epoch": e, "loss": 3.0 - e / 10, "val_labelled_ap11": val * e / 20} for e in range(1, 21)]
    (directory / f"fold{fold}.log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log))


def test_means_over_folds_and_families_without_important_objects_left_out(tmp_path: Path) -> None:
    write_fold(tmp_path, "paper", 0, perfect=0.4, detected=0.3, val=0.5)
    write_fold(tmp_path, "paper", 1, perfect=0.6, detected=0.5, val=0.7)
    write_fold(tmp_path, "no-graph", 0, perfect=0.8, detected=0.7, val=0.6)
    text, raw = ablation.tables(tmp_path, ["paper", "no-graph"])
    lines = text.splitlines()
    paper = "| paper graph (E = softmax(IS) + I) | 2 | 0.500 ± 0.141 | 0.400 ± 0.141 | 0.400 / 0.600 |"
    assert lines[2].startswith(paper)
    assert lines[3].startswith("| without the interaction graph | 1 | 0.800 | 0.700 | 0.800 | – | 0.600 |")
    header = next(line for line in lines if line.startswith("| variant (perfect boxes) |"))
    assert "crossing" in header and "parked" not in header  # no important objects: no AP, not 0
    assert "| 1.0 / 0.50 |" not in text and "| 1.00 / 0.50 |" in text  # epoch 20 of paper fold 0
    assert [r["variant"] for r in raw] == ["paper", "paper", "no-graph"]
    assert [r["pairs_ap11"] for r in raw] == [None, None, None]


def test_the_directional_pairs_column_is_the_mean_of_the_folds_tested_on_them(tmp_path: Path) -> None:
    write_fold(tmp_path, "pairwise", 0, perfect=0.9, detected=0.6, val=0.8)
    write_fold(tmp_path, "pairwise", 1, perfect=0.9, detected=0.6, val=0.8)
    write_fold(tmp_path, "pairwise", 2, perfect=0.9, detected=0.6, val=0.8)
    for fold, ap11 in ((0, 0.95), (2, 0.75)):  # fold 1 not tested on the pairs yet
        pairs = {"labelled": {"all": {"ap11": ap11}, "by_scenario": {}}, "proposals": {"all": {"ap11": ap11}}}
        (tmp_path / "pairwise" / f"fold{fold}.pairs.json").write_text(json.dumps(pairs))
    text, raw = ablation.tables(tmp_path, ["pairwise"])
    assert "| 0.900 / 0.900 / 0.900 | 0.850 ± 0.141 | 0.800 ± 0.000 |" in text.splitlines()[2]
    assert [r["pairs_ap11"] for r in raw] == [0.95, None, 0.75]


def test_no_reports_is_an_error(tmp_path: Path, capsys) -> None:
    assert ablation_table.main(["--runs", str(tmp_path)]) == 1
    assert "no test reports" in capsys.readouterr().err
