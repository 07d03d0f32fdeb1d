"""What a training reads: sample sets as tensors, and the augmentation of a batch.

Data: any object with ``.maps (N,2,S,S)`` (float16 memmap is fine), ``.labels (N,)``, ``.targets (N,4)``
and ``.background`` (int | None) — a `frustum.store.SampleStore` or a small dataclass. The maps are
converted once per training into one contiguous float32 tensor (memmap reads per batch are slow).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch


class SampleData(Protocol):
    """What training needs from a sample store (see `frustum.store.SampleStore`). Read-only members: a
    frozen dataclass's fields and a store's properties do."""

    @property
    def maps(self) -> Any: ...  # (N, 2, S, S) float16/float32, a numpy array (memmap) or a tensor

    @property
    def labels(self) -> np.ndarray | torch.Tensor: ...  # (N,) int

    @property
    def targets(self) -> np.ndarray | torch.Tensor: ...  # (N, 4) float

    @property
    def background(self) -> int | None: ...


@dataclass
class TensorData:
    """An in-memory sample set: maps (N,2,S,S) float32, labels (N,) int64, targets (N,4) float32."""

    maps: torch.Tensor
    labels: torch.Tensor
    targets: torch.Tensor
    background: int | None = None

    def __len__(self) -> int:
        return int(self.labels.shape[0])


def to_tensors(data: SampleData, limit: int = 0) -> TensorData:
    """Copy a store (or anything `SampleData`-shaped) into float32/int64 tensors, once.

    `limit` > 0 keeps only the first `limit` samples of a fixed permutation (seeded by N) so a validation
    subset is the same in every call.
    """
    if isinstance(data, TensorData):
        return data
    n = len(data.labels)
    idx = None
    if 0 < limit < n:
        idx = np.sort(np.random.default_rng(n).permutation(n)[:limit])
    maps_np = data.maps if idx is None else data.maps[idx]
    maps = torch.from_numpy(np.ascontiguousarray(np.asarray(maps_np, dtype=np.float32)))
    labels_np = np.asarray(data.labels, dtype=np.int64)
    targets_np = np.asarray(data.targets, dtype=np.float32)
    if idx is not None:
        labels_np, targets_np = labels_np[idx], targets_np[idx]
    if maps.dim() != 4:
        raise ValueError(f"sample maps must be (N, C, S, S), got {tuple(maps.shape)}")
    if labels_np.shape != (maps.shape[0],) or targets_np.shape[0] != maps.shape[0]:
        raise ValueError(
            f"inconsistent sample set: maps {tuple(maps.shape)}, labels {labels_np.shape}, "
            f"targets {targets_np.shape}"
        )
    bg = getattr(data, "background", None)
    return TensorData(maps, torch.from_numpy(labels_np.copy()), torch.from_numpy(targets_np.copy()), bg)


def augment_intensity(
    maps: torch.Tensor, gain: float, speckle: float, generator: torch.Generator
) -> torch.Tensor:
    """A copy of a (B,2,S,S) batch with its intensity channel (1) scaled by a per-sample gain
    exp(U(-gain, gain)) and a per-pixel factor exp(N(0, speckle^2)) where the depth channel (0) holds
    a return, clipped to [0, 1]. The depth channel and empty pixels are unchanged."""
    b = maps.shape[0]
    factor = torch.exp((torch.rand(b, 1, 1, generator=generator) * 2.0 - 1.0) * gain)
    if speckle > 0:
        factor = factor * torch.exp(torch.randn(b, *maps.shape[2:], generator=generator) * speckle)
    out = maps.clone()
    hit = maps[:, 0] > 0
    out[:, 1] = torch.where(hit, (maps[:, 1] * factor).clamp(0.0, 1.0), maps[:, 1])
    return out
