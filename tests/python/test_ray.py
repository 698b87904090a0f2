"""`python -m importance_cli.ray score-dataset` against `importance-cli batch` on the same clips: a
cluster of two nodes on this machine (`ray start --block`, separate temp dirs, loopback only) with a
worker SIGKILLed at a random point (seed printed), Ctrl-C, resume, a clip that kills its worker
twice, and the refusals before any work; a local run (the product as a user runs it, Ray
unpatched) that listens on the loopback only and stops on SIGTERM with whole lines. The cluster
is stopped by the PIDs the tests started (never `ray stop`, which ends every Ray process of the
machine). Every Ray process of the tests runs with a HOME of the tests' own and the auth token
they make there (`ray get-auth-token --generate`; Ray 2.61 refuses to start a cluster without
one), so nothing in the home folder counts.

Cost on 2 cores: 40 to 60 s when quiet before the loopback and SIGTERM test, which adds about a
quarter (the cluster's start, six runs of a few seconds each, and three runs on a local Ray
instance, whose start is about 7 s); 373 s at a load of 20 to 24."""

from __future__ import annotations

import ipaddress
import json
import os
import random
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

if os.environ.get("IMPORTANCE_CLI_REQUIRE_BINDINGS"):
    import importance_cli
else:
    importance_cli = pytest.importorskip("importance_cli", reason="the bindings are built by scripts/setup.sh")
pytest.importorskip("ray", reason="ray is in scripts/requirements.txt")

