"""One grid, three ways to run it: the process pool, a local Ray, and separate ``--cells`` processes give
the same ledgers value for value; per-cell locks; a Ray worker killed in the middle of a step."""

from __future__ import annotations

import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from active.cells import CellInUse, cell_lock, cell_lock_path, parse_cells
from active.grid import RunInUse, run_lock
from active.locks import busy_holder, read_holder
from frustal.cli import main

from .test_cli import TINY

STRATEGIES = "random,mc-mi,ensemble-entropy"
CELLS = ["random__r0", "mc-mi__r0", "ensemble-entropy__r0"]
GRID = ["--setting", "perfect", "--profile", "smoke", "--strategies", STRATEGIES, "--repeats", "1",
        "--threads", "1", "--quiet", *TINY, "--set", "loop.steps=3"]  # fmt: skip
#: what a ledger or the reference records about the clock, not about the computation
TIMING = {"train_seconds", "score_seconds", "finished_at"}

try:
    import ray  # noqa: F401

    HAVE_RAY = True
except ImportError:
    HAVE_RAY = False
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason="Ray is not installed (pip install 'frustal[ray]')")


def ledger_values(path: Path) -> dict[str, list]:
    """Every table of a ledger, rows sorted, timing columns left out."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        out = {}
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")]
        for t in sorted(tables):
            cur = con.execute(f"SELECT * FROM {t}")
            cols = [d[0] for d in cur.description]
            keep = [i for i, c in enumerate(cols) if c not in TIMING]
            out[t] = sorted(tuple(row[i] for i in keep) for row in cur.fetchall())
        return out
    finally:
        con.close()


def _finished_at(path: Path) -> list[tuple[int, str]]:
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return con.execute("SELECT step, finished_at FROM steps ORDER BY step").fetchall()
    finally:
        con.close()


def run_values(run: Path) -> dict[str, object]:
    """Each cell's ledger values and the reference's metrics (its training time aside)."""
    out: dict[str, object] = {c: ledger_values(run / "ledgers" / f"{c}.sqlite") for c in CELLS}
    full = json.loads((run / "full" / "metrics.json").read_text())
    full.pop("train_seconds")
    out["full"] = full
    return out


def _cli(*args: str) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "frustal", *args], env=env, stderr=subprocess.PIPE, text=True
    )


@pytest.fixture(scope="module")
def pool_grid(tmp_path_factory, tiny_stores) -> dict[str, object]:
    """The smoke grid on the process pool (2 workers, 1 thread each): the values every other way must give."""
    run = tmp_path_factory.mktemp("pool") / "run"
    stores = str(tiny_stores["pool"].parent)
    assert main(["active", str(run), "--stores", stores, *GRID, "--workers", "2", "--executor", "pool"]) == 0
    return run_values(run)


def test_parse_cells():
    strategies = ["random", "mc-mi"]
    assert parse_cells("random/0, mc-mi/1,full,random/0", strategies, 2) == [
        ("random", 0),
        ("mc-mi", 1),
        ("full", 0),
    ]
    for bad in ("random/2", "badge/0", "random", "random/x", ","):
        with pytest.raises(ValueError, match="--cells"):
            parse_cells(bad, strategies, 2)


def test_cell_locks_name_the_cell_and_their_holder(tmp_path):
    run = tmp_path / "run"
    with cell_lock(run, ("random", 0)):
        assert read_holder(cell_lock_path(run, ("random", 0))) == f"{socket.gethostname()} pid {os.getpid()}"
        with pytest.raises(CellInUse, match=rf"cell random/0 is being run by .* pid {os.getpid()}"):
            with cell_lock(run, ("random", 0)):
                pass
        with cell_lock(run, ("random", 1)):  # another cell of the same run: free
            pass
        assert busy_holder(cell_lock_path(run, ("random", 1))) is None
    with cell_lock(run, ("random", 0)):  # released on exit
        pass
    with run_lock(run):
        with pytest.raises(RunInUse, match="another frustal active is preparing it"):
            with run_lock(run, wait=0.3):
                pass


def test_a_killed_holder_leaves_no_lock(tmp_path):
    run = tmp_path / "run"
    code = (
        "import sys, time; from active.cells import cell_lock\n"
        f"with cell_lock({str(run)!r}, ('random', 0)):\n    print('HELD', flush=True); time.sleep(60)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "HELD"
        with pytest.raises(CellInUse, match=f"pid {p.pid}"):
            with cell_lock(run, ("random", 0)):
                pass
    finally:
        p.kill()
        p.wait()
    with cell_lock(run, ("random", 0)):  # kill -9 of the holder: the kernel dropped its lock
        pass


def test_without_flock_an_owner_marker_stands_in(tmp_path, monkeypatch):
    """A file system without locks: the O_EXCL marker refuses a live holder and clears a dead one of this
    host."""
    import errno
    import fcntl

    import active.locks as locks

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(locks.fcntl, "flock", no_flock)
    assert fcntl.flock is no_flock
    run = tmp_path / "run"
    marker = Path(f"{cell_lock_path(run, ('random', 0))}.owner")
    with cell_lock(run, ("random", 0)):
        assert marker.read_text() == f"{socket.gethostname()} pid {os.getpid()}"
        with pytest.raises(CellInUse, match="random/0 .*owner"):
            with cell_lock(run, ("random", 0)):
                pass
        assert busy_holder(cell_lock_path(run, ("random", 0))).startswith(socket.gethostname())
    assert not marker.exists() and busy_holder(cell_lock_path(run, ("random", 0))) is None
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    marker.write_text(f"{socket.gethostname()} pid {dead.pid}")  # a holder killed before it removed it
    with cell_lock(run, ("random", 0)):
        pass
    marker.write_text(f"another-host pid {os.getpid()}")  # another host's holder: cannot be seen dead
    with pytest.raises(CellInUse, match="another-host"):
        with cell_lock(run, ("random", 0)):
            pass


@pytest.mark.slow
def test_separate_cells_processes_equal_the_pool_and_refuse_a_running_cell(
    tmp_path, tiny_stores, pool_grid, capsys
):
    """--prepare-only, then two --cells processes at once on different cells: both finish, a third on a
    running cell is refused naming it, and the ledgers equal the pool's grid."""
    run = tmp_path / "run"
    stores = str(tiny_stores["pool"].parent)
    assert main(["active", str(run), "--stores", stores, *GRID, "--prepare-only"]) == 0
    assert (run / "run.json").is_file() and not (run / "ledgers").exists()
    slow = _cli(
        "active", str(run), "--cells", "ensemble-entropy/0", "--workers", "1", "--threads", "1", "--quiet"
    )
    rest = _cli("active", str(run), "--cells", "random/0,mc-mi/0,full", "--threads", "1", "--quiet")
    try:
        lock = cell_lock_path(run, ("ensemble-entropy", 0))
        deadline = time.monotonic() + 120
        while busy_holder(lock) != f"{socket.gethostname()} pid {slow.pid}":
            assert slow.poll() is None and time.monotonic() < deadline, slow.stderr.read()
            time.sleep(0.05)
        capsys.readouterr()
        assert main(["active", str(run), "--cells", "ensemble-entropy/0", "--quiet"]) == 1
        err = capsys.readouterr().err
        assert slow.poll() is None  # it was running while the third was refused
        assert "ensemble-entropy/0" in err and f"pid {slow.pid}" in err
    finally:
        assert slow.wait(300) == 0, slow.stderr.read()
        assert rest.wait(300) == 0, rest.stderr.read()
    assert run_values(run) == pool_grid
    # `frustal report RUN` reads the finished cells
    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 0


