"""Score a data set of clips on a Ray cluster: `python -m importance_cli.ray score-dataset`.

    python -m importance_cli.ray score-dataset CLIPS... --out FILE --workers N [--address ADDR]

CLIPS are batch's INPUTs (clips, directories, globs, list files). Each of N Ray actors holds one
`Scorer` (models loaded once per worker) and scores one clip at a time; the driver writes each
record as it arrives, one whole line per write, to one JSON Lines file whose content is what
`importance-cli batch CLIPS --out FILE` writes (the same lines; in natural order of the clips
once every clip has its record). The output is batch's in every respect, by batch's own code
(`_native.BatchOutput`): failed clips are error records, a re-run resumes (clips recorded with
the same models and unchanged are skipped; records of other models are refused), and the file is
locked against a second writer, a batch included.

Faults: a worker that dies (SIGKILL, a crash, out of memory) loses nothing: its clip goes back
to the queue and a new worker takes its place; a clip whose scoring killed a worker twice gets an
error record (stage `worker`) instead. Nothing is written twice: only the driver writes, and a
clip's line is written once, when its result arrives. Ctrl-C (or SIGTERM) stops with whole lines
only (exit 130 or 143); the next run resumes.

Without `--address` a local Ray instance is started (and stopped at the end), listening on
127.0.0.1 only; docs/many-machines.md describes a cluster run.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import logging
import os
import re
import signal
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import importance_cli
from importance_cli import _native

PROG = "importance_cli.ray"
# Where a usage error points, as the CLI's `(see importance-cli batch --help)` does.
HELP = f"python -m {PROG} score-dataset --help"
# Test hook: clip names (comma-separated) whose scoring kills the worker (SIGKILL).
CRASH_ENV = "IMPORTANCE_CLI_RAY_TEST_CRASH"
# Variables the workers need to find what the driver finds (on a cluster they do not inherit it).
PASSED_ENV = ("ORT_DYLIB_PATH", "OPENVINO_LIB_DIR", "IMPORTANCE_CLI_MODELS", "XDG_CACHE_HOME")
# 0: Ray's single-machine mode (ray_constants.ENABLE_RAY_CLUSTER), whose node address is 127.0.0.1.
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def say(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


def usage(message: str) -> str:
    """A usage error's line as the CLI's (`usage: …`), ending with this program's help in place of
    the one the library's message names."""
    rest = re.sub(r" \(see [^()]*\)$", "", message.removeprefix("usage: "))
    return f"usage: {rest} (see {HELP})"


def refusal(error: importance_cli.ImportanceError) -> str:
    """The one line for an error before any work: a usage error's ending this program's help."""
    return usage(str(error)) if isinstance(error, importance_cli.UsageError) else str(error)


class Stopped(Exception):
    """SIGTERM, handled like Ctrl-C."""


@dataclass
class Summary:
    scored: int = 0
    failed: int = 0
    skipped: int = 0
    left: int = 0
    interrupted: int | None = None
    crashes: int = 0
    elapsed_s: float = 0.0
    # From the first clip sent to the last record written (the workers already started).
    scoring_s: float = 0.0

    def line(self) -> str:
        text = f"{self.scored} scored, {self.failed} failed, {self.skipped} skipped in {self.elapsed_s:.1f} s"
        done = self.scored + self.failed
        if done:
            text += f" ({done / max(self.scoring_s, 1e-9):.1f} clips/s once the workers were ready)"
        if self.crashes:
            text += f", {self.crashes} worker{'s' if self.crashes != 1 else ''} lost and replaced"
        if self.left:
            text += f", {self.left} not reached"
        if self.interrupted is not None:
            text += " (interrupted)"
        return text

    def exit_code(self) -> int:
        if self.interrupted is not None:
            return self.interrupted
        return 1 if self.failed else 0


@dataclass
class Options:
    inputs: list[str]
    out: str
    workers: int = 2
    address: str | None = None
    scorer: dict[str, Any] = field(default_factory=dict)
    frame: int | None = None
    cpus_per_worker: float = 1.0
    crash_limit: int = 2
    quiet: bool = False
    temp_dir: str | None = None


