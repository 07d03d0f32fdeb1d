"""The ledger survives kill -9 at any moment: no label lost or duplicated, finished steps not redone,
and the resumed run ends exactly where an uninterrupted one does."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from active.ledger import Ledger
from active.loop import ActiveRun, ledger_path

from .test_loop import tiny_config

STEPS = 3
QUERY = 16

SCRIPT = textwrap.dedent(
    """
    import sys, time
    import torch
    torch.set_num_threads(1)
    sys.path.insert(0, {tests!r})
    from frustum.store import open_store
    import active.loop as loop
    from active.loop import ActiveRun
    from test_loop import tiny_config

    real_fit = ActiveRun._fit
    def slow_fit(self, step, train, previous):
        print("TRAINING", step, flush=True)
        if step == 2:
            time.sleep({pause})  # a window in the middle of step 2
        return real_fit(self, step, train, previous)
    ActiveRun._fit = slow_fit

    stores = {{k: open_store(v) for k, v in {stores!r}.items()}}
    run = ActiveRun({run!r}, "mc-entropy", 0, tiny_config(steps={steps}, query_size={query}),
                    stores["pool"], stores["val"], stores["test"])
    run.run(on_step=lambda s, r: print("DONE", s, flush=True))
    print("FINISHED", flush=True)
    """
)


def _start(run_dir: Path, stores: dict, pause: float) -> subprocess.Popen:
    tests = str(Path(__file__).resolve().parent)
    code = SCRIPT.format(
        tests=tests,
        pause=pause,
        stores={k: str(v) for k, v in stores.items()},
        run=str(run_dir),
        steps=STEPS,
        query=QUERY,
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)


def _check_invariants(path: Path, n0: int | None) -> tuple[list[dict], int]:
    with Ledger(path) as led:
        rows = led.steps()
        steps = [r["step"] for r in rows]
        assert steps == list(range(len(steps)))  # contiguous, each once
        samples, labels, lstep = led.labelled()
        assert len(np.unique(samples)) == len(samples)
        counts = np.bincount(lstep, minlength=len(steps)) if len(lstep) else np.zeros(0, int)
        assert len(counts) == len(steps)  # no label of an unfinished step
        if len(steps):
            n0 = int(counts[0])
            assert counts[1:].tolist() == [QUERY] * (len(steps) - 1)
            assert [r["n_labelled"] for r in rows] == [n0 + QUERY * k for k in range(len(steps))]
        return rows, n0 or 0


def test_kill_mid_step_then_resume(tmp_path, tiny_stores, opened):
    run_dir = tmp_path / "run"
    proc = _start(run_dir, tiny_stores, pause=30.0)
    try:
        # wait until steps 0 and 1 are committed and step 2 is in the middle of its training
        for line in proc.stdout:
            if line.split() == ["TRAINING", "2"]:
                break
        else:
            raise AssertionError(f"worker ended early (rc {proc.wait()})")
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    path = ledger_path(run_dir, "mc-entropy", 0)
    before, _ = _check_invariants(path, None)
    assert [r["step"] for r in before] == [0, 1]
    # resume in this process: steps 0 and 1 are not redone
    run = ActiveRun(
        run_dir,
        "mc-entropy",
        0,
        tiny_config(steps=STEPS, query_size=QUERY),
        opened["pool"],
        opened["val"],
        opened["test"],
    )
    redone = []
    run.run(on_step=lambda s, r: redone.append(s))
    assert redone == [2, 3]
    after, _ = _check_invariants(path, None)
    assert after[:2] == before  # byte-identical rows, finished_at included
    # and the result is the uninterrupted run's
    ref_dir = tmp_path / "ref"
    ref = ActiveRun(
        ref_dir,
        "mc-entropy",
        0,
        tiny_config(steps=STEPS, query_size=QUERY),
        opened["pool"],
        opened["val"],
        opened["test"],
    )
    ref.run()
    a, b = run.ledger.labelled(), ref.ledger.labelled()
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_allclose(run.ledger.array(3, "test_probs"), ref.ledger.array(3, "test_probs"))


def test_kill_at_random_moments(tmp_path, tiny_stores, opened):
    run_dir = tmp_path / "run"
    path = ledger_path(run_dir, "mc-entropy", 0)
    rng = np.random.default_rng(7)
    finished = False
    for _attempt in range(3):
        proc = _start(run_dir, tiny_stores, pause=0.0)
        time.sleep(float(rng.uniform(2.0, 5.0)))  # torch import ~2 s, then a step every ~0.3 s
        finished = proc.poll() is not None
        proc.kill()
        proc.wait()
        if path.exists():
            _check_invariants(path, None)
        if finished:
            break
    run = ActiveRun(
        run_dir,
        "mc-entropy",
        0,
        tiny_config(steps=STEPS, query_size=QUERY),
        opened["pool"],
        opened["val"],
        opened["test"],
    )
    run.run()
    rows, _ = _check_invariants(path, None)
    assert [r["step"] for r in rows] == list(range(STEPS + 1))
    assert not list((run_dir / "checkpoints").rglob("*.training"))  # every step's states were removed
