"""KITTI label files (label_2) and result files, as a column table.

One object a line, 15 fields (16 with ``score`` in result files): type, truncated, occluded, alpha,
bbox (left top right bottom, image_2 pixels), dimensions (h w l, metres), location (x y z, rectified
camera frame, the **bottom centre** of the box), rotation_y (around the camera y axis, radians).
DontCare lines are kept apart in `Labels.dontcare` (their boxes only).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kitti.classes import KITTI_TYPES, PAPER_CLASSES, paper_class
from kitti.errors import KittiFormatError

_VALID_TYPES = set(KITTI_TYPES) | {"DontCare"}


@dataclass(frozen=True)
class Labels:
    """The labelled objects of one frame (DontCare excluded), as arrays of N rows.

    type: (N,) str KITTI type. truncation: (N,) float in 0..1. occlusion: (N,) int 0..3.
    alpha: (N,) float radians. box2d: (N,4) xyxy image_2 pixels. hwl: (N,3) h, w, l metres.
    location: (N,3) bottom centre, rectified camera frame, metres. rotation_y: (N,) radians.
    score: (N,) float or None (result files only). dontcare: (M,4) xyxy of DontCare regions.
    """

    type: np.ndarray
    truncation: np.ndarray
    occlusion: np.ndarray
    alpha: np.ndarray
    box2d: np.ndarray
    hwl: np.ndarray
    location: np.ndarray
    rotation_y: np.ndarray
    score: np.ndarray | None = None
    # None (no DontCare regions) becomes a (0, 4) array in __post_init__: the attribute is never None
    dontcare: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        n = len(np.asarray(self.type))
        object.__setattr__(self, "type", np.asarray(self.type, dtype=object).reshape(n))
        for name, shape, dtype in (
            ("truncation", (n,), np.float64),
            ("occlusion", (n,), np.int64),
            ("alpha", (n,), np.float64),
            ("box2d", (n, 4), np.float64),
            ("hwl", (n, 3), np.float64),
            ("location", (n, 3), np.float64),
            ("rotation_y", (n,), np.float64),
        ):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=dtype).reshape(shape))
        if self.score is not None:
            object.__setattr__(self, "score", np.asarray(self.score, dtype=np.float64).reshape(n))
        dc = np.zeros((0, 4)) if self.dontcare is None else self.dontcare
        object.__setattr__(self, "dontcare", np.asarray(dc, dtype=np.float64).reshape(-1, 4))

    def __len__(self) -> int:
        return int(self.type.shape[0])

    def __getitem__(self, index: np.ndarray | slice) -> Labels:
        return Labels(
            self.type[index],
            self.truncation[index],
            self.occlusion[index],
            self.alpha[index],
            self.box2d[index],
            self.hwl[index],
            self.location[index],
            self.rotation_y[index],
            None if self.score is None else self.score[index],
            self.dontcare,
        )

    @staticmethod
    def empty() -> Labels:
        z = np.zeros(0)
        return Labels(
            np.zeros(0, dtype=object), z, z, z, np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, 3)), z
        )

    @property
    def paper_classes(self) -> np.ndarray:
        """(N,) str paper class of each object (Small Vehicle, Human, Truck, Tram, Misc)."""
        return np.array([paper_class(t) for t in self.type], dtype=object)

    @property
    def paper_class_ids(self) -> np.ndarray:
        """(N,) int index into `PAPER_CLASSES`."""
        return np.array([PAPER_CLASSES.index(paper_class(t)) for t in self.type], dtype=np.int64)

    @property
    def difficulty(self) -> np.ndarray:
        """(N,) int KITTI difficulty: 0 Easy, 1 Moderate, 2 Hard, -1 ignored."""
        return difficulty(self.box2d, self.occlusion, self.truncation)

    def corners_rect(self) -> np.ndarray:
        """(N,8,3) box corners in the rectified camera frame."""
        return box3d_corners(self.hwl, self.location, self.rotation_y)

    @property
    def centers_rect(self) -> np.ndarray:
        """(N,3) 3D box centroids in the rectified camera frame (location lifted by h/2; y is down)."""
        c = self.location.copy()
        c[:, 1] -= self.hwl[:, 0] / 2.0
        return c


def difficulty(box2d: np.ndarray, occlusion: np.ndarray, truncation: np.ndarray) -> np.ndarray:
    """KITTI devkit difficulty per object: 0 Easy, 1 Moderate, 2 Hard, -1 ignored.

    Easy: height >= 40 px, occlusion <= 0, truncation <= 0.15; Moderate: >= 25, <= 1, <= 0.30;
    Hard: >= 25, <= 2, <= 0.50. The easiest level an object satisfies is its difficulty.
    """
    box2d = np.asarray(box2d, dtype=np.float64).reshape(-1, 4)
    h = box2d[:, 3] - box2d[:, 1]
    occ = np.asarray(occlusion).reshape(-1)
    trunc = np.asarray(truncation, dtype=np.float64).reshape(-1)
    out = np.full(len(h), -1, dtype=np.int64)
    for level, (min_h, max_occ, max_trunc) in reversed(
        list(enumerate([(40, 0, 0.15), (25, 1, 0.30), (25, 2, 0.50)]))
    ):
        ok = (h >= min_h) & (occ <= max_occ) & (trunc <= max_trunc)
        out[ok] = level
    return out


def angle_error(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(N,) absolute differences of two angles (radians, any range), wrapped into [0, pi]: 3.1 vs -3.1 is
    0.083, not 6.2."""
    d = np.remainder(np.asarray(pred) - np.asarray(ref) + np.pi, 2 * np.pi) - np.pi
    return np.abs(d)