ROOT = Path(__file__).resolve().parents[2]
CLI = ROOT / "target" / "release" / "importance-cli"
# Ray turns 127.0.0.1 into the machine's address (services.resolve_ip_for_localhost, in `ray
# start` and `ray.init` alike, so its servers listen on every interface); undone here, so that the
# test cluster, its nodes and its drivers stay on the loopback.
LOOPBACK = "import ray._private.services as s; s.resolve_ip_for_localhost = lambda host: host; "
RAY = [
    sys.executable,
    "-c",
    LOOPBACK + "import sys; from ray.scripts.scripts import main; sys.argv[0] = 'ray'; sys.exit(main())",
]
SCORE_DATASET = [
    sys.executable,
    "-c",
    LOOPBACK + "import runpy; runpy.run_module('importance_cli.ray', run_name='__main__', alter_sys=True)",
    "score-dataset",
]
# The product as a user runs it, Ray unpatched: a local run must keep to the loopback by itself.
PRODUCT = [sys.executable, "-m", "importance_cli.ray", "score-dataset"]
MODELS = ROOT / "fixtures" / "models"
RECIPE = ROOT / "docs" / "many-machines.md"
MODEL_FLAGS = [
    "--importance-model",
    str(MODELS / "importance-tiny.onnx"),
    "--detector-model",
    str(MODELS / "detector-tiny.onnx"),
    # One thread per session: the same summation order in batch and in the workers.
    "--threads",
    "1",
]
# Completed by the `ray_home` fixture (HOME and RAY_AUTH_TOKEN_PATH) before any test runs.
ENV = {
    **{k: v for k, v in os.environ.items() if k not in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE")},
    "ORT_DYLIB_PATH": str(ROOT / ".ort" / "lib" / "libonnxruntime.so"),
    "RAY_USAGE_STATS_ENABLED": "0",
}


def recipe() -> list[list[str]]:
    """The `ray` commands of docs/many-machines.md's cluster recipe (its first `sh` block under
    `## A cluster`), split as the shell splits them, without the program: the token's, the
    head's, the other nodes'. The tests run these, so that the page cannot drift."""
    section = RECIPE.read_text().split("\n## A cluster\n", 1)[1]
    block = section.split("```sh\n", 1)[1].split("```", 1)[0]
    commands = [shlex.split(line)[1:] for line in block.splitlines() if line.startswith(".venv/bin/ray ")]
    shape = [(c[0], "--head" in c) for c in commands]
    assert shape == [("get-auth-token", False), ("start", True), ("start", False)], commands
    return commands


def on_this_machine(command: list[str], values: dict[str, str]) -> list[str]:
    """A recipe command with the values of `values`' options (`--port=6379` -> a free port,
    HEAD and NODE -> 127.0.0.1) in place of the page's; every other word as the page has it."""
    args = []
    for arg in command:
        key, eq, _ = arg.partition("=")
        args.append(f"{key}={values[key]}" if eq and key in values else arg)
    assert not [a for a in args if "HEAD" in a or "NODE" in a or "6379" in a], args
    return args


@pytest.fixture(scope="module", autouse=True)
def ray_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A home folder of the tests' own, with the cluster's auth token made in it by the recipe's
    first command (`ray get-auth-token --generate` writes ~/.ray/auth_token); every Ray process
    and driver of the tests gets HOME and RAY_AUTH_TOKEN_PATH pointing there."""
    home = tmp_path_factory.mktemp("home")
    made = subprocess.run(
        [*RAY, *recipe()[0]],
        env={**ENV, "HOME": str(home)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    token = home / ".ray" / "auth_token"
    assert made.returncode == 0 and token.is_file(), made.stderr
    assert token.stat().st_mode & 0o077 == 0, oct(token.stat().st_mode)  # a secret: the owner's only
    before = dict(ENV)
    ENV.update(HOME=str(home), RAY_AUTH_TOKEN_PATH=str(token))
    yield home
    ENV.clear()
    ENV.update(before)


def free_ports(n: int) -> list[int]:
    sockets = [socket.socket() for _ in range(n)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def descendants(pids: list[int]) -> set[int]:
    """Every process below `pids` (from /proc), so that nothing the tests started outlives them."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(entry.name))
    found: set[int] = set()
    todo = list(pids)
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def start_time(pid: int) -> str | None:
    """When the process `pid` started (/proc/PID/stat), to tell it from a later one of that PID."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[19]
    except OSError:
        return None


def listening(pids: set[int]) -> dict[int, list[str]]:
    """The TCP addresses each of `pids` listens on: its sockets (/proc/PID/fd) found by inode in
    /proc/net/tcp and tcp6 (state 0A, LISTEN)."""
    owner: dict[str, int] = {}
    for pid in pids:
        try:
            fds = list((Path("/proc") / str(pid) / "fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                owner[target[len("socket:[") : -1]] = pid
    found: dict[int, list[str]] = {}
    for table in ("tcp", "tcp6"):
        for row in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = row.split()
            if fields[3] == "0A" and fields[9] in owner:
                host, port = fields[1].split(":")
                # Each 32-bit word of the address is printed in the host's byte order.
                words = [bytes.fromhex(host[i : i + 8]) for i in range(0, len(host), 8)]
                raw = b"".join(w[::-1] if sys.byteorder == "little" else w for w in words)
                found.setdefault(owner[fields[9]], []).append(f"{ipaddress.ip_address(raw)} {int(port, 16)}")
    return found


def loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address.split()[0])
    mapped = getattr(ip, "ipv4_mapped", None)
    return ip.is_loopback or (mapped is not None and mapped.is_loopback)


def stop(processes: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM to the `ray start --block` processes we started (they stop their node), then
    SIGKILL for anything of theirs still there."""
    everything = {p.pid for p in processes} | descendants([p.pid for p in processes])
    for p in processes:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 15
    for p in processes:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for pid in everything | descendants([p.pid for p in processes]):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for p in processes:
        p.wait(timeout=10)


@dataclass
class Cluster:
    address: str
    processes: list[subprocess.Popen[bytes]]

    def listening(self) -> list[str]:
        """The TCP addresses the cluster's processes listen on."""
        pids = {p.pid for p in self.processes} | descendants([p.pid for p in self.processes])
        return [a for addresses in listening(pids).values() for a in addresses]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    """A head and a second node, one CPU each, on 127.0.0.1, started with the recipe's commands."""
    base = tmp_path_factory.mktemp("ray")
    # Ray's socket paths must stay short (108 bytes): temp dirs of their own below /tmp.
    temps = [Path(f"/tmp/rt-{os.getpid()}-{i}") for i in range(2)]
    port, *others = free_ports(15)
    worker_ports = 20000 + (os.getpid() % 400) * 100
    address = f"127.0.0.1:{port}"
    processes: list[subprocess.Popen[bytes]] = []

    values = {"--node-ip-address": "127.0.0.1", "--port": str(port), "--address": address, "--num-cpus": "1"}

    def node(i: int) -> list[str]:
        p = others[7 * i : 7 * i + 7]
        return [
            *RAY,
            *on_this_machine(recipe()[1 + i], values),
            # What two nodes on one machine need beside the page's words.
            *(["--include-dashboard=false"] if i == 0 else []),
            "--block",
            f"--temp-dir={temps[i]}",
            "--object-store-memory=80000000",
            "--disable-usage-stats",
            f"--node-manager-port={p[0]}",
            f"--object-manager-port={p[1]}",
            f"--metrics-export-port={p[2]}",
            f"--dashboard-agent-listen-port={p[3]}",
            f"--dashboard-agent-grpc-port={p[4]}",
            f"--runtime-env-agent-port={p[5]}",
            # Worker ports: 50 per node, in a range of this test run's own (by its pid).
            f"--min-worker-port={worker_ports + 50 * i}",
            f"--max-worker-port={worker_ports + 50 * i + 49}",
        ]

    try:
        processes.append(
            subprocess.Popen(node(0), env=ENV, stdout=open(base / "head.log", "wb"), stderr=subprocess.STDOUT)
        )
        # The second node joins once the head's GCS listens.
        deadline = time.monotonic() + 60
        while socket.socket().connect_ex(("127.0.0.1", port)) != 0:
            assert processes[0].poll() is None and time.monotonic() < deadline, (base / "head.log").read_text()
            time.sleep(0.2)
        processes.append(
            subprocess.Popen(
                node(1),
                env=ENV,
                stdout=open(base / "node.log", "wb"),
                stderr=subprocess.STDOUT,
            )
        )
        yield Cluster(address, processes)
    finally:
        stop(processes)
        for t in temps:
            shutil.rmtree(t, ignore_errors=True)


@pytest.fixture(scope="module")
def clips(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """24 clips (copies of the fixture clips, so each has its own record) and 2 that fail."""
    folder = tmp_path_factory.mktemp("clips")
    sources = ["textured.mp4", "index.mp4", "textured.mkv", "index.mkv"]
    for i in range(24):
        source = ROOT / "fixtures" / "clips" / sources[i % len(sources)]
        shutil.copy(source, folder / f"clip{i:02d}{source.suffix}")
    shutil.copy(ROOT / "fixtures" / "clips" / "truncated.mp4", folder / "broken.mp4")
    shutil.copy(ROOT / "fixtures" / "clips" / "short10.mp4", folder / "short.mp4")
    return folder


@pytest.fixture(scope="module")
def batch_lines(clips: Path, tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    out = tmp_path_factory.mktemp("batch") / "batch.jsonl"
    run = subprocess.run(
        [str(CLI), "batch", str(clips), "--out", str(out), "--quiet", *MODEL_FLAGS],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 1, run.stderr  # the two failing clips
    return sorted(out.read_text().splitlines())


class Driver:
    """score-dataset in a process of its own, its stderr read as it comes."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None, command: list[str] = SCORE_DATASET) -> None:
        self.process = subprocess.Popen(
            [*command, *args, *MODEL_FLAGS],
            env=env or ENV,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.lines.append(line.rstrip("\n"))

    def pids(self, timeout: float = 120) -> list[int]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.lines:
                if "workers ready" in line:
                    return [int(p) for p in line.rsplit("(pids ", 1)[1].rstrip(")").split()]
            assert self.process.poll() is None, "\n".join(self.lines)
            time.sleep(0.02)
        raise AssertionError("\n".join(self.lines))

    def wait(self, timeout: float = 300) -> int:
        code = self.process.wait(timeout=timeout)
        self.reader.join(timeout=10)
        return code


def lines_of(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


def wait_for_lines(path: Path, n: int, driver: Driver, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while lines_of(path) < n:
        assert driver.process.poll() is None, "\n".join(driver.lines)
        assert time.monotonic() < deadline, "\n".join(driver.lines)
        time.sleep(0.005)


def records(path: Path) -> list[dict]:
    text = path.read_text()
    assert text.endswith("\n")
    return [json.loads(line) for line in text.splitlines()]


def test_a_cluster_run_with_a_killed_worker_equals_batch(
    cluster: Cluster, clips: Path, batch_lines: list[str], tmp_path: Path
) -> None:
    seed = int(os.environ.get("IMPORTANCE_CLI_RAY_SEED", random.randrange(1 << 30)))
    print(f"seed {seed} (IMPORTANCE_CLI_RAY_SEED={seed} repeats this run)")
    rng = random.Random(seed)
    out = tmp_path / "ray.jsonl"
    driver = Driver([str(clips), "--out", str(out), "--workers", "2", "--address", cluster.address])
    pids = driver.pids()
    victim, after = rng.choice(pids), rng.randrange(1, 12)
    wait_for_lines(out, after, driver)
    os.kill(victim, signal.SIGKILL)
    print(f"killed worker {victim} after {lines_of(out)} records")
    code = driver.wait()
    log = "\n".join(driver.lines)
    assert code == 1, log  # the two failing clips, as batch
    assert f"worker {victim} died while scoring" in log or lines_of(out) == len(batch_lines), log
    names = [r["clip"] for r in records(out)]
    assert len(names) == len(set(names)) == 26, log  # exactly one record per clip
    assert sorted(out.read_text().splitlines()) == batch_lines
    # Loopback only: every server of the cluster listens on 127.0.0.1.
    addresses = cluster.listening()
    assert addresses and all(loopback(a) for a in addresses), addresses
    assert out.read_text().splitlines() == sorted(
        out.read_text().splitlines(), key=lambda line: json.loads(line)["clip"]
    )


def test_ctrl_c_leaves_whole_lines_and_a_rerun_finishes(
    cluster: Cluster, clips: Path, batch_lines: list[str], tmp_path: Path
) -> None:
    out = tmp_path / "ray.jsonl"
    driver = Driver([str(clips), "--out", str(out), "--workers", "2", "--address", cluster.address])
    driver.pids()
    wait_for_lines(out, 5, driver)
    driver.process.send_signal(signal.SIGINT)
    code = driver.wait()
    assert code == 130, "\n".join(driver.lines)
    done = records(out)  # every line whole
    assert 5 <= len(done) < 26
    rerun = Driver([str(clips), "--out", str(out), "--workers", "2", "--address", cluster.address])
    assert rerun.wait() == 1, "\n".join(rerun.lines)
    assert f"{len([r for r in done if 'error' not in r])} skipped" in rerun.lines[-1]
    assert sorted(out.read_text().splitlines()) == batch_lines


def test_refusals_come_before_any_work(cluster: Cluster, clips: Path, tmp_path: Path) -> None:
    # An output folder that is a file: batch's refusal and exit code, nothing created or changed.
    blocker = tmp_path / "results"
    blocker.write_text("mine\n")
    ours = subprocess.run(
        [sys.executable, "-m", "importance_cli.ray", "score-dataset", str(clips), "--out", str(blocker / "o.jsonl")],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=60,
    )
    theirs = subprocess.run(
        [str(CLI), "batch", str(clips), "--out", str(blocker / "o.jsonl"), *MODEL_FLAGS],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert ours.returncode == theirs.returncode != 0
    assert ours.stderr.strip().splitlines() == [
        theirs.stderr.strip().splitlines()[-1].replace("importance-cli: ", "importance_cli.ray: ")
    ]
    assert blocker.read_text() == "mine\n" and sorted(os.listdir(tmp_path)) == ["results"]
    # A missing clip given as an INPUT: batch's usage error, pointing to this program's help.
    missing = Driver([str(tmp_path / "none.mp4"), "--out", str(tmp_path / "o.jsonl")])
    assert missing.wait() == 2
    batch = subprocess.run(
        [str(CLI), "batch", str(tmp_path / "none.mp4"), "--out", str(tmp_path / "o.jsonl")],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert batch.returncode == 2
    assert missing.lines == [
        batch.stderr.strip()
        .replace("importance-cli: ", "importance_cli.ray: ")
        .replace("(see importance-cli batch --help)", "(see python -m importance_cli.ray score-dataset --help)")
    ]
    # A broken model: the CLI's message once, exit 4, no output.
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"not a model")
    flags = [str(clips), "--out", str(tmp_path / "o.jsonl"), "--address", cluster.address, "--quiet"]
    run = subprocess.run(
        [*SCORE_DATASET, *flags, "--importance-model", str(broken)],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=120,
    )
    cli = subprocess.run(
        [str(CLI), "score", str(clips / "clip00.mp4"), "--importance-model", str(broken)],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == cli.returncode == 4, run.stderr
    assert run.stderr.strip().splitlines() == [cli.stderr.strip().replace("importance-cli: ", "importance_cli.ray: ")]
    assert not (tmp_path / "o.jsonl").exists()


def test_a_local_run_turns_a_clip_that_kills_its_worker_twice_into_an_error_record(
    clips: Path, batch_lines: list[str], tmp_path: Path
) -> None:
    out = tmp_path / "ray.jsonl"
    victim = str(clips / "clip03.mkv")
    env = {**ENV, "IMPORTANCE_CLI_RAY_TEST_CRASH": victim}
    driver = Driver([str(clips), "--out", str(out), "--workers", "2"], env=env, command=PRODUCT)
    assert driver.wait() == 1
    log = "\n".join(driver.lines)
    assert log.count(f"died while scoring {victim}") == 2, log
    by_clip = {r["clip"]: r for r in records(out)}
    assert len(by_clip) == 26 and len(out.read_text().splitlines()) == 26
    assert by_clip[victim]["error"]["stage"] == "worker"
    assert "died 2 times" in by_clip[victim]["error"]["message"]
    expected = {json.loads(line)["clip"]: line for line in batch_lines}
    for line in out.read_text().splitlines():
        clip = json.loads(line)["clip"]
        assert clip == victim or line == expected[clip]
    # The rerun without the crash scores it (and the two bad clips again), skipping the rest.
    rerun = Driver([str(clips), "--out", str(out), "--workers", "2"], command=PRODUCT)
    assert rerun.wait() == 1
    assert rerun.lines[-1].startswith("importance_cli.ray: 1 scored, 2 failed, 23 skipped"), rerun.lines
    assert sorted(out.read_text().splitlines()) == batch_lines


def test_a_local_run_listens_on_the_loopback_only_and_sigterm_leaves_whole_lines(
    cluster: Cluster, clips: Path, batch_lines: list[str], tmp_path: Path
) -> None:
    out = tmp_path / "ray.jsonl"
    driver = Driver([str(clips), "--out", str(out), "--workers", "2"], command=PRODUCT)
    workers = driver.pids()
    wait_for_lines(out, 3, driver)
    # A worker stopped: the run cannot end on its own before the SIGTERM, however fast it goes.
    os.kill(workers[0], signal.SIGSTOP)
    tree = {pid: start_time(pid) for pid in {driver.process.pid} | descendants([driver.process.pid])}
    try:
        # The instance (GCS, raylet, agents) and both workers, all up now: every listening
        # socket of the run's processes on the loopback.
        sockets = listening(set(tree))
        driver.process.send_signal(signal.SIGTERM)
        code = driver.wait(timeout=120)
    finally:
        # Whatever of the run is left (nothing, when its shutdown worked), by the PIDs it had.
        for pid, start in tree.items():
            if start is not None and start_time(pid) == start:
                os.kill(pid, signal.SIGKILL)
        driver.process.wait(timeout=10)
    log = "\n".join(driver.lines)
    assert set(workers) <= set(sockets), (workers, sockets)
    outside = {pid: a for pid, addresses in sockets.items() for a in addresses if not loopback(a)}
    assert not outside, (outside, sockets)
    # SIGTERM: batch's exit code, whole lines only, and a rerun (on the cluster) that finishes.
    assert code == 143, log
    assert driver.lines[-1].endswith("(interrupted)"), log
    done = records(out)
    assert 3 <= len(done) < 26
    rerun = Driver([str(clips), "--out", str(out), "--workers", "2", "--address", cluster.address])
    assert rerun.wait() == 1, "\n".join(rerun.lines)
    assert f"{len([r for r in done if 'error' not in r])} skipped" in rerun.lines[-1]
    assert sorted(out.read_text().splitlines()) == batch_lines
