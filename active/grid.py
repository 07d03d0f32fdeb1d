"""The experiment grid: the run folder and running its cells.

Run folder (``docs/contracts.md``)::

    RUN/run.json                      setting, profile, strategies, repeats, stores, resolved config, data
    RUN/stores/{pool,val,test}/       sample stores (`active.stores`: built once, reused)
    RUN/full/metrics.json             the fully trained reference network's test metrics (`active.reference`)
    RUN/ledgers/<strategy>__r<r>.sqlite
    RUN/checkpoints/<strategy>__r<r>/step_NNN/member_<e>.pt
    RUN/logs/<cell>.log
    RUN/.lock                         held while a command prepares the folder (stores, run.json, recall)
    RUN/locks/<cell>.lock             held by the process that runs the cell (`active.locks`)

`prepare_run` makes or resumes the folder (a `RunRequest`); `run_grid` runs its cells (`active.cells`) on
an executor (a `GridRequest`; `active.executors`: ``pool``, ``ray``, or another package's). Ensembles are
submitted first (the longest). Progress is read from the ledgers themselves, so it needs no messages from
the workers and shows exactly what a resumed run would find.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from active.cells import Cell, CellJob, cell_name, grid_cells, refuse_busy_cells
from active.config import ActiveConfig, consistent, to_dict
from active.executors import Executor
from active.locks import LockBusy, file_lock
from active.loop import ledger_path
from active.pool_executor import PoolExecutor
from active.queries import parse_strategy
from active.stores import STORE_NAMES, build_stores
from core.io import json_types, write_json
from core.ledger_schema import RESUMABLE_LOOP_KEYS, comparable_config


def _changed_keys(old: dict[str, Any], new: dict[str, Any], prefix: str = "") -> list[str]:
    """``"section.key: run OLD, now NEW"`` for every leaf that differs between two nested configs."""
    out: list[str] = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _changed_keys(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: run {a!r}, now {b!r}")
    return out


def config_changes(run_dir: str | Path, cfg: ActiveConfig) -> list[str]:
    """The keys (``"section.key: run OLD, now NEW"``) in which ``RUN/run.json``'s config differs from `cfg`
    resolved for that run (its class count and setting), ``workers`` and `RESUMABLE_LOOP_KEYS` aside, i.e.
    why resuming RUN with `cfg` would be refused; [] without a run.json."""
    rj = Path(run_dir) / "run.json"
    return _config_diff(json.loads(rj.read_text()), cfg) if rj.is_file() else []


def _config_diff(info: dict[str, Any], cfg: ActiveConfig) -> list[str]:
    """`config_changes` of a run whose run.json holds ``info``."""
    have = info.get("config", {})
    n_classes = have.get("net", {}).get("num_classes")
    resolved = consistent(cfg, num_classes=n_classes, setting=info.get("setting"))
    now = json_types(to_dict(resolved))
    return _changed_keys(comparable_config(have), comparable_config(now))


# --- the run folder ------------------------------------------------------------------------------


class RunInUse(LockBusy):
    """Another live process is preparing this RUN folder (its stores, run.json)."""


def run_lock(
    run_dir: str | Path, wait: float = 0.0, waiting: Callable[[str], None] | None = None
) -> AbstractContextManager[None]:
    """``RUN/.lock``, held while a command prepares the run folder (stores, run.json, recall);
    `active.locks` says how it holds across hosts. Raises `RunInUse` after ``wait`` s (``waiting(holder)``
    is called once if it has to wait)."""

    def busy(holder: str) -> RunInUse:
        return RunInUse(f"{run_dir}: another frustal active is preparing it ({holder})", holder)

    return file_lock(Path(run_dir) / ".lock", busy, wait=wait, waiting=waiting)


# --- running the grid ----------------------------------------------------------------------------


@dataclass(frozen=True)
class GridRequest:
    """A grid to run (`run_grid`): the run's resolved config, strategies, repeats and stores (paths by
    name, as `prepare_run` returns them), and the executor that runs its cells.

    full_reference: the reference cell too (when ``cells`` is None); annotator: the run's; progress: bars
    (a terminal) or a line per finished step; threads: torch threads per cell (0: the executor's
    share); cells: only these cells (None: every (strategy, repeat), and the reference with
    `full_reference`)."""

    run_dir: Path
    cfg: ActiveConfig
    strategies: tuple[str, ...]
    repeats: int
    stores: Mapping[str, Path]
    executor: Executor = field(default_factory=PoolExecutor)
    full_reference: bool = True
    annotator: str = "simulated"
    progress: bool = True
    threads: int = 0
    cells: tuple[Cell, ...] | None = None


def _job_cost(job: Cell, cfg: ActiveConfig) -> float:
    if job[0] == "full":
        return 2.0
    est = parse_strategy(job[0]).estimator
    return float(cfg.loop.ensemble_members) if est == "ensemble" else 1.0


def _finished_steps(run_dir: Path, job: Cell) -> int:
    import sqlite3

    if job[0] == "full":
        return int((run_dir / "full" / "metrics.json").is_file())
    p = ledger_path(run_dir, *job)
    if not p.is_file():
        return 0
    try:
        con = sqlite3.connect(f"file:{p}?mode=ro", uri=True, timeout=5)
        try:
            return int(con.execute("SELECT COUNT(*) FROM steps").fetchone()[0])
        finally:
            con.close()
    except sqlite3.Error:  # being created right now
        return 0


def run_grid(request: GridRequest) -> list[dict[str, Any]]:
    """Run the request's cells on its executor; each resumes what its ledger holds. A cell another live
    process runs (`active.cells.cell_lock`) is refused before anything starts (`CellInUse`); a failed cell
    does not stop the others, and the grid then raises a RuntimeError naming every failed one."""
    req = request
    run_dir, cfg, executor = Path(req.run_dir), req.cfg, req.executor
    run_cells = (
        list(req.cells)
        if req.cells is not None
        else grid_cells(req.strategies, req.repeats, req.full_reference)
    )
    refuse_busy_cells(run_dir, run_cells)
    from tqdm import tqdm

    jobs = sorted(run_cells, key=lambda j: -_job_cost(j, cfg))
    total = {j: (1 if j[0] == "full" else cfg.loop.steps + 1) for j in jobs}
    job = CellJob(
        str(run_dir),
        cfg,
        {k: str(v) for k, v in req.stores.items()},
        executor.threads(req.threads, cfg),
        req.annotator,
        device=os.environ.get("FRUSTAL_DEVICE"),
        lock_wait=executor.lock_wait,
    )
    progress = req.progress
    tty = progress and sys.stderr.isatty()
    bars = {
        j: tqdm(
            total=total[j],
            desc=f"{cell_name(j):<22}",
            position=i,
            unit="step",
            disable=not tty,
            file=sys.stderr,
            leave=True,
        )
        for i, j in enumerate(jobs)
    }
    shown = {j: -1 for j in jobs}

    def poll() -> None:
        for j in jobs:
            n = _finished_steps(run_dir, j)
            if n != shown[j]:
                bars[j].n = n
                bars[j].refresh()
                if progress and not tty and shown[j] != -1:
                    print(f"[{time.strftime('%H:%M:%S')}] {cell_name(j)}: {n}/{total[j]} steps", flush=True)
                shown[j] = n

    try:
        results, errors = executor.run(jobs, job, poll)
    finally:
        for b in bars.values():
            b.close()
    if errors:
        raise RuntimeError(
            f"{len(errors)} of {len(jobs)} jobs failed (logs in {run_dir / 'logs'}): " + "; ".join(errors)
        )
    return results


# --- run.json -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunRequest:
    """A run folder to make or resume (`prepare_run`).

    data: the KITTI-layout dataset (a new run; None: the run's, or the stores'); setting: ``perfect`` |
    ``pretrained`` (None: the run's); profile: the profile's name, recorded; cfg: the config from it and
    the overrides, not yet resolved for the stores' classes; annotator: ``simulated`` | ``person`` (a
    resumed run keeps its own); workers: extraction processes; stores_from: a folder with ready pool/,
    val/, test/ stores (none built); pool_split: a person labels the second setting's pool drawn from this
    split's unlabelled frames (`active.stores.build_stores`)."""

    run_dir: Path
    cfg: ActiveConfig
    profile: str
    strategies: tuple[str, ...]
    repeats: int
    data: Path | None = None
    setting: str | None = None
    annotator: str = "simulated"
    workers: int = 1
    progress: bool = True
    stores_from: Path | None = None
    pool_split: str | None = None


