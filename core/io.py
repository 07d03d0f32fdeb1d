"""The one atomic file write, and the one JSON encoder of numpy values.

A write goes to a temporary file beside the target (same folder, so the rename never crosses a file
system), is flushed to disk (fsync) and renamed onto the target: a reader, or a run resumed after
``kill -9``, sees the old file or the new one, never half of one. A failed write leaves the target as it
was and removes its temporary file.

A write cannot be redirected: the temporary file has an unpredictable name and is created exclusively
(``O_CREAT | O_EXCL | O_NOFOLLOW``: a file or link planted under that name makes it fail, never write
through), and a target that is a symbolic link is refused (`LinkRefused`), as is any link among the
folders between ``within`` (a run's or an export's folder) and the target. ``within`` itself may be a
link: users point a run folder elsewhere on purpose.
"""

from __future__ import annotations

import json
import os
import re
import secrets
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def json_default(o: object) -> object:
    """``json.dumps(default=...)``: numpy scalars -> Python numbers, arrays -> lists, paths -> strings."""
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def json_types(obj: Any) -> Any:
    """`obj` as JSON would read it back: tuples -> lists, numpy values -> Python ones (`json_default`),
    dict keys -> strings. Records compare equal to what their files hold."""
    return json.loads(json.dumps(obj, default=json_default))


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # a platform without directory handles: the rename itself is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:  # a file system that cannot flush a folder (EINVAL): the rename itself is still atomic
        pass
    finally:
        os.close(fd)


class LinkRefused(OSError):
    """A write whose target, or a folder between its root and the target, is a symbolic link."""


def _refuse_links(path: Path, within: str | Path | None) -> None:
    if path.is_symlink():
        raise LinkRefused(f"{path}: is a symbolic link; frustal does not write through or replace links")
    if within is None:
        return
    root = Path(within)
    try:
        rel = path.parent.relative_to(root)
    except ValueError:
        raise LinkRefused(f"{path}: not inside {root}") from None
    folder = root
    for part in rel.parts:
        folder = folder / part
        if folder.is_symlink():
            raise LinkRefused(f"{folder}: a symbolic link inside {root}; frustal does not write through it")


def refuse_links_below(root: str | Path) -> None:
    """`LinkRefused` naming the first symbolic link found anywhere below `root` (not following any;
    `root` itself may be one): a folder frustal is about to write into must hold no link that would
    redirect a write."""
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(folder) / name
            if p.is_symlink():
                raise LinkRefused(f"{p}: a symbolic link inside {root}; frustal does not write through it")


_TEMP_NAME = re.compile(r"^\..*\.tmp-(\d+)-[0-9a-f]{16}")


def remove_stale_temporaries(root: str | Path) -> list[Path]:
    """Remove the temporary files that writers killed in the middle of a write (``kill -9``) left below
    `root`, those of processes no longer running on this machine; returns them. A folder frustal writes
    again from the start (an export) then holds what an uninterrupted write leaves, nothing more."""
    gone = []
    for folder, _dirs, files in os.walk(root):
        for name in files:
            m = _TEMP_NAME.match(name)
            if m is None or _running(int(m.group(1))):
                continue
            p = Path(folder) / name
            p.unlink(missing_ok=True)
            gone.append(p)
    return gone


def _running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):  # another user's process; a pid beyond the system's: kept
        return True
    return True


def _exclusive_temp(folder: Path, stem: str, suffix: str) -> Path:
    """A new empty file in `folder` with an unpredictable name, created exclusively (never through a link)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    while True:
        tmp = folder / f".{stem}.tmp-{os.getpid()}-{secrets.token_hex(8)}{suffix}"
        try:
            os.close(os.open(tmp, flags, 0o666))
            return tmp
        except FileExistsError:  # 64 random bits: practically never; a planted name is simply skipped
            continue


@contextmanager
def atomic_path(
    path: str | Path,
    tmp_dir: str | Path | None = None,
    fsync: bool = True,
    within: str | Path | None = None,
) -> Iterator[Path]:
    """Yield a temporary path to write to (an empty file already created); on leaving the block without
    an exception it is fsynced and renamed onto `path`, otherwise removed.

    The temporary file lies beside `path`, or in `tmp_dir` (on the same file system: a folder that a
    resumed writer clears). Its name keeps `path`'s suffix (some writers choose the format by it) and holds
    the process id and 64 random bits; it is created exclusively (see the module's docstring). A `path`
    that is a symbolic link, or a link among the folders below `within`, is `LinkRefused`, before and
    again just before the rename. ``fsync=False`` skips the flushes to disk, for files that are cheap to
    make again (the rename still makes a kill leave the old file or the new one)."""
    path = Path(path)
    _refuse_links(path, within)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = path.parent if tmp_dir is None else Path(tmp_dir)
    tmp = _exclusive_temp(folder, path.stem, path.suffix)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        _refuse_links(path, within)
        os.replace(tmp, path)
        if fsync:
            _fsync_dir(path.parent)
    finally:
        if tmp.exists() or tmp.is_symlink():
            tmp.unlink()


def write_atomic(path: str | Path, write: Callable[[Path], object], **kw: Any) -> None:
    """Atomically write `path` with ``write(tmp_path)`` (any writer that takes a path); keywords as for
    `atomic_path`."""
    with atomic_path(path, **kw) as tmp:
        write(tmp)


def write_bytes(path: str | Path, data: bytes, within: str | Path | None = None) -> None:
    """Atomically write `data` to `path` (`within`: as for `atomic_path`)."""
    with atomic_path(path, within=within) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str, within: str | Path | None = None) -> None:
    """Atomically write `text` (UTF-8) to `path` (`within`: as for `atomic_path`)."""
    write_bytes(path, text.encode("utf-8"), within=within)


def write_json(
    path: str | Path,
    obj: Any,
    indent: int | None = 1,
    newline: bool = False,
    within: str | Path | None = None,
    **kw: Any,
) -> None:
    """Atomically write `obj` as JSON (numpy values through `json_default`; NaN allowed); `newline`
    ends the file with a line break; `within` as for `atomic_path`; other keywords go to `json.dumps`
    (e.g. ``sort_keys``)."""
    text = json.dumps(obj, indent=indent, default=json_default, allow_nan=True, **kw)
    write_text(path, text + "\n" if newline else text, within=within)
