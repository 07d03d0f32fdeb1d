"""Label savings with their uncertainty: Table I's savings as bootstrap intervals, over repeats and over
independent data sets.

Table I reads one number off one mean curve; with three repeats and one query step of resolution that
number moves by tens of percent from one set of seeds to the next, and more from one data set to the next.
Here every saving comes with percentile bootstrap intervals:

- **Curves.** For each data set (a run folder, with its own fully trained reference), the per-repeat
  relative errors ``E`` (R, T) of a strategy at the query steps every repeat finished (`eval.tables`'
  definitions: accuracy points ``acc_full - acc``; ``(mse - mse_full) / mse_full``). Errors relative to each
  set's own reference make sets comparable, so several sets pool into one curve: the mean over every
  repeat of every set (a set weighs by its number of repeats), step by step (`_pooled`).
- **Crossing.** The labelled count at which the pooled mean error reaches a level, by Table I's rule
  (``stay`` or ``first``), read either at the step (``read="step"``, Table I's reading) or
  ``read="interpolate"``: linearly between the last labelled count outside the level and the first within,
  which removes the query step's rounding (a crossing is then any real count, not a multiple of 200).
- **Saving.** ``(n_baseline - n_strategy) / n_baseline`` in percent.
- **Interval within sets** (``resample="repeats"``). ``n_boot`` resamples: within each set, the
  strategy's repeats and the Baseline's repeats are drawn with replacement (separately), the pooled curves
  are rebuilt, and the saving is read again. The interval is the (alpha/2, 1 - alpha/2) percentiles over
  the resamples in which both curves reach the level; the share of resamples in which either does not is
  reported beside it (``unreached``), since an interval that drops many resamples is optimistic. It says
  how far the loop's seeds move the saving on *these* sets, not how far another data set would.
- **Interval over sets** (``resample="sets"``): the two-stage (hierarchical) bootstrap of nested data:
  the S data sets are drawn with replacement (the same draw for the strategy and the Baseline: a saving
  compares two curves on one set), then, within each drawn set, its repeats as above. Sets are the
  independent units: repeats of one set share its frames, pool, test set and reference network, so
  resampling repeats alone treats S x R correlated curves as independent and leaves the set-to-set
  spread out, which is the spread a user with another data set meets. The second stage keeps the
  within-set noise in the interval (with replacement at both stages the within-set variance counts about
  twice, so the interval errs wide rather than narrow). With few sets it is coarse: S sets give only
  C(2S - 1, S) distinct draws of sets (3 for two sets), so the interval hardly reaches beyond the sets' own
  savings; with one set it is the within-set interval.
- **Leave one set out** (`leave_one_set_out`): the check of the set-level interval: for each set, the
  interval from the other sets, and whether it holds the left-out set's own saving; the coverage over
  every fold. It asks more than a confidence interval for the mean promises (the new set's saving
  scatters around the mean by the between-set spread and its own repeats' noise), and it is the question
  the headline answers for a user: what saving to expect on the next data set.
- **Paired difference** (`difference_interval`): two strategies ran on the same sets with the same
  repeats (seeds); each draw resamples the shared (set, repeat) units once and reads both savings, so
  the difference's interval keeps what the two share out of the difference.

All arrays are numpy; the random generator is seeded (``seed``), so a report is reproducible.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from eval.curves import Curve, learning_curves
from eval.ledger_io import Run
from eval.tables import relative_error
from eval.tables import samples_to_reach as crossing

T = TypeVar("T")


@dataclass(frozen=True)
class ErrorCurves:
    """One strategy's per-repeat relative errors on one data set: n_labelled (T,), errors (R, T), at the
    query steps every repeat finished."""

    strategy: str
    n_labelled: np.ndarray
    errors: np.ndarray


def error_curves(
    run: Run, task: str, two_sided: bool = False, metric_curves: dict[str, Curve] | None = None
) -> dict[str, ErrorCurves]:
    """Relative-error curves of every strategy of ``run`` for ``task`` (``"cls"`` or ``"loc"``).

    Needs ``RUN/full/metrics.json`` (the reference): a ValueError names the folder otherwise."""
    if run.full_metrics is None:
        raise ValueError(f"{run.path}/full/metrics.json is missing: savings need the fully trained network")
    metric = "accuracy" if task == "cls" else "mse"
    full = float(run.full_metrics["accuracy" if task == "cls" else "mse"])
    curves = metric_curves if metric_curves is not None else learning_curves(run, metric)
    out = {}
    for s, c in curves.items():
        c = c.restrict(c.complete)
        out[s] = ErrorCurves(s, c.n_labelled, relative_error(c.values, task, full, two_sided))
    return out


def _pooled(groups: Sequence[ErrorCurves]) -> tuple[np.ndarray, np.ndarray]:
    """The sets' curves aligned by query step, all their repeats stacked: n (T,), errors (sum R, T).

    Sets of one profile differ in their labelled counts only by the initial set (a rare class with fewer
    samples than ``initial_per_class``): the pooled count of a step is the mean of the sets' counts. Counts
    further apart than a quarter of a query step mean another profile: a ValueError."""
    t = min(g.n_labelled.size for g in groups)
    ns = np.stack([g.n_labelled[:t] for g in groups])
    n0 = ns.mean(axis=0)
    step = float(np.median(np.diff(n0))) if t > 1 else 0.0
    if len(groups) > 1 and np.abs(ns - n0).max() > 0.25 * max(step, 1.0):
        raise ValueError(
            f"{groups[0].strategy}: the data sets query different labelled counts "
            f"({', '.join(str(r.tolist()) for r in ns)}): pool only runs of one profile"
        )
    return n0, np.concatenate([g.errors[:, :t] for g in groups], axis=0)


RESAMPLES: tuple[str, ...] = ("repeats", "sets")
"""How a bootstrap draw is made: ``"repeats"`` keeps every data set and draws its repeats with replacement
(the within-set interval); ``"sets"`` draws the data sets with replacement, then the repeats within each
drawn set (the two-stage, set-level interval)."""

Draw = list[tuple[int, tuple[np.ndarray, ...]]]
"""One draw of `draw_units`: (set index, repeat indices per group) per drawn set."""

RESAMPLE_WORDS = {"repeats": "repeats within each set", "sets": "sets, then repeats within each"}


def draw_units(rng: np.random.Generator, sizes: Sequence[Sequence[int]], resample: str = "repeats") -> Draw:
    """One bootstrap draw of the (set, repeat) units: the resampler every interval here uses.

    ``sizes[k][j]``: the number of repeats of group j on set k (a group: the curves whose repeats are the
    same units and are drawn together, e.g. two strategies run with the same seeds; other groups are
    drawn on their own). Returns one entry per drawn set: its index k and, per group, R_kj repeat indices
    drawn with replacement. ``resample="repeats"``: the S sets in order; ``"sets"``: S sets drawn with
    replacement first (a set drawn twice gets two independent draws of its repeats)."""
    if resample not in RESAMPLES:
        raise ValueError(f"unknown resampling {resample!r}; known: {', '.join(RESAMPLES)}")
    n_sets = len(sizes)
    sets = rng.integers(0, n_sets, n_sets) if resample == "sets" else np.arange(n_sets)
    return [(int(k), tuple(rng.integers(0, r, r) for r in sizes[k])) for k in sets]


def _bootstrap(
    sizes: Sequence[Sequence[int]],
    resample: str,
    n_boot: int,
    seed: int,
    value: Callable[[Draw], float | None],
) -> np.ndarray:
    """(n_boot,) ``value`` of each of ``n_boot`` seeded draws of `draw_units` (NaN where it is None)."""
    rng = np.random.default_rng(seed)
    boot = np.full(n_boot, np.nan)
    for b in range(n_boot):
        v = value(draw_units(rng, sizes, resample))
        if v is not None:
            boot[b] = v
    return boot


def _drawn_mean(draw: Draw, curves: Sequence[ErrorCurves], group: int, t: int) -> np.ndarray:
    """(t,) mean error over the drawn repeats (of draw group ``group``) of every drawn set."""
    return np.concatenate([curves[k].errors[idx[group]][:, :t] for k, idx in draw]).mean(axis=0)


def _percentiles(boot: np.ndarray, confidence: float) -> tuple[float | None, float | None, float]:
    """(lo, hi, share unreached) of the resampled values ``boot`` (NaN: a curve did not reach): the
    (alpha/2, 1 - alpha/2) percentiles of the finite ones, None when fewer than half are finite."""
    ok = np.isfinite(boot)
    unreached = 1.0 - float(ok.mean()) if boot.size else 1.0
    if boot.size == 0 or ok.sum() < max(1, boot.size // 2):
        return None, None, unreached
    a = (1 - confidence) / 2
    lo, hi = (float(x) for x in np.quantile(boot[ok], [a, 1 - a]))
    return lo, hi, unreached


@dataclass(frozen=True)
class SavingInterval:
    """A saving (percent, vs the Baseline) with its bootstrap interval.

    point: from the pooled mean curves (None if either does not reach the level); lo, hi: the interval
    (None if fewer than half the resamples reach); n_strategy, n_baseline: the crossings of the point
    estimate; unreached: share of resamples in which either curve does not reach the level; resample: how
    the draws were made (`RESAMPLES`); repeats, baseline_repeats: the repeats per data set behind it."""

    strategy: str
    task: str
    level: float
    point: float | None
    lo: float | None
    hi: float | None
    n_strategy: float | None
    n_baseline: float | None
    unreached: float
    n_boot: int
    confidence: float
    resample: str = "repeats"
    repeats: tuple[int, ...] = ()
    baseline_repeats: tuple[int, ...] = ()

    @property
    def n_sets(self) -> int:
        return len(self.repeats)

    def text(self) -> str:
        """``+24% [+12, +38]``, ``n.r.`` or ``+24% [n/a]``."""
        if self.point is None:
            return "n.r." if self.n_strategy is None else "Baseline n.r."
        s = f"{self.point:+.0f}%"
        if self.lo is None or self.hi is None:
            return s + " [n/a]"
        s += f" [{self.lo:+.0f}, {self.hi:+.0f}]"
        if self.unreached > 0.005:
            s += f" ({100 * self.unreached:.0f}% n.r.)"
        return s


def _saving(nb: float | None, ns: float | None) -> float | None:
    if nb is None or ns is None or nb <= 0:
        return None
    return 100.0 * (nb - ns) / nb


def _check(strategy: Sequence[ErrorCurves], baseline: Sequence[ErrorCurves], confidence: float) -> None:
    if len(strategy) != len(baseline) or not strategy:
        raise ValueError("strategy and baseline need one error curve per data set, the same sets")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")


def _point(
    strategy: Sequence[ErrorCurves], baseline: Sequence[ErrorCurves], level: float, rule: str, read: str
) -> tuple[float | None, float | None, float | None]:
    """(saving, n_strategy, n_baseline) of the pooled mean curves."""
    ns_n, ns_e = _pooled(strategy)
    nb_n, nb_e = _pooled(baseline)
    n_s = crossing(ns_n, ns_e.mean(axis=0), level, rule, read) if ns_e.size else None
    n_b = crossing(nb_n, nb_e.mean(axis=0), level, rule, read) if nb_e.size else None
    return _saving(n_b, n_s), n_s, n_b


def saving_interval(
    strategy: Sequence[ErrorCurves],
    baseline: Sequence[ErrorCurves],
    level: float,
    task: str = "cls",
    rule: str = "stay",
    read: str = "step",
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    resample: str = "repeats",
) -> SavingInterval:
    """The saving of ``strategy`` against ``baseline`` at ``level``, pooled over data sets.

    ``strategy`` and ``baseline``: one `ErrorCurves` per data set, in the same order (the same sets).
    ``resample``: within sets (``"repeats"``) or two-stage (``"sets"``, `draw_units`); the sets drawn are
    the same for both curves, their repeats are drawn separately."""
    _check(strategy, baseline, confidence)
    point, n_s, n_b = _point(strategy, baseline, level, rule, read)
    ns_n, nb_n = _pooled(strategy)[0], _pooled(baseline)[0]
    sizes = [(gs.errors.shape[0], gb.errors.shape[0]) for gs, gb in zip(strategy, baseline)]

    def value(draw: Draw) -> float | None:
        es = _drawn_mean(draw, strategy, 0, ns_n.size)
        eb = _drawn_mean(draw, baseline, 1, nb_n.size)
        return _saving(crossing(nb_n, eb, level, rule, read), crossing(ns_n, es, level, rule, read))

    boot = _bootstrap(sizes, resample, n_boot, seed, value)
    lo, hi, unreached = _percentiles(boot, confidence)
    return SavingInterval(
        strategy[0].strategy,
        task,
        float(level),
        point,
        lo,
        hi,
        n_s,
        n_b,
        unreached,
        n_boot,
        confidence,
        resample,
        tuple(int(r) for r, _ in sizes),
        tuple(int(r) for _, r in sizes),
    )


@dataclass(frozen=True)
class Coverage:
    """Leave-one-set-out check of the set-level interval at one level: for each data set k, the two-stage
    interval from the other sets, and whether it holds set k's own point estimate.

    folds: (point of set k, lo, hi of the others' interval) per set, in the sets' order (None where a curve
    does not reach, or the interval is n/a); covered: folds whose point lies in the interval; judged: folds
    with both a point and an interval."""

    strategy: str
    task: str
    level: float
    folds: tuple[tuple[float | None, float | None, float | None], ...]
    n_boot: int
    confidence: float

    @property
    def judged(self) -> int:
        return sum(1 for p, lo, hi in self.folds if p is not None and lo is not None and hi is not None)

    @property
    def covered(self) -> int:
        return sum(
            1
            for p, lo, hi in self.folds
            if p is not None and lo is not None and hi is not None and lo <= p <= hi
        )

    def text(self) -> str:
        """``1/2`` (covered / judged folds), or ``n/a``."""
        return f"{self.covered}/{self.judged}" if self.judged else "n/a"


def leave_one_set_out(
    strategy: Sequence[ErrorCurves],
    baseline: Sequence[ErrorCurves],
    level: float,
    task: str = "cls",
    rule: str = "stay",
    read: str = "step",
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Coverage:
    """`Coverage` of the set-level interval over ``len(strategy)`` >= 2 folds. With two sets the others'
    interval is one set's (the two-stage draw of a single set is its within-set draw)."""
    _check(strategy, baseline, confidence)
    if len(strategy) < 2:
        raise ValueError("leaving one set out needs at least two data sets")
    folds = []
    for k in range(len(strategy)):
        rest = [i for i in range(len(strategy)) if i != k]
        iv = saving_interval(
            [strategy[i] for i in rest],
            [baseline[i] for i in rest],
            level,
            task,
            rule,
            read,
            n_boot,
            confidence,
            seed,
            "sets",
        )
        own = _point([strategy[k]], [baseline[k]], level, rule, read)[0]
        folds.append((own, iv.lo, iv.hi))
    return Coverage(strategy[0].strategy, task, float(level), tuple(folds), n_boot, confidence)


@dataclass(frozen=True)
class DifferenceInterval:
    """The paired difference of two strategies' savings, ``strategy`` minus ``other``, in percentage points
    of the Baseline's labels (equal to ``100 (n_other - n_strategy) / n_baseline``), with its bootstrap
    interval.

    point: from the pooled mean curves (None if a curve does not reach); lo, hi: the interval; above: the
    share of the reaching resamples in which the difference is > 0; unreached: the share in which a curve
    does not reach; repeats: the shared repeats per data set."""

    strategy: str
    other: str
    task: str
    level: float
    point: float | None
    lo: float | None
    hi: float | None
    above: float | None
    unreached: float
    n_boot: int
    confidence: float
    resample: str
    repeats: tuple[int, ...]

    @property
    def n_sets(self) -> int:
        return len(self.repeats)

    def text(self) -> str:
        """``+9 [+3, +15]`` (points), ``n.r.`` or ``+9 [n/a]``."""
        if self.point is None:
            return "n.r."
        s = f"{self.point:+.0f}"
        if self.lo is None or self.hi is None:
            return s + " [n/a]"
        s += f" [{self.lo:+.0f}, {self.hi:+.0f}]"
        if self.unreached > 0.005:
            s += f" ({100 * self.unreached:.0f}% n.r.)"
        return s


def difference_interval(
    strategy: Sequence[ErrorCurves],
    other: Sequence[ErrorCurves],
    baseline: Sequence[ErrorCurves],
    level: float,
    task: str = "cls",
    rule: str = "stay",
    read: str = "step",
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    resample: str = "repeats",
) -> DifferenceInterval:
    """Paired bootstrap of ``saving(strategy) - saving(other)`` at ``level``, pooled over data sets.

    The two strategies ran on the same sets with the same repeats (seeds), so their repeat r of set k is
    one unit: each draw resamples the (set, repeat) units once (`draw_units`, one group for both) and
    reads both savings off it, against the same draw of the Baseline's repeats. What the two share (the
    set, the initial labelled set and seeds of a repeat, the Baseline) then cancels in the difference,
    which two separate intervals cannot show. A ValueError if the two have other repeat counts."""
    _check(strategy, baseline, confidence)
    _check(other, baseline, confidence)
    for a, b in zip(strategy, other):
        if a.errors.shape[0] != b.errors.shape[0]:
            raise ValueError(
                f"{a.strategy} and {b.strategy}: {a.errors.shape[0]} and {b.errors.shape[0]} repeats on one "
                "data set; a paired difference needs the same repeats"
            )
    pa, pb = _point(strategy, baseline, level, rule, read)[0], _point(other, baseline, level, rule, read)[0]
    point = None if pa is None or pb is None else pa - pb
    na, no, nb = _pooled(strategy)[0], _pooled(other)[0], _pooled(baseline)[0]
    sizes = [(a.errors.shape[0], b.errors.shape[0]) for a, b in zip(strategy, baseline)]

    def value(draw: Draw) -> float | None:
        n_b = crossing(nb, _drawn_mean(draw, baseline, 1, nb.size), level, rule, read)
        sa = _saving(n_b, crossing(na, _drawn_mean(draw, strategy, 0, na.size), level, rule, read))
        so = _saving(n_b, crossing(no, _drawn_mean(draw, other, 0, no.size), level, rule, read))
        return None if sa is None or so is None else sa - so

    boot = _bootstrap(sizes, resample, n_boot, seed, value)
    lo, hi, unreached = _percentiles(boot, confidence)
    ok = np.isfinite(boot)
    above = float(np.mean(boot[ok] > 0)) if ok.any() else None
    return DifferenceInterval(
        strategy[0].strategy,
        other[0].strategy,
        task,
        float(level),
        point,
        lo,
        hi,
        above,
        unreached,
        n_boot,
        confidence,
        resample,
        tuple(int(r) for r, _ in sizes),
    )


SetCurves = dict[str, list[dict[str, ErrorCurves]]]
"""Per task (``"cls"``, ``"loc"``), one {strategy: `ErrorCurves`} per data set, in the sets' order."""


def set_curves(runs: Sequence[Run | Path | str], tasks: Sequence[str], two_sided: bool = False) -> SetCurves:
    """The error curves of every strategy of every run (an independent data set each: a `Run`, or the
    folder of a run or of a committed result, `result_error_curves`) for each task."""

    def curves(r: Run | Path | str, task: str) -> dict[str, ErrorCurves]:
        if isinstance(r, Run):
            return error_curves(r, task, two_sided)
        return result_error_curves(r, task, two_sided)

    return {task: [curves(r, task) for r in runs] for task in tasks}


def _shared(sets: list[dict[str, ErrorCurves]], baseline: str) -> list[str]:
    """The strategies (not the Baseline) that every set has, in the first set's order; [] without a
    Baseline in every set."""
    if not sets or not all(baseline in x for x in sets):
        return []
    return [s for s in sets[0] if s != baseline and all(s in x for x in sets)]


def savings_table(
    runs: Sequence[Run | Path | str] | SetCurves,
    levels: dict[str, Sequence[float]],
    baseline: str = "random",
    rule: str = "stay",
    read: str = "step",
    two_sided: bool = False,
    n_boot: int = 2000,
    seed: int = 0,
    resample: str = "repeats",
) -> dict[str, list[SavingInterval]]:
    """Savings with intervals of every strategy that all ``runs`` have (or the `SetCurves` of them),
    pooled over the runs, at ``levels`` {"cls": (...), "loc": (...)}: {strategy: [cls levels..., loc
    levels...]}; ``resample`` as in `saving_interval`."""
    per_task = runs if isinstance(runs, dict) else set_curves(runs, list(levels), two_sided)
    return _by_strategy(
        per_task,
        levels,
        baseline,
        lambda st, base, level, task: saving_interval(
            st, base, level, task, rule, read, n_boot, seed=seed, resample=resample
        ),
    )


def _by_strategy(
    curves: SetCurves,
    levels: dict[str, Sequence[float]],
    baseline: str,
    cell: Callable[[list[ErrorCurves], list[ErrorCurves], float, str], T],
) -> dict[str, list[T]]:
    """``cell(strategy's curves, Baseline's curves, level, task)`` (one curve per set) of every strategy
    all sets share, at every level: {strategy: [cls levels..., loc levels...]}."""
    out: dict[str, list[T]] = {}
    for task, lv in levels.items():
        sets = curves[task]
        for name in _shared(sets, baseline):
            for level in lv:
                out.setdefault(name, []).append(
                    cell([x[name] for x in sets], [x[baseline] for x in sets], level, task)
                )
    return out


def coverage_table(
    curves: SetCurves,
    levels: dict[str, Sequence[float]],
    baseline: str = "random",
    rule: str = "stay",
    read: str = "step",
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, list[Coverage]]:
    """`leave_one_set_out` of every shared strategy at ``levels`` (needs two sets or more):
    {strategy: [cls levels..., loc levels...]}."""
    return _by_strategy(
        curves,
        levels,
        baseline,
        lambda st, base, level, task: leave_one_set_out(st, base, level, task, rule, read, n_boot, seed=seed),
    )


def difference_table(
    curves: SetCurves,
    levels: dict[str, Sequence[float]],
    pairs: Sequence[tuple[str, str]],
    baseline: str = "random",
    rule: str = "stay",
    read: str = "step",
    n_boot: int = 2000,
    seed: int = 0,
    resample: str = "repeats",
) -> list[DifferenceInterval]:
    """`difference_interval` of each (strategy, other) of ``pairs`` at every level, in order. A ValueError
    names a strategy that some set (or the Baseline) lacks."""
    out = []
    for task, lv in levels.items():
        sets = curves[task]
        known = _shared(sets, baseline)
        for a, b in pairs:
            for name in (a, b):
                if name not in known:
                    raise ValueError(
                        f"strategy {name!r} is not in every data set beside the Baseline {baseline!r} "
                        f"(shared: {', '.join(known) or 'none'})"
                    )
            for level in lv:
                out.append(
                    difference_interval(
                        [x[a] for x in sets],
                        [x[b] for x in sets],
                        [x[baseline] for x in sets],
                        level,
                        task,
                        rule,
                        read,
                        n_boot,
                        seed=seed,
                        resample=resample,
                    )
                )
    return out


def _sets_x_repeats(repeats: Sequence[int]) -> str:
    """``2 x 3`` (sets x repeats) when every set has as many repeats, else ``3 + 2``."""
    if len(set(repeats)) == 1:
        return f"{len(repeats)} x {repeats[0]}" if len(repeats) > 1 else str(repeats[0])
    return " + ".join(str(r) for r in repeats)


@dataclass(frozen=True)
class SavingsDocument:
    """What `frustal savings` prints and writes: ``markdown`` (the tables), ``record`` (JSON-ready: every
    interval, coverage and difference), ``csv`` (the same in long form, one row each, column ``table``)."""

    markdown: str
    record: dict
    csv: str


def savings_document(
    folders: Sequence[Run | Path | str],
    baseline: str = "random",
    rule: str = "stay",
    read: str = "step",
    two_sided: bool = False,
    n_boot: int = 2000,
    seed: int = 0,
    pairs: Sequence[tuple[str, str]] = (),
    against: str | None = None,
    levels: dict[str, Sequence[float]] | None = None,
) -> SavingsDocument:
    """Savings of every strategy that all ``folders`` (one independent data set each) have: per set and
    pooled with the within-set interval; with two sets or more also the set-level interval and the
    leave-one-set-out coverage; the paired differences of ``pairs`` and of every strategy against
    ``against`` (within sets, and over sets with two or more)."""
    import dataclasses

    from core.names import display_name
    from eval.tables import CLS_LEVELS, LOC_LEVELS, to_csv

    levels = levels if levels is not None else {"cls": CLS_LEVELS, "loc": LOC_LEVELS}
    labels = [str(f.path if isinstance(f, Run) else f) for f in folders]
    curves = set_curves(folders, list(levels), two_sided)
    n_sets = len(labels)
    head = [f"{'acc' if t == 'cls' else 'MSE'} {100 * v:g}%" for t, lv in levels.items() for v in lv]
    bar = "|---|---|" + "---|" * len(head)
    base = display_name(baseline)
    kw = dict(baseline=baseline, rule=rule, read=read, n_boot=n_boot, seed=seed)
    out: list[str] = []
    intervals, coverage, differences, rows = [], [], [], []

    def saving_rows(label: str, table: dict[str, list[SavingInterval]]) -> None:
        for s, cells in table.items():
            reps = _sets_x_repeats(cells[0].repeats)
            out.append(f"| {display_name(s)} | {reps} | " + " | ".join(iv.text() for iv in cells) + " |")
            for iv in cells:
                intervals.append({"data sets": label, **dataclasses.asdict(iv)})
                rows.append(
                    {
                        "table": "saving",
                        "data sets": label,
                        "resample": iv.resample,
                        "strategy": s,
                        "task": iv.task,
                        "relative_error": iv.level,
                        "point": _r(iv.point),
                        "lo": _r(iv.lo),
                        "hi": _r(iv.hi),
                        "n_strategy": _r(iv.n_strategy, 1),
                        "n_baseline": _r(iv.n_baseline, 1),
                        "share_unreached": round(iv.unreached, 4),
                        "sets": iv.n_sets,
                        "repeats": "+".join(map(str, iv.repeats)),
                        "baseline_repeats": "+".join(map(str, iv.baseline_repeats)),
                    }
                )

    groups = (
        [(labels[k], {t: [c[k]] for t, c in curves.items()}) for k in range(n_sets)] if n_sets > 1 else []
    )
    pooled = "pooled" if n_sets > 1 else labels[0]
    groups.append((pooled, curves))
    for label, cs in groups:
        table = savings_table(cs, levels, resample="repeats", **kw)
        brep = _baseline_repeats(table)
        where = f"pooled over {n_sets} data sets" if cs is curves and n_sets > 1 else label
        out += [
            "",
            f"{where}: saving vs {base} (repeats: {brep}), 95% bootstrap interval over the repeats "
            f"within each set ({n_boot} resamples)",
            "| strategy | "
            + ("sets x repeats" if cs is curves and n_sets > 1 else "repeats")
            + " | "
            + " | ".join(head)
            + " |",
            bar,
        ]
        saving_rows(label, table)
    if n_sets > 1:
        table = savings_table(curves, levels, resample="sets", **kw)
        out += [
            "",
            f"pooled over {n_sets} data sets: saving vs {base}, 95% two-stage bootstrap interval (the "
            f"{n_sets} sets drawn with replacement, then the repeats within each drawn set; "
            f"{n_boot} resamples)",
            "| strategy | sets x repeats | " + " | ".join(head) + " |",
            bar,
        ]
        saving_rows("pooled", table)
        cov = coverage_table(curves, levels, **kw)
        out += [
            "",
            f"leave one set out ({n_sets} folds): does the two-stage interval of the other sets hold the "
            "left-out set's own saving? covered / folds",
            "| strategy | folds | " + " | ".join(head) + " |",
            bar,
        ]
        for s, cells in cov.items():
            out.append(f"| {display_name(s)} | {n_sets} | " + " | ".join(c.text() for c in cells) + " |")
            for c in cells:
                folds = [
                    {"left out": labels[k], "point": p, "lo": lo, "hi": hi}
                    for k, (p, lo, hi) in enumerate(c.folds)
                ]
                coverage.append(
                    {
                        "strategy": s,
                        "task": c.task,
                        "level": c.level,
                        "covered": c.covered,
                        "judged": c.judged,
                        "folds": folds,
                        "n_boot": c.n_boot,
                        "confidence": c.confidence,
                    }
                )
                rows.append(
                    {
                        "table": "coverage",
                        "data sets": "leave one out",
                        "resample": "sets",
                        "strategy": s,
                        "task": c.task,
                        "relative_error": c.level,
                        "covered": c.covered,
                        "folds": c.judged,
                        "sets": n_sets,
                    }
                )
        for task in levels:
            covered = sum(c.covered for cells in cov.values() for c in cells if c.task == task)
            judged = sum(c.judged for cells in cov.values() for c in cells if c.task == task)
            what = "accuracy" if task == "cls" else "MSE"
            out.append(f"\nover every strategy, fold and {what} level: {covered} of {judged} folds covered")
    pairs = list(pairs)
    if against is not None:
        shared = _shared(curves[next(iter(levels))], baseline)
        if against not in shared:
            raise ValueError(
                f"--against {against!r}: not a strategy of every set (shared: {', '.join(shared)})"
            )
        pairs += [(s, against) for s in shared if s != against and (s, against) not in pairs]
    if pairs:
        out += [
            "",
            f"paired difference of savings vs {base}, A - B in percentage points of the {base}'s labels, "
            "95% bootstrap interval (each draw resamples the (set, repeat) units the two share once)",
            "| A - B | resampling | " + " | ".join(head) + " |",
            bar,
        ]
        for resample in ("repeats", "sets") if n_sets > 1 else ("repeats",):
            diffs = difference_table(curves, levels, pairs, resample=resample, **kw)
            for a, b in pairs:
                cells = [d for d in diffs if (d.strategy, d.other) == (a, b)]
                how = f"{RESAMPLE_WORDS[resample]} ({_sets_x_repeats(cells[0].repeats)})"
                out.append(
                    f"| {display_name(a)} - {display_name(b)} | {how} | "
                    + " | ".join(d.text() for d in cells)
                    + " |"
                )
            for d in diffs:
                differences.append({"data sets": pooled, **dataclasses.asdict(d)})
                rows.append(
                    {
                        "table": "difference",
                        "data sets": pooled,
                        "resample": d.resample,
                        "strategy": d.strategy,
                        "other": d.other,
                        "task": d.task,
                        "relative_error": d.level,
                        "point": _r(d.point),
                        "lo": _r(d.lo),
                        "hi": _r(d.hi),
                        "share_above": "" if d.above is None else round(d.above, 4),
                        "share_unreached": round(d.unreached, 4),
                        "sets": d.n_sets,
                        "repeats": "+".join(map(str, d.repeats)),
                    }
                )
    record = {
        "crossing": read,
        "rule": rule,
        "baseline": baseline,
        "data sets": labels,
        "intervals": intervals,
        "coverage": coverage,
        "differences": differences,
    }
    return SavingsDocument("\n".join(out).lstrip("\n") + "\n", record, to_csv(rows))


def _r(v: float | None, nd: int = 2) -> float | str:
    return "" if v is None else round(v, nd)


def _baseline_repeats(table: dict[str, list[SavingInterval]]) -> str:
    first = next((cells[0] for cells in table.values() if cells), None)
    return "none" if first is None else _sets_x_repeats(first.baseline_repeats)


def curves_from_csv(path: Path | str, metric: str) -> dict[str, Curve]:
    """The learning curves a report wrote (``report/fig3_learning_curves.csv``: strategy, metric, step,
    n_labelled, mean, std, repeats, r0, r1, ...), so that committed results without their ledgers can be
    read again: {strategy: Curve} of ``metric``."""
    import csv

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no learning-curve CSV at {path}")
    rows: dict[str, list[dict[str, str]]] = {}
    with path.open() as f:
        for r in csv.DictReader(f):
            if r.get("metric") == metric:
                rows.setdefault(r["strategy"], []).append(r)
    out = {}
    for s, rs in rows.items():
        rs.sort(key=lambda r: int(r["step"]))
        reps = sorted((k for k in rs[0] if k and k[0] == "r" and k[1:].isdigit()), key=lambda k: int(k[1:]))
        values = np.array([[float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rs] for k in reps])
        # a repeat without a finished step (a grid in progress) carries nothing: left out, as `load_run` does
        keep = np.isfinite(values).any(axis=1) if values.size else np.zeros(0, bool)
        steps = np.array([int(r["step"]) for r in rs])
        n = np.array([float(r["n_labelled"]) for r in rs])
        ids = tuple(int(k[1:]) for k, ok in zip(reps, keep) if ok)
        out[s] = Curve(s, metric, steps, n, values[keep], ids)
    return out


def result_error_curves(folder: Path | str, task: str, two_sided: bool = False) -> dict[str, ErrorCurves]:
    """`error_curves` of a run folder (its ledgers) or of a committed result folder (``full_metrics.json``
    and ``report/fig3_learning_curves.csv`` or ``report/fig7_pretrained.csv``, as in ``results/``)."""
    from eval.ledger_io import load_run

    folder = Path(folder)
    if (folder / "ledgers").is_dir():
        return error_curves(load_run(folder), task, two_sided)
    import json

    full_path = folder / "full_metrics.json"
    if not full_path.is_file():
        raise FileNotFoundError(f"{folder}: neither ledgers/ nor full_metrics.json (a committed result)")
    full = json.loads(full_path.read_text())
    metric = "accuracy" if task == "cls" else "mse"
    # the first setting's report writes Fig. 3's curves, the second setting's Fig. 7's
    csvs = [folder / "report" / f for f in ("fig3_learning_curves.csv", "fig7_pretrained.csv")]
    curves = curves_from_csv(next((p for p in csvs if p.is_file()), csvs[0]), metric)
    fake = Run(folder, {}, {}, full, None, [])
    return error_curves(fake, task, two_sided, metric_curves=curves)
