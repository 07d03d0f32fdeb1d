"""Sparsification ("error curve", the paper's Fig. 6, after Ilg et al. 2018).

Per test sample: the uncertainty is the predictive entropy H[y|x] (nats) of the estimator's mean
prediction ``test_probs_unc``; the error is the cross-entropy loss -log p(y_true|x) (nats) of the same
prediction. The error curve removes the most uncertain fraction f of the samples (f = 0, 1/K, ..., up to
``max_fraction``) and averages the error of the rest; the oracle ("benchmark") removes by the true error
instead, so it is the lowest curve possible for those predictions. Each estimator has its own oracle.

"Error sum" (paper, Fig. 6b): the mean absolute deviation between the curve and its oracle over the
fractions. The paper plots the cross-entropy itself and does not mention normalisation, so the curves and
the error sum are in nats, unnormalised; `SparsificationCurve.error_sum_normalised` (both curves divided
by the error at f = 0, as Ilg et al. do) is reported beside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.uncertainty import entropy
from eval.calibration import estimator_probs, per_step_measures
from eval.ledger_io import Run

EPS = 1e-12


def cross_entropy(probs: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(N,) -log p(y=label|x) (nats) of probs (N, C) and labels (N,)."""
    p = np.asarray(probs, np.float64)
    labels = np.asarray(labels).astype(np.int64)
    if p.ndim != 2 or labels.shape != (p.shape[0],):
        raise ValueError(f"probs must be (N, C) and labels (N,), got {p.shape} and {labels.shape}")
    return -np.log(np.clip(p[np.arange(p.shape[0]), labels], EPS, 1.0))


def default_fractions(k: int = 50, max_fraction: float = 0.98) -> np.ndarray:
    """(k,) fractions removed, evenly spaced from 0 to ``max_fraction``."""
    return np.linspace(0.0, max_fraction, k)


def remove_and_average(order_key: np.ndarray, error: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Mean ``error`` of what remains after removing the fraction f with the largest ``order_key``.

    order_key, error (N,); fractions (K,) in [0, 1). Ties are broken by the error (smallest removed
    last) so that an uncertainty equal to the error reproduces the oracle exactly.
    """
    n = error.size
    if n == 0:
        return np.full(fractions.shape, np.nan)
    # descending by key; among equal keys larger errors first (lexsort: last key is primary)
    order = np.lexsort((-error, -order_key))
    e = error[order]
    # tail sums: mean of e[k:]
    tail = np.cumsum(e[::-1])[::-1]
    k = np.minimum(np.floor(fractions * n).astype(int), n - 1)
    return tail[k] / (n - k)


@dataclass(frozen=True)
class SparsificationCurve:
    """fractions (K,), curve (K,) by uncertainty, oracle (K,) by true error; errors in nats."""

    fractions: np.ndarray
    curve: np.ndarray
    oracle: np.ndarray

    @property
    def error_sum(self) -> float:
        """Mean |curve - oracle| over the fractions (nats)."""
        return float(np.mean(np.abs(self.curve - self.oracle)))

    @property
    def error_sum_normalised(self) -> float:
        """The same with both curves divided by the mean error at f = 0."""
        e0 = self.curve[0]
        return float(np.mean(np.abs(self.curve - self.oracle)) / e0) if e0 > 0 else float("nan")


def sparsification(
    uncertainty: np.ndarray, error: np.ndarray, fractions: np.ndarray | None = None
) -> SparsificationCurve:
    """Error curve and oracle of per-sample ``uncertainty`` (N,) and ``error`` (N,)."""
    uncertainty = np.asarray(uncertainty, np.float64)
    error = np.asarray(error, np.float64)
    if uncertainty.shape != error.shape or uncertainty.ndim != 1:
        raise ValueError(f"uncertainty and error must both be (N,), got {uncertainty.shape}, {error.shape}")
    f = default_fractions() if fractions is None else np.asarray(fractions, float)
    return SparsificationCurve(
        f, remove_and_average(uncertainty, error, f), remove_and_average(error, error, f)
    )


def sparsification_from_probs(
    probs: np.ndarray, labels: np.ndarray, fractions: np.ndarray | None = None
) -> SparsificationCurve:
    """Sparsification of a prediction probs (N, C): uncertainty = entropy, error = cross-entropy.

    The probabilities are floored at `EPS` as in the error: samples certain to below `EPS` tie, and the
    larger error goes first among them (`sparsification`)."""
    floored = np.clip(np.asarray(probs, np.float64), EPS, 1.0)
    return sparsification(entropy(floored, axis=1), cross_entropy(probs, labels), fractions)


@dataclass(frozen=True)
class SparsificationSeries:
    """Error sums of one strategy: steps (T,), error_sum / error_sum_normalised (R, T), NaN = missing."""

    strategy: str
    steps: np.ndarray
    error_sum: np.ndarray
    error_sum_normalised: np.ndarray


def sparsification_series(
    run: Run, strategy: str, fractions: np.ndarray | None = None
) -> SparsificationSeries:
    """The error sum at every finished step of every repeat of ``strategy``."""

    def measure(p: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
        c = sparsification_from_probs(p, labels, fractions)
        return c.error_sum, c.error_sum_normalised

    steps, (es, en) = per_step_measures(run, strategy, measure, 2)
    return SparsificationSeries(strategy, steps, es, en)


def mean_curve_at(
    run: Run, strategy: str, step: int, fractions: np.ndarray | None = None
) -> tuple[SparsificationCurve, int] | None:
    """Curve and oracle at ``step`` averaged over the repeats that finished it; (curve, n_repeats)."""
    curves = []
    for led in run.ledgers.get(strategy, []):
        labels = led.test_labels
        p = estimator_probs(led, step) if labels is not None else None
        if p is not None and labels is not None:
            curves.append(sparsification_from_probs(p, labels, fractions))
    if not curves:
        return None
    f = curves[0].fractions
    return (
        SparsificationCurve(
            f, np.mean([c.curve for c in curves], axis=0), np.mean([c.oracle for c in curves], axis=0)
        ),
        len(curves),
    )
