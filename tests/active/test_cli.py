"""`frustal active` end to end on tiny hand-made stores: the grid, resume, people in the loop."""

from __future__ import annotations

import csv
import json
import os
import re

import numpy as np
import pytest

from active.ledger import Ledger
from active.loop import ledger_path
from frustal.cli import main
from frustum.store import open_store

TINY = [
    "--set", "extract.frustum.size=12", "--set", "extract.frustum.context=1",
    "--set", "net.channels=4", "--set", "net.pool_out=4", "--set", "net.fc=16", "--set", "net.pool_after=4",
    "--set", "train.epochs=2", "--set", "loop.initial_per_class=8", "--set", "loop.query_size=16",
    "--set", "loop.steps=2", "--set", "loop.mc_samples=4", "--set", "loop.ensemble_members=2",
    "--set", "loop.min_updates=0",
]  # fmt: skip


def test_grid_runs_and_resumes(tmp_path, tiny_stores, capsys):
    root = tiny_stores["pool"].parent
    run = tmp_path / "run"
    argv = ["active", str(run), "--stores", str(root), "--setting", "perfect", "--profile", "smoke",
            "--strategies", "random,ensemble-mi", "--repeats", "2", "--workers", "1", "--quiet",
            *TINY]  # fmt: skip
    assert main(argv) == 0
    info = json.loads((run / "run.json").read_text())
    assert info["setting"] == "perfect" and info["repeats"] == 2
    assert info["config"]["net"]["num_classes"] == 3 and info["config"]["net"]["size"] == 12
    assert set(info["stores"]) == {"pool", "val", "test"}
    full = json.loads((run / "full" / "metrics.json").read_text())
    assert 0 <= full["accuracy"] <= 1 and full["n_train"] == 240
    assert not (run / "full" / "train_state.pt").exists()  # kept only until the reference is written
    shas = {}
    for s in ("random", "ensemble-mi"):
        for r in (0, 1):
            with Ledger(ledger_path(run, s, r)) as led:
                assert led.finished_steps() == [0, 1, 2]
                assert led.config()["strategy"] == s
                shas[s, r] = [x["finished_at"] + x["checkpoint_sha"] for x in led.steps()]
    # repeats differ in their seeds: different initial sets
    with Ledger(ledger_path(run, "random", 0)) as a, Ledger(ledger_path(run, "random", 1)) as b:
        sa, _, la = a.labelled()
        sb, _, lb = b.labelled()
        assert not np.array_equal(sa[la == 0], sb[lb == 0])
    # the same command again: nothing is redone
    assert main(argv) == 0
    for (s, r), v in shas.items():
        with Ledger(ledger_path(run, s, r)) as led:
            assert [x["finished_at"] + x["checkpoint_sha"] for x in led.steps()] == v
    # another config for this run is refused, naming the key
    assert main([*argv, "--set", "loop.query_size=3"]) == 1
    assert "loop.query_size: run " in capsys.readouterr().err
    # more steps are not another config: the same run goes on from where it stopped
    assert main([*argv, "--set", "loop.steps=3"]) == 0
    assert json.loads((run / "run.json").read_text())["config"]["loop"]["steps"] == 3
    for (s, r), v in shas.items():
        with Ledger(ledger_path(run, s, r)) as led:
            assert led.finished_steps() == [0, 1, 2, 3]
            assert [x["finished_at"] + x["checkpoint_sha"] for x in led.steps()][:3] == v


def test_a_run_without_the_reference_stays_without_it(tmp_path, tiny_stores):
    # a Baseline run on for more steps (`--no-full`, then resumed with only --set loop.steps) must not
    # train the reference it was made without; naming the cell still does
    root = tiny_stores["pool"].parent
    run = tmp_path / "run"
    argv = ["active", str(run), "--stores", str(root), "--setting", "perfect", "--profile", "smoke",
            "--strategies", "random", "--repeats", "1", "--workers", "1", "--quiet", *TINY]  # fmt: skip
    assert main([*argv, "--no-full"]) == 0
    assert json.loads((run / "run.json").read_text())["config"]["loop"]["full_reference"] is False
    assert main(["active", str(run), "--workers", "1", "--quiet", *TINY, "--set", "loop.steps=3"]) == 0
    with Ledger(ledger_path(run, "random", 0)) as led:
        assert led.finished_steps() == [0, 1, 2, 3]
    assert not (run / "full" / "metrics.json").exists()
    assert json.loads((run / "run.json").read_text())["config"]["loop"]["full_reference"] is False
    assert main(["active", str(run), "--workers", "1", "--quiet", "--cells", "full"]) == 0
    assert (run / "full" / "metrics.json").is_file()


def test_threads_reach_the_workers(tmp_path, tiny_stores):
    import torch

    from active.pool_executor import worker_threads

    assert worker_threads(2, cores=2) == 1 and worker_threads(1, cores=2) == 2
    assert worker_threads(3, cores=2) == 1
    assert worker_threads(2, threads=3, cores=2) == 3
    with pytest.raises(ValueError, match="threads must be >= 0"):
        worker_threads(1, threads=-1)
    root = tiny_stores["pool"].parent
    run = tmp_path / "run"
    argv = ["active", str(run), "--stores", str(root), "--setting", "perfect", "--profile", "smoke",
            "--strategies", "random", "--repeats", "1", "--workers", "1", "--quiet", "--no-full",
            *TINY]  # fmt: skip
    before = torch.get_num_threads()
    try:
        assert main([*argv, "--threads", "-2"]) == 1
        assert main([*argv, "--threads", "3"]) == 0
    finally:
        torch.set_num_threads(before)
    assert "random__r0: 3 torch threads" in (run / "logs" / "random__r0.log").read_text()


