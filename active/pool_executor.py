"""``frustal active RUN --executor pool`` (the default): the grid's cells on worker processes of this host.

``--workers`` spawned processes (1: the cells one after another in this process), each with ``cores //
workers`` torch threads unless ``--threads`` says otherwise: two grids side by side on one machine should
split the cores between them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from typing import Any, ClassVar

from active.cells import Cell, CellJob, cell_name
from active.config import ActiveConfig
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


@dataclass(frozen=True)
class PoolExecutor:
    """workers: the process pool's size (1: the cells one after another in this process)."""

    workers: int = 1
    lock_wait: ClassVar[float] = 0.0  # a cell held elsewhere is refused before the grid starts

    def check(self) -> None:
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")

    def threads(self, requested: int, cfg: ActiveConfig) -> int:
        return worker_threads(self.workers, requested)

    def run(
        self, cells: Sequence[Cell], job: CellJob, poll: Callable[[], None]
    ) -> tuple[list[dict[str, Any]], list[str]]:
        results: list[dict[str, Any]] = []
        errors: list[str] = []
        if self.workers <= 1:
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

        with process_pool(self.workers, mp.get_context("spawn")) as ex:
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
