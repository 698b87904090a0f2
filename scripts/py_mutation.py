#!/usr/bin/env python3
"""Mutation testing of the Python core, in the manner of mutmut: plant one small bug at a time in
a module, run the tests that guard it, and count the bugs they catch.

  py_mutation.py [--module NAME ...] [--list] [--jobs N] [--survivors] [--resume] [--timeout 300]
                [--out .cache/py_mutants]

Each mutant changes one node of the module's syntax tree: a comparison (< and <=, > and >=,
== and !=, `is` and `is not`, `in` and `not in`), an arithmetic operator (+ and -, * and /, //
and /), `and` and `or`, a `not` dropped, a number (0 and 1, n and n + 1, x and 2x) or a
True/False swapped. The mutated module is written into a copy of scripts/, and pytest runs the
module's tests against that copy (`-o pythonpath=COPY`, first failure stops) in a child forked
from this process, which imported torch and the like once. A mutant is caught
when the tests fail, survives when they pass, and times out after --timeout seconds (counted as
caught, as cargo-mutants counts them). Docstrings and type annotations are not mutated.

Writes OUT/NAME.json (counts, and the survivors with their index and line) and prints a table per
module, so that each survivor gets a sharper test or a reason in docs/mutation.md. `--survivors`
runs again only the last full run's survivors (into OUT/NAME-survivors.json), after tests were
added; `--jobs N` tests N mutants at once, each in its own copy; `--resume` goes on with an
interrupted run (each outcome is appended to OUT/NAME.progress.jsonl as it comes, and kept while
the module's source and tests list are unchanged). Not part of CI: a module takes minutes to hours.
"""

from __future__ import annotations

import argparse
import ast
import copy
import hashlib
import importlib
import json
import os
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Target:
    module: str  # under scripts/
    tests: list[str]  # pytest arguments: the tests that guard it
    functions: tuple[str, ...] = ()  # only these functions and classes (empty: the whole module)


MODULES: dict[str, Target] = {
    "loss": Target("importance/training.py", ["tests/python/test_train.py", "tests/python/test_train_scale.py", "-k",
                   "hard_negative or keras or few_training_steps or mixed_precision"],
                   ("hard_negative_loss", "keras_decay", "kernel_parameters", "Trainer")),
    "metrics": Target("importance/metrics.py", ["tests/python/test_train.py", "-k", "ap or precision"]),
    "slots": Target("importance/dataset.py", ["tests/python/test_train.py", "tests/python/test_train_scale.py", "-k",
                    "missing or folds or group or slot or preprocessed"],
                    ("is_positive", "missed_important", "pack_slots", "fold_indices", "group_of", "group_folds",
                     "group_fold_indices", "preprocess")),
    # With the fixture models' regeneration: they are built by model.py's version-1 random init of
    # the tiny preset, so they pin its constants, which test_model.py takes from the module itself.
    "model": Target("importance/model.py", ["tests/python/test_model.py",
                    "tests/python/test_export.py::test_fixture_models_regenerate_identically"]),
    # Without the two paper-size tests (5 minutes a run here; they test model.py's random init at
    # paper size, and onnx_export.py has no path that depends on the preset) and with one graph
    # variant of five (the one with every option): the others differ only in model.py.
    "export": Target("importance/onnx_export.py", ["tests/python/test_export.py", "-k",
                     "not paper_ and not flags0 and not flags1 and not flags2 and not flags3"]),
    # The RPN proposal count (export.py detector --rpn-proposals, export.py proposals), added after
    # the export runs: its functions only, with the tests that name it.
    "proposals": Target("importance/onnx_export.py", ["tests/python/test_export.py", "-k",
                        "rpn or proposals or provenance_for_each"],
                        ("_rpn_cut", "refuse_overwriting", "check_proposal_count", "limit_rpn_proposals",
                         "build_detector")),
}  # fmt: skip

SWAPS: dict[type, type] = {
    ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq,
    ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In,
    ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Div,
    ast.And: ast.Or, ast.Or: ast.And,
}  # fmt: skip


