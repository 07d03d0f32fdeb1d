"""The one atomic file write, and the one JSON encoder of numpy values.

A write goes to a temporary file beside the target (same folder, so the rename never crosses a file
system), is flushed to disk (fsync) and renamed onto the target: a reader, or a run resumed after
``kill -9``, sees the old file or the new one, never half of one. A failed write leaves the target as it
was and removes its temporary file.
"""

from __future__ import annotations

import json
import os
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
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | Path, tmp_dir: str | Path | None = None, fsync: bool = True) -> Iterator[Path]:
    """Yield a temporary path to write to; on leaving the block without an exception it is fsynced and
    renamed onto `path`, otherwise removed.

    The temporary file lies beside `path`, or in `tmp_dir` (on the same file system: a folder that a
    resumed writer clears). Its name keeps `path`'s suffix (some writers choose the format by it) and holds
    the process id (two processes never share one). ``fsync=False`` skips the flushes to disk, for files
    that are cheap to make again (the rename still makes a kill leave the old file or the new one)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = path.parent if tmp_dir is None else Path(tmp_dir)
    tmp = folder / f".{path.stem}.tmp-{os.getpid()}{path.suffix}"
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
        if fsync:
            _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_atomic(path: str | Path, write: Callable[[Path], object], **kw: Any) -> None:
    """Atomically write `path` with ``write(tmp_path)`` (any writer that takes a path); keywords as for
    `atomic_path`."""
    with atomic_path(path, **kw) as tmp:
        write(tmp)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Atomically write `data` to `path`."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    """Atomically write `text` (UTF-8) to `path`."""
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, obj: Any, indent: int | None = 1, newline: bool = False, **kw: Any) -> None:
    """Atomically write `obj` as JSON (numpy values through `json_default`; NaN allowed); `newline`
    ends the file with a line break; other keywords go to `json.dumps` (e.g. ``sort_keys``)."""
    text = json.dumps(obj, indent=indent, default=json_default, allow_nan=True, **kw)
    write_text(path, text + "\n" if newline else text)