# The record schema of importance-cli batch (report::json::SCHEMA_VERSION; 2 added `track_id`).
SCHEMA_VERSION = 2


def worker_error_line(name: str, crashes: int) -> str:
    """Batch's error record for a clip that killed its worker `crashes` times."""
    record = {
        "schema_version": SCHEMA_VERSION,
        "clip": name,
        "error": {
            "stage": "worker",
            "message": f"{name}: the worker scoring it died {crashes} times (killed, crashed or out of memory); "
            "not retried",
        },
    }
    return json.dumps(record, ensure_ascii=False, separators=(",", ":"))


def task_error_line(name: str, error: BaseException) -> str:
    cause = str(error).strip().splitlines()[-1] if str(error).strip() else type(error).__name__
    record = {
        "schema_version": SCHEMA_VERSION,
        "clip": name,
        "error": {"stage": "internal", "message": f"{name}: {cause}"},
    }
    return json.dumps(record, ensure_ascii=False, separators=(",", ":"))


class Progress:
    """A line on stderr every few seconds (and per failure), as batch's bar would say it."""

    def __init__(self, total: int, quiet: bool) -> None:
        self.total, self.quiet = total, quiet
        self.done = self.failed = 0
        self.started = self.last = time.monotonic()

    def record(self, name: str, line: str) -> bool:
        """Count a written line; returns whether it is an error record."""
        self.done += 1
        error = json.loads(line).get("error")
        failed = error is not None
        if failed:
            self.failed += 1
            if not self.quiet:
                say(f"{error['stage']}: {error['message']}")
        now = time.monotonic()
        if not self.quiet and (now - self.last >= 2.0 or self.done == self.total):
            self.last = now
            rate = self.done / max(now - self.started, 1e-9)
            say(f"{self.done}/{self.total} clips ({self.failed} failed), {rate:.1f} clips/s")
        return failed


def _import_ray(local: bool) -> Any:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if local:
        # Ray's single-machine mode (its default on macOS and Windows): the node's address is the
        # loopback, so the local instance's servers (GCS, raylet, agents, workers) listen on
        # 127.0.0.1 only. On Linux Ray would otherwise take the machine's address and listen on
        # every interface. Read once, when Ray is imported; the instance's processes inherit it.
        os.environ[LOCAL_ONLY_ENV] = "0"
    try:
        import ray
    except ImportError as e:  # pragma: no cover - ray is in scripts/requirements.txt
        error = importance_cli.UsageError(usage(f"settings: Ray is not installed ({e}); pip install ray"))
        error.stage, error.exit_code = "settings", 2
        raise error from e
    return ray


class Pool:
    """N actors, one clip each at a time; a dead one is replaced."""

    def __init__(self, ray: Any, options: Options, crash_on: list[str]) -> None:
        from importance_cli._ray_worker import ClipScorer

        self.ray = ray
        self.options = options
        self.crash_on = crash_on
        self.actor_class = ray.remote(num_cpus=options.cpus_per_worker, max_restarts=0, max_task_retries=0)(ClipScorer)
        self.pids: dict[int, int] = {}

    def start(self) -> Any:
        return self.actor_class.remote(self.options.scorer, os.getcwd(), self.crash_on)

    def ready(self, actors: list[Any]) -> list[dict[str, Any]]:
        infos = self.ray.get([a.ready.remote() for a in actors])
        for actor, info in zip(actors, infos, strict=True):
            self.pids[id(actor)] = info["pid"]
        return infos


def refuse(info: dict[str, Any]) -> int:
    say(usage(info["error"]) if info.get("kind") == "UsageError" else info["error"])
    return int(info.get("exit_code", 1))


