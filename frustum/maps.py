"""The type of a set of frustum maps as the networks read them.

A store's ``maps`` are (N, 2, S, S) float16, a read-only memmap (`frustum.store.SampleStore`); training
and inference take any such stack whose rows are read by slice, batch by batch: a numpy array or memmap,
a torch tensor, or a lazy selection of a memmap's rows. `MapRows` is that shape of object.
"""

from __future__ import annotations

from typing import Any, Protocol


class MapRows(Protocol):
    """(N, 2, S, S) maps (channel 0 depth / depth_max, channel 1 intensity): ``len`` is N, ``shape`` the
    full shape, and ``maps[i:j]`` the rows i..j-1 as an array or tensor."""

    @property
    def shape(self) -> tuple[int, ...]: ...

    def __len__(self) -> int: ...

    def __getitem__(self, rows: slice, /) -> Any: ...
