"""Worker processes that do not outlive the command that started them.

A grid cell or an ensemble member runs for minutes inside a `ProcessPoolExecutor` worker. If the parent
command is killed (``kill PID``, ``kill -9``, a closed terminal), such a worker would otherwise finish
its task as an orphan: it keeps the cores busy, and a resumed run would have two processes writing the
same ledger. `exit_with_parent` is a pool *initializer*: a daemon thread in the worker polls its parent
and ends the worker at once when the parent is gone. Exiting mid-step is safe for the same reason
``kill -9`` is: every ledger write is one SQLite transaction (the active tests kill a run and resume).
`usable_cores` is what such pools share out.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing.context import BaseContext

from core.allocator import keep_freed_memory

POLL_SECONDS = 1.0


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity where the system has one, else all)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        pass
    return True


def _watch(parent_pid: int, first_ppid: int, interval: float) -> None:
    while True:
        # A dead parent's children are re-parented (to init or a subreaper): the parent pid changes. The
        # liveness check covers a worker whose parent is not `parent_pid` (a forkserver's child).
        if os.getppid() != first_ppid or not _alive(parent_pid):
            os._exit(3)
        time.sleep(interval)


def exit_with_parent(parent_pid: int, interval: float = POLL_SECONDS) -> None:
    """Pool initializer: end this worker process when process `parent_pid` (the pool's creator) has died.

    Pass ``os.getpid()`` of the process creating the pool. A spawned worker takes seconds to import its
    modules before the initializer runs; a parent killed in that window has already re-parented it, so
    the worker exits here at once rather than living on as an orphan that takes the queued tasks.
    """
    first_ppid = os.getppid()
    if first_ppid != parent_pid and not _alive(parent_pid):
        os._exit(3)
    threading.Thread(
        target=_watch, args=(parent_pid, first_ppid, interval), daemon=True, name="exit-with-parent"
    ).start()


def _start_worker(parent_pid: int) -> None:
    # A spawned worker starts with glibc's allocator defaults; the commands that start pools tune theirs.
    keep_freed_memory()
    exit_with_parent(parent_pid)


def process_pool(max_workers: int, mp_context: BaseContext | None) -> ProcessPoolExecutor:
    """A `ProcessPoolExecutor` whose workers run `exit_with_parent` for the calling process and keep freed
    memory (`core.allocator.keep_freed_memory`)."""
    return ProcessPoolExecutor(
        max_workers=max_workers,
        mp_context=mp_context,
        initializer=_start_worker,
        initargs=(os.getpid(),),
    )