def run(options: Options) -> int:
    """score-dataset from end to end; returns the exit code (batch's)."""
    started = time.monotonic()
    try:
        output = _native.BatchOutput(options.inputs, options.out)
    except importance_cli.ImportanceError as e:
        say(refusal(e))
        return getattr(e, "exit_code", 2)
    names = output.clips()
    local = options.address is None
    try:
        ray = _import_ray(local)
    except importance_cli.UsageError as e:
        output.close()
        say(str(e))
        return 2
    summary = Summary()
    stop_code: list[int] = []

    def on_term(signum: int, _frame: object) -> None:
        stop_code.append(143)
        raise Stopped

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        env = {k: os.environ[k] for k in PASSED_ENV if k in os.environ}
        init: dict[str, Any] = {
            "address": options.address,
            "logging_level": logging.WARNING,
            "log_to_driver": False,
            "runtime_env": {"env_vars": env} if env else None,
        }
        if local:
            init.update(
                num_cpus=max(1, int(round(options.workers * options.cpus_per_worker))),
                include_dashboard=False,
                object_store_memory=100 * 1024 * 1024,
                _temp_dir=options.temp_dir,
            )
        ray.init(**{k: v for k, v in init.items() if v is not None or k == "address"})
        # ray.init puts its own SIGTERM handlers in place (Python's, and the core worker's fatal
        # signal handler, which aborts the process): ours again, for exit 143 with whole lines.
        signal.signal(signal.SIGTERM, on_term)
        node_ip = ray.util.get_node_ip_address()
        if local and not ipaddress.ip_address(node_ip).is_loopback:
            # Ray imported before run() could choose its single-machine mode: refused, not exposed.
            output.close()
            say(
                usage(
                    f"settings: the local Ray instance took the address {node_ip}, not the loopback; "
                    f"set {LOCAL_ONLY_ENV}=0 before Ray is imported"
                )
            )
            return 2
        crash_on = [c for c in os.environ.get(CRASH_ENV, "").split(",") if c]
        pool = Pool(ray, options, crash_on)
        actors = [pool.start() for _ in range(options.workers)]
        infos = pool.ready(actors)
        for info in infos:
            if "error" in info:
                output.close()
                return refuse(info)
        first = infos[0]
        for line in first["warnings"]:
            say(f"warning: {line}")
        for line in first["notes"]:
            say(f"note: {line}")
        if not options.quiet:
            pids = " ".join(str(i["pid"]) for i in infos)
            say(f"{len(actors)} workers ready in {time.monotonic() - started:.1f} s (pids {pids})")
        try:
            todo = output.plan(first["models_json"], first["threshold"])
        except importance_cli.ImportanceError as e:
            output.close()
            say(refusal(e))
            return getattr(e, "exit_code", 2)
        summary.skipped = output.skipped
        summary = dispatch(ray, pool, actors, output, names, todo, options, summary, stop_code)
        if summary.interrupted is None and summary.left == 0:
            output.finish()
        else:
            output.close()
    except (KeyboardInterrupt, Stopped):
        # Only between writes: a line is written whole (the write runs without the GIL).
        output.close()
        summary.interrupted = stop_code[0] if stop_code else 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        if ray.is_initialized():
            ray.shutdown()
    summary.elapsed_s = time.monotonic() - started
    if not options.quiet:
        say(summary.line())
    return summary.exit_code()