@dataclass
class Mutant:
    index: int
    line: int
    change: str
    outcome: str = ""


def skipped_nodes(tree: ast.Module, functions: tuple[str, ...]) -> set[int]:
    """Docstrings and annotations (changing them changes no behaviour), and with `functions`
    everything outside those top-level functions and classes."""
    skip: set[int] = set()
    if functions:
        for statement in tree.body:
            if getattr(statement, "name", None) not in functions:
                skip.update(id(n) for n in ast.walk(statement))
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
        ):
            skip.update(id(n) for n in ast.walk(body[0]))
        for annotation in (getattr(node, "annotation", None), getattr(node, "returns", None)):
            if isinstance(annotation, ast.AST):
                skip.update(id(n) for n in ast.walk(annotation))
    return skip


def mutation_of(node: ast.AST) -> tuple[str, ast.AST] | None:
    """One mutation of `node` (a changed copy and a description), or None."""
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in SWAPS:
        new = copy.copy(node)
        new.ops = [SWAPS[type(node.ops[0])]()]
        return f"{type(node.ops[0]).__name__} -> {type(new.ops[0]).__name__}", new
    if isinstance(node, (ast.BinOp, ast.AugAssign)) and type(node.op) in SWAPS:
        new = copy.copy(node)
        new.op = SWAPS[type(node.op)]()
        return f"{type(node.op).__name__} -> {type(new.op).__name__}", new
    if isinstance(node, ast.BoolOp) and type(node.op) in SWAPS:
        new = copy.copy(node)
        new.op = SWAPS[type(node.op)]()
        return f"{type(node.op).__name__} -> {type(new.op).__name__}", new
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
        return "not dropped", node.operand
    if isinstance(node, ast.Constant) and type(node.value) is bool:
        return f"{node.value} -> {not node.value}", ast.Constant(not node.value)
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        value = node.value
        changed = 1 if value == 0 else (value + 1 if isinstance(value, int) else value * 2)
        return f"{value!r} -> {changed!r}", ast.Constant(changed)
    return None


class Planter(ast.NodeTransformer):
    """Counts the mutable nodes in walk order; replaces the `target`-th (None: only count)."""

    def __init__(self, skip: set[int], target: int | None) -> None:
        self.skip, self.target, self.count = skip, target, 0
        self.found: list[tuple[int, str]] = []

    def generic_visit(self, node: ast.AST) -> ast.AST:
        node = super().generic_visit(node)
        if id(node) in self.skip:
            return node
        mutated = mutation_of(node)
        if mutated is None:
            return node
        index = self.count
        self.count += 1
        self.found.append((getattr(node, "lineno", 0), mutated[0]))
        if index == self.target:
            return ast.copy_location(mutated[1], node)
        return node


def mutants_of(source: str, functions: tuple[str, ...] = ()) -> list[Mutant]:
    tree = ast.parse(source)
    planter = Planter(skipped_nodes(tree, functions), None)
    planter.visit(tree)
    return [Mutant(i, line, change) for i, (line, change) in enumerate(planter.found)]


def mutated_source(source: str, index: int, functions: tuple[str, ...] = ()) -> str:
    tree = ast.parse(source)
    tree = Planter(skipped_nodes(tree, functions), index).visit(tree)
    return ast.unparse(ast.fix_missing_locations(tree))


# Imported once here so that every test run, forked from this process, starts with them loaded
# (seconds a run otherwise); never the project's modules, which each run imports from its copy.
HEAVY_IMPORTS = ("numpy", "onnx", "onnxruntime", "pytest", "torch", "torchvision")


def start_pytest(args: list[str]) -> int:
    """Fork a child that runs pytest.main(args), its output discarded; returns the child's pid."""
    pid = os.fork()
    if pid == 0:  # the child: exits here, whatever happens
        code = 99
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            os.chdir(REPO)
            sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != REPO / "scripts"]
            import pytest

            code = int(pytest.main(args))
        finally:
            os._exit(code)
    return pid


