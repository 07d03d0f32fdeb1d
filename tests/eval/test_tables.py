"""Table I crossings and savings on hand-made and synthetic curves with known answers; Table II."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from eval_fakerun import TAU, add_unfinished_repeat, make_fake_run

from eval import tables
from eval.curves import learning_curves
from eval.ledger_io import extend_run, ledger_finished, load_run


def test_samples_to_reach_rules() -> None:
    n = np.array([1000, 1200, 1400, 1600, 1800])
    err = np.array([0.10, 0.04, 0.06, 0.03, 0.02])
    assert tables.samples_to_reach(n, err, 0.05, "first") == 1200
    assert tables.samples_to_reach(n, err, 0.05, "stay") == 1600
    assert tables.samples_to_reach(n, err, 0.01, "stay") is None
    assert tables.samples_to_reach(n, err, 0.01, "first") is None
    # within at the start and throughout
    assert tables.samples_to_reach(n, err, 0.2, "stay") == 1000
    # the last point leaves the band: never "stays"
    assert tables.samples_to_reach(n, np.array([0.1, 0.01, 0.01, 0.01, 0.1]), 0.05, "stay") is None
    # NaN (a missing value) is not within
    assert tables.samples_to_reach(n, np.array([0.1, 0.01, np.nan, 0.01, 0.01]), 0.05, "stay") == 1600
    with pytest.raises(ValueError, match="rule"):
        tables.samples_to_reach(n, err, 0.05, "bogus")


def test_relative_error_definitions() -> None:
    assert tables.relative_error(np.array([0.85]), "cls", 0.9) == pytest.approx([0.05])
    assert tables.relative_error(np.array([0.95]), "cls", 0.9) == pytest.approx([-0.05])
    assert tables.relative_error(np.array([0.95]), "cls", 0.9, two_sided=True) == pytest.approx([0.05])
    assert tables.relative_error(np.array([0.015]), "loc", 0.01) == pytest.approx([0.5])
    with pytest.raises(ValueError):
        tables.relative_error(np.array([0.01]), "loc", 0.0)


def _expected(
    tau: float, level: float, task: str, n_init: int = 1000, per_step: int = 200, n_steps: int = 40
) -> float | None:
    """The known crossing of the fake curves (eval_fakerun): monotone, so first == stay."""
    for k in range(n_steps + 1):
        n = n_init + k * per_step
        x = np.exp(-(n - n_init) / tau)
        err = 0.3 * x + 0.005 if task == "cls" else 3.0 * x
        if err <= level:
            return float(n)
    return None


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_fake_run(
        tmp_path_factory.mktemp("t1") / "RUN",
        strategies=["random", "mc-entropy", "ensemble-entropy"],
        repeats=2,
        n_steps=40,
        n_test=50,
        n_pool=12000,
        with_arrays=False,
        recall=False,
    )


def test_table_one_known_crossings_and_savings(clean_run: Path) -> None:
    run = load_run(clean_run)
    t1 = tables.table_one(run)
    assert list(t1.cells) == ["random", "mc-entropy", "ensemble-entropy"]
    levels = [("cls", lv) for lv in tables.CLS_LEVELS] + [("loc", lv) for lv in tables.LOC_LEVELS]
    n_reached = 0
    for s, row in t1.cells.items():
        assert len(row) == len(levels)
        for cell, (task, lv) in zip(row, levels):
            exp = _expected(TAU[s], lv, task)
            assert cell.task == task and cell.level == lv
            assert cell.n_mean == exp, (s, task, lv)
            assert cell.n_repeats == (exp, exp)
            n_reached += exp is not None
            if s != "random":
                base = _expected(TAU["random"], lv, task)
                if exp is not None and base is not None:
                    assert cell.saving == pytest.approx(100 * (base - exp) / base)
                    assert not cell.saving_is_bound
                elif exp is not None:
                    assert cell.saving_is_bound and cell.saving == pytest.approx(100 * (9000 - exp) / 9000)
                else:
                    assert cell.saving is None
    assert n_reached >= 15  # the case is not vacuous
    md = tables.table_one_markdown(t1)
    assert "| Baseline |" in md and "| Ensemble + Entropy |" in md and "MC-dropout + Entropy" in md
    # ensemble at 5% classification: tau 900 -> 2800 samples, baseline 4800 -> +42%
    assert _expected(900, 0.05, "cls") == 2800 and _expected(2000, 0.05, "cls") == 4800
    assert "2800 (+42%)" in md
    rows = tables.table_one_rows(t1)
    assert len(rows) == 3 * 8
    csv = tables.to_csv(rows)
    assert csv.splitlines()[0].startswith("strategy,name,task,relative_error,n_mean_curve")


def test_first_rule_and_noisy_repeat(tmp_path: Path) -> None:
    # a noisy run: "first" never needs more samples than "stay"
    run = load_run(
        make_fake_run(
            tmp_path / "RUN",
            strategies=["random", "ensemble-entropy"],
            repeats=3,
            n_steps=25,
            noise=0.01,
            with_arrays=False,
            n_pool=8000,
        )
    )
    stay = tables.table_one(run, rule="stay")
    first = tables.table_one(run, rule="first")
    for s in stay.cells:
        for a, b in zip(stay.cells[s], first.cells[s]):
            if a.n_mean is not None:
                assert b.n_mean is not None and b.n_mean <= a.n_mean
            assert len(a.n_repeats) == 3


def test_mean_curve_crossing_differs_from_repeats(tmp_path: Path) -> None:
    """Mean curve by hand: repeats (0.80, 0.90) and (0.90, 0.90) -> mean (0.85, 0.90)."""
    from eval_fakerun import create_ledger, write_step

    root = tmp_path / "RUN"
    for r, accs in enumerate([(0.80, 0.87, 0.90), (0.90, 0.90, 0.90)]):
        con = create_ledger(root / "ledgers" / f"random__r{r}.sqlite", "random", r)
        for k, a in enumerate(accs):
            write_step(con, k, 1000 + 200 * k, a, 0.01)
        con.close()
    (root / "full").mkdir()
    (root / "full" / "metrics.json").write_text('{"accuracy": 0.9, "mse": 0.01}')
    t1 = tables.table_one(load_run(root), cls_levels=(0.05, 0.02), loc_levels=(0.05,))
    c5, c2, loc = t1.cells["random"]
    assert c5.n_mean == 1000  # mean 0.85: 0.05 below, within 5%
    assert c5.n_repeats == (1200, 1000)
    assert c2.n_mean == 1200  # mean 0.885
    assert c2.n_repeats == (1400, 1000)
    assert c2.n_repeat_mean == 1200 and c2.n_repeat_std == 200
    assert loc.n_mean == 1000


def test_curves_with_missing_step_and_unequal_repeats(tmp_path: Path) -> None:
    root = make_fake_run(
        tmp_path / "RUN",
        strategies=["random"],
        repeats=2,
        n_steps=6,
        with_arrays=False,
        skip_steps={("random", 1): [3, 5, 6]},
        recall=False,
    )
    c = learning_curves(load_run(root))["random"]
    assert c.steps.tolist() == list(range(7))
    assert c.count.tolist() == [2, 2, 2, 1, 2, 1, 1]
    assert c.complete.tolist() == [True, True, True, False, True, False, False]
    assert np.isfinite(c.mean).all()
    assert c.std[3] == 0.0


def test_table_two_from_recall_json() -> None:
    rows = tables.table_two_rows(
        {
            "iou": 0.5,
            "classes": {
                "Small Vehicle": {"recall": 0.9171, "n_gt": 10},
                "Human": {"recall": 0.862, "n_gt": 5},
            },
        }
    )
    assert rows[0] == {"": "Recall", "Small Vehicle": 0.917, "Human": 0.862}
    assert rows[1] == {"": "Ground-truth objects", "Small Vehicle": 10, "Human": 5}
    with pytest.raises(ValueError, match="classes"):
        tables.table_two_rows({"iou": 0.5})


def test_versus_baseline_counts_steps_by_hand() -> None:
    from eval.curves import Curve

    steps = np.arange(5)
    n = 100.0 + 60 * steps

    def curve(name: str, metric: str, values: list[list[float]]) -> Curve:
        return Curve(name, metric, steps, n, np.array(values, dtype=float), tuple(range(len(values))))

    base_acc = curve("random", "accuracy", [[0.5, 0.6, 0.7, 0.8, 0.9], [0.5, 0.6, 0.7, 0.8, 0.9]])
    # the strategy's step 0 is never compared, and its step 4 lacks a repeat (so it is left out too)
    s_acc = curve("ensemble-entropy", "accuracy", [[0.5, 0.7, 0.7, 0.7, 0.95], [0.5, 0.6, 0.7, 0.8, np.nan]])
    base_mse = curve("random", "mse", [[0.1, 0.08, 0.06, 0.05, 0.04]] * 2)
    s_mse = curve("ensemble-entropy", "mse", [[0.1, 0.04, 0.06, 0.10, 0.02], [0.1, 0.04, 0.06, 0.10, np.nan]])
    rows = tables.versus_baseline(
        {"random": base_acc, "ensemble-entropy": s_acc}, {"random": base_mse, "ensemble-entropy": s_mse}
    )
    assert len(rows) == 1
    r = rows[0]
    assert r["strategy"] == "Ensemble + Entropy"
    assert r["steps compared"] == 3  # steps 1, 2, 3 (0: shared start; 4: a repeat is missing)
    # accuracy means 0.65 / 0.70 / 0.75 against 0.6 / 0.7 / 0.8: >= at steps 1 and 2
    assert r["accuracy >= Baseline (share of steps)"] == pytest.approx(2 / 3)
    assert r["mean accuracy difference (points)"] == pytest.approx((0.05 + 0.0 - 0.05) / 3)
    # MSE 0.04 / 0.06 / 0.10 against 0.08 / 0.06 / 0.05: <= at steps 1 and 2
    assert r["MSE <= Baseline (share of steps)"] == pytest.approx(2 / 3)
    assert r["mean relative MSE difference"] == pytest.approx((-0.5 + 0.0 + 1.0) / 3)
    assert tables.versus_baseline({"ensemble-entropy": s_acc}, {}) == []


def _grid(root: Path, n_steps: int = 10) -> Path:
    return make_fake_run(
        root,
        strategies=["random", "ensemble-entropy"],
        repeats=3,
        n_steps=n_steps,
        with_arrays=False,
        recall=False,
        record_plan=True,
    )


def test_an_unfinished_repeat_is_left_out_of_table_one(tmp_path: Path) -> None:
    """A grid in progress: one repeat of a strategy started (a ledger without a step), two finished. Table
    I and the step-by-step comparison use the two, and say so; with the empty repeat in, every cell was
    n.r. and no step was compared."""
    done = load_run(_grid(tmp_path / "done"))
    root = _grid(tmp_path / "busy")
    add_unfinished_repeat(root, "ensemble-entropy", 2, steps=0, n_steps=10)
    run = load_run(root)
    assert [led.repeat for led in run.ledgers["ensemble-entropy"]] == [0, 1]
    assert [led.repeat for led in run.in_progress["ensemble-entropy"]] == [2]
    note = next(n for n in run.notes if n.startswith("ensemble-entropy:"))
    assert "2 of 3 repeats finished" in note and "repeat 2 (0 of 11 steps finished)" in note
    ref, t1 = tables.table_one(done), tables.table_one(run)
    # the fake repeats are noise-free, so two finished repeats give the three's crossings
    got = [(c.n_mean, c.saving) for c in t1.cells["ensemble-entropy"]]
    assert got == [(c.n_mean, c.saving) for c in ref.cells["ensemble-entropy"]]
    assert sum(c.n_mean is not None for c in t1.cells["ensemble-entropy"]) >= 3
    assert t1.repeats["ensemble-entropy"] == (0, 1) and t1.in_progress == {"ensemble-entropy": (2,)}
    md = tables.table_one_markdown(t1)
    assert "| Ensemble + Entropy (2 finished repeats; unfinished: r2) |" in md
    assert "| Baseline |" in md and "unfinished" not in tables.table_one_markdown(ref)
    rows = [r for r in tables.table_one_rows(t1) if r["strategy"] == "ensemble-entropy"]
    assert {r["repeats_used"] for r in rows} == {2}
    vs = tables.versus_baseline(learning_curves(run), learning_curves(run, "mse"))
    assert vs[0]["steps compared"] == 10


def test_finished_means_the_loop_is_done(tmp_path: Path) -> None:
    root = _grid(tmp_path / "R", n_steps=6)
    # repeat 2 stopped at step 3 of 6: left out while repeats 0 and 1 are finished
    add_unfinished_repeat(root, "ensemble-entropy", 2, steps=4, n_steps=6)
    run = load_run(root)
    assert [ledger_finished(led) for led in run.ledgers["ensemble-entropy"]] == [True, True]
    assert [ledger_finished(led) for led in run.in_progress["ensemble-entropy"]] == [False]
    # a strategy none of whose repeats has finished keeps the started ones (the curves of a young grid)
    for r in range(3):
        add_unfinished_repeat(root, "mc-entropy", r, steps=2 if r < 2 else 0, n_steps=6)
    run = load_run(root)
    assert [led.repeat for led in run.ledgers["mc-entropy"]] == [0, 1]
    assert [led.repeat for led in run.in_progress["mc-entropy"]] == [2]
    assert any(n.startswith("mc-entropy: no repeat has finished yet") for n in run.notes)
    # ledgers that record no plan (loop.steps): any with a step counts as finished
    plain = load_run(make_fake_run(tmp_path / "P", strategies=["random"], repeats=2, with_arrays=False))
    assert [ledger_finished(led) for led in plain.ledgers["random"]] == [None, None]


def test_extending_a_grid_in_progress(tmp_path: Path) -> None:
    """The Baseline run on for more steps while one of its repeats is still running: the merged run uses
    the finished longer ledgers and marks the one in progress."""
    grid = _grid(tmp_path / "G", n_steps=4)
    ext = _grid(tmp_path / "E", n_steps=8)
    (ext / "run.json").write_text((grid / "run.json").read_text())  # the same stores and config
    add_unfinished_repeat(ext, "random", 2, steps=6, n_steps=8)
    run = extend_run(load_run(grid), load_run(ext))
    base = run.ledgers["random"]
    assert [(led.repeat, len(led.finished_steps())) for led in base] == [(0, 9), (1, 9)]
    assert [(led.repeat, len(led.finished_steps())) for led in run.in_progress["random"]] == [(2, 6)]
    assert sum("random: 2 of 3 repeats finished" in n for n in run.notes) == 1