def dispatch(
    ray: Any,
    pool: Pool,
    actors: list[Any],
    output: Any,
    names: list[str],
    todo: list[int],
    options: Options,
    summary: Summary,
    stop_code: list[int],
) -> Summary:
    queue: deque[int] = deque(todo)
    crashes: dict[int, int] = {}
    idle = list(actors)
    # ref -> (actor, clip index) for running clips; ref -> actor for workers being started.
    running: dict[Any, tuple[Any, int]] = {}
    starting: dict[Any, Any] = {}
    progress = Progress(len(todo), options.quiet)
    started = time.monotonic()
    try:
        while queue or running:
            while idle and queue:
                actor, i = idle.pop(), queue.popleft()
                running[actor.score.remote(i, names[i], options.frame)] = (actor, i)
            if not running and not starting:
                break
            ready, _ = ray.wait([*running, *starting], num_returns=1)
            ref = ready[0]
            if ref in starting:
                actor = starting.pop(ref)
                try:
                    info = ray.get(ref)
                except ray.exceptions.RayActorError:
                    # The new worker died before it was ready: start yet another.
                    actor = pool.start()
                    starting[actor.ready.remote()] = actor
                    continue
                if "error" in info:
                    raise RuntimeError(info["error"])
                pool.pids[id(actor)] = info["pid"]
                idle.append(actor)
                continue
            actor, i = running.pop(ref)
            try:
                _, line = ray.get(ref)
            except ray.exceptions.RayActorError:
                summary.crashes += 1
                crashes[i] = crashes.get(i, 0) + 1
                if not options.quiet:
                    say(f"worker {pool.pids.get(id(actor), '?')} died while scoring {names[i]}; starting another")
                ray.kill(actor, no_restart=True)
                replacement = pool.start()
                starting[replacement.ready.remote()] = replacement
                if crashes[i] >= options.crash_limit:
                    line = worker_error_line(names[i], crashes[i])
                else:
                    queue.appendleft(i)
                    continue
            except ray.exceptions.RayTaskError as e:
                line = task_error_line(names[i], e)
                idle.append(actor)
            else:
                idle.append(actor)
            output.write(i, line)
            if progress.record(names[i], line):
                summary.failed += 1
            else:
                summary.scored += 1
    finally:
        summary.scoring_s = time.monotonic() - started
        summary.left = len(todo) - summary.scored - summary.failed
        for actor in [*idle, *(a for a, _ in running.values()), *starting.values()]:
            ray.kill(actor, no_restart=True)
    return summary


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"python -m {PROG}", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser(
        "score-dataset",
        help="score clips on a Ray cluster into one JSON Lines file (batch's records)",
        description="Score CLIPS (batch's INPUTs: clips, directories, globs, list files) on Ray workers, one Scorer "
        "per worker, into one JSON Lines file with the records `importance-cli batch` writes; resumable.",
    )
    s.add_argument("clips", nargs="+", metavar="CLIPS", help="clips, directories, globs or list files")
    s.add_argument("--out", required=True, metavar="FILE", help="the JSON Lines output (resumed if it exists)")
    s.add_argument("--workers", type=int, default=2, metavar="N", help="Ray actors, one Scorer each (default 2)")
    s.add_argument("--address", metavar="ADDR", help="a running cluster (ray start's address); default: a local one")
    s.add_argument("--cpus-per-worker", type=float, default=1.0, metavar="C", help="Ray CPUs per actor (default 1)")
    s.add_argument("--temp-dir", metavar="DIR", help="the local Ray instance's temporary folder")
    s.add_argument("--quiet", action="store_true", help="no progress, failure or summary lines")
    g = s.add_argument_group("the CLI's scoring options")
    g.add_argument("--importance-model", metavar="FILE")
    g.add_argument("--detector-model", metavar="FILE")
    g.add_argument("--proposals", metavar="FILE")
    g.add_argument("--models", default="road", choices=["road", "synth"])
    g.add_argument("--backend", default="ort", choices=["ort", "openvino"])
    g.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "int8"])
    g.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="threads per session (default: the runtime's; the count changes the last digits of the scores, so "
        "compare with a batch of the same --threads)",
    )
    g.add_argument("--threshold", type=float)
    g.add_argument("--detector-threshold", type=float)
    g.add_argument("--frame", type=int, metavar="K")
    g.add_argument("--pad-short", action="store_true")
    g.add_argument("--no-cache", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.workers < 1:
        say(usage("--workers must be at least 1"))
        return 2
    scorer = {
        "importance_model": args.importance_model,
        "detector_model": args.detector_model,
        "proposals": args.proposals,
        "models": args.models,
        "backend": args.backend,
        "precision": args.precision,
        "threads": args.threads,
        "threshold": args.threshold,
        "detector_threshold": args.detector_threshold,
        "pad_short": args.pad_short,
        "no_cache": args.no_cache,
    }
    options = Options(
        inputs=args.clips,
        out=args.out,
        workers=args.workers,
        address=args.address,
        scorer=scorer,
        frame=args.frame,
        cpus_per_worker=args.cpus_per_worker,
        quiet=args.quiet,
        temp_dir=args.temp_dir,
    )
    return run(options)


if __name__ == "__main__":
    sys.exit(main())
