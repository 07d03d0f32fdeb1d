"""Calibration plots (the paper's Fig. 4): predicted probability in bins vs the observed frequency.

Which probability is binned: the paper's example reads "60% of samples should be correctly classified as
class c when a well-calibrated network predicts them with p(y=c|x) = 60%", so every class probability
p(y=c|x) of every test sample is one point (N x C points), and it is "correct" iff c is the sample's true
class (``mode="all"``, the default). ``mode="top"`` bins only the top-label confidence (Guo et al. 2017).
The probabilities are the estimator's mean prediction ``test_probs_unc`` (softmax / MC-dropout mean over
T passes / ensemble mean over E members), not the one-pass ``test_probs`` of the fair accuracy.

Calibration error (paper): the mean absolute deviation between the observed frequency and the diagonal,
over the non-empty bins, unweighted: mean_b |freq_b - conf_b| with conf_b the mean predicted probability
in bin b (the diagonal's value at that point of the QQ-plot). ECE (Guo et al.) beside it: top-label
confidence in the same ``n_bins`` bins, |accuracy - confidence| weighted by the bin counts.

Bins with fewer than ``min_count`` points (default `MIN_COUNT` = 10) are left out of the calibration error
and drawn hollow: one or two points in a bin make a frequency of 0 or 1 that says nothing about calibration,
yet would weigh as much as a full bin in the unweighted mean. The ECE, being count-weighted, uses every bin.

Equal-width bins on [0, 1]; the last bin includes 1.0. Repeats are pooled for a step's diagram (all their
points in one set of bins, as "averaged over three runs"); the error per step is computed per repeat and
reported as mean and std over repeats.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from eval.ledger_io import Ledger, Run

MODES = ("all", "top")
MIN_COUNT = 10


@dataclass(frozen=True)
class Reliability:
    """A calibration diagram: edges (B+1,), conf (B,) mean predicted probability, freq (B,) observed
    frequency of correct, counts (B,) points per bin; conf / freq are NaN for empty bins; bins with fewer
    than ``min_count`` points do not count in `error`."""

    edges: np.ndarray
    conf: np.ndarray
    freq: np.ndarray
    counts: np.ndarray
    min_count: int = 1

    @property
    def used(self) -> np.ndarray:
        """(B,) bool: bins with at least ``min_count`` (and at least one) points."""
        return self.counts >= max(self.min_count, 1)

    @property
    def centres(self) -> np.ndarray:
        return 0.5 * (self.edges[:-1] + self.edges[1:])

    @property
    def error(self) -> float:
        """Mean |freq - conf| over the bins with >= min_count points (the paper's calibration error)."""
        ok = self.used
        return float(np.mean(np.abs(self.freq[ok] - self.conf[ok]))) if ok.any() else float("nan")

    @property
    def ece(self) -> float:
        """Count-weighted mean |freq - conf| (the expected calibration error of these points)."""
        ok = self.counts > 0
        if not ok.any():
            return float("nan")
        w = self.counts[ok] / self.counts[ok].sum()
        return float(np.sum(w * np.abs(self.freq[ok] - self.conf[ok])))


def _check(probs: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    probs = np.asarray(probs, dtype=np.float64)
    labels = np.asarray(labels).astype(np.int64)
    if probs.ndim != 2 or labels.shape != (probs.shape[0],):
        raise ValueError(f"probs must be (N, C) and labels (N,), got {probs.shape} and {labels.shape}")
    if labels.size and (labels.min() < 0 or labels.max() >= probs.shape[1]):
        raise ValueError(
            f"labels must be class ids in [0, {probs.shape[1]}), got [{labels.min()}, {labels.max()}]"
        )
    return probs, labels


def points(probs: np.ndarray, labels: np.ndarray, mode: str = "all") -> tuple[np.ndarray, np.ndarray]:
    """The (confidence, correct) points binned by a calibration plot, see the module docstring.

    probs (N, C) class probabilities, labels (N,) true class ids. Returns conf (M,) float, correct (M,) bool
    with M = N*C for ``"all"`` and M = N for ``"top"``.
    """
    probs, labels = _check(probs, labels)
    if mode == "all":
        correct = np.arange(probs.shape[1])[None, :] == labels[:, None]
        return probs.ravel(), correct.ravel()
    if mode == "top":
        return probs.max(axis=1), probs.argmax(axis=1) == labels
    raise ValueError(f"unknown calibration mode {mode!r}; known: {', '.join(MODES)}")


def reliability(
    probs: np.ndarray, labels: np.ndarray, n_bins: int = 10, mode: str = "all", min_count: int = MIN_COUNT
) -> Reliability:
    """Calibration diagram of probs (N, C) against labels (N,) in ``n_bins`` equal-width bins."""
    conf, correct = points(probs, labels, mode)
    return reliability_from_points(conf, correct, n_bins, min_count)


def reliability_from_points(
    conf: np.ndarray, correct: np.ndarray, n_bins: int = 10, min_count: int = MIN_COUNT
) -> Reliability:
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    b = np.clip(np.searchsorted(edges, conf, side="right") - 1, 0, n_bins - 1)
    counts = np.bincount(b, minlength=n_bins).astype(np.int64)
    s_conf = np.bincount(b, weights=conf, minlength=n_bins)
    s_corr = np.bincount(b, weights=correct.astype(float), minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_conf = np.where(counts > 0, s_conf / np.maximum(counts, 1), np.nan)
        freq = np.where(counts > 0, s_corr / np.maximum(counts, 1), np.nan)
    return Reliability(edges, mean_conf, freq, counts, int(min_count))


def calibration_error(
    probs: np.ndarray, labels: np.ndarray, n_bins: int = 10, mode: str = "all", min_count: int = MIN_COUNT
) -> float:
    """The paper's calibration error: mean |freq - conf| over the bins with >= ``min_count`` points."""
    return reliability(probs, labels, n_bins, mode, min_count).error


def ece(probs: np.ndarray, labels: np.ndarray, n_bins: int = 10) -> float:
    """Expected calibration error (Guo et al. 2017): top-label, count-weighted."""
    return reliability(probs, labels, n_bins, "top").ece


def estimator_probs(led: Ledger, step: int) -> np.ndarray | None:
    """(N_test, C) the estimator's mean prediction at ``step``: ``test_probs_unc``, else the mean of
    ``test_probs_samples`` over S, else None."""
    p = led.array(step, "test_probs_unc")
    if p is None:
        s = led.array(step, "test_probs_samples")
        if s is None:
            return None
        p = s.astype(np.float32).mean(axis=2)
    return p.astype(np.float64)


@dataclass(frozen=True)
class CalibrationSeries:
    """Calibration of one strategy over steps: steps (T,), error / ece (R, T) (NaN = missing)."""

    strategy: str
    steps: np.ndarray
    error: np.ndarray
    ece: np.ndarray


def per_step_measures(
    run: Run, strategy: str, measure: Callable[[np.ndarray, np.ndarray], tuple[float, ...]], n_out: int
) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``measure(probs (N,C), labels (N,)) -> n_out floats`` to the estimator's test prediction at
    every finished step of every repeat of ``strategy``.

    Returns steps (T,) and values (n_out, R, T), NaN where a repeat has not finished a step or lacks arrays.
    """
    ledgers = run.ledgers.get(strategy, [])
    steps = sorted({s for led in ledgers for s in led.finished_steps()})
    out = np.full((n_out, len(ledgers), len(steps)), np.nan)
    for i, led in enumerate(ledgers):
        labels = led.test_labels
        if labels is None:
            continue
        for j, s in enumerate(steps):
            p = estimator_probs(led, s)
            if p is not None:
                out[:, i, j] = measure(p, labels)
    return np.array(steps, np.int64), out


def calibration_series(
    run: Run, strategy: str, n_bins: int = 10, mode: str = "all", min_count: int = MIN_COUNT
) -> CalibrationSeries:
    """The calibration error and ECE at every finished step of every repeat of ``strategy``."""

    def measure(p: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
        return calibration_error(p, labels, n_bins, mode, min_count), ece(p, labels, n_bins)

    steps, (err, ec) = per_step_measures(run, strategy, measure, 2)
    return CalibrationSeries(strategy, steps, err, ec)


def pooled_reliability(
    run: Run, strategy: str, step: int, n_bins: int = 10, mode: str = "all", min_count: int = MIN_COUNT
) -> Reliability | None:
    """The diagram at ``step`` with the points of all repeats that finished it pooled; None if none has."""
    confs, corrs = [], []
    for led in run.ledgers.get(strategy, []):
        labels = led.test_labels
        p = estimator_probs(led, step) if labels is not None else None
        if p is None or labels is None:
            continue
        c, k = points(p, labels, mode)
        confs.append(c)
        corrs.append(k)
    if not confs:
        return None
    return reliability_from_points(np.concatenate(confs), np.concatenate(corrs), n_bins, min_count)


def pick_steps(
    available: list[int], last_of_paper: int = 60, paper_steps: tuple[int, ...] = (5, 15, 30, 55), n: int = 4
) -> list[int]:
    """Steps for the calibration panels: the paper's 5, 15, 30, 55 of 60 scaled to this run's last step,
    each replaced by the nearest finished step; duplicates dropped."""
    if not available:
        return []
    avail = np.array(sorted(available))
    last = int(avail.max())
    out: list[int] = []
    for ps in paper_steps[:n]:
        target = ps * last / last_of_paper if last < last_of_paper else ps
        s = int(avail[np.argmin(np.abs(avail - target))])
        if s not in out:
            out.append(s)
    return out
