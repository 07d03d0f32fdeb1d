"""Learning curves: a per-step metric against the number of labelled samples, over repeats.

A curve aligns the repeats of one strategy by query step (step 0 = the initial labelled set). Repeats of a
run in progress (or with a missing step) may lack some steps: their entries are NaN, and the mean / std at
a step use the repeats that have it. `Curve.complete` marks the steps every repeat has finished; Table I
uses only those, so a mean is never taken over a changing set of repeats.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eval.ledger_io import Ledger, Run

METRICS: dict[str, str] = {
    "accuracy": "Recognition accuracy",
    "mse": "Mean squared error of t",
    "mse_w": "MSE of w / w_max",
    "mse_l": "MSE of l / l_max",
    "mse_h": "MSE of h / h_max",
    "mse_d": "MSE of d / d_max",
    "ensemble_accuracy": "Accuracy of the ensemble / MC mean",
    "ensemble_mse": "MSE of the ensemble / MC mean",
}
"""Step columns that make a learning curve, with axis labels."""


def _nanmean(a: np.ndarray) -> np.ndarray:
    """Column mean over the finite entries of (R, T) ``a``; NaN (without a warning) where none is."""
    ok = np.isfinite(a)
    n = ok.sum(axis=0)
    s = np.where(ok, a, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


@dataclass(frozen=True)
class Curve:
    """One strategy's metric over the query steps.

    steps (T,) int; n_labelled (T,) float (mean over the repeats that have the step);
    values (R, T) float, NaN where a repeat has not finished that step; repeats (R,) repeat ids.
    """

    strategy: str
    metric: str
    steps: np.ndarray
    n_labelled: np.ndarray
    values: np.ndarray
    repeats: tuple[int, ...]

    @property
    def count(self) -> np.ndarray:
        """(T,) number of repeats that finished each step."""
        return np.sum(np.isfinite(self.values), axis=0)

    @property
    def complete(self) -> np.ndarray:
        """(T,) bool: every repeat finished this step."""
        return self.count == self.values.shape[0]

    @property
    def mean(self) -> np.ndarray:
        """(T,) mean over the repeats that finished each step."""
        return _nanmean(self.values)

    @property
    def std(self) -> np.ndarray:
        """(T,) population standard deviation over repeats (0 for a single repeat)."""
        v = self.values
        m = self.mean
        n = np.maximum(self.count, 1)
        return np.sqrt(np.nansum((v - m) ** 2, axis=0) / n)

    def restrict(self, mask: np.ndarray) -> Curve:
        """The curve at the steps where ``mask`` (T,) is True."""
        return Curve(
            self.strategy,
            self.metric,
            self.steps[mask],
            self.n_labelled[mask],
            self.values[:, mask],
            self.repeats,
        )


def curve_from_ledgers(strategy: str, ledgers: list[Ledger], metric: str) -> Curve:
    """Align the finished steps of ``ledgers`` (the repeats of one strategy) for ``metric``."""
    rows = [led.steps() for led in ledgers]
    all_steps = sorted({int(s) for r in rows for s in r.step})
    steps = np.array(all_steps, dtype=np.int64)
    idx = {s: j for j, s in enumerate(all_steps)}
    values = np.full((len(rows), steps.size), np.nan)
    nl = np.full((len(rows), steps.size), np.nan)
    for i, r in enumerate(rows):
        col = r.column(metric)
        for j, s in enumerate(r.step):
            values[i, idx[int(s)]] = col[j]
            nl[i, idx[int(s)]] = r.columns["n_labelled"][j]
    n_labelled = _nanmean(nl) if len(rows) else np.zeros(0)
    return Curve(strategy, metric, steps, n_labelled, values, tuple(led.repeat for led in ledgers))


def learning_curves(run: Run, metric: str = "accuracy") -> dict[str, Curve]:
    """Curves of every strategy of ``run`` (paper order) that has at least one finished step."""
    out: dict[str, Curve] = {}
    for s in run.strategies:
        c = curve_from_ledgers(s, run.ledgers[s], metric)
        if c.steps.size:
            out[s] = c
    return out


def per_class_curves(run: Run, strategy: str) -> dict[str, Curve]:
    """Per-class accuracy curves of one strategy: {class name: Curve} (metric ``acc:<class>``)."""
    ledgers = run.ledgers.get(strategy, [])
    rows = [led.steps() for led in ledgers]
    names: list[str] = []
    for r in rows:
        for d in r.per_class_accuracy:
            names += [k for k in d if k not in names]
    all_steps = sorted({int(s) for r in rows for s in r.step})
    idx = {s: j for j, s in enumerate(all_steps)}
    out: dict[str, Curve] = {}
    nl = np.full((len(rows), len(all_steps)), np.nan)
    for i, r in enumerate(rows):
        for j, s in enumerate(r.step):
            nl[i, idx[int(s)]] = r.columns["n_labelled"][j]
    n_labelled = _nanmean(nl) if rows else np.zeros(0)
    for name in names:
        values = np.full((len(rows), len(all_steps)), np.nan)
        for i, r in enumerate(rows):
            for j, s in enumerate(r.step):
                values[i, idx[int(s)]] = r.per_class_accuracy[j].get(name, np.nan)
        out[name] = Curve(
            strategy,
            f"acc:{name}",
            np.array(all_steps, np.int64),
            n_labelled,
            values,
            tuple(led.repeat for led in ledgers),
        )
    return out