def _resumed(req: RunRequest, old: dict[str, Any], rj: Path) -> RunRequest:
    """The request against the existing run whose run.json (``rj``) holds ``old``: the run's data, stores
    and setting where the request names none, and its annotator and pool split. Another setting, pool
    split or config is a ValueError saying which."""
    setting = req.setting or old["setting"]
    if req.pool_split not in (None, old.get("pool_split")):
        raise ValueError(f"{rj}: this run's pool is split {old.get('pool_split')!r}, not {req.pool_split!r}")
    if old["setting"] != setting:
        raise ValueError(f"{rj}: this run is setting {old['setting']!r}, not {setting!r}")
    # before the stores: a forgotten --set must not read as stores built for another run
    diff = _config_diff(old, req.cfg)
    if diff:
        raise ValueError(
            f"{rj}: the run was made with another config ({'; '.join(diff)}); repeat the --profile and "
            "--set it was made with, or use a new RUN (only workers and "
            + ", ".join(f"loop.{k}" for k in RESUMABLE_LOOP_KEYS)
            + " may change on a resume)"
        )
    data, stores_from = req.data or old.get("data"), req.stores_from or old.get("stores_from")
    return dataclasses.replace(
        req,
        data=None if data is None else Path(data),
        stores_from=None if stores_from is None else Path(stores_from),
        setting=setting,
        annotator=old.get("annotator", req.annotator),
        pool_split=old.get("pool_split"),
    )