def test_report_reads_the_cells_finished_so_far(tmp_path, tiny_stores):
    run = tmp_path / "run"
    stores = str(tiny_stores["pool"].parent)
    assert main(["active", str(run), "--stores", stores, *GRID, "--prepare-only"]) == 0
    assert main(["active", str(run), "--cells", "random/0", "--threads", "1", "--quiet"]) == 0
    assert sorted(p.name for p in (run / "ledgers").iterdir()) == ["random__r0.sqlite"]
    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 0
    assert (tmp_path / "report" / "report.html").is_file()


def test_ray_without_ray_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed: `import ray` raises ImportError
    assert main(["active", str(tmp_path / "run"), "--profile", "smoke", "--executor", "ray"]) == 1
    err = capsys.readouterr().err
    assert "pip install 'frustal[ray]'" in err and not (tmp_path / "run").exists()


@needs_ray
def test_local_ray_equals_the_pool(tmp_path, tiny_stores, pool_grid):
    run = tmp_path / "run"
    stores = str(tiny_stores["pool"].parent)
    argv = ["active", str(run), "--stores", stores, *GRID, "--executor", "ray"]
    assert main(argv) == 0
    assert run_values(run) == pool_grid
    for c in CELLS:  # each cell ran in a Ray worker, not in this process
        assert f"pid {os.getpid()})" not in (run / "logs" / f"{c}.log").read_text()


KILL = ["--setting", "perfect", "--profile", "smoke", "--strategies", "ensemble-entropy", "--repeats", "1",
        "--threads", "1", "--quiet", "--no-full", *TINY, "--set", "train.epochs=40"]  # fmt: skip


