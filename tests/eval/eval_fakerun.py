"""Build fake run folders by hand (sqlite3 + np.save bytes), following docs/contracts.md (active/).

Used by the eval tests; nothing here imports active/. Curves and predictions are synthetic with known
properties: accuracy rises as acc_full - gap * exp(-n / tau[strategy]), MSE falls likewise.
"""

from __future__ import annotations

import io
import json
import sqlite3
from pathlib import Path

import numpy as np

CLASSES = ["Small Vehicle", "Human", "Truck", "Tram", "Misc"]
ALL_STRATEGIES = ["random", "softmax-entropy", "mc-mi", "mc-entropy", "ensemble-mi", "ensemble-entropy"]
TAU = {
    "random": 2000.0,
    "softmax-entropy": 1200.0,
    "mc-mi": 1100.0,
    "mc-entropy": 1000.0,
    "ensemble-mi": 1000.0,
    "ensemble-entropy": 900.0,
}


def npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def create_ledger(
    path: Path, strategy: str, repeat: int, seed: int = 0, config: dict | None = None
) -> sqlite3.Connection:
    """A ledger with the schema and its config rows (``config``: the resolved config, {} by default)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    con = sqlite3.connect(path)
    con.execute("PRAGMA synchronous=OFF")  # test data: no fsync per step
    con.executescript(
        """
        CREATE TABLE config(key TEXT PRIMARY KEY, value TEXT);
        CREATE TABLE pool(sample INTEGER PRIMARY KEY, label INTEGER, labelled_step INTEGER);
        CREATE TABLE steps(step INTEGER PRIMARY KEY, n_labelled INTEGER, accuracy REAL, mse REAL,
            mse_w REAL, mse_l REAL, mse_h REAL, mse_d REAL, per_class_accuracy TEXT,
            ensemble_accuracy REAL, ensemble_mse REAL, train_seconds REAL, score_seconds REAL,
            checkpoint_sha TEXT, finished_at TEXT);
        CREATE TABLE arrays(step INTEGER, name TEXT, data BLOB, PRIMARY KEY(step, name));
        """
    )
    con.executemany(
        "INSERT INTO config VALUES (?, ?)",
        [
            ("strategy", strategy),
            ("repeat", str(repeat)),
            ("seed", str(seed)),
            ("config", json.dumps(config or {})),
        ],
    )
    con.commit()
    return con


def write_step(
    con: sqlite3.Connection,
    step: int,
    n_labelled: int,
    accuracy: float,
    mse: float,
    per_class: dict[str, float] | None = None,
    arrays: dict[str, np.ndarray] | None = None,
) -> None:
    with con:
        for name, a in (arrays or {}).items():
            con.execute("INSERT INTO arrays VALUES (?, ?, ?)", (step, name, npy(a)))
        con.execute(
            "INSERT INTO steps(step, n_labelled, accuracy, mse, mse_w, mse_l, mse_h, mse_d, "
            "per_class_accuracy,"
            " ensemble_accuracy, ensemble_mse, train_seconds, score_seconds, checkpoint_sha, finished_at)"
            " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                step,
                n_labelled,
                accuracy,
                mse,
                mse,
                mse,
                mse,
                mse,
                json.dumps(per_class or {}),
                accuracy,
                mse,
                1.0,
                0.5,
                "0" * 8,
                "2026-01-01T00:00:00",
            ),
        )


def synthetic_probs(
    rng: np.random.Generator,
    labels: np.ndarray,
    n_classes: int,
    strength: float,
    temperature: float,
    n_samples: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(probs_unc (N,C) float32, samples (N,C,S) float16): logits favour the true class by `strength`."""
    n = labels.size
    base = rng.normal(size=(n, n_classes)) + strength * np.eye(n_classes)[labels]
    samples = base[:, :, None] + 0.5 * rng.normal(size=(n, n_classes, n_samples))
    z = samples / temperature
    z -= z.max(axis=1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(axis=1, keepdims=True)
    return p.mean(axis=2).astype(np.float32), p.astype(np.float16)


def make_fake_run(
    root: Path,
    strategies: list[str] | None = None,
    repeats: int = 2,
    n_steps: int = 12,
    n_init: int = 1000,
    per_step: int = 200,
    n_test: int = 300,
    n_pool: int = 4000,
    acc_full: float = 0.9,
    mse_full: float = 0.01,
    noise: float = 0.0,
    skip_steps: dict[tuple[str, int], list[int]] | None = None,
    with_arrays: bool = True,
    setting: str = "perfect",
    recall: bool = True,
    seed: int = 0,
    classes: list[str] | None = None,
    record_plan: bool = False,
) -> Path:
    """Write RUN/run.json, RUN/full/metrics.json, RUN/recall.json and RUN/ledgers/*.sqlite; return RUN.

    ``record_plan``: the ledgers' config records ``loop.steps`` = ``n_steps``, as the loop's ledgers do (so
    that a repeat that stopped early reads as unfinished)."""
    strategies = list(ALL_STRATEGIES if strategies is None else strategies)
    classes = list(CLASSES if classes is None else classes)
    n_cls = len(classes)
    skip_steps = skip_steps or {}
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    (root / "run.json").write_text(
        json.dumps(
            {
                "setting": setting,
                "profile": "test",
                "strategies": strategies,
                "repeats": repeats,
                "stores": {"pool": "nowhere/pool", "val": "nowhere/val", "test": "nowhere/test"},
                "config": {"class_names": classes, "steps": n_steps, "per_step": per_step},
                "frustal_version": "0.1.0",
            }
        )
    )
    (root / "full").mkdir(exist_ok=True)
    (root / "full" / "metrics.json").write_text(
        json.dumps(
            {"accuracy": acc_full, "mse": mse_full, "per_class_accuracy": {c: acc_full for c in classes}}
        )
    )
    if recall:
        (root / "recall.json").write_text(
            json.dumps(
                {
                    "iou": 0.5,
                    "source": "gt",
                    "classes": {
                        "Small Vehicle": {
                            "recall": 0.917,
                            "n_gt": 100,
                            "n_proposals": 120,
                            "mean_best_iou": 0.8,
                            "precision": 0.7,
                            "by_difficulty": {},
                        },
                        "Human": {
                            "recall": 0.862,
                            "n_gt": 50,
                            "n_proposals": 60,
                            "mean_best_iou": 0.75,
                            "precision": 0.6,
                            "by_difficulty": {},
                        },
                    },
                }
            )
        )
    # imbalanced pool, like the paper (78% Small Vehicle)
    ratios = np.array([0.78, 0.156, 0.027, 0.013, 0.024][:n_cls] + [0.05] * max(0, n_cls - 5))
    ratios = ratios / ratios.sum()
    pool_labels = rng.choice(n_cls, size=n_pool, p=ratios)
    test_labels = rng.choice(n_cls, size=n_test, p=ratios)
    for s in strategies:
        for r in range(repeats):
            plan = {"loop": {"steps": n_steps}} if record_plan else None
            con = create_ledger(root / "ledgers" / f"{s}__r{r}.sqlite", s, r, seed=r, config=plan)
            lstep = np.full(n_pool, -1)
            init = np.concatenate(
                [
                    rng.choice(
                        np.flatnonzero(pool_labels == c),
                        size=min(n_init // n_cls, int((pool_labels == c).sum()) // 2),
                        replace=False,
                    )
                    for c in range(n_cls)
                ]
            )
            lstep[init] = 0
            with con:
                if with_arrays:
                    con.execute("INSERT INTO arrays VALUES (-1, 'test_labels', ?)", (npy(test_labels),))
                    con.execute(
                        "INSERT INTO arrays VALUES (-1, 'test_targets', ?)",
                        (npy(rng.random((n_test, 4)).astype(np.float32)),),
                    )
            for k in range(n_steps + 1):
                if k > 0:
                    free = np.flatnonzero(lstep < 0)
                    if s == "random":
                        pick = rng.choice(free, size=per_step, replace=False)
                    else:  # favour the rare classes
                        w = 1.0 / ratios[pool_labels[free]]
                        pick = rng.choice(free, size=per_step, replace=False, p=w / w.sum())
                    lstep[pick] = k
                if k in skip_steps.get((s, r), []):
                    continue
                n = n_init + k * per_step
                acc = acc_full - 0.3 * np.exp(-(n - n_init) / TAU[s]) - 0.005 + noise * rng.normal()
                mse = (
                    mse_full * (1 + 3.0 * np.exp(-(n - n_init) / TAU[s]))
                    + 0.0
                    + noise * mse_full * rng.normal()
                )
                arrays = {}
                if with_arrays:
                    temp = {"softmax": 0.5}.get(s.split("-")[0], 1.0)
                    unc, smp = synthetic_probs(
                        rng,
                        test_labels,
                        n_cls,
                        1.0 + 0.1 * k,
                        temp,
                        1 if s.startswith(("softmax", "random")) else 5,
                    )
                    arrays = {
                        "test_probs": unc,
                        "test_probs_unc": unc,
                        "test_probs_samples": smp,
                        "pool_scores": np.where(lstep >= 0, np.nan, rng.random(n_pool)).astype(np.float32),
                        "test_boxes": rng.random((n_test, 4)).astype(np.float32),
                    }
                write_step(con, k, n, float(acc), float(mse), {c: float(acc) for c in classes}, arrays)
            # the pool table, with when each sample was labelled (NULL = still unlabelled)
            with con:
                con.executemany(
                    "INSERT INTO pool VALUES (?, ?, ?)",
                    [
                        (int(i), int(pool_labels[i]), None if lstep[i] < 0 else int(lstep[i]))
                        for i in range(n_pool)
                    ],
                )
            con.close()
    return root


def add_unfinished_repeat(root: Path, strategy: str, repeat: int, steps: int = 0, n_steps: int = 12) -> Path:
    """A repeat started but not finished: a ledger of ``strategy`` / ``repeat`` whose loop was to run
    ``n_steps`` query steps, with ``steps`` finished ones (0: created, no step yet). Returns the ledger."""
    path = root / "ledgers" / f"{strategy}__r{repeat}.sqlite"
    if path.exists():
        path.unlink()
    con = create_ledger(path, strategy, repeat, seed=repeat, config={"loop": {"steps": n_steps}})
    with con:  # a pool with samples left to query (an empty pool would end the loop)
        con.executemany("INSERT INTO pool VALUES (?, 0, NULL)", [(i,) for i in range(50)])
    for k in range(steps):
        write_step(con, k, 1000 + 200 * k, 0.5, 0.05)
    con.close()
    return path
