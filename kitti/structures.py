"""Small typed array structures shared by every stage."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kitti.classes import PAPER_CLASSES


@dataclass(frozen=True)
class Boxes2D:
    """2D boxes in image pixels of image_2.

    xyxy: (N, 4) float64, left top right bottom, 0-based pixels (KITTI's bbox convention).
    scores: (N,) float64 confidence in [0, 1] (1 for ground truth).
    classes: (N,) int64 index into the class-name tuple `names` (-1: unknown/unmapped).
    names: the class-name tuple the ids refer to (default: the paper's five classes).
    Zero rows are allowed everywhere.
    """

    xyxy: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    names: tuple[str, ...] = field(default=PAPER_CLASSES)

    def __post_init__(self) -> None:
        xyxy = np.asarray(self.xyxy, dtype=np.float64).reshape(-1, 4)
        n = xyxy.shape[0]
        scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        classes = np.asarray(self.classes, dtype=np.int64).reshape(-1)
        if scores.shape != (n,) or classes.shape != (n,):
            raise ValueError(
                f"Boxes2D: xyxy has {n} rows but scores {scores.shape} and classes {classes.shape}"
            )
        object.__setattr__(self, "xyxy", xyxy)
        object.__setattr__(self, "scores", scores)
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "names", tuple(self.names))

    def __len__(self) -> int:
        return int(self.xyxy.shape[0])

    def __getitem__(self, index: np.ndarray | slice | int) -> Boxes2D:
        if isinstance(index, (int, np.integer)):
            index = np.array([index])
        return Boxes2D(self.xyxy[index], self.scores[index], self.classes[index], self.names)

    @property
    def widths(self) -> np.ndarray:
        return self.xyxy[:, 2] - self.xyxy[:, 0]

    @property
    def heights(self) -> np.ndarray:
        return self.xyxy[:, 3] - self.xyxy[:, 1]

    @property
    def areas(self) -> np.ndarray:
        return np.clip(self.widths, 0, None) * np.clip(self.heights, 0, None)

    @staticmethod
    def empty(names: tuple[str, ...] = PAPER_CLASSES) -> Boxes2D:
        return Boxes2D(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64), names)

    @staticmethod
    def concatenate(parts: list[Boxes2D]) -> Boxes2D:
        if not parts:
            return Boxes2D.empty()
        names = parts[0].names
        for p in parts:
            if p.names != names:
                raise ValueError("Boxes2D.concatenate: class-name tuples differ")
        return Boxes2D(
            np.concatenate([p.xyxy for p in parts]),
            np.concatenate([p.scores for p in parts]),
            np.concatenate([p.classes for p in parts]),
            names,
        )

    def clip(self, width: int, height: int) -> Boxes2D:
        """Boxes clipped to the image [0, width] x [0, height]."""
        xyxy = self.xyxy.copy()
        xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0, width)
        xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0, height)
        return Boxes2D(xyxy, self.scores, self.classes, self.names)
