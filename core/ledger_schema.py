"""The ledger's schema: what `active.ledger` writes and `eval.ledger_io` reads (``docs/contracts.md``).

Both read it from here, so eval/ never imports active/. Tables: ``config``, ``pool``, ``steps``, ``arrays``
(the contract) and ``pending``, ``answers``, ``label_times`` (frustal-internal); `active.ledger` says what
each holds.
Arrays are stored as ``np.save`` bytes (`array_to_blob`).
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping
from typing import Any

import numpy as np

STEP_COLUMNS: tuple[str, ...] = (
    "n_labelled",
    "accuracy",
    "mse",
    "mse_w",
    "mse_l",
    "mse_h",
    "mse_d",
    "per_class_accuracy",
    "ensemble_accuracy",
    "ensemble_mse",
    "train_seconds",
    "score_seconds",
    "checkpoint_sha",
    "finished_at",
)
"""The columns of ``steps`` besides ``step``, in table order; a step's metrics row has keys from these."""

LABEL_TIMES_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS label_times (sample INTEGER PRIMARY KEY, step INTEGER, seconds REAL)"
)
"""Seconds a person spent on each answer (NULL: not measured); not in `SCHEMA`: the first step that
records a time makes it, so ledgers of simulated runs keep exactly their tables."""

NUMERIC_STEP_COLUMNS: tuple[str, ...] = tuple(
    c for c in STEP_COLUMNS if c not in ("per_class_accuracy", "checkpoint_sha", "finished_at")
)
"""The numeric ones (counts, accuracies, MSEs, seconds)."""

SCHEMA = """
CREATE TABLE IF NOT EXISTS config (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS pool (sample INTEGER PRIMARY KEY, label INTEGER, labelled_step INTEGER);
CREATE TABLE IF NOT EXISTS steps (
    step INTEGER PRIMARY KEY, n_labelled INTEGER, accuracy REAL, mse REAL, mse_w REAL, mse_l REAL,
    mse_h REAL, mse_d REAL, per_class_accuracy TEXT, ensemble_accuracy REAL, ensemble_mse REAL,
    train_seconds REAL, score_seconds REAL, checkpoint_sha TEXT, finished_at TEXT);
CREATE TABLE IF NOT EXISTS arrays (step INTEGER, name TEXT, data BLOB, PRIMARY KEY (step, name));
CREATE TABLE IF NOT EXISTS pending (step INTEGER PRIMARY KEY, samples TEXT, pool_scores BLOB);
CREATE TABLE IF NOT EXISTS answers (
    sample INTEGER PRIMARY KEY, label INTEGER, w REAL, l REAL, h REAL, d REAL);
CREATE INDEX IF NOT EXISTS pool_step ON pool (labelled_step);
"""

#: Loop settings that only say how far a run goes (``steps``, ``target_accuracy``) or how it is executed
#: (``full_reference``, ``keep_checkpoints``), not what its steps compute. A run is resumed with other values
#: of these (e.g. ``--set loop.steps=12`` on a finished 6-step run goes on from step 7), and two runs that
#: differ only in them extend each other (`eval.ledger_io.extend_run`). `EXECUTION_KEYS` are the same kind.
RESUMABLE_LOOP_KEYS: tuple[str, ...] = ("steps", "target_accuracy", "full_reference", "keep_checkpoints")

#: Top-level config keys that say how a grid is executed (process pool workers, a Ray cell's resources):
#: never compared between runs, so a run may be resumed on another executor or machine.
EXECUTION_KEYS: tuple[str, ...] = ("workers", "num_cpus", "num_gpus")


# Config keys added after runs had been recorded, with the value those runs behaved as (each equals the
# dataclass default; a test checks). A recorded config without one of them counts as having that value.
ADDED_KEYS: dict[tuple[str, str], float | str] = {
    ("data", "pretrained_min_score"): 0.0,
    ("train", "distance_loss"): "mse",
    ("train", "distance_ref"): 0.25,
    ("net", "heading"): "none",
    ("net", "heading_bins"): 12,
    ("extract", "taxonomy"): "paper",
}


def with_added_keys(config: Mapping[str, Any]) -> dict[str, Any]:
    """``config`` (sections of nested dicts, JSON types) with every `ADDED_KEYS` entry it lacks filled in."""
    cfg = json.loads(json.dumps(config))
    for (section, key), value in ADDED_KEYS.items():
        if isinstance(cfg.get(section), dict):
            cfg[section].setdefault(key, value)
    return cfg


def comparable_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """A resolved config (`active.config.to_dict`, JSON types) without the `EXECUTION_KEYS` and the
    `RESUMABLE_LOOP_KEYS`, older configs completed with `ADDED_KEYS`: what must be equal for a ledger or
    run to be resumed or extended."""
    cfg = with_added_keys(config)
    for k in EXECUTION_KEYS:
        cfg.pop(k, None)
    loop = cfg.get("loop")
    if isinstance(loop, dict):
        for k in RESUMABLE_LOOP_KEYS:
            loop.pop(k, None)
    return cfg


def array_to_blob(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(a), allow_pickle=False)
    return buf.getvalue()


def blob_to_array(b: bytes) -> np.ndarray:
    return np.load(io.BytesIO(b), allow_pickle=False)
