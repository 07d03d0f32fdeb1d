"""Savings with bootstrap intervals (eval/savings.py) on hand-made curves and fake runs with known answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from eval_fakerun import add_unfinished_repeat, make_fake_run

from eval import savings, tables
from eval.ledger_io import load_run
from eval.savings import ErrorCurves


def test_interpolated_crossing_by_hand() -> None:
    n = np.array([1000.0, 1200.0, 1400.0, 1600.0])
    err = np.array([0.10, 0.06, 0.02, 0.01])
    assert tables.samples_to_reach(n, err, 0.05, "stay", "step") == 1400
    # 0.06 at 1200 -> 0.02 at 1400: the level 0.05 is a quarter of the way, at 1250
    assert tables.samples_to_reach(n, err, 0.05, "stay", "interpolate") == pytest.approx(1250.0)
    # within from the start: nothing to interpolate from
    assert tables.samples_to_reach(n, err, 0.2, "stay", "interpolate") == 1000.0
    # the "stay" rule interpolates from the last step outside, not the first crossing
    wob = np.array([0.10, 0.04, 0.08, 0.00])
    assert tables.samples_to_reach(n, wob, 0.05, "stay", "interpolate") == pytest.approx(1400 + 200 * 3 / 8)
    assert tables.samples_to_reach(n, wob, 0.05, "first", "interpolate") == pytest.approx(1000 + 200 * 5 / 6)
    with pytest.raises(ValueError, match="reading"):
        tables.samples_to_reach(n, err, 0.05, "stay", "nearest")


def _curves(name: str, n: np.ndarray, errors: list[list[float]]) -> ErrorCurves:
    return ErrorCurves(name, n, np.asarray(errors, float))


def test_identical_repeats_give_a_point_interval() -> None:
    n = np.array([0.0, 200.0, 400.0, 600.0, 800.0])
    s = _curves("s", n, [[0.1, 0.05, 0.01, 0.0, 0.0]] * 3)
    b = _curves("random", n, [[0.1, 0.08, 0.05, 0.03, 0.01]] * 3)
    iv = savings.saving_interval([s], [b], 0.02, n_boot=200)
    # strategy reaches 0.02 at 400, Baseline at 800: 50 %
    assert iv.point == pytest.approx(50.0)
    assert iv.lo == pytest.approx(50.0) and iv.hi == pytest.approx(50.0)
    assert iv.unreached == 0.0
    assert iv.text() == "+50% [+50, +50]"


def test_interval_covers_the_spread_of_the_repeats() -> None:
    n = np.arange(0, 2001, 200.0)

    # three repeats that reach the level 0.02 at 600, 800 and 1200 labels (a step function each)
    def rep(at: float) -> list[float]:
        return [0.1 if x < at else 0.0 for x in n]

    s = _curves("s", n, [rep(600), rep(800), rep(1200)])
    b = _curves("random", n, [rep(1600)] * 3)
    iv = savings.saving_interval([s], [b], 0.02, n_boot=2000, seed=1)
    # the mean curve of the three is within 0.02 once all three are: at 1200 -> 25 %
    assert iv.point == pytest.approx(25.0)
    # a resample of three draws from {600, 800, 1200} reaches at the largest drawn value: 600..1200 ->
    # savings 62.5..25 %; the 95 % interval spans most of that range and contains the point
    assert iv.lo == pytest.approx(25.0)
    assert 50.0 <= iv.hi <= 62.5
    assert iv.lo <= iv.point <= iv.hi


def test_baseline_never_reaching_counts_as_unreached() -> None:
    n = np.arange(0, 1001, 200.0)
    s = _curves("s", n, [[0.1, 0.0, 0.0, 0.0, 0.0, 0.0]] * 2)
    b = _curves("random", n, [[0.1] * 6] * 2)
    iv = savings.saving_interval([s], [b], 0.02, n_boot=100)
    assert iv.point is None and iv.n_baseline is None and iv.unreached == 1.0
    assert iv.lo is None and iv.text() == "Baseline n.r."


def test_sets_of_other_query_sizes_are_refused() -> None:
    s1 = _curves("s", np.array([0.0, 200.0]), [[0.1, 0.0]])
    s2 = _curves("s", np.array([0.0, 100.0]), [[0.1, 0.0]])
    with pytest.raises(ValueError, match="different labelled counts"):
        savings.saving_interval([s1, s2], [s1, s2], 0.02)


@pytest.fixture(scope="module")
def two_sets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("sets")
    kw = dict(
        strategies=["random", "ensemble-entropy"], repeats=3, n_steps=24, n_pool=8000, with_arrays=False
    )
    return (
        make_fake_run(root / "A", noise=0.004, seed=1, **kw),
        make_fake_run(root / "B", noise=0.004, seed=2, **kw),
    )


def test_noise_free_runs_match_table_one(tmp_path: Path) -> None:
    run = load_run(
        make_fake_run(tmp_path / "R", strategies=["random", "ensemble-entropy"], repeats=2, with_arrays=False)
    )
    t1 = tables.table_one(run)
    sv = savings.savings_table([run], {"cls": tables.CLS_LEVELS, "loc": tables.LOC_LEVELS}, n_boot=50)
    for cell, iv in zip(t1.cells["ensemble-entropy"], sv["ensemble-entropy"]):
        assert (cell.task, cell.level) == (iv.task, iv.level)
        if cell.saving is None or cell.saving_is_bound:
            assert iv.point is None
            continue
        assert iv.point == pytest.approx(cell.saving)
        assert iv.lo == pytest.approx(cell.saving) and iv.hi == pytest.approx(cell.saving)


def test_pooling_two_sets(two_sets: tuple[Path, Path]) -> None:
    a, b = (load_run(p) for p in two_sets)
    levels = {"cls": (0.05,)}
    per_a = savings.savings_table([a], levels, n_boot=300)["ensemble-entropy"][0]
    per_b = savings.savings_table([b], levels, n_boot=300)["ensemble-entropy"][0]
    pooled = savings.savings_table([a, b], levels, n_boot=300)["ensemble-entropy"][0]
    for iv in (per_a, per_b, pooled):
        assert iv.point is not None and iv.lo is not None and iv.lo <= iv.point <= iv.hi
        # the fake strategy's curve (tau 900) is ahead of the Baseline's (tau 2000)
        assert iv.point > 0
    # more repeats in the pool: the pooled interval is no wider than the wider of the two sets'
    assert pooled.hi - pooled.lo <= max(per_a.hi - per_a.lo, per_b.hi - per_b.lo) + 1e-9


def test_committed_result_folder_reproduces_its_table_one(tmp_path: Path) -> None:
    """`frustal savings` on a committed result (no ledgers: full_metrics.json + the report's curve CSV):
    its point estimates are the savings of the committed Table I, and every interval holds its point."""
    import csv
    import json

    from frustal.cli import main

    folder = Path(__file__).resolve().parents[2] / "results" / "quick-perfect-seed0"
    out = tmp_path / "s.json"
    assert main(["savings", str(folder), "--bootstrap", "300", "--json", str(out)]) == 0
    got = {
        (r["strategy"], r["task"], round(r["level"], 4)): r for r in json.loads(out.read_text())["intervals"]
    }
    n = 0
    for row in csv.DictReader((folder / "report" / "table1.csv").open()):
        if (
            row["strategy"] == "random"
            or row["saving_percent"] == ""
            or row["saving_is_lower_bound"] == "True"
        ):
            continue
        task = "cls" if row["task"] == "classification" else "loc"
        iv = got[(row["strategy"], task, round(float(row["relative_error"]), 4))]
        assert iv["point"] == pytest.approx(float(row["saving_percent"]), abs=0.01)
        assert iv["lo"] <= iv["point"] <= iv["hi"]
        n += 1
    assert n >= 20


def test_savings_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from frustal.cli import main

    assert main(["savings", str(tmp_path)]) == 1
    assert "neither ledgers/ nor full_metrics.json" in capsys.readouterr().err


def test_sets_with_other_initial_sizes_pool_by_step() -> None:
    # one set's initial set is 11 labels smaller (a rare class short of initial_per_class)
    a = _curves("s", np.array([429.0, 529.0, 629.0]), [[0.1, 0.0, 0.0]])
    b = _curves("s", np.array([440.0, 540.0, 640.0]), [[0.1, 0.1, 0.0]])
    base = _curves("random", np.array([429.0, 529.0, 629.0]), [[0.1, 0.1, 0.0]])
    base_b = _curves("random", np.array([440.0, 540.0, 640.0]), [[0.1, 0.1, 0.0]])
    iv = savings.saving_interval([a, b], [base, base_b], 0.06, n_boot=10)
    # pooled strategy error at step 1: 0.05 (within 0.06) -> 534.5 labels; Baseline at step 2: 634.5
    assert iv.n_strategy == pytest.approx(534.5) and iv.n_baseline == pytest.approx(634.5)


def _step_curves(name: str, n: np.ndarray, at: list[float]) -> ErrorCurves:
    """One repeat per entry of ``at``: error 0.1 before that labelled count, 0 from it (a step function)."""
    return ErrorCurves(name, n, np.array([[0.1 if x < a else 0.0 for x in n] for a in at]))


N = np.arange(0, 2001, 200.0)


def test_within_set_draws_are_the_resampler_of_before() -> None:
    """The within-set draw takes, set by set, the strategy's repeats then the Baseline's: the committed
    intervals stay reproducible."""
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    draw = savings.draw_units(rng_a, [(3, 2), (4, 3)], "repeats")
    assert [k for k, _ in draw] == [0, 1]
    expected = [rng_b.integers(0, r, r) for r in (3, 2, 4, 3)]
    got = [idx for _, groups in draw for idx in groups]
    assert all(np.array_equal(g, e) for g, e in zip(got, expected))
    sets = savings.draw_units(np.random.default_rng(1), [(3, 3)] * 4, "sets")
    assert len(sets) == 4 and all(0 <= k < 4 and len(g) == 2 for k, g in sets)
    with pytest.raises(ValueError, match="resampling"):
        savings.draw_units(rng_a, [(3, 3)], "cases")


def _two_sets_of_known_savings() -> tuple[list[ErrorCurves], list[ErrorCurves]]:
    # set A: the strategy's three identical repeats reach 0.02 at 800, set B at 1200; the Baseline at 1600
    strategy = [_step_curves("s", N, [800] * 3), _step_curves("s", N, [1200] * 3)]
    baseline = [_step_curves("random", N, [1600] * 3)] * 2
    return strategy, baseline


def test_set_level_interval_spans_the_sets() -> None:
    strategy, baseline = _two_sets_of_known_savings()
    within = savings.saving_interval(strategy, baseline, 0.02, n_boot=400, seed=3)
    over = savings.saving_interval(strategy, baseline, 0.02, n_boot=400, seed=3, resample="sets")
    # pooled, the mean curve is within once set B's repeats are: 1200 against 1600 = 25 %
    assert within.point == over.point == pytest.approx(25.0)
    # identical repeats within each set: drawing them changes nothing
    assert within.lo == pytest.approx(25.0) and within.hi == pytest.approx(25.0)
    # drawing the sets: {A, A} (probability 1/4) saves 50 %, {A, B} and {B, B} 25 %
    assert over.lo == pytest.approx(25.0) and over.hi == pytest.approx(50.0)
    assert over.resample == "sets" and over.n_sets == 2 and over.repeats == (3, 3)
    assert over.baseline_repeats == (3, 3)


def test_leave_one_set_out_coverage_by_hand() -> None:
    # three sets saving 50, 25 and 25 %
    strategy = [_step_curves("s", N, [at] * 3) for at in (800, 1200, 1200)]
    baseline = [_step_curves("random", N, [1600] * 3)] * 3
    cov = savings.leave_one_set_out(strategy, baseline, 0.02, n_boot=400, seed=2)
    points = [p for p, _, _ in cov.folds]
    assert points == pytest.approx([50.0, 25.0, 25.0])
    # A out: B and C give [25, 25], which misses A's 50; B out: A and C give [25, 50], which holds 25
    assert cov.folds[0][1:] == pytest.approx((25.0, 25.0))
    assert cov.folds[1][1:] == pytest.approx((25.0, 50.0))
    assert (cov.covered, cov.judged, cov.text()) == (2, 3, "2/3")
    with pytest.raises(ValueError, match="two data sets"):
        savings.leave_one_set_out(strategy[:1], baseline[:1], 0.02)


def test_paired_difference_of_a_known_lead() -> None:
    # B's repeat r comes within 200 labels after A's repeat r (same seeds: the same units), the Baseline
    # at 2000: A saves 10 points more in every draw, though the repeats spread both savings widely
    a = _step_curves("a", N, [600, 800, 1000])
    b = _step_curves("b", N, [800, 1000, 1200])
    base = _step_curves("random", N, [2000] * 3)
    ia = savings.saving_interval([a], [base], 0.02, n_boot=500, seed=4)
    ib = savings.saving_interval([b], [base], 0.02, n_boot=500, seed=4)
    assert ia.point - ib.point == pytest.approx(10.0)
    assert ia.lo < ib.hi  # the two intervals overlap ...
    d = savings.difference_interval([a], [b], [base], 0.02, n_boot=500, seed=4)
    # ... the paired difference is exactly 10 points
    assert d.point == pytest.approx(10.0)
    assert d.lo == pytest.approx(10.0) and d.hi == pytest.approx(10.0) and d.above == 1.0
    assert d.text() == "+10 [+10, +10]"
    # over two sets of such pairs, drawn by set then repeat: still 10
    d2 = savings.difference_interval([a, a], [b, b], [base, base], 0.02, n_boot=200, resample="sets")
    assert d2.lo == pytest.approx(10.0) and d2.hi == pytest.approx(10.0) and d2.n_sets == 2
    with pytest.raises(ValueError, match="same repeats"):
        savings.difference_interval([a], [_step_curves("b", N, [800, 1000])], [base], 0.02)


@pytest.fixture(scope="module")
def three_strategy_sets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("sets3")
    kw = dict(
        strategies=["random", "mc-entropy", "ensemble-entropy"],
        repeats=3,
        n_steps=24,
        n_pool=8000,
        with_arrays=False,
    )
    return (
        make_fake_run(root / "A", noise=0.004, seed=1, **kw),
        make_fake_run(root / "B", noise=0.004, seed=2, **kw),
    )


def test_savings_cli_writes_both_intervals_coverage_and_pairs(
    three_strategy_sets: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import csv
    import json

    from frustal.cli import main

    a, b = three_strategy_sets
    out = tmp_path / "out"
    args = [
        "savings",
        str(a),
        str(b),
        "--bootstrap",
        "40",
        "--against",
        "ensemble-entropy",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    md = (out / "savings.md").read_text()
    assert md in printed
    assert "two-stage bootstrap interval" in md and "leave one set out (2 folds)" in md
    assert "| MC-dropout + Entropy - Ensemble + Entropy | repeats within each set (2 x 3) |" in md
    assert "| MC-dropout + Entropy - Ensemble + Entropy | sets, then repeats within each (2 x 3) |" in md
    doc = json.loads((out / "savings.json").read_text())
    kinds = {(r["data sets"], r["resample"]) for r in doc["intervals"]}
    assert kinds == {(str(a), "repeats"), (str(b), "repeats"), ("pooled", "repeats"), ("pooled", "sets")}
    cov = doc["coverage"]
    assert len(cov) == 2 * 8 and all(len(c["folds"]) == 2 and c["judged"] <= 2 for c in cov)
    assert [f["left out"] for f in cov[0]["folds"]] == [str(a), str(b)]
    diffs = doc["differences"]
    assert {(d["strategy"], d["other"], d["resample"]) for d in diffs} == {
        ("mc-entropy", "ensemble-entropy", "repeats"),
        ("mc-entropy", "ensemble-entropy", "sets"),
    }
    # the fake MC-dropout curve (tau 1000) lags the ensemble's (tau 900): its saving is lower at 5 %
    five = next(d for d in diffs if d["level"] == 0.05 and d["resample"] == "repeats")
    assert five["point"] < 0
    rows = list(csv.DictReader((out / "savings.csv").open()))
    assert {r["table"] for r in rows} == {"saving", "coverage", "difference"}
    assert main(["savings", str(a), "--pair", "mc-entropy,nope"]) == 1
    assert "'nope'" in capsys.readouterr().err


def test_savings_use_the_finished_repeats(tmp_path: Path) -> None:
    kw = dict(strategies=["random", "ensemble-entropy"], repeats=3, n_steps=16, with_arrays=False)
    done = load_run(make_fake_run(tmp_path / "done", record_plan=True, **kw))
    root = make_fake_run(tmp_path / "busy", record_plan=True, **kw)
    add_unfinished_repeat(root, "ensemble-entropy", 2, steps=0, n_steps=16)
    busy = load_run(root)
    levels = {"cls": (0.10, 0.08)}  # levels the fake Baseline reaches within 16 steps
    a = savings.savings_table([done], levels, n_boot=20)["ensemble-entropy"]
    b = savings.savings_table([busy], levels, n_boot=20)["ensemble-entropy"]
    assert [iv.repeats for iv in b] == [(2,)] * 2 and [iv.repeats for iv in a] == [(3,)] * 2
    # noise-free repeats: two finished repeats give the three's savings (the empty one made them n.r.)
    assert [iv.point for iv in b] == pytest.approx([iv.point for iv in a])
    assert all(iv.point is not None for iv in b)
