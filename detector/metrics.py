"""Test metrics of the detector: accuracy, per-class accuracy, confusion matrix, MSE of t.

All from arrays, no torch. probs (N, C) (or (N, C, S): averaged over S), boxes (N, 4) predicted normalised
t, labels (N,) int class ids, targets (N, 4) ground-truth t, background: the Background class id or None.
The MSE (and the distance error) is over object samples only (label != background): Background has no box.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

T_NAMES = ("w", "l", "h", "d")
# Ranges (metres) of the distance-error breakdown; near objects are where an absolute-error fit fails.
D_RANGES = ((0.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, float("inf")))


def evaluate(
    probs: np.ndarray,
    boxes: np.ndarray,
    labels: np.ndarray,
    targets: np.ndarray,
    background: int | None,
    class_names: Sequence[str] | None = None,
    d_max: float | None = None,
) -> dict[str, Any]:
    """Metrics dict: ``accuracy``, ``per_class_accuracy`` {name: acc} (NaN for a class absent from the
    labels), ``confusion`` (C x C list, rows true, columns predicted), ``mse`` (mean over the 4 components),
    ``mse_w mse_l mse_h mse_d``, ``median_rel_d`` (median |d_pred - d_gt| / d_gt; scale-free, so it is the
    same in metres and normalised), ``rel_d_within_15`` (share of objects with that error <= 0.15, the
    sim-to-real criterion), ``n``, ``n_objects``, ``class_names``; with ``d_max`` (metres of t_d = 1) also
    ``rel_d_by_range``: one row per `D_RANGES` range of the true distance, {"range", "n", "median",
    "within_15"}.
    """
    probs = np.asarray(probs, dtype=np.float64)
    if probs.ndim == 3:
        probs = probs.mean(axis=2)
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    targets = np.asarray(targets, dtype=np.float64).reshape(-1, 4)
    n, c = probs.shape if probs.ndim == 2 else (0, len(class_names or []))
    if not (labels.shape[0] == n == boxes.shape[0] == targets.shape[0]):
        raise ValueError(
            f"evaluate: probs {probs.shape}, boxes {boxes.shape}, labels {labels.shape}, "
            f"targets {targets.shape} disagree on N"
        )
    names = list(class_names) if class_names is not None else [str(i) for i in range(c)]
    if len(names) != c:
        raise ValueError(f"evaluate: {c} classes in probs but {len(names)} class names")
    pred = probs.argmax(axis=1) if n else np.zeros(0, np.int64)
    conf = np.zeros((c, c), dtype=np.int64)
    np.add.at(conf, (labels, pred), 1)
    per_class = {}
    for k, name in enumerate(names):
        tot = conf[k].sum()
        per_class[name] = float(conf[k, k] / tot) if tot else float("nan")
    obj = labels != background if background is not None else np.ones(n, dtype=bool)
    se = (boxes[obj] - targets[obj]) ** 2
    mse_c = se.mean(axis=0) if len(se) else np.full(4, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(boxes[obj, 3] - targets[obj, 3]) / targets[obj, 3]
    finite = np.isfinite(rel)
    d_true = targets[obj, 3][finite]
    rel = rel[finite]
    out: dict[str, Any] = {
        "accuracy": float((pred == labels).mean()) if n else float("nan"),
        "per_class_accuracy": per_class,
        "confusion": conf.tolist(),
        "mse": float(mse_c.mean()),
        **{f"mse_{k}": float(v) for k, v in zip(T_NAMES, mse_c)},
        "median_rel_d": float(np.median(rel)) if len(rel) else float("nan"),
        "rel_d_within_15": float((rel <= 0.15).mean()) if len(rel) else float("nan"),
        "n": int(n),
        "n_objects": int(obj.sum()),
        "class_names": names,
    }
    if d_max is not None:
        rows = []
        for lo, hi in D_RANGES:
            m = (d_true * d_max >= lo) & (d_true * d_max < hi)
            r = rel[m]
            label = f"{lo:g}-{hi:g} m" if np.isfinite(hi) else f">= {lo:g} m"
            rows.append(
                {
                    "range": label,
                    "n": int(m.sum()),
                    "median": float(np.median(r)) if len(r) else float("nan"),
                    "within_15": float((r <= 0.15).mean()) if len(r) else float("nan"),
                }
            )
        out["rel_d_by_range"] = rows
    return out


def format_metrics(m: dict[str, Any]) -> str:
    """A printable table: accuracy, per-class accuracy, confusion matrix, MSE per component of t."""
    names = m["class_names"]
    w = max(12, *(len(s) for s in names)) + 1
    lines = [
        f"test samples {m['n']} (objects {m['n_objects']}), accuracy {m['accuracy']:.4f}",
        f"median |d_pred - d_gt| / d_gt = {m['median_rel_d']:.4f}",
    ]
    if "rel_d_within_15" in m:
        lines.append(f"objects within 15 % in distance: {m['rel_d_within_15']:.4f}")
    for row in m.get("rel_d_by_range", []):
        lines.append(
            f"  {row['range']:>9}: n {row['n']:>6d}  median {row['median']:.4f}  "
            f"within 15 % {row['within_15']:.4f}"
        )
    lines += [
        "",
        f"{'class':<{w}}{'accuracy':>9}{'n':>8}",
    ]
    conf = np.asarray(m["confusion"])
    for k, name in enumerate(names):
        lines.append(f"{name:<{w}}{m['per_class_accuracy'][name]:>9.4f}{int(conf[k].sum()):>8d}")
    lines += ["", "confusion (rows true, columns predicted)", " " * w + "".join(f"{s[:8]:>9}" for s in names)]
    for k, name in enumerate(names):
        lines.append(f"{name:<{w}}" + "".join(f"{v:>9d}" for v in conf[k]))
    lines += [
        "",
        "MSE of t (normalised): "
        + "  ".join(f"{k} {m[f'mse_{k}']:.6f}" for k in T_NAMES)
        + f"  mean {m['mse']:.6f}",
    ]
    return "\n".join(lines)
