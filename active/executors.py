"""Executors: what runs a grid's cells, and their registry.

An executor is an object with its own options (`Executor`): ``pool`` (`active.pool_executor`: worker
processes on this host) and ``ray`` (`active.ray_executor`: a Ray task a cell) ship with frustal; another
package adds its own through the entry-point group ``frustal.executors`` (in its pyproject:
``[project.entry-points."frustal.executors"] slurm = "mypkg.grid:SlurmExecutor"``), and
``frustal active RUN --executor slurm`` then runs the grid on it. A registered member is a factory
(typically a frozen dataclass) called with keywords; `make_executor` passes it those of the command's
options (``workers``, ``ray_address``, ``max_retries``) that it declares, so each executor takes only its
own.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from active.cells import Cell, CellJob
from active.config import ActiveConfig
from active.pool_executor import PoolExecutor
from active.ray_executor import RayExecutor
from core.registry import Registry


class Executor(Protocol):
    """Runs a grid's cells (`active.grid.run_grid` hands it them, longest first)."""

    @property
    def lock_wait(self) -> float:
        """Seconds a cell waits for its lock's previous holder (a retry on another node after its first
        node died: that node's NFS locks outlive it for a while)."""
        ...

    def check(self) -> None:
        """Raise a ValueError in words when this executor cannot run here (e.g. a package missing),
        before any store is built."""
        ...

    def threads(self, requested: int, cfg: ActiveConfig) -> int:
        """Torch threads each cell gets: ``requested`` (``--threads``) when > 0, else this executor's
        share of the cores."""
        ...

    def run(
        self, cells: Sequence[Cell], job: CellJob, poll: Callable[[], None]
    ) -> tuple[list[dict[str, Any]], list[str]]:
        """Run ``job(cell)`` for every cell, calling ``poll()`` every few seconds (the progress, read from
        the ledgers); a failed cell does not stop the others. Returns (the cells' results, one line per
        failed cell: ``"<cell>: <error>"``)."""
        ...


#: name -> a factory of executors, called with keywords (its own options)
EXECUTORS: Registry[Callable[..., Executor]] = Registry("executor", "frustal.executors")
EXECUTORS.register("pool", PoolExecutor)
EXECUTORS.register("ray", RayExecutor)


def make_executor(name: str, **options: object) -> Executor:
    """The executor ``name`` built with the ``options`` its factory declares (all of them if it takes
    ``**kwargs``); the others are not its options and are left out. Unknown names are a ValueError listing
    the known ones."""
    factory = EXECUTORS.get(name)
    params = inspect.signature(factory).parameters.values()
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        accepted = {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        options = {k: v for k, v in options.items() if k in accepted}
    return factory(**options)
