"""The SQLite ledger of one active-learning run (one strategy, one repeat).

Schema (``docs/contracts.md``; its tables, columns and the config comparison live in
`core.ledger_schema`, which eval/ reads without importing this package):

- ``config(key TEXT PRIMARY KEY, value TEXT)``: ``strategy``, ``repeat``, ``seed``, ``config`` (JSON).
- ``pool(sample INTEGER PRIMARY KEY, label INTEGER, labelled_step INTEGER)``: every pool sample (its row in
  the pool store). ``labelled_step`` NULL = unlabelled, 0 = initial set, k = queried at step k. ``label``: the
  class id the annotator gave; the simulated annotator's ground truth is filled in for every sample at
  creation (so eval can count the pool's classes), a person's answer is NULL until given.
- ``steps(step INTEGER PRIMARY KEY, n_labelled, accuracy, mse, mse_w, mse_l, mse_h, mse_d, per_class_accuracy
  TEXT JSON, ensemble_accuracy, ensemble_mse, train_seconds, score_seconds, checkpoint_sha, finished_at)``.
  ``ensemble_*``: the ensemble average's metrics; for MC-dropout ``ensemble_accuracy`` is the T-pass mean's
  (its ``ensemble_mse`` NULL: boxes are not sampled); NULL for a single softmax.
- ``arrays(step INTEGER, name TEXT, data BLOB, PRIMARY KEY(step, name))``: ``np.save`` bytes.

Extra tables (frustal-internal, not part of the contract): ``pending(step, samples JSON, pool_scores BLOB)``
the batch exported to a person and not answered yet; ``answers(sample, label, w, l, h, d)`` a person's
answers in metres (the simulated annotator's answers are the pool store's targets); ``label_times(sample
INTEGER PRIMARY KEY, step INTEGER, seconds REAL)`` the time a person spent on each answer (shown to
submitted; NULL = not measured), made by the first step that records one (so ledgers of simulated runs
keep their tables), read by eval for the labelling cost.

Crash safety: a step's rows (pool labels, arrays, the ``steps`` row) are written in **one** transaction, so
after ``kill -9`` at any moment a step is either fully there or not at all: a step is finished iff its
``steps`` row exists, and a label is never lost or written twice (`commit_step` refuses samples that are
already labelled).
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from core.ledger_schema import (
    LABEL_TIMES_SCHEMA,
    SCHEMA,
    STEP_COLUMNS,
    array_to_blob,
    blob_to_array,
    comparable_config,
)


def _finite_or_none(v: float | None) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def _comparable(config_json: str | None) -> dict[str, Any] | None:
    try:
        return comparable_config(json.loads(config_json)) if config_json else None
    except (TypeError, ValueError):  # a damaged stored config differs from any: `initialise` names the key
        return None


class Ledger:
    """One run's ledger file. Methods that write do so in a single transaction each."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Autocommit mode; transactions are opened explicitly (BEGIN IMMEDIATE) so that each public writer is
        # atomic. timeout: a reader (eval, `frustal report`) may hold the file briefly.
        self.con = sqlite3.connect(str(self.path), isolation_level=None, timeout=60.0)
        try:
            self.con.execute("PRAGMA journal_mode=DELETE")
            self.con.execute("PRAGMA synchronous=FULL")
            with self.transaction():
                for stmt in SCHEMA.strip().split(";"):
                    if stmt.strip():
                        self.con.execute(stmt)
        except sqlite3.DatabaseError as e:  # a damaged file or another program's: said, not a traceback
            self.con.close()
            raise ValueError(f"{self.path}: not a frustal ledger, or a damaged one (SQLite: {e})") from None

    def close(self) -> None:
        self.con.close()

    def __enter__(self) -> Ledger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        self.con.execute("BEGIN IMMEDIATE")
        try:
            yield self.con
        except BaseException:
            self.con.execute("ROLLBACK")
            raise
        self.con.execute("COMMIT")

    # --- creation ---------------------------------------------------------------------------------------

    def initialise(
        self,
        *,
        strategy: str,
        repeat: int,
        seed: int,
        config: Mapping[str, Any],
        n_pool: int,
        pool_labels: np.ndarray | None,
        test_labels: np.ndarray,
        test_targets: np.ndarray,
    ) -> bool:
        """Create the run's rows once; on an existing ledger check it is the same run.

        pool_labels: (n_pool,) int ground truth for the simulated annotator, or None (a person labels).
        test_labels (N_test,) int64 and test_targets (N_test, 4) float32 go to ``arrays`` at step -1.
        Returns True if created now, False if it existed. Raises ValueError if the existing ledger belongs
        to another strategy/repeat/seed/config or another pool size; a config that differs only in
        `RESUMABLE_LOOP_KEYS` or `EXECUTION_KEYS` is the same run, and the ledger records the new one.
        """
        want = {
            "strategy": strategy,
            "repeat": str(int(repeat)),
            "seed": str(int(seed)),
            "config": json.dumps(config, sort_keys=True),
        }
        with self.transaction() as con:
            have = dict(con.execute("SELECT key, value FROM config").fetchall())
            if have:
                diff = [k for k in want if k != "config" and have.get(k) != want[k]]
                if _comparable(have.get("config")) != _comparable(want["config"]):
                    diff.append("config")
                if diff:
                    detail = "; ".join(
                        f"{k}: ledger {have.get(k)!r:.200} vs now {want[k]!r:.200}" for k in diff
                    )
                    raise ValueError(
                        f"{self.path}: ledger belongs to another run ({detail}); use a new RUN folder or "
                        "the same settings"
                    )
                n = con.execute("SELECT COUNT(*) FROM pool").fetchone()[0]
                if n != n_pool:
                    raise ValueError(f"{self.path}: ledger has {n} pool samples, the pool store {n_pool}")
                if have.get("config") != want["config"]:  # resumed with other resumable settings: record them
                    con.execute("UPDATE config SET value = ? WHERE key = 'config'", (want["config"],))
                return False
            con.executemany("INSERT INTO config (key, value) VALUES (?, ?)", list(want.items()))
            if pool_labels is not None:
                pool_labels = np.asarray(pool_labels)
                if pool_labels.shape != (n_pool,):
                    raise ValueError(f"pool_labels shape {pool_labels.shape} != ({n_pool},)")
                rows: list[tuple[int, int | None, None]] = [
                    (i, int(pool_labels[i]), None) for i in range(n_pool)
                ]
            else:
                rows = [(i, None, None) for i in range(n_pool)]
            con.executemany("INSERT INTO pool (sample, label, labelled_step) VALUES (?, ?, ?)", rows)
            con.execute(
                "INSERT INTO arrays (step, name, data) VALUES (-1, 'test_labels', ?)",
                (array_to_blob(np.asarray(test_labels, dtype=np.int64)),),
            )
            con.execute(
                "INSERT INTO arrays (step, name, data) VALUES (-1, 'test_targets', ?)",
                (array_to_blob(np.asarray(test_targets, dtype=np.float32)),),
            )
        return True

    # --- reading ----------------------------------------------------------------------------------------

    def config(self) -> dict[str, str]:
        return dict(self.con.execute("SELECT key, value FROM config").fetchall())

    def finished_steps(self) -> list[int]:
        return [r[0] for r in self.con.execute("SELECT step FROM steps ORDER BY step")]

    def last_step(self) -> int | None:
        r = self.con.execute("SELECT MAX(step) FROM steps").fetchone()[0]
        return None if r is None else int(r)

    def step_row(self, step: int) -> dict[str, Any] | None:
        cur = self.con.execute("SELECT * FROM steps WHERE step = ?", (step,))
        row = cur.fetchone()
        if row is None:
            return None
        return dict(zip([d[0] for d in cur.description], row))

    def steps(self) -> list[dict[str, Any]]:
        cur = self.con.execute("SELECT * FROM steps ORDER BY step")
        names = [d[0] for d in cur.description]
        return [dict(zip(names, r)) for r in cur.fetchall()]

    def n_pool(self) -> int:
        return int(self.con.execute("SELECT COUNT(*) FROM pool").fetchone()[0])

    def labelled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(samples (K,), labels (K,), labelled_step (K,)) of the labelled pool samples, by sample index."""
        rows = self.con.execute(
            "SELECT sample, label, labelled_step FROM pool WHERE labelled_step IS NOT NULL ORDER BY sample"
        ).fetchall()
        a = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
        return a[:, 0], a[:, 1], a[:, 2]

    def unlabelled(self) -> np.ndarray:
        rows = self.con.execute(
            "SELECT sample FROM pool WHERE labelled_step IS NULL ORDER BY sample"
        ).fetchall()
        return np.asarray([r[0] for r in rows], dtype=np.int64)

    def pool_labels(self) -> np.ndarray:
        """(N_pool,) int64 labels, -1 where unknown (NULL)."""
        rows = self.con.execute("SELECT label FROM pool ORDER BY sample").fetchall()
        return np.asarray([-1 if r[0] is None else r[0] for r in rows], dtype=np.int64)

    def array(self, step: int, name: str) -> np.ndarray:
        r = self.con.execute("SELECT data FROM arrays WHERE step = ? AND name = ?", (step, name)).fetchone()
        if r is None:
            raise KeyError(f"{self.path}: no array {name!r} at step {step}")
        return blob_to_array(r[0])

    def answers(self) -> dict[int, tuple[int, float, float, float, float]]:
        """A person's answers: sample -> (label, w, l, h, d) in metres."""
        rows = self.con.execute("SELECT sample, label, w, l, h, d FROM answers").fetchall()
        return {int(r[0]): (int(r[1]), r[2], r[3], r[4], r[5]) for r in rows}

    def label_times(self) -> dict[int, float | None]:
        """sample -> seconds a person spent on its answer (None: not measured); {} when none recorded."""
        if not self.con.execute("SELECT 1 FROM sqlite_master WHERE name = 'label_times'").fetchone():
            return {}
        return {int(r[0]): r[1] for r in self.con.execute("SELECT sample, seconds FROM label_times")}

    # --- the pending batch of a person -----------------------------------------------------------------

    def set_pending(self, step: int, samples: np.ndarray, pool_scores: np.ndarray | None) -> None:
        with self.transaction() as con:
            if con.execute("SELECT 1 FROM steps WHERE step = ?", (step,)).fetchone():
                raise ValueError(f"{self.path}: step {step} is already finished")
            con.execute("DELETE FROM pending")
            con.execute(
                "INSERT INTO pending (step, samples, pool_scores) VALUES (?, ?, ?)",
                (
                    step,
                    json.dumps([int(s) for s in samples]),
                    None if pool_scores is None else array_to_blob(np.asarray(pool_scores, np.float32)),
                ),
            )

    def pending(self) -> tuple[int, np.ndarray, np.ndarray | None] | None:
        r = self.con.execute("SELECT step, samples, pool_scores FROM pending").fetchone()
        if r is None:
            return None
        scores = None if r[2] is None else blob_to_array(r[2])
        return int(r[0]), np.asarray(json.loads(r[1]), dtype=np.int64), scores

    # --- the one writer of a step ----------------------------------------------------------------------

    def commit_step(
        self,
        step: int,
        samples: np.ndarray,
        labels: np.ndarray,
        row: Mapping[str, Any],
        arrays: Mapping[str, np.ndarray],
        answers: Mapping[int, tuple[int, float, float, float, float]] | None = None,
        label_seconds: Mapping[int, float] | None = None,
    ) -> None:
        """Write step ``step`` atomically: label ``samples`` (K,) with ``labels`` (K,) at this step, store
        ``arrays`` and the metrics ``row`` (keys from `STEP_COLUMNS`), clear the pending batch; a person's
        ``answers`` (sample -> label, w, l, h, d metres) and ``label_seconds`` (sample -> seconds, NaN =
        not measured) go to ``answers`` / ``label_times`` in the same transaction.

        Raises ValueError (and writes nothing) if the step exists, a sample is out of range, repeated, or
        already labelled.
        """
        samples = np.asarray(samples, dtype=np.int64)
        labels = np.asarray(labels, dtype=np.int64)
        if samples.shape != labels.shape or samples.ndim != 1:
            raise ValueError(f"samples {samples.shape} and labels {labels.shape} must be equal 1-D shapes")
        if len(np.unique(samples)) != len(samples):
            raise ValueError(f"step {step}: a sample appears twice in the batch")
        unknown = sorted(set(row) - set(STEP_COLUMNS))
        if unknown:
            raise ValueError(f"unknown step columns {unknown}; known: {list(STEP_COLUMNS)}")
        values = dict(row)
        values.setdefault("finished_at", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        if isinstance(values.get("per_class_accuracy"), Mapping):
            values["per_class_accuracy"] = json.dumps(values["per_class_accuracy"])
        with self.transaction() as con:
            if con.execute("SELECT 1 FROM steps WHERE step = ?", (step,)).fetchone():
                raise ValueError(f"{self.path}: step {step} is already finished")
            n_pool = con.execute("SELECT COUNT(*) FROM pool").fetchone()[0]
            if len(samples) and (samples.min() < 0 or samples.max() >= n_pool):
                raise ValueError(f"step {step}: sample index out of range [0, {n_pool})")
            for s, lab in zip(samples.tolist(), labels.tolist()):
                cur = con.execute(
                    "UPDATE pool SET label = ?, labelled_step = ? WHERE sample = ? AND labelled_step IS NULL",
                    (lab, step, s),
                )
                if cur.rowcount != 1:
                    raise ValueError(f"step {step}: pool sample {s} is already labelled")
            if answers:
                con.executemany(
                    "INSERT OR REPLACE INTO answers (sample, label, w, l, h, d) VALUES (?, ?, ?, ?, ?, ?)",
                    [(int(s), int(a[0]), *map(float, a[1:])) for s, a in answers.items()],
                )
            if label_seconds:
                con.execute(LABEL_TIMES_SCHEMA)
                con.executemany(
                    "INSERT OR REPLACE INTO label_times (sample, step, seconds) VALUES (?, ?, ?)",
                    [(int(k), step, _finite_or_none(v)) for k, v in label_seconds.items()],
                )
            con.executemany(
                "INSERT OR REPLACE INTO arrays (step, name, data) VALUES (?, ?, ?)",
                [(step, name, array_to_blob(a)) for name, a in arrays.items()],
            )
            n_lab = con.execute("SELECT COUNT(*) FROM pool WHERE labelled_step IS NOT NULL").fetchone()[0]
            values.setdefault("n_labelled", n_lab)
            cols = ["step", *values]
            con.execute(
                f"INSERT INTO steps ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                [step, *values.values()],
            )
            con.execute("DELETE FROM pending")