def pytest_args(copy_dir: Path, target: Target) -> list[str]:
    return ["-x", "-q", "-p", "no:cacheprovider", "-o", f"pythonpath={copy_dir}", *target.tests]


@dataclass
class Run:
    """A mutant under test in one worker's copy of scripts/."""

    mutant: Mutant | None  # None: the unmutated baseline
    pid: int
    deadline: float


def run_all(
    target: Target, source: str, mutants: list[Mutant], jobs: int, timeout: float, name: str, progress: Path
) -> None:
    """Each mutant's outcome, `jobs` at a time, each worker in its own copy of scripts/; stops
    if the tests fail without a mutant. Outcome: caught, survived or timeout."""
    with tempfile.TemporaryDirectory() as tmp:
        copies = []
        for worker in range(jobs):
            copy_dir = Path(tmp) / str(worker) / "scripts"
            shutil.copytree(REPO / "scripts", copy_dir, ignore=shutil.ignore_patterns("__pycache__"))
            copies.append(copy_dir)
        key = run_key(source, target.tests)  # what the progress file's outcomes hold for
        queue: list[Mutant | None] = [None, *mutants]  # the baseline first, alone
        running: dict[int, Run] = {}  # worker -> its run
        done = 0

        def start(worker: int, mutant: Mutant | None) -> None:
            pid = start_pytest(pytest_args(copies[worker], target))
            running[worker] = Run(mutant, pid, time.monotonic() + timeout)

        def finish(run: Run, outcome: str) -> None:
            nonlocal done
            if run.mutant is None:
                if outcome != "survived":
                    raise SystemExit(f"py_mutation: {name}: the tests fail without any mutant")
                return
            run.mutant.outcome = outcome
            done += 1
            with progress.open("a") as handle:
                handle.write(json.dumps({"run": key, "index": run.mutant.index,
                                         "line": run.mutant.line, "change": run.mutant.change,
                                         "outcome": outcome}) + "\n")  # fmt: skip
            print(f"py_mutation: {name} {done}/{len(mutants)} (#{run.mutant.index}) line {run.mutant.line} "
                  f"{run.mutant.change}: {outcome}", file=sys.stderr, flush=True)  # fmt: skip

        while queue or running:
            baseline_running = any(run.mutant is None for run in running.values())
            for worker in range(jobs):
                if worker in running or not queue or baseline_running:
                    continue
                mutant = queue.pop(0)
                text = source if mutant is None else mutated_source(source, mutant.index, target.functions)
                (copies[worker] / target.module).write_text(text)
                start(worker, mutant)
                baseline_running = mutant is None
            time.sleep(0.05)
            for worker, run in list(running.items()):
                ended, status = os.waitpid(run.pid, os.WNOHANG)
                if not ended:
                    if time.monotonic() > run.deadline:
                        os.kill(run.pid, signal.SIGKILL)
                        os.waitpid(run.pid, 0)
                        del running[worker]
                        finish(run, "timeout")
                    continue
                del running[worker]
                finish(run, "caught" if os.waitstatus_to_exitcode(status) != 0 else "survived")


def run_module(
    name: str, timeout: float, out: Path, jobs: int, survivors_only: bool, resume: bool
) -> dict[str, object]:
    target_spec = MODULES[name]
    source = (REPO / "scripts" / target_spec.module).read_text()
    mutants = mutants_of(source, target_spec.functions)
    result_path = out / f"{name}.json"
    if survivors_only:
        mutants = survivors_of(result_path, mutants)
    out.mkdir(parents=True, exist_ok=True)
    progress = out / f"{name}{'-survivors' if survivors_only else ''}.progress.jsonl"
    todo = mutants
    if resume:
        todo = resumed(progress, source, target_spec.tests, mutants)
        print(f"py_mutation: {name}: {len(mutants) - len(todo)} outcomes taken from {progress}", file=sys.stderr)
    else:
        progress.unlink(missing_ok=True)
    started = time.perf_counter()
    run_all(target_spec, source, todo, jobs, timeout, name, progress)
    counts = {k: sum(m.outcome == k for m in mutants) for k in ("caught", "survived", "timeout")}
    survivors = [{"index": m.index, "line": m.line, "change": m.change} for m in mutants if m.outcome == "survived"]
    result = {"module": target_spec.module, "functions": list(target_spec.functions), "tests": target_spec.tests,
              "mutants": len(mutants), **counts, "minutes": round((time.perf_counter() - started) / 60, 1),
              "survivors": survivors}  # fmt: skip
    if survivors_only:
        result_path = out / f"{name}-survivors.json"
    result_path.write_text(json.dumps(result, indent=2) + "\n")
    progress.unlink(missing_ok=True)
    return result


