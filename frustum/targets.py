"""The box head's target normalisation: one type for t = (w/w_max, l/l_max, h/h_max, d/d_max).

w, l, h are the object's width, length and height and d its distance from the camera, all in metres (the
rectified camera frame: d is the norm of the box centre there). A store keeps the four maxima in
``meta.json`` (``normalisers``, beside the maps' ``depth_max``), a checkpoint keeps the ones it was trained
with, and every conversion between metres and t goes through `BoxScale`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np


@dataclass(frozen=True)
class BoxScale:
    """The metres of t = 1 for each of (w, l, h, d); all positive and finite."""

    w_max: float
    l_max: float
    h_max: float
    d_max: float

    KEYS: ClassVar[tuple[str, str, str, str]] = ("w_max", "l_max", "h_max", "d_max")

    def __post_init__(self) -> None:
        bad = [k for k in self.KEYS if not (0 < float(getattr(self, k)) < math.inf)]
        if bad:
            raise ValueError(f"box normalisers {bad} must be positive finite metres (got {self.as_dict()})")

    @classmethod
    def from_mapping(cls, norm: Mapping[str, object], what: str = "normalisers") -> BoxScale:
        """From a store's or a checkpoint's ``normalisers`` (other keys, such as ``depth_max``, ignored).
        ValueError naming ``what`` if a key is missing or not a positive number."""
        if not isinstance(norm, Mapping):
            raise ValueError(f"{what}: expected a mapping of {list(cls.KEYS)}, got {norm!r}")
        missing = [k for k in cls.KEYS if k not in norm]
        if missing:
            raise ValueError(f"{what}: lacks {missing} (got {dict(norm)!r})")
        values = [norm[k] for k in cls.KEYS]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            raise ValueError(f"{what}: {list(cls.KEYS)} must be numbers (got {dict(norm)!r})")
        try:
            return cls(*(float(v) for v in values))  # type: ignore[arg-type]  # checked numbers
        except ValueError as e:
            raise ValueError(f"{what}: {e}") from None

    @classmethod
    def from_maxima(cls, sizes_m: np.ndarray) -> BoxScale:
        """The "max" rule: the largest w, l, h, d of (N, 4) labelled objects' metres, rounded up to 0.5 m
        (at least 0.5 m)."""
        sizes = np.asarray(sizes_m, dtype=np.float64)
        if sizes.ndim != 2 or sizes.shape[1] != 4 or len(sizes) == 0:
            raise ValueError("normalisers 'max': the extracted frames hold no labelled object in front")
        m = np.ceil(sizes.max(axis=0) * 2.0) / 2.0
        return cls(*(float(max(v, 0.5)) for v in m))

    def as_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in self.KEYS}

    @property
    def scale(self) -> np.ndarray:
        """(4,) float64: the metres of t = 1, in the order (w, l, h, d)."""
        return np.array([self.w_max, self.l_max, self.h_max, self.d_max], dtype=np.float64)

    def normalise(self, sizes_m: np.ndarray) -> np.ndarray:
        """(N, 4) w, l, h, d metres -> (N, 4) float32 targets t; NaN rows (Background) become zeros."""
        t = np.asarray(sizes_m, dtype=np.float64) / self.scale
        return np.nan_to_num(t, nan=0.0).astype(np.float32)

    def metres(self, targets: np.ndarray) -> np.ndarray:
        """(..., 4) targets t -> (..., 4) float64 metres (w, l, h, d)."""
        return np.asarray(targets, dtype=np.float64) * self.scale