def box3d_corners(hwl: np.ndarray, location: np.ndarray, rotation_y: np.ndarray) -> np.ndarray:
    """(N,8,3) corners of KITTI boxes in the rectified camera frame.

    hwl: (N,3) h, w, l metres; location: (N,3) bottom centre (rect); rotation_y: (N,) radians.
    Corner order: 0-3 the bottom face, 4-7 the top face (KITTI devkit order).
    """
    hwl = np.asarray(hwl, dtype=np.float64).reshape(-1, 3)
    loc = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    ry = np.asarray(rotation_y, dtype=np.float64).reshape(-1)
    h, w, l = hwl[:, 0:1], hwl[:, 1:2], hwl[:, 2:3]
    x = np.concatenate([l / 2, l / 2, -l / 2, -l / 2] * 2, axis=1)
    y = np.concatenate([0 * h] * 4 + [-h] * 4, axis=1)
    z = np.concatenate([w / 2, -w / 2, -w / 2, w / 2] * 2, axis=1)
    c, s = np.cos(ry)[:, None], np.sin(ry)[:, None]
    # R_y = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    xr = c * x + s * z
    zr = -s * x + c * z
    return np.stack([xr, y, zr], axis=2) + loc[:, None, :]


def _float(path: Path, lineno: int, field_name: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise KittiFormatError(path, f"field {field_name!r} is not a number ({text!r})", lineno) from None


_FIELD_NAMES = (
    "type",
    "truncated",
    "occluded",
    "alpha",
    "left",
    "top",
    "right",
    "bottom",
    "h",
    "w",
    "l",
    "x",
    "y",
    "z",
    "rotation_y",
    "score",
)


def read_labels(path: str | Path) -> Labels:
    """Read a label_2 or result file. Lines of 15 fields (16 with score); a result file must give the
    score on every line. Wrong field counts, unknown types and non-numbers are `KittiFormatError`s
    naming the file and line. Trailing whitespace and blank lines are accepted."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise KittiFormatError(path, f"cannot read label file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise KittiFormatError(path, f"label file is not text (byte {e.start}: {e.reason})") from None
    rows: list[list[float]] = []
    types: list[str] = []
    dontcare: list[list[float]] = []
    n_fields_seen: set[int] = set()
    for lineno, raw in enumerate(text.splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) not in (15, 16):
            raise KittiFormatError(
                path, f"label line has {len(parts)} fields, expected 15 (16 with score)", lineno
            )
        kitti_type = parts[0]
        if kitti_type not in _VALID_TYPES:
            raise KittiFormatError(path, f"unknown object type {kitti_type!r}", lineno)
        vals = [_float(path, lineno, _FIELD_NAMES[i], p) for i, p in enumerate(parts) if i > 0]
        if kitti_type == "DontCare":
            dontcare.append(vals[3:7])
            continue
        n_fields_seen.add(len(parts))
        types.append(kitti_type)
        rows.append(vals)
    if len(n_fields_seen) > 1:
        raise KittiFormatError(path, "some lines have a score (16 fields) and others not (15)")
    if not rows:
        empty = Labels.empty()
        return Labels(
            empty.type,
            empty.truncation,
            empty.occlusion,
            empty.alpha,
            empty.box2d,
            empty.hwl,
            empty.location,
            empty.rotation_y,
            None,
            np.array(dontcare).reshape(-1, 4),
        )
    a = np.array(rows, dtype=np.float64)
    return Labels(
        type=np.array(types, dtype=object),
        truncation=a[:, 0],
        occlusion=a[:, 1].astype(np.int64),
        alpha=a[:, 2],
        box2d=a[:, 3:7],
        hwl=a[:, 7:10],
        location=a[:, 10:13],
        rotation_y=a[:, 13],
        score=a[:, 14] if a.shape[1] == 15 else None,
        dontcare=np.array(dontcare).reshape(-1, 4),
    )


def format_label_line(labels: Labels, i: int) -> str:
    """One KITTI line (15 fields, 16 when `labels.score` is set) for object i."""
    b = labels.box2d[i]
    h, w, l = labels.hwl[i]
    x, y, z = labels.location[i]
    line = (
        f"{labels.type[i]} {labels.truncation[i]:.2f} {int(labels.occlusion[i])} {labels.alpha[i]:.2f} "
        f"{b[0]:.2f} {b[1]:.2f} {b[2]:.2f} {b[3]:.2f} {h:.2f} {w:.2f} {l:.2f} "
        f"{x:.2f} {y:.2f} {z:.2f} {labels.rotation_y[i]:.2f}"
    )
    if labels.score is not None:
        line += f" {labels.score[i]:.4f}"
    return line


def write_labels(path: str | Path, labels: Labels) -> None:
    """Write a label file with KITTI's 2-decimal precision (score with 4); DontCare lines follow."""
    lines = [format_label_line(labels, i) for i in range(len(labels))]
    for b in labels.dontcare:
        dc = f"DontCare -1 -1 -10 {b[0]:.2f} {b[1]:.2f} {b[2]:.2f} {b[3]:.2f} -1 -1 -1 -1000 -1000 -1000 -10"
        if labels.score is not None:
            dc += " 0.0000"
        lines.append(dc)
    Path(path).write_text("".join(line + "\n" for line in lines))
