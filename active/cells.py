"""A grid's cells: their names, their locks, and `CellJob`, what runs one of them.

A cell is one (strategy, repeat) loop, or ``full``, the fully trained reference; each writes only its own
ledger (or ``RUN/full/``), so cells run in any order, on any host that sees the run folder, each at most
once at a time: the process that runs a cell holds ``RUN/locks/<cell>.lock`` (`active.locks`). Executors
(`active.executors`) hand cells to `CellJob` wherever they run them.
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from active.config import ActiveConfig
from active.locks import LockBusy, busy_holder, file_lock, holder_id
from active.loop import ActiveRun
from active.reference import train_full_reference
from active.stores import STORE_NAMES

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


class CellInUse(LockBusy):
    """Another live process, on this host or another, is running this cell."""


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


@dataclass(frozen=True)
class CellJob:
    """What every cell of one grid runs with; picklable and small (the stores travel as paths, each task
    reads them from the run folder). ``job(cell)`` runs one cell in the calling process.

    threads: torch intra-op threads (0: leave torch's own); device: the process's ``$FRUSTAL_DEVICE`` (a
    task on another node does not inherit the command's); lock_wait: seconds to wait for a previous
    holder of the cell's lock (`cell_lock`)."""

    run_dir: str
    cfg: ActiveConfig
    stores: dict[str, str]
    threads: int
    annotator: str = "simulated"
    device: str | None = None
    lock_wait: float = 0.0

    def __call__(self, cell: Cell) -> dict[str, Any]:
        """The loop of (strategy, repeat), or the full reference, holding the cell's lock; its progress
        goes to ``RUN/logs/<cell>.log``. Returns ``{"job", "seconds", "last_step" | "accuracy"}``."""
        import torch

        from frustum.store import open_store

        if self.device is not None:
            os.environ["FRUSTAL_DEVICE"] = self.device
        if self.threads > 0:
            torch.set_num_threads(self.threads)
        with cell_lock(self.run_dir, cell, wait=self.lock_wait):
            log_path = Path(self.run_dir) / "logs" / f"{cell_name(cell)}.log"
            log_path.parent.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            with open(log_path, "a") as logf:

                def log(msg: str) -> None:
                    logf.write(f"{time.strftime('%H:%M:%S')} {msg}\n")
                    logf.flush()

                log(f"{cell_name(cell)}: {torch.get_num_threads()} torch threads ({holder_id()})")
                try:
                    if cell[0] == "full":
                        m = train_full_reference(self.run_dir, self.cfg, self.stores, threads=0)
                        log(f"full reference: accuracy {m['accuracy']:.4f} mse {m['mse']:.5f}")
                        return {"job": "full", "seconds": time.perf_counter() - t0, "accuracy": m["accuracy"]}
                    pool, val, test = (open_store(self.stores[n]) for n in STORE_NAMES)
                    run = ActiveRun(
                        self.run_dir,
                        cell[0],
                        cell[1],
                        self.cfg,
                        pool,
                        val,
                        test,
                        annotator=self.annotator,
                        log=log,
                    )
                    try:
                        last = run.run()
                    finally:
                        run.close()
                    return {"job": cell_name(cell), "seconds": time.perf_counter() - t0, "last_step": last}
                except BaseException:
                    log(traceback.format_exc())
                    raise
