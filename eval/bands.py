"""The second setting by proposal IoU: what the strategies query and where they are right.

In the second setting a sample is a detector proposal, and its class comes from its best IoU with a
labelled object: >= 0.5 an object, < 0.2 Background in the pool; the test set keeps the 0.2-0.5 band
as Background too (the paper's mining). A proposal near those thresholds is ambiguous by construction
(a box at IoU 0.52 and one at 0.45 hold nearly the same points), so where an uncertainty strategy
spends its labels along the IoU axis, and which IoU groups it then gets right or wrong, explains much
of how it compares with random sampling. Not a figure of the paper.

Reads the pool and test stores of the run (``run.json``'s ``stores``; their ``table.npy`` ``iou``
column) and the ledgers: the queried samples (``labelled_step >= 1``, the initial set excluded) and
the test probabilities at the last step that every repeat of every strategy has finished.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eval.ledger_io import Run

IOU_GROUPS: tuple[tuple[str, float, float], ...] = (
    ("Background, IoU < 0.1", -np.inf, 0.1),
    ("Background, IoU 0.1-0.2", 0.1, 0.2),
    ("0.2-0.5 band (Background, test only)", 0.2, 0.5),
    ("object, IoU 0.5-0.7", 0.5, 0.7),
    ("object, IoU >= 0.7", 0.7, np.inf),
)
"""(name, low, high): a proposal is in a group when low <= IoU < high."""


@dataclass(frozen=True)
class IouBreakdown:
    """groups: the `IOU_GROUPS` names (G). pool_share, test_share: (G,) fractions of the pool (at the
    start, initial set included) and of the test set. queried_share: strategy -> (G,) fractions of
    the samples it queried (all repeats pooled). step: the query step of the accuracies; n_labelled
    the labelled samples then. test_accuracy / test_accuracy_std: strategy -> (G,) mean and standard
    deviation over repeats (NaN where the group is empty)."""

    groups: tuple[str, ...]
    pool_share: np.ndarray
    test_share: np.ndarray
    queried_share: dict[str, np.ndarray]
    step: int
    n_labelled: int
    test_accuracy: dict[str, np.ndarray]
    test_accuracy_std: dict[str, np.ndarray]


def group_index(iou: np.ndarray) -> np.ndarray:
    """(N,) IoUs -> (N,) int64 index into `IOU_GROUPS` (NaN IoU, e.g. ground-truth boxes: the top group)."""
    iou = np.nan_to_num(np.asarray(iou, dtype=np.float64), nan=1.0)
    g = np.zeros(iou.shape, dtype=np.int64)
    for k, (_, lo, _) in enumerate(IOU_GROUPS):
        g[iou >= lo] = k
    return g


def _store_ious(run: Run, key: str) -> np.ndarray:
    from frustum.store import open_store

    p = (run.info.get("stores") or {}).get(key)
    if not p:
        raise ValueError(f"{run.path}/run.json names no '{key}' store")
    for cand in (Path(p), run.path / p):
        if (cand / "table.npy").is_file():
            return np.asarray(open_store(cand).table["iou"], dtype=np.float64)
    raise ValueError(f"the {key} store {p} of {run.path} is not on this machine")


def _shares(g: np.ndarray) -> np.ndarray:
    counts = np.bincount(g, minlength=len(IOU_GROUPS)).astype(np.float64)
    return counts / max(counts.sum(), 1.0)


def iou_breakdown(run: Run) -> IouBreakdown:
    """The breakdown of a second-setting run (see the module docstring). ValueError when the stores
    are not reachable, a ledger stores no test probabilities, or no query step is finished by all."""
    pool_g = group_index(_store_ious(run, "pool"))
    test_g = group_index(_store_ious(run, "test"))
    finished = [set(led.finished_steps()) for s in run.strategies for led in run.ledgers[s]]
    steps = sorted(s for s in set.intersection(*finished) if s >= 1) if finished else []
    if not steps:
        raise ValueError("no query step is finished by every ledger")
    step = steps[-1]
    queried: dict[str, np.ndarray] = {}
    acc: dict[str, np.ndarray] = {}
    acc_std: dict[str, np.ndarray] = {}
    n_labelled = 0
    for s in run.strategies:
        picked, per_rep = [], []
        for led in run.ledgers[s]:
            sample, _, lstep = led.pool()
            if sample.size and int(sample.max()) >= len(pool_g):
                raise ValueError(f"{led.path}: pool sample {int(sample.max())} is outside the pool store")
            picked.append(sample[np.nan_to_num(lstep, nan=-1.0) >= 1])
            probs = led.array(step, "test_probs")
            labels = led.test_labels
            if probs is None or labels is None:
                raise ValueError(f"{led.path}: no stored test predictions at step {step}")
            if len(labels) != len(test_g):
                raise ValueError(f"{led.path}: {len(labels)} test labels, the test store has {len(test_g)}")
            right = probs.argmax(axis=1) == labels
            per_rep.append(
                [right[test_g == k].mean() if (test_g == k).any() else np.nan for k in range(len(IOU_GROUPS))]
            )
            rows = led.steps()
            n_labelled = int(rows.column("n_labelled")[list(rows.step).index(step)])
        queried[s] = _shares(pool_g[np.concatenate(picked)])
        a = np.asarray(per_rep, dtype=np.float64)
        acc[s] = a.mean(axis=0)
        acc_std[s] = a.std(axis=0)
    return IouBreakdown(
        groups=tuple(n for n, _, _ in IOU_GROUPS),
        pool_share=_shares(pool_g),
        test_share=_shares(test_g),
        queried_share=queried,
        step=step,
        n_labelled=n_labelled,
        test_accuracy=acc,
        test_accuracy_std=acc_std,
    )


__all__ = ["IOU_GROUPS", "IouBreakdown", "group_index", "iou_breakdown"]