def test_people_in_the_loop_round_trip(tmp_path, tiny_stores):
    root = tiny_stores["pool"].parent
    run = tmp_path / "run"
    pool = open_store(tiny_stores["pool"])
    assert main(["active", str(run), "--stores", str(root), "--setting", "perfect", "--profile", "smoke",
                 "--strategies", "ensemble-entropy", "--repeats", "1", "--annotator", "file", "--quiet",
                 *TINY]) == 0  # fmt: skip
    ledger = ledger_path(run, "ensemble-entropy", 0)

    def fill(batch_dir, out, mutate=None):
        rows = list(csv.DictReader(open(batch_dir / "answers.csv")))
        names = list(pool.class_names)
        norm = pool.normalisers
        for r in rows:
            s = int(r["sample"])
            t = pool.targets[s]
            r["class"] = names[pool.labels[s]]
            r["w"], r["l"], r["h"], r["d"] = (f"{v * norm[k]:.6f}" for v, k in
                                              zip(t, ("w_max", "l_max", "h_max", "d_max")))  # fmt: skip
        if mutate:
            mutate(rows)
        with open(out, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        return rows

    for step in (0, 1):
        bdir = tmp_path / f"batch{step}"
        assert main(["active", "query", str(run), "--export", str(bdir)]) == 0
        manifest = json.loads((bdir / "manifest.json").read_text())
        assert manifest["step"] == step
        n = len(manifest["samples"])
        assert n == (24 if step == 0 else 16)
        assert (bdir / "manifest.csv").is_file()
        s0 = manifest["samples"][0]
        assert (bdir / s0["depth_map"]).is_file() and (bdir / s0["intensity_map"]).is_file()
        # querying again exports the same batch
        assert main(["active", "query", str(run), "--export", str(tmp_path / "again")]) == 0
        again = json.loads((tmp_path / "again" / "manifest.json").read_text())
        assert [r["sample"] for r in again["samples"]] == [r["sample"] for r in manifest["samples"]]

        # bad answers are refused with the line named, and nothing is applied
        def unknown_class(rows):
            rows[2]["class"] = "Spaceship"

        def negative(rows):
            rows[1]["h"] = "-1.5"

        def missing(rows):
            del rows[-1]

        for bad, msg in ((unknown_class, "line 4: unknown class 'Spaceship'"),
                         (negative, "line 3: sizes must be positive"),
                         (missing, "1 sample(s) of the batch not answered")):  # fmt: skip
            fill(bdir, tmp_path / "bad.csv", bad)
            with pytest.raises(ValueError, match=re.escape(msg)):
                from active.annotators import read_answers

                read_answers(tmp_path / "bad.csv", np.array([r["sample"] for r in manifest["samples"]]),
                             pool, pool.class_names, None)  # fmt: skip
            assert main(["active", "label", str(run), "--import", str(tmp_path / "bad.csv")]) == 1
            with Ledger(ledger) as led:
                assert led.finished_steps() == list(range(step))
                assert led.pending() is not None

        rows = fill(bdir, tmp_path / f"answers{step}.csv")
        assert main(["active", "label", str(run), "--import", str(tmp_path / f"answers{step}.csv")]) == 0
        with Ledger(ledger) as led:
            assert led.finished_steps() == list(range(step + 1))
            assert led.pending() is None
            samples, labels, lstep = led.labelled()
            got = dict(zip(samples.tolist(), labels.tolist()))
            for r in rows:
                assert got[int(r["sample"])] == pool.labels[int(r["sample"])]
            ans = led.answers()
            s = int(rows[0]["sample"])
            assert ans[s][1] == pytest.approx(float(rows[0]["w"]))
    # the same answers again after their step committed (a rerun after a kill): said so, and nothing changes
    with Ledger(ledger) as led:
        before = (led.finished_steps(), led.labelled()[0].tolist(), led.answers())
    assert main(["active", "label", str(run), "--import", str(tmp_path / "answers1.csv")]) == 0
    with Ledger(ledger) as led:
        assert (led.finished_steps(), led.labelled()[0].tolist(), led.answers()) == before


def test_dispatch_errors(tmp_path):
    assert main(["active", "query"]) == 1
    assert main(["active", "query", str(tmp_path / "nope"), "--export", str(tmp_path / "x")]) == 1
    assert main(["active", str(tmp_path / "r"), "--setting", "perfect", "--profile", "nope"]) == 1
    assert main(["active", str(tmp_path / "r"), "--profile", "smoke", "--set", "loop.bogus=1"]) == 1


def test_a_second_run_on_a_running_cell_is_refused(tmp_path, tiny_stores, capsys):
    from active.cells import CellInUse, cell_lock

    run = tmp_path / "r"
    root = tiny_stores["pool"].parent
    argv = ["active", str(run), "--stores", str(root), "--setting", "perfect", "--profile", "smoke",
            "--strategies", "random", "--repeats", "1", "--workers", "1", "--quiet", "--no-full",
            *TINY]  # fmt: skip
    with cell_lock(run, ("random", 0)):
        with pytest.raises(CellInUse, match=f"pid {os.getpid()}"):
            with cell_lock(run, ("random", 0)):
                pass
        assert main(argv) == 1
        assert "random/0 (" in capsys.readouterr().err
        assert not (run / "ledgers").exists()  # refused before any cell started
    assert main(argv) == 0  # released on exit: the next run takes it
