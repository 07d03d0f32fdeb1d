"""Errors of the data layer."""

from __future__ import annotations

from pathlib import Path


class KittiFormatError(ValueError):
    """A KITTI file that does not follow the format; the message names the file (and line or key)."""

    def __init__(self, path: str | Path, message: str, line: int | None = None) -> None:
        where = f"{path}" if line is None else f"{path}:{line}"
        super().__init__(f"{where}: {message}")
        self.path = Path(path)
        self.line = line