def prepare_run(request: RunRequest) -> tuple[ActiveConfig, dict[str, Path], dict[str, Any]]:
    """Create or resume RUN: stores, resolved config, run.json; returns (the resolved config, the stores'
    paths by name, run.json's content). An existing run must have the same data, setting and config
    (strategies and repeats may grow); it keeps its annotator and pool split, and a run made without the
    fully trained reference (``loop.full_reference`` false) stays without it."""
    from active.annotators import PERSON_ANNOTATORS
    from core.version import __version__
    from frustum.store import open_store

    run_dir = Path(request.run_dir)
    rj = run_dir / "run.json"
    old = json.loads(rj.read_text()) if rj.is_file() else None
    req = request if old is None else _resumed(request, old, rj)
    data, setting, stores_from, pool_split = req.data, req.setting, req.stores_from, req.pool_split
    if stores_from is not None and data is None:
        data = open_store(stores_from / "pool").meta.get("data")
    if setting is None or (data is None and stores_from is None):
        raise ValueError("a new run needs --data DATA (or --stores DIR) and --setting perfect|pretrained")
    for s in req.strategies:
        parse_strategy(s)
    person = req.annotator in PERSON_ANNOTATORS
    if pool_split is not None and not person:
        raise ValueError("--pool-split: its frames have no labels, a person labels them: --annotator person")
    if pool_split is not None and stores_from is not None:
        raise ValueError("--pool-split builds the run's stores: it cannot be given with --stores")
    if stores_from is not None:  # stores built elsewhere (shared between runs, or hand-made)
        stores = {n: stores_from / n for n in STORE_NAMES}
        for p in stores.values():
            st = open_store(p)
            if st.meta.get("setting") not in (None, setting):
                raise ValueError(f"{p}: a store of setting {st.meta.get('setting')!r}, not {setting!r}")
    else:
        stores = build_stores(
            run_dir / "stores",
            data,
            setting,
            req.cfg,
            workers=req.workers,
            progress=req.progress,
            pool_split=pool_split,
            keep_points=person,
        )
    pool = open_store(stores["pool"])
    cfg = consistent(req.cfg, num_classes=len(pool.class_names), setting=setting)
    if old is not None and not old["config"]["loop"].get("full_reference", True):
        # resumable, but a resume must not train the reference the run was made without
        cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, full_reference=False))
    strategies, repeats = list(req.strategies), int(req.repeats)
    if old is not None:
        strategies = list(dict.fromkeys([*old["strategies"], *strategies]))
        repeats = max(int(old["repeats"]), repeats)
    info = {
        "setting": setting,
        "profile": req.profile,
        "strategies": strategies,
        "repeats": repeats,
        "stores": {k: str(v.resolve()) for k, v in stores.items()},
        "config": json_types(to_dict(cfg)),
        "frustal_version": __version__,
        "data": None if data is None else str(Path(data).resolve()),
        "annotator": req.annotator,
        "pool_split": pool_split,
        "stores_from": None if stores_from is None else str(stores_from.resolve()),
        "pool_size": len(pool),
        "class_names": list(pool.class_names),
    }
    write_json(rj, info)
    return cfg, stores, info


def load_run(run_dir: str | Path) -> tuple[dict[str, Any], ActiveConfig]:
    """run.json and its resolved config."""
    from core.config import from_dict

    rj = Path(run_dir) / "run.json"
    if not rj.is_file():
        raise FileNotFoundError(f"{rj}: not an active-learning run (no run.json)")
    info = json.loads(rj.read_text())
    return info, from_dict(ActiveConfig, info["config"], where=str(rj))
