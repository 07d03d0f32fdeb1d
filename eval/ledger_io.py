"""Read an active-learning run folder: ``run.json``, ``full/metrics.json``, ``recall.json`` and the ledgers.

The layout is fixed in ``docs/contracts.md`` (section *active/*). This module only reads: every SQLite
ledger is opened read-only, so ``frustal report`` can run beside a loop that is still writing, and only
*finished* steps are seen (a step is finished iff its ``steps`` row exists; its arrays are written in the
same transaction). eval/ never imports ``active``: the schema comes from `core.ledger_schema`.

A grid in progress has repeats that have not finished (`ledger_finished`): `load_run` sets them aside
(`Run.in_progress`, with a note each) whenever the strategy has finished repeats, so that every curve and
table is over the finished repeats only; a strategy none of whose repeats has finished keeps the started
ones. A ledger without a finished step is always set aside (it has nothing to show).

Units: accuracies are fractions in [0, 1]; MSEs are of the normalised box encoding
t = (w/w_max, l/l_max, h/h_max, d/d_max) (dimensionless).
"""

from __future__ import annotations

import dataclasses
import json
import re
import sqlite3
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from core.ledger_schema import NUMERIC_STEP_COLUMNS, RESUMABLE_LOOP_KEYS, blob_to_array, comparable_config

STRATEGY_ORDER: tuple[str, ...] = (
    "random",
    "softmax-entropy",
    "mc-mi",
    "mc-entropy",
    "ensemble-mi",
    "ensemble-entropy",
)
"""The paper's strategies in the row order of its Table I."""

_LEDGER_NAME = re.compile(r"^(?P<strategy>.+)__r(?P<repeat>\d+)\.sqlite$")


def strategy_sort_key(strategy: str) -> tuple[int, str]:
    """Sort strategies in the paper's order, unknown ones after it by name."""
    try:
        return (STRATEGY_ORDER.index(strategy), strategy)
    except ValueError:
        return (len(STRATEGY_ORDER), strategy)


def _connect_ro(path: Path) -> sqlite3.Connection:
    """Open an SQLite file read-only (never creates or modifies it; safe beside a running writer).

    One exception: a *hot journal* (the writer was killed inside a transaction) cannot be rolled back by a
    read-only connection; then the file is opened normally, which rolls the unfinished step back exactly as
    the writer would on resume (a step is either fully there or not at all).
    """
    if not path.is_file():
        raise FileNotFoundError(f"ledger not found: {path}")
    try:
        # as_uri percent-encodes the path (spaces, '?', '#' in folder names)
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=30.0)
        try:
            con.execute("SELECT count(*) FROM sqlite_master").fetchone()
        except sqlite3.OperationalError:
            con.close()
            if not Path(str(path) + "-journal").exists():
                raise
            con = sqlite3.connect(str(path), timeout=30.0)
            con.execute("SELECT count(*) FROM sqlite_master").fetchone()
    except sqlite3.DatabaseError as e:
        raise ValueError(f"{path}: not a readable SQLite ledger ({e})") from None
    return con


def load_npy_bytes(blob: bytes, where: str = "") -> np.ndarray:
    """Decode the ``np.save`` bytes stored in the ``arrays`` table."""
    try:
        return blob_to_array(blob)
    except (ValueError, OSError) as e:
        raise ValueError(f"{where}: array blob is not np.save data ({e})") from None


@dataclass(frozen=True)
class StepRows:
    """The finished steps of one ledger, as column arrays sorted by step.

    ``step`` (T,) int; each name of `NUMERIC_STEP_COLUMNS` (T,) float (NaN where NULL);
    ``per_class_accuracy`` a list of T dicts {class name: accuracy}.
    """

    step: np.ndarray
    columns: dict[str, np.ndarray]
    per_class_accuracy: list[dict[str, float]]

    def __len__(self) -> int:
        return int(self.step.size)

    def column(self, name: str) -> np.ndarray:
        if name not in self.columns:
            raise KeyError(f"unknown step column {name!r}; known: {', '.join(self.columns)}")
        return self.columns[name]