@needs_ray
@pytest.mark.slow
def test_a_ray_worker_killed_mid_step_is_retried_to_the_uninterrupted_ledger(tmp_path, tiny_stores):
    stores = str(tiny_stores["pool"].parent)
    run = tmp_path / "run"
    cell = ("ensemble-entropy", 0)
    driver = _cli("active", str(run), "--stores", stores, *KILL, "--executor", "ray", "--max-retries", "2")
    try:
        training = run / "checkpoints" / "ensemble-entropy__r0" / "step_001.training"
        deadline = time.monotonic() + 300
        while not (training.is_dir() and any(training.glob("*.state"))):  # a member of step 1 finished
            assert driver.poll() is None and time.monotonic() < deadline, driver.stderr.read()
            time.sleep(0.01)
        holder = read_holder(cell_lock_path(run, cell))
        pid = int(holder.rpartition(" pid ")[2])
        assert pid not in (os.getpid(), driver.pid)
        before = _finished_at(run / "ledgers" / "ensemble-entropy__r0.sqlite")
        os.kill(pid, signal.SIGKILL)
    finally:
        assert driver.wait(300) == 0, driver.stderr.read()
    log = (run / "logs" / "ensemble-entropy__r0.log").read_text()
    starts = [line for line in log.splitlines() if "torch threads" in line]
    assert len(starts) == 2 and f"pid {pid})" in starts[0]  # killed once, run again by Ray
    assert [s for s, _ in before] == [0]  # killed in step 1; step 0 kept as it was, not redone
    assert _finished_at(run / "ledgers" / "ensemble-entropy__r0.sqlite")[:1] == before
    after = ledger_values(run / "ledgers" / "ensemble-entropy__r0.sqlite")
    ref = tmp_path / "ref"
    assert main(["active", str(ref), "--stores", stores, *KILL, "--workers", "1"]) == 0
    assert after == ledger_values(ref / "ledgers" / "ensemble-entropy__r0.sqlite")


def test_make_executor_passes_each_executor_its_own_options():
    from active.executors import EXECUTORS, make_executor
    from active.pool_executor import PoolExecutor
    from active.ray_executor import RayExecutor

    options = {"workers": 3, "ray_address": "head:6379", "max_retries": 5}
    assert make_executor("pool", **options) == PoolExecutor(workers=3)
    assert make_executor("ray", **options) == RayExecutor(workers=3, ray_address="head:6379", max_retries=5)
    assert {"pool", "ray"} <= set(EXECUTORS.names())
    with pytest.raises(ValueError, match="unknown executor 'slurm'; known: .*pool.*ray"):
        make_executor("slurm", **options)


def test_the_executors_choose_their_threads_and_lock_wait():
    from active.config import load_config
    from active.pool_executor import PoolExecutor
    from active.ray_executor import RayExecutor

    cfg = load_config("smoke", ["num_cpus=3"])
    assert PoolExecutor(workers=1).threads(4, cfg) == 4  # --threads wins
    assert PoolExecutor(workers=10_000).threads(0, cfg) == 1  # cores // workers, at least one
    assert RayExecutor().threads(0, cfg) == 3 and RayExecutor().threads(2, cfg) == 2  # num_cpus a cell
    assert PoolExecutor().lock_wait == 0.0 and RayExecutor().lock_wait > 60


class RecordingExecutor:
    """A user's executor: takes the one option it declares, runs the cells in this process in the order it
    was handed them, and records what it got."""

    seen: list[dict[str, object]] = []

    def __init__(self, max_retries: int = 0) -> None:
        self.max_retries = max_retries

    lock_wait = 0.0

    def check(self) -> None:
        self.seen.append({"checked": True})

    def threads(self, requested: int, cfg) -> int:
        return 1

    def run(self, cells, job, poll):
        self.seen.append({"max_retries": self.max_retries, "cells": list(cells), "threads": job.threads})
        results = [job(c) for c in cells]
        poll()
        return results, []


def test_a_users_executor_runs_the_grid(tmp_path, tiny_stores, capsys):
    from active.executors import EXECUTORS

    EXECUTORS.register("recording", RecordingExecutor)
    RecordingExecutor.seen.clear()
    try:
        run = tmp_path / "run"
        stores = str(tiny_stores["pool"].parent)
        argv = ["active", str(run), "--stores", stores, "--setting", "perfect", "--profile", "smoke",
                "--strategies", "random,ensemble-entropy", "--repeats", "1", "--quiet", "--no-full", *TINY,
                "--set", "loop.steps=1", "--executor", "recording", "--max-retries", "7"]  # fmt: skip
        assert main(argv) == 0, capsys.readouterr().err
    finally:
        EXECUTORS.unregister("recording")
    checked, ran = RecordingExecutor.seen[0], RecordingExecutor.seen[-1]
    assert checked == {"checked": True}
    # its own option only; the grid hands it the ensemble first (the longest cell), with its threads
    assert ran == {"max_retries": 7, "cells": [("ensemble-entropy", 0), ("random", 0)], "threads": 1}
    for c in ("random__r0", "ensemble-entropy__r0"):
        assert len(ledger_values(run / "ledgers" / f"{c}.sqlite")["steps"]) == 2
        assert "1 torch threads" in (run / "logs" / f"{c}.log").read_text()
    assert main(["active", str(tmp_path / "r2"), "--profile", "smoke", "--executor", "nope"]) == 1
    assert "unknown executor 'nope'" in capsys.readouterr().err and not (tmp_path / "r2").exists()
