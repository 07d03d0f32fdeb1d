"""Advisory file locks of a run folder that may live on a disk several hosts share (NFS).

The lock is ``flock`` on the lock file: the kernel drops it when its holder dies, however it dies, so a
killed process never leaves a stale lock; on NFS the Linux client turns ``flock`` into a lock the server
arbitrates, so it holds across hosts, and a crashed host's locks go when its NFS lease runs out (about 90
s). The file keeps ``"<host> pid <pid>"`` of its holder for the message of whoever is refused.

Where the file system has no locks at all (``ENOLCK``/``EOPNOTSUPP``: some NFSv3 mounts without lockd,
``nolock`` mounts), an ``O_EXCL`` marker ``<lock>.owner`` holding host and pid stands in. Its holder's
death is seen only on the holder's own host (a marker of a dead pid of this host is removed); a marker left
by a crashed host must be removed by hand, and the refusal says which file.
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

#: errno values of a file system that has no flock (the O_EXCL marker is used instead)
NO_LOCKS = frozenset({errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL})


class LockBusy(RuntimeError):
    """The lock is held by another live process (``holder``: ``"<host> pid <pid>"``)."""

    def __init__(self, message: str, holder: str) -> None:
        super().__init__(message)
        self.holder = holder

    def __reduce__(self) -> tuple:  # crosses process boundaries (a pool worker, a Ray task) whole
        return (type(self), (str(self), self.holder))


def holder_id() -> str:
    """``"<host> pid <pid>"`` of this process."""
    return f"{socket.gethostname()} pid {os.getpid()}"


def read_holder(path: str | Path) -> str:
    """The holder a lock file (or its O_EXCL marker) names, "unknown" if none."""
    for p in (Path(f"{path}.owner"), Path(path)):
        try:
            text = p.read_text().strip()
        except OSError:  # released meanwhile, or unreadable: the holder's name only, for a message
            continue
        if text:
            return text
    return "unknown"


def _flock(fh, deadline: float, waiting: Callable[[str], None] | None) -> bool:
    """Take ``flock`` on ``fh``, retrying until ``deadline``; False if still held then."""
    first = True
    while True:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() >= deadline:
                return False
            if first and waiting is not None:
                fh.seek(0)
                waiting(fh.read().strip() or "unknown")
            first = False
            time.sleep(0.2)


def _alive_here(holder: str) -> bool:
    """Whether ``holder`` ("<host> pid <pid>") may still be alive: always, unless it is of this host and
    its pid is gone (another host's processes cannot be seen from here)."""
    host, _, pid = holder.partition(" pid ")
    if host != socket.gethostname() or not pid.isdigit():
        return True
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _take_marker(marker: Path, me: str, deadline: float) -> str | None:
    """Create the O_EXCL marker holding ``me``; None when taken, else the live holder it names."""
    while True:
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                other = marker.read_text().strip()
            except FileNotFoundError:
                continue  # released in between
            if other and not _alive_here(other):
                marker.unlink(missing_ok=True)  # its holder died on this host
                continue
            if time.monotonic() >= deadline:
                return other or "unknown"
            time.sleep(0.2)
            continue
        with os.fdopen(fd, "w") as f:
            f.write(me)
        return None


def busy_holder(path: str | Path) -> str | None:
    """The holder of the lock ``path`` if a live process holds it now, else None; takes nothing and
    writes nothing (a look before starting work that will take the lock itself)."""
    path = Path(path)
    if not path.is_file():
        return None
    with open(path) as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return fh.read().strip() or "unknown"
        except OSError as e:
            if e.errno not in NO_LOCKS:
                raise
            marker = Path(f"{path}.owner")
            try:
                other = marker.read_text().strip()
            except FileNotFoundError:
                return None
            return f"{other} (marker {marker})" if _alive_here(other) else None
        return None


@contextmanager
def file_lock(
    path: str | Path,
    busy: Callable[[str], LockBusy],
    wait: float = 0.0,
    waiting: Callable[[str], None] | None = None,
) -> Iterator[None]:
    """Hold the lock ``path`` (created with its folder) for the block; ``wait`` seconds for a holder to
    let go (``waiting(holder)`` called once when it has to), then ``busy(holder)`` is raised."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    deadline = time.monotonic() + max(0.0, wait)
    me = holder_id()
    fh = open(path, "a+")
    marker: Path | None = None
    try:
        try:
            got = _flock(fh, deadline, waiting)
        except OSError as e:
            if e.errno not in NO_LOCKS:
                raise
            marker = Path(f"{path}.owner")
            other = _take_marker(marker, me, deadline)
            if other is not None:
                marker = None
                raise busy(f"{other} (marker {path}.owner)") from None
        else:
            if not got:
                fh.seek(0)
                raise busy(fh.read().strip() or "unknown")
            fh.seek(0)
            fh.truncate()
            fh.write(me)
            fh.flush()
        yield
    finally:
        if marker is not None:
            marker.unlink(missing_ok=True)
        fh.close()
