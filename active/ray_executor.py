"""``frustal active RUN --executor ray``: each grid cell a Ray task (the optional extra ``frustal[ray]``).

The run folder must be on storage every node sees (NFS, a shared disk): the stores are built once before
any task starts and every task reads them from there (paths, not objects in Ray's store), each task writes
its own cell's ledger only, under its cell lock (`active.cells.cell_lock`), one transaction per step. A task
whose worker process dies (killed, out of memory, its node lost) is rerun by Ray up to ``max_retries``
times and goes on from its last finished step and that step's finished ensemble members, as the same
command run again does. Progress is read from the ledgers by the command, as with the process pool.

Address: ``--ray-address`` or ``$RAY_ADDRESS`` (an existing cluster, e.g. ``ray start --head`` on one
node and ``ray start --address HEAD:6379`` on the others); without one a local Ray is started for the
grid, with ``--workers`` x ``num_cpus`` logical CPUs (``--workers`` cells at once, as on the process pool)
and the GPUs torch would see, and shut down after it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from active.cells import Cell, CellJob, cell_name
from active.config import ActiveConfig

INSTALL_HINT = "pip install 'frustal[ray]'"


def import_ray() -> Any:
    """The ``ray`` module, or a ValueError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ValueError(f"--executor ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


def _run_cell(job: CellJob, cell: Cell) -> dict[str, Any]:
    """The body of a cell's Ray task."""
    return job(cell)


def _check_resources(ray: Any, num_cpus: float, num_gpus: float) -> None:
    """A cell that no node can hold would wait forever: say so instead."""
    have = ray.cluster_resources()
    short = [
        f"{n} {k} (the cluster has {have.get(k, 0):g})"
        for k, n in (("CPU", num_cpus), ("GPU", num_gpus))
        if n > 0 and have.get(k, 0) < n
    ]
    if short:
        raise ValueError(
            f"each cell asks for {' and '.join(short)}; lower it with --set num_cpus=N / --set num_gpus=N"
        )


def _error(e: BaseException) -> str:
    cause = getattr(e, "cause", None)  # RayTaskError: the exception the task raised
    if isinstance(cause, BaseException):
        e = cause
    first = str(e).strip().splitlines()
    return f"{type(e).__name__}: {first[0] if first else ''}"


@dataclass(frozen=True)
class RayExecutor:
    """workers: cells at once on a local Ray (its logical CPUs: ``workers`` x ``num_cpus``); ray_address: a
    Ray cluster's address (None: ``$RAY_ADDRESS``, else a local Ray started for the grid); max_retries:
    how often Ray reruns a cell whose worker process died (it goes on from its last finished step)."""

    workers: int = 1
    ray_address: str | None = None
    max_retries: int = 3
    # a retry after its node died: the dead node's NFS locks outlive it ~90 s
    lock_wait: ClassVar[float] = 120.0

    def check(self) -> None:
        import_ray()

    def threads(self, requested: int, cfg: ActiveConfig) -> int:
        """``--threads``, else the profile's ``num_cpus`` a cell (what Ray reserves for it)."""
        return requested if requested > 0 else max(1, int(cfg.num_cpus))

    def run(
        self, cells: Sequence[Cell], job: CellJob, poll: Callable[[], None]
    ) -> tuple[list[dict[str, Any]], list[str]]:
        """Run ``cells`` as Ray tasks with the profile's ``num_cpus``/``num_gpus`` each; (results, errors)."""
        ray = import_ray()
        num_cpus, num_gpus = float(job.cfg.num_cpus), float(job.cfg.num_gpus)
        address = self.ray_address or os.environ.get("RAY_ADDRESS") or None
        started = False
        if not ray.is_initialized():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(  # --workers cells at once, as on the process pool
                    num_cpus=math.ceil(max(1, self.workers) * num_cpus),
                    include_dashboard=False,
                    log_to_driver=False,
                )
            started = True
        try:
            _check_resources(ray, num_cpus, num_gpus)
            task = ray.remote(
                num_cpus=num_cpus, num_gpus=num_gpus, max_retries=self.max_retries, retry_exceptions=False
            )(_run_cell)
            refs = {task.options(name=f"frustal:{cell_name(c)}").remote(job, c): c for c in cells}
            results: list[dict[str, Any]] = []
            errors: list[str] = []
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=len(pending), timeout=2.0, fetch_local=False)
                poll()
                for r in done:
                    try:
                        results.append(ray.get(r))
                    except Exception as e:  # keep going: the other cells are independent
                        errors.append(f"{cell_name(refs[r])}: {_error(e)}")
            poll()
            return results, errors
        finally:
            if started:
                ray.shutdown()
