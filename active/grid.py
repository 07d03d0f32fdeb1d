"""The experiment grid: the run folder, its cells (strategy x repeat, and the reference), their locks and
the executors that run them.

Run folder (``docs/contracts.md``)::

    RUN/run.json                      setting, profile, strategies, repeats, stores, resolved config, data
    RUN/stores/{pool,val,test}/       sample stores (`active.stores`: built once, reused)
    RUN/full/metrics.json             the fully trained reference network's test metrics (`active.reference`)
    RUN/ledgers/<strategy>__r<r>.sqlite
    RUN/checkpoints/<strategy>__r<r>/step_NNN/member_<e>.pt
    RUN/logs/<cell>.log
    RUN/.lock                         held while a command prepares the folder (stores, run.json, recall)
    RUN/locks/<cell>.lock             held by the process that runs the cell (`active.locks`)

A cell is one (strategy, repeat) loop, or ``full``, the fully trained reference; each writes only its own
ledger (or ``RUN/full/``), so cells run in any order, on any host that sees the folder, each at most once
at a time. Executors (`EXECUTORS`): ``pool``, parallel worker processes here (``--workers``), each with
``cores // workers`` torch threads (``--threads`` sets it: two grids side by side on one machine should
split the cores between them); ``ray``, a Ray task per cell (`active.ray_executor`). Ensembles are
submitted first (the longest). Progress is read from the ledgers themselves, so it needs no messages from
the workers and shows exactly what a resumed run would find.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from active.config import ActiveConfig, consistent, to_dict
from active.locks import LockBusy, busy_holder, file_lock, holder_id
from active.loop import ActiveRun, ledger_path
from active.queries import parse_strategy
from active.reference import train_full_reference
from active.stores import STORE_NAMES, build_stores
from core.io import json_types, write_json
from core.ledger_schema import RESUMABLE_LOOP_KEYS, comparable_config
from core.registry import Registry
from core.workers import usable_cores


def worker_threads(workers: int, threads: int = 0, cores: int | None = None) -> int:
    """Torch intra-op threads of each grid worker: `threads` when > 0, else the cores this process may
    use shared out, ``max(1, cores // workers)``. Another busy process on the machine is not seen, so two
    grids side by side each take every core unless told (4 threads on 2 cores ran 3x slower)."""
    if threads < 0:
        raise ValueError(f"threads must be >= 0 (0 = cores // workers), got {threads}")
    if threads > 0:
        return threads
    return max(1, (usable_cores() if cores is None else cores) // max(1, workers))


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


# --- jobs ---------------------------------------------------------------------------------------


# --- cells ---------------------------------------------------------------------------------------

#: A grid cell: (strategy, repeat); ``("full", 0)`` is the fully trained reference.
Cell = tuple[str, int]
FULL: Cell = ("full", 0)


def cell_name(cell: Cell) -> str:
    """The cell's file stem: ``<strategy>__r<repeat>`` (its ledger, log, lock, checkpoints) or ``full``."""
    return "full" if cell[0] == "full" else f"{cell[0]}__r{cell[1]}"


def cell_label(cell: Cell) -> str:
    """The cell as ``--cells`` names it: ``<strategy>/<repeat>`` or ``full``."""
    return "full" if cell[0] == "full" else f"{cell[0]}/{cell[1]}"


def grid_cells(strategies: Sequence[str], repeats: int, full_reference: bool) -> list[Cell]:
    """Every cell of a grid: strategies x repeats, then the reference."""
    cells: list[Cell] = [(s, r) for s in strategies for r in range(repeats)]
    return [*cells, FULL] if full_reference else cells


def parse_cells(spec: str, strategies: Sequence[str], repeats: int) -> list[Cell]:
    """``"random/0,mc-mi/2,full"`` -> cells of a run with these strategies and repeats (order kept,
    duplicates dropped); a cell the run does not have is a ValueError naming it and the run's cells."""
    cells: list[Cell] = []
    for item in (x.strip() for x in spec.split(",")):
        if not item:
            continue
        if item == "full":
            cell = FULL
        else:
            strategy, sep, rep = item.rpartition("/")
            if not sep or not rep.isdigit() or strategy not in strategies or int(rep) >= repeats:
                raise ValueError(
                    f"--cells: no cell {item!r} in this run; it has <strategy>/<repeat> with strategies "
                    f"{', '.join(strategies)} and repeats 0..{repeats - 1}, and full"
                )
            cell = (strategy, int(rep))
        if cell not in cells:
            cells.append(cell)
    if not cells:
        raise ValueError("--cells: no cell named (e.g. --cells random/0,mc-mi/2,full)")
    return cells


class RunInUse(LockBusy):
    """Another live process is preparing this RUN folder (its stores, run.json)."""


class CellInUse(LockBusy):
    """Another live process, on this host or another, is running this cell."""


def run_lock(
    run_dir: str | Path, wait: float = 0.0, waiting: Callable[[str], None] | None = None
) -> AbstractContextManager[None]:
    """``RUN/.lock``, held while a command prepares the run folder (stores, run.json, recall);
    `active.locks` says how it holds across hosts. Raises `RunInUse` after ``wait`` s (``waiting(holder)``
    is called once if it has to wait)."""

    def busy(holder: str) -> RunInUse:
        return RunInUse(f"{run_dir}: another frustal active is preparing it ({holder})", holder)

    return file_lock(Path(run_dir) / ".lock", busy, wait=wait, waiting=waiting)


def cell_lock_path(run_dir: str | Path, cell: Cell) -> Path:
    return Path(run_dir) / "locks" / f"{cell_name(cell)}.lock"


def cell_lock(run_dir: str | Path, cell: Cell, wait: float = 0.0) -> AbstractContextManager[None]:
    """``RUN/locks/<cell>.lock``, held by the process that runs the cell (the only writer of its ledger,
    or of ``RUN/full/``). Raises `CellInUse` naming the cell and its holder after ``wait`` s."""

    def busy(holder: str) -> CellInUse:
        return CellInUse(f"{run_dir}: cell {cell_label(cell)} is being run by {holder}", holder)

    return file_lock(cell_lock_path(run_dir, cell), busy, wait=wait)


def refuse_busy_cells(run_dir: str | Path, cells: Sequence[Cell]) -> None:
    """Raise `CellInUse` naming every cell of ``cells`` another live process runs now (nothing started
    yet); the cells take their locks for real when they start."""
    busy = [(c, h) for c in cells if (h := busy_holder(cell_lock_path(run_dir, c))) is not None]
    if busy:
        names = ", ".join(f"{cell_label(c)} ({h})" for c, h in busy)
        raise CellInUse(f"{run_dir}: cells being run by another process: {names}", busy[0][1])


# --- running one cell ----------------------------------------------------------------------------


def run_job(
    run_dir: str,
    job: Cell,
    cfg: ActiveConfig,
    stores: dict[str, str],
    threads: int,
    annotator: str = "simulated",
    device: str | None = None,
    lock_wait: float = 0.0,
) -> dict[str, Any]:
    """One grid cell in a worker process: the loop of (strategy, repeat), or the full reference, holding
    the cell's lock (`cell_lock`, waiting ``lock_wait`` s for a previous holder). ``device``: this
    process's ``$FRUSTAL_DEVICE`` (a Ray task on another node does not inherit the command's)."""
    import torch

    from frustum.store import open_store

    if device is not None:
        os.environ["FRUSTAL_DEVICE"] = device
    if threads > 0:
        torch.set_num_threads(threads)
    with cell_lock(run_dir, job, wait=lock_wait):
        log_path = Path(run_dir) / "logs" / f"{cell_name(job)}.log"
        log_path.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        with open(log_path, "a") as logf:

            def log(msg: str) -> None:
                logf.write(f"{time.strftime('%H:%M:%S')} {msg}\n")
                logf.flush()

            log(f"{cell_name(job)}: {torch.get_num_threads()} torch threads ({holder_id()})")
            try:
                if job[0] == "full":
                    m = train_full_reference(run_dir, cfg, stores, threads=0)
                    log(f"full reference: accuracy {m['accuracy']:.4f} mse {m['mse']:.5f}")
                    return {"job": "full", "seconds": time.perf_counter() - t0, "accuracy": m["accuracy"]}
                pool, val, test = (open_store(stores[n]) for n in STORE_NAMES)
                run = ActiveRun(run_dir, job[0], job[1], cfg, pool, val, test, annotator=annotator, log=log)
                try:
                    last = run.run()
                finally:
                    run.close()
                return {"job": cell_name(job), "seconds": time.perf_counter() - t0, "last_step": last}
            except BaseException:
                log(traceback.format_exc())
                raise


@dataclass(frozen=True)
class CellJob:
    """What every cell of one grid runs with; picklable and small (the stores travel as paths, each task
    reads them from the run folder). ``job(cell)`` runs one cell (`run_job`)."""

    run_dir: str
    cfg: ActiveConfig
    stores: dict[str, str]
    threads: int
    annotator: str = "simulated"
    device: str | None = None
    lock_wait: float = 0.0

    def __call__(self, cell: Cell) -> dict[str, Any]:
        return run_job(
            self.run_dir,
            cell,
            self.cfg,
            self.stores,
            self.threads,
            self.annotator,
            device=self.device,
            lock_wait=self.lock_wait,
        )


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


# --- executors -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExecutorOptions:
    """workers: the process pool's size (1: the cells one after another in this process). ray_address:
    a Ray cluster's address (None: ``$RAY_ADDRESS``, else a local Ray started for the grid). max_retries:
    how often Ray reruns a cell whose worker process died (it goes on from its last finished step)."""

    workers: int = 1
    ray_address: str | None = None
    max_retries: int = 3


#: An executor runs cells: ``(cells, job, poll, options) -> (results, errors)``; it calls ``poll()``
#: every few seconds (the progress, read from the ledgers) and keeps going when a cell fails.
Executor = Callable[
    [Sequence[Cell], CellJob, Callable[[], None], ExecutorOptions], tuple[list[dict[str, Any]], list[str]]
]
EXECUTORS: Registry[Executor] = Registry("executor")


@EXECUTORS.register("pool")
def run_in_pool(
    cells: Sequence[Cell], job: CellJob, poll: Callable[[], None], options: ExecutorOptions
) -> tuple[list[dict[str, Any]], list[str]]:
    """The embedded executor: ``options.workers`` spawned processes on this host (1: this process)."""
    results: list[dict[str, Any]] = []
    errors: list[str] = []
    if options.workers <= 1:
        for c in cells:
            poll()
            try:
                results.append(job(c))
            except Exception as e:  # keep going: the other cells are independent
                errors.append(f"{cell_name(c)}: {type(e).__name__}: {e}")
        poll()
        return results, errors
    import multiprocessing as mp

    from core.workers import process_pool

    with process_pool(options.workers, mp.get_context("spawn")) as ex:
        futs: dict[Future, Cell] = {ex.submit(job, c): c for c in cells}
        pending = set(futs)
        while pending:
            done, pending = wait(pending, timeout=2.0, return_when=FIRST_COMPLETED)
            poll()
            for f in done:
                try:
                    results.append(f.result())
                except Exception as e:
                    errors.append(f"{cell_name(futs[f])}: {type(e).__name__}: {e}")
    return results, errors


@EXECUTORS.register("ray")
def run_on_ray(
    cells: Sequence[Cell], job: CellJob, poll: Callable[[], None], options: ExecutorOptions
) -> tuple[list[dict[str, Any]], list[str]]:
    """Each cell a Ray task (`active.ray_executor`; Ray is imported only here)."""
    from active.ray_executor import run_cells

    return run_cells(cells, job, poll, options)


def run_grid(
    run_dir: str | Path,
    cfg: ActiveConfig,
    strategies: Sequence[str],
    repeats: int,
    stores: dict[str, Path],
    workers: int = 1,
    full_reference: bool = True,
    annotator: str = "simulated",
    progress: bool = True,
    threads: int = 0,
    cells: Sequence[Cell] | None = None,
    executor: str = "pool",
    ray_address: str | None = None,
    max_retries: int = 3,
) -> list[dict[str, Any]]:
    """Run the grid's cells on ``executor`` ("pool": ``workers`` processes here; "ray": a Ray task each);
    each resumes what its ledger holds.

    cells: which cells (default: every (strategy, repeat), and the reference with `full_reference`).
    threads: torch threads per cell (0: the pool's `worker_threads`, Ray's ``cfg.num_cpus``).
    A cell another live process runs (`cell_lock`) is refused before anything starts (`CellInUse`)."""
    run_dir = Path(run_dir)
    run_cells = list(cells) if cells is not None else grid_cells(strategies, repeats, full_reference)
    executor_fn = EXECUTORS.get(executor)
    if executor == "ray":
        threads = threads if threads > 0 else max(1, int(cfg.num_cpus))
        lock_wait = 120.0  # a retry after its node died: the dead node's NFS locks outlive it ~90 s
    else:
        threads, lock_wait = worker_threads(workers, threads), 0.0
    refuse_busy_cells(run_dir, run_cells)
    from tqdm import tqdm

    jobs = sorted(run_cells, key=lambda j: -_job_cost(j, cfg))
    total = {j: (1 if j[0] == "full" else cfg.loop.steps + 1) for j in jobs}
    job = CellJob(
        str(run_dir),
        cfg,
        {k: str(v) for k, v in stores.items()},
        threads,
        annotator,
        device=os.environ.get("FRUSTAL_DEVICE"),
        lock_wait=lock_wait,
    )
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
        results, errors = executor_fn(jobs, job, poll, ExecutorOptions(workers, ray_address, max_retries))
    finally:
        for b in bars.values():
            b.close()
    if errors:
        raise RuntimeError(
            f"{len(errors)} of {len(jobs)} jobs failed (logs in {run_dir / 'logs'}): " + "; ".join(errors)
        )
    return results


# --- run.json -----------------------------------------------------------------------------------


def prepare_run(
    run_dir: str | Path,
    data: str | Path | None,
    setting: str | None,
    profile: str,
    strategies: Sequence[str],
    repeats: int,
    cfg: ActiveConfig,
    annotator: str = "simulated",
    workers: int = 1,
    progress: bool = True,
    stores_from: str | Path | None = None,
    pool_split: str | None = None,
) -> tuple[ActiveConfig, dict[str, Path], dict[str, Any]]:
    """Create or resume RUN: stores, resolved config, run.json. An existing run must have the same data,
    setting and config (strategies and repeats may grow); it keeps its annotator and pool split, and a run
    made without the fully trained reference (``loop.full_reference`` false) stays without it.
    pool_split: a person labels the second setting's pool drawn from this split's unlabelled frames
    (`active.stores.build_stores`)."""
    from active.annotators import PERSON_ANNOTATORS
    from core.version import __version__
    from frustum.store import open_store

    run_dir = Path(run_dir)
    rj = run_dir / "run.json"
    old = json.loads(rj.read_text()) if rj.is_file() else None
    if old is not None:
        data = data or old.get("data")
        stores_from = stores_from or old.get("stores_from")
        setting = setting or old["setting"]
        annotator = old.get("annotator", annotator)
        if pool_split not in (None, old.get("pool_split")):
            raise ValueError(f"{rj}: this run's pool is split {old.get('pool_split')!r}, not {pool_split!r}")
        pool_split = old.get("pool_split")
        if old["setting"] != setting:
            raise ValueError(f"{rj}: this run is setting {old['setting']!r}, not {setting!r}")
        # before the stores: a forgotten --set must not read as stores built for another run
        diff = _config_diff(old, cfg)
        if diff:
            raise ValueError(
                f"{rj}: the run was made with another config ({'; '.join(diff)}); repeat the --profile and "
                "--set it was made with, or use a new RUN (only workers and "
                + ", ".join(f"loop.{k}" for k in RESUMABLE_LOOP_KEYS)
                + " may change on a resume)"
            )
    if stores_from is not None and data is None:
        data = open_store(Path(stores_from) / "pool").meta.get("data")
    if setting is None or (data is None and stores_from is None):
        raise ValueError("a new run needs --data DATA (or --stores DIR) and --setting perfect|pretrained")
    for s in strategies:
        parse_strategy(s)
    person = annotator in PERSON_ANNOTATORS
    if pool_split is not None and not person:
        raise ValueError("--pool-split: its frames have no labels, a person labels them: --annotator person")
    if pool_split is not None and stores_from is not None:
        raise ValueError("--pool-split builds the run's stores: it cannot be given with --stores")
    if stores_from is not None:  # stores built elsewhere (shared between runs, or hand-made)
        stores = {n: Path(stores_from) / n for n in STORE_NAMES}
        for p in stores.values():
            st = open_store(p)
            if st.meta.get("setting") not in (None, setting):
                raise ValueError(f"{p}: a store of setting {st.meta.get('setting')!r}, not {setting!r}")
    else:
        stores = build_stores(
            run_dir / "stores",
            data,
            setting,
            cfg,
            workers=workers,
            progress=progress,
            pool_split=pool_split,
            keep_points=person,
        )
    pool = open_store(stores["pool"])
    cfg = consistent(cfg, num_classes=len(pool.class_names), setting=setting)
    if old is not None and not old["config"]["loop"].get("full_reference", True):
        # resumable, but a resume must not train the reference the run was made without
        cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, full_reference=False))
    cfg_dict = json_types(to_dict(cfg))
    if old is not None:
        strategies = list(dict.fromkeys([*old["strategies"], *strategies]))
        repeats = max(int(old["repeats"]), int(repeats))
    info = {
        "setting": setting,
        "profile": profile,
        "strategies": list(strategies),
        "repeats": int(repeats),
        "stores": {k: str(v.resolve()) for k, v in stores.items()},
        "config": cfg_dict,
        "frustal_version": __version__,
        "data": None if data is None else str(Path(data).resolve()),
        "annotator": annotator,
        "pool_split": pool_split,
        "stores_from": None if stores_from is None else str(Path(stores_from).resolve()),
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
