"""Class distribution of the queried samples (the paper's Fig. 5).

For a ledger, ``queried[c, k]`` = samples of class c queried at steps 1..k (cumulative; the initial set,
``labelled_step = 0``, is not a query), divided by the number of class-c samples in the unlabelled pool at
the start (every pool sample not in the initial set). The figure shows, per class, a strategy's mean over
repeats minus the Baseline's mean, in percent of the class's pool: "the accumulative queried samples
relative to the baseline, normalized by the number of samples of the corresponding classes in the
unlabeled data pool". Only steps up to the ledger's last finished step are counted (a run in progress may
have marked the next query already).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eval.ledger_io import Ledger, Run


@dataclass(frozen=True)
class QueriedFractions:
    """steps (K,) = 1..last; fraction (C, K) cumulative queried / pool count; pool_counts (C,)."""

    steps: np.ndarray
    fraction: np.ndarray
    pool_counts: np.ndarray


def queried_fractions(
    labels: np.ndarray, labelled_step: np.ndarray, n_classes: int, last_step: int
) -> QueriedFractions:
    """From the pool table: labels (N,) class ids, labelled_step (N,) float (NaN = unlabelled, 0 = "
    "initial)."""
    labels = np.asarray(labels, np.int64)
    ls = np.asarray(labelled_step, float)
    if labels.size and labels.max() >= n_classes:
        n_classes = int(labels.max()) + 1
    unl = ~(ls == 0)  # NaN or > 0: in the unlabelled pool at the start
    pool_counts = np.bincount(labels[unl & (labels >= 0)], minlength=n_classes).astype(float)
    steps = np.arange(1, max(last_step, 0) + 1)
    frac = np.zeros((n_classes, steps.size))
    q = np.isfinite(ls) & (ls >= 1) & (ls <= last_step) & (labels >= 0)
    if steps.size:
        per_step = np.zeros((n_classes, steps.size))
        np.add.at(per_step, (labels[q], ls[q].astype(int) - 1), 1.0)
        cum = np.cumsum(per_step, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(pool_counts[:, None] > 0, cum / np.maximum(pool_counts[:, None], 1), np.nan)
    return QueriedFractions(steps, frac, pool_counts)


def ledger_fractions(led: Ledger, n_classes: int) -> QueriedFractions:
    _, labels, ls = led.pool()
    fin = led.finished_steps()
    return queried_fractions(labels, ls, n_classes, max(fin) if fin else 0)


@dataclass(frozen=True)
class ClassDistribution:
    """steps (K,); relative (C, K) strategy minus baseline, fraction of the class pool (mean over repeats);
    strategy_fraction / baseline_fraction (C, K) the two means; pool_share (C,) class share of the pool."""

    strategy: str
    baseline: str
    class_names: list[str]
    steps: np.ndarray
    relative: np.ndarray
    strategy_fraction: np.ndarray
    baseline_fraction: np.ndarray
    pool_share: np.ndarray


def _mean_fraction(ledgers: list[Ledger], n_classes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steps (K,), mean fraction (C, K), pool counts (C,)) over the repeats.

    The mean at step k uses the repeats that have finished step k (a run in progress may have one repeat
    ahead of another); ledgers without a pool table or without a finished step are left out.
    """
    qs = []
    for led in ledgers:
        if led.unlabelled_count() is None:  # no pool table: left out; a damaged ledger is an error naming it
            continue
        q = ledger_fractions(led, n_classes)
        if q.steps.size:
            qs.append(q)
    if not qs:
        return np.zeros(0, np.int64), np.zeros((n_classes, 0)), np.zeros(n_classes)
    c = max(q.fraction.shape[0] for q in qs)
    k = max(q.steps.size for q in qs)
    total = np.zeros((c, k))
    count = np.zeros(k)
    for q in qs:
        f = np.nan_to_num(q.fraction, nan=0.0)
        total[: f.shape[0], : f.shape[1]] += f
        count[: f.shape[1]] += 1
    counts = np.mean([np.pad(q.pool_counts, (0, c - q.pool_counts.size)) for q in qs], axis=0)
    return np.arange(1, k + 1), total / count[None, :], counts


def class_distribution(
    run: Run, strategy: str = "ensemble-entropy", baseline: str = "random"
) -> ClassDistribution:
    """Fig. 5 data for ``strategy`` against ``baseline`` (both must have ledgers)."""
    for s in (strategy, baseline):
        if not run.has(s):
            raise ValueError(f"class distribution needs strategy {s!r}, which has no ledger in {run.path}")
    n_classes = max(len(run.class_names), 1)
    s_steps, s_frac, counts = _mean_fraction(run.ledgers[strategy], n_classes)
    b_steps, b_frac, _ = _mean_fraction(run.ledgers[baseline], n_classes)
    k = min(s_steps.size, b_steps.size)
    c = max(s_frac.shape[0], b_frac.shape[0])
    s_frac = np.pad(s_frac[:, :k], ((0, c - s_frac.shape[0]), (0, 0)))
    b_frac = np.pad(b_frac[:, :k], ((0, c - b_frac.shape[0]), (0, 0)))
    names = list(run.class_names) + [f"class {i}" for i in range(len(run.class_names), c)]
    share = counts / counts.sum() if counts.sum() > 0 else counts
    return ClassDistribution(
        strategy,
        baseline,
        names[:c],
        np.arange(1, k + 1),
        s_frac - b_frac,
        s_frac,
        b_frac,
        np.pad(share, (0, c - share.size)),
    )