def run_key(source: str, tests: list[str]) -> str:
    """What a progress file's outcomes hold for: the module's source and its guarding tests."""
    return hashlib.sha256((source + repr(tests)).encode()).hexdigest()


def resumed(progress: Path, source: str, tests: list[str], mutants: list[Mutant]) -> list[Mutant]:
    """Outcomes of an interrupted run of the same module source and tests, from its progress file,
    set on `mutants`; returns the mutants still to test."""
    key = run_key(source, tests)
    known: dict[tuple[int, int, str], str] = {}
    if progress.is_file():
        for text in progress.read_text().splitlines():
            try:
                entry = json.loads(text)
                if entry["run"] == key:
                    known[(entry["index"], entry["line"], entry["change"])] = entry["outcome"]
            except (ValueError, KeyError, TypeError):
                continue  # a line cut off by the interruption
    todo = []
    for mutant in mutants:
        outcome = known.get((mutant.index, mutant.line, mutant.change))
        if outcome is None:
            todo.append(mutant)
        else:
            mutant.outcome = outcome
    return todo


def survivors_of(result_path: Path, mutants: list[Mutant]) -> list[Mutant]:
    """The mutants that survived the module's last full run, found again by index, line and change."""
    if not result_path.is_file():
        raise SystemExit(f"py_mutation: {result_path}: no full run to take the survivors from")
    last = json.loads(result_path.read_text())
    again = []
    for survivor in last["survivors"]:
        index = survivor.get("index")
        mutant = mutants[index] if isinstance(index, int) and index < len(mutants) else None
        if mutant is None or (mutant.line, mutant.change) != (survivor["line"], survivor["change"]):
            raise SystemExit(f"py_mutation: {result_path}: survivor {survivor} is not in the module as it is now; "
                             "run the module in full")  # fmt: skip
        again.append(mutant)
    return again


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--module", action="append", choices=sorted(MODULES), help="default: all")
    parser.add_argument("--list", action="store_true", help="only list the mutants")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per test run")
    parser.add_argument("--out", type=Path, default=REPO / ".cache" / "py_mutants")
    parser.add_argument("--jobs", type=int, default=1, help="mutants tested at once (each in its own copy)")
    parser.add_argument(
        "--survivors",
        action="store_true",
        help="only the mutants that survived the last full run (into OUT/NAME-survivors.json)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the outcomes of an interrupted run of the same module source (OUT/NAME.progress.jsonl)",
    )
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    names = args.module or sorted(MODULES)
    if not args.list:
        for module in HEAVY_IMPORTS:
            importlib.import_module(module)
    if args.list:
        for name in names:
            spec = MODULES[name]
            for m in mutants_of((REPO / "scripts" / spec.module).read_text(), spec.functions):
                print(f"{name}\t{m.index}\tline {m.line}\t{m.change}")
        return 0
    print("| module | file | mutants | caught | survived | timeout | score |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for name in names:
        r = run_module(name, args.timeout, args.out, args.jobs, args.survivors, args.resume)
        killed = int(r["caught"]) + int(r["timeout"])  # type: ignore[call-overload]
        score = f"{100 * killed / int(r['mutants']):.0f}%" if r["mutants"] else "-"  # type: ignore[call-overload]
        print(f"| {name} | scripts/{r['module']} | {r['mutants']} | {r['caught']} | {r['survived']} | "
              f"{r['timeout']} | {score} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