class Ledger:
    """One ``RUN/ledgers/<strategy>__r<repeat>.sqlite`` file, read-only.

    The connection is opened per query, so no handle is held while the writer commits. The list of
    finished steps is read once (a snapshot): a report made while the loop runs is consistent.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        m = _LEDGER_NAME.match(self.path.name)
        self._table_cache: set[str] | None = None
        self._steps_cache: StepRows | None = None
        cfg = self._config_table()
        self.strategy: str = cfg.get("strategy") or (m.group("strategy") if m else self.path.stem)
        rep = cfg.get("repeat")
        if rep is None and m:
            rep = m.group("repeat")
        try:
            self.repeat: int = int(rep) if rep is not None else 0
        except ValueError:
            raise ValueError(f"{self.path}: config key 'repeat' is not an integer: {rep!r}") from None
        self.seed: str | None = cfg.get("seed")
        try:
            self.config: dict[str, Any] = json.loads(cfg["config"]) if cfg.get("config") else {}
        except json.JSONDecodeError as e:
            raise ValueError(f"{self.path}: config key 'config' is not JSON ({e})") from None

    def __repr__(self) -> str:
        return f"Ledger({self.strategy!r}, repeat={self.repeat}, path={str(self.path)!r})"

    def _query(self, sql: str, args: tuple = ()) -> list[tuple]:
        con = _connect_ro(self.path)
        try:
            return con.execute(sql, args).fetchall()
        except sqlite3.OperationalError as e:
            raise ValueError(f"{self.path}: {e} (in: {sql.split(' FROM ')[-1][:40]})") from None
        finally:
            con.close()

    def _tables(self) -> set[str]:
        if self._table_cache is None:
            self._table_cache = {
                r[0] for r in self._query("SELECT name FROM sqlite_master WHERE type='table'")
            }
        return self._table_cache

    def _config_table(self) -> dict[str, str]:
        if "config" not in self._tables():
            return {}
        return {str(k): v for k, v in self._query("SELECT key, value FROM config")}

    def steps(self) -> StepRows:
        """The finished steps (rows of ``steps``), sorted by step (read once, then cached)."""
        if self._steps_cache is None:
            self._steps_cache = self._read_steps()
        return self._steps_cache

    def _read_steps(self) -> StepRows:
        if "steps" not in self._tables():
            return StepRows(np.zeros(0, int), {c: np.zeros(0) for c in NUMERIC_STEP_COLUMNS}, [])
        have = {r[1] for r in self._query("PRAGMA table_info(steps)")}
        cols = [c for c in NUMERIC_STEP_COLUMNS if c in have]
        pca = "per_class_accuracy" if "per_class_accuracy" in have else "NULL"
        rows = self._query(f"SELECT step, {pca}, {', '.join(cols) or 'NULL'} FROM steps ORDER BY step")
        step = np.array([r[0] for r in rows], dtype=np.int64)
        columns: dict[str, np.ndarray] = {}
        for c in NUMERIC_STEP_COLUMNS:
            if c in cols:
                k = cols.index(c) + 2
                columns[c] = np.array([np.nan if r[k] is None else float(r[k]) for r in rows], float)
            else:
                columns[c] = np.full(len(rows), np.nan)
        per_class: list[dict[str, float]] = []
        for r in rows:
            try:
                d = json.loads(r[1]) if r[1] else {}
            except json.JSONDecodeError as e:
                raise ValueError(f"{self.path}: step {r[0]} per_class_accuracy is not JSON ({e})") from None
            per_class.append({str(k): (np.nan if v is None else float(v)) for k, v in d.items()})
        return StepRows(step, columns, per_class)

    def finished_steps(self) -> list[int]:
        return [int(s) for s in self.steps().step]

    @property
    def planned_steps(self) -> int | None:
        """``loop.steps`` of the ledger's config (the last step the loop runs to), or None if unrecorded."""
        loop = self.config.get("loop")
        try:
            return int(loop["steps"]) if isinstance(loop, dict) and "steps" in loop else None
        except (TypeError, ValueError):
            return None

    def unlabelled_count(self) -> int | None:
        """Pool samples not yet labelled, or None where the ledger has no pool table."""
        if "pool" not in self._tables():
            return None
        return int(self._query("SELECT count(*) FROM pool WHERE labelled_step IS NULL")[0][0])

    def array(self, step: int, name: str) -> np.ndarray | None:
        """The array ``name`` stored at ``step`` (``test_labels`` lives at step -1), or None if absent.

        Arrays of unfinished steps are never returned (a step is finished iff its ``steps`` row exists).
        """
        if "arrays" not in self._tables():
            return None
        if step >= 0 and step not in self.finished_steps():
            return None
        rows = self._query("SELECT data FROM arrays WHERE step=? AND name=?", (step, name))
        if not rows:
            return None
        return load_npy_bytes(rows[0][0], f"{self.path} step {step} array {name!r}")

    @cached_property
    def test_labels(self) -> np.ndarray | None:
        """(N_test,) int64 true class ids of the test samples, or None if not stored."""
        a = self.array(-1, "test_labels")
        return None if a is None else a.astype(np.int64)

    def label_times(self) -> dict[int, float]:
        """sample -> seconds a person spent on its answer (NaN: not measured), for the answers of the
        finished steps (the ``label_times`` table; {} where there is none)."""
        if "label_times" not in self._tables():
            return {}
        done = set(self.finished_steps())
        rows = self._query("SELECT sample, step, seconds FROM label_times")
        return {int(s): (np.nan if v is None else float(v)) for s, st, v in rows if st in done}

    def pool(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pool table: (sample (N,), label (N,), labelled_step (N,) float with NaN = unlabelled)."""
        if "pool" not in self._tables():
            raise ValueError(f"{self.path}: no 'pool' table")
        rows = self._query("SELECT sample, label, labelled_step FROM pool ORDER BY sample")
        sample = np.array([r[0] for r in rows], dtype=np.int64)
        label = np.array([-1 if r[1] is None else r[1] for r in rows], dtype=np.int64)
        lstep = np.array([np.nan if r[2] is None else float(r[2]) for r in rows], dtype=float)
        return sample, label, lstep


def ledger_finished(led: Ledger) -> bool | None:
    """Whether the loop of ``led`` is done, by the loop's own test: its last finished step reached
    ``loop.steps``, its test accuracy reached ``loop.target_accuracy`` (when > 0), or no pool sample is left.

    False for a ledger without a finished step; None when the config does not record ``loop.steps`` (a
    ledger written by hand or by another tool: nothing says how far it was meant to go)."""
    st = led.steps()
    if not len(st):
        return False
    planned = led.planned_steps
    if planned is None:
        return None
    if int(st.step[-1]) >= planned:
        return True
    loop = led.config.get("loop") or {}
    target = float(loop.get("target_accuracy") or 0.0)
    if target > 0 and float(st.column("accuracy")[-1]) >= target:
        return True
    return led.unlabelled_count() == 0


def split_in_progress(
    ledgers: dict[str, list[Ledger]],
) -> tuple[dict[str, list[Ledger]], dict[str, list[Ledger]]]:
    """Split each strategy's repeats into (used, set aside): used are the finished repeats (`ledger_finished`
    True, or None: unknown plan counts as finished); when a strategy has none, the started ones (at least
    one finished step). Set aside: the others, always including ledgers without a finished step. A
    strategy all of whose ledgers are set aside is only in the second dict."""
    used: dict[str, list[Ledger]] = {}
    aside: dict[str, list[Ledger]] = {}
    for s, group in ledgers.items():
        state = [(led, ledger_finished(led)) for led in group]
        keep = [led for led, f in state if f is not False]
        if not keep:
            keep = [led for led in group if len(led.steps())]
        if keep:
            used[s] = keep
        rest = [led for led in group if led not in keep]
        if rest:
            aside[s] = rest
    return used, aside


def _progress_notes(used: dict[str, list[Ledger]], aside: dict[str, list[Ledger]]) -> list[str]:
    """One note per strategy with repeats set aside or in progress (what `split_in_progress` did)."""

    def where(led: Ledger) -> str:
        n, planned = len(led.steps()), led.planned_steps
        of = f" of {planned + 1}" if planned is not None else ""
        return f"repeat {led.repeat} ({n}{of} steps finished)"

    notes = []
    for s in sorted(set(used) | set(aside), key=strategy_sort_key):
        mine, rest = used.get(s, []), aside.get(s, [])
        unfinished = [led for led in mine if ledger_finished(led) is False]
        if unfinished:
            notes.append(
                f"{s}: no repeat has finished yet; its curves are of the {len(mine)} started "
                f"repeat(s), in progress: "
                + ", ".join(where(led) for led in unfinished)
                + (f"; not started: {', '.join(str(led.repeat) for led in rest)}" if rest else "")
            )
        elif rest:
            notes.append(
                f"{s}: {len(mine)} of {len(mine) + len(rest)} repeats finished and used"
                + (f" ({', '.join(str(led.repeat) for led in mine)})" if mine else "")
                + "; unfinished, left out: "
                + ", ".join(where(led) for led in rest)
            )
    return notes


@dataclass
class Run:
    """A run folder: its metadata and its ledgers grouped by strategy (repeats sorted).

    ``ledgers``: the repeats every curve and table uses (`split_in_progress`); ``in_progress``: the
    unfinished repeats set aside (strategy -> ledgers), which `notes` name."""

    path: Path
    info: dict[str, Any]
    ledgers: dict[str, list[Ledger]]
    full_metrics: dict[str, Any] | None
    recall: dict[str, Any] | None
    class_names: list[str]
    notes: list[str] = field(default_factory=list)
    in_progress: dict[str, list[Ledger]] = field(default_factory=dict)

    @property
    def setting(self) -> str:
        return str(self.info.get("setting", "unknown"))

    @property
    def strategies(self) -> list[str]:
        return sorted(self.ledgers, key=strategy_sort_key)

    def has(self, strategy: str) -> bool:
        return bool(self.ledgers.get(strategy))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None


def _class_names(run_dir: Path, info: dict[str, Any], ledgers: dict[str, list[Ledger]]) -> list[str]:
    """Class names in id order: from the pool store's meta.json, else the run config, else the ledgers."""
    stores = info.get("stores") or {}
    for key in ("pool", "test", "val"):
        p = stores.get(key)
        if not p:
            continue
        for cand in (Path(p), run_dir / p):
            meta = cand / "meta.json"
            if meta.is_file():
                names = _read_json(meta).get("class_names")
                if names:
                    return [str(n) for n in names]
    cfg = info.get("config") or {}
    for holder in (info, cfg, cfg.get("data", {}) if isinstance(cfg.get("data"), dict) else {}):
        names = holder.get("class_names") if isinstance(holder, dict) else None
        if names:
            return [str(n) for n in names]
    # per_class_accuracy JSON keys keep the writer's order (class id order).
    for group in ledgers.values():
        for led in group:
            st = led.steps()
            for d in st.per_class_accuracy:
                if d:
                    return list(d)
    return []


def load_run(run_dir: Path | str) -> Run:
    """Read a run folder (see ``docs/contracts.md``). Missing optional parts become notes, not errors."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run folder not found: {run_dir}")
    notes: list[str] = []
    info_path = run_dir / "run.json"
    if info_path.is_file():
        info = _read_json(info_path)
        if not isinstance(info, dict):
            raise ValueError(f"{info_path}: expected a JSON object")
    else:
        info = {}
        notes.append(f"no run.json in {run_dir}")
    led_dir = run_dir / "ledgers"
    paths = sorted(led_dir.glob("*.sqlite")) if led_dir.is_dir() else []
    if not paths:
        raise FileNotFoundError(f"no ledgers in {led_dir} (expected <strategy>__r<repeat>.sqlite)")
    ledgers: dict[str, list[Ledger]] = {}
    for p in paths:
        led = Ledger(p)
        ledgers.setdefault(led.strategy, []).append(led)
    for group in ledgers.values():
        group.sort(key=lambda led: led.repeat)
    for s in info.get("strategies", []) or []:
        if s not in ledgers:
            notes.append(f"strategy {s!r} is in run.json but has no ledger yet")
    names = _class_names(run_dir, info, ledgers)
    ledgers, aside = split_in_progress(ledgers)
    notes += _progress_notes(ledgers, aside)
    full_path = run_dir / "full" / "metrics.json"
    full = _read_json(full_path) if full_path.is_file() else None
    if full is None:
        notes.append("no full/metrics.json: Table I (relative to the fully trained network) is skipped")
    recall_path = run_dir / "recall.json"
    recall = _read_json(recall_path) if recall_path.is_file() else None
    return Run(
        path=run_dir,
        info=info,
        ledgers=ledgers,
        full_metrics=full,
        recall=recall,
        class_names=names,
        notes=notes,
        in_progress=aside,
    )


def extend_run(run: Run, other: Run) -> Run:
    """``run`` with the longer ledgers of ``other``: a run of the same stores and config that only differs
    in ``loop.steps`` / ``loop.target_accuracy`` (e.g. the Baseline run on for more steps, so that Table I
    can say where it reaches a level the grid's last step does not).
    Unfinished repeats of either run take part, and the merged repeats are split again
    (`split_in_progress`).

    ``workers``, ``loop.full_reference`` and ``loop.keep_checkpoints`` may differ too (they do not change
    what is computed). For each (strategy, repeat) the ledger with more finished steps is kept; strategies
    only in ``other`` are added. The reference network, recall and run.json stay ``run``'s. A note per
    replaced ledger says how far the two agree on the steps both finished (the loop is deterministic per
    seed and thread count, so they normally agree exactly). Different stores or config are a ValueError.
    """
    for key in ("pool", "test"):
        a, b = (run.info.get("stores") or {}).get(key), (other.info.get("stores") or {}).get(key)
        if a != b:
            raise ValueError(f"{other.path}: its {key} store is {b!r}, not {a!r} as in {run.path}")
    if run.setting != other.setting:
        raise ValueError(f"{other.path}: setting {other.setting!r}, not {run.setting!r} as in {run.path}")
    ca = comparable_config(run.info.get("config") or {})
    cb = comparable_config(other.info.get("config") or {})
    if ca != cb:
        diff = sorted(k for k in set(ca) | set(cb) if ca.get(k) != cb.get(k))
        raise ValueError(
            f"{other.path}: made with another config (sections {diff}) than {run.path}; only workers and "
            + ", ".join(f"loop.{k}" for k in RESUMABLE_LOOP_KEYS)
            + " may differ"
        )
    ledgers = _all_ledgers(run)
    stale = set(_progress_notes(run.ledgers, run.in_progress)) | set(
        _progress_notes(other.ledgers, other.in_progress)
    )
    notes = [n for n in run.notes if n not in stale]
    for s, group in _all_ledgers(other).items():
        mine = {led.repeat: led for led in ledgers.get(s, [])}
        for led in group:
            old = mine.get(led.repeat)
            n_new = len(led.finished_steps())
            if old is not None and n_new <= len(old.finished_steps()):
                continue
            msg = f"{s} repeat {led.repeat}: {n_new} finished steps from {other.path}"
            if old is not None:
                a, b = old.steps(), led.steps()
                common, ia, ib = np.intersect1d(a.step, b.step, return_indices=True)
                if len(common):
                    d = np.abs(a.column("accuracy")[ia] - b.column("accuracy")[ib])
                    msg += f" (replacing {len(old.finished_steps())}; on the {len(common)} shared steps"
                    msg += f" the test accuracy differs by at most {float(np.nanmax(d)):.4f})"
            mine[led.repeat] = led
            notes.append(msg)
        ledgers[s] = [mine[r] for r in sorted(mine)]
    used, aside = split_in_progress(ledgers)
    notes += _progress_notes(used, aside)
    return dataclasses.replace(run, ledgers=used, notes=notes, in_progress=aside)


def _all_ledgers(run: Run) -> dict[str, list[Ledger]]:
    """Every ledger of ``run``, used and set aside, by strategy (repeats sorted)."""
    out = {s: list(group) for s, group in run.ledgers.items()}
    for s, group in run.in_progress.items():
        out.setdefault(s, []).extend(group)
    return {s: sorted(g, key=lambda led: led.repeat) for s, g in out.items()}
