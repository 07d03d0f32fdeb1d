"""KITTI calibration files and the velodyne -> rectified camera -> image chain.

A calib file has lines ``KEY: v1 v2 ...`` (row-major): P0..P3 (3x4 projection of rectified camera
coordinates to each camera's image), R0_rect (3x3 rectifying rotation), Tr_velo_to_cam (3x4 rigid
velodyne -> unrectified camera 0), Tr_imu_to_velo (3x4). Extra keys are kept, unknown to us.

Projection of a velodyne point X (homogeneous): ``x = P2 @ R0_rect @ Tr_velo_to_cam @ X`` then divide by
``x[2]``. ``x[2]`` is the depth in the rectified camera frame (z forward, metres) up to P2's small
translation term; `rect_to_image` returns the rectified z as depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kitti.errors import KittiFormatError

_SHAPES = {
    "P0": (3, 4),
    "P1": (3, 4),
    "P2": (3, 4),
    "P3": (3, 4),
    "R0_rect": (3, 3),
    "Tr_velo_to_cam": (3, 4),
    "Tr_imu_to_velo": (3, 4),
}
_REQUIRED = ("P2", "R0_rect", "Tr_velo_to_cam")
_KEY_ORDER = ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo")


def _hom(m: np.ndarray) -> np.ndarray:
    """Extend a 3x3 or 3x4 matrix to 4x4 (bottom row 0 0 0 1)."""
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


@dataclass(frozen=True)
class Calibration:
    """Calibration of one KITTI frame.

    P2: (3,4) projection of rectified camera coordinates to image_2 pixels.
    R0_rect: (3,3) rectification rotation. Tr_velo_to_cam: (3,4) velodyne -> camera 0 (unrectified).
    P0, P1, P3, Tr_imu_to_velo: as in the file (identity-like defaults when absent).
    """

    P2: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    P0: np.ndarray | None = None
    P1: np.ndarray | None = None
    P3: np.ndarray | None = None
    Tr_imu_to_velo: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key, shape in _SHAPES.items():
            value = getattr(self, key)
            if value is None:
                continue
            arr = np.asarray(value, dtype=np.float64)
            if arr.size != shape[0] * shape[1]:
                raise ValueError(f"Calibration.{key} needs {shape[0]}x{shape[1]} values, got {arr.size}")
            object.__setattr__(self, key, arr.reshape(shape))

    # --- transforms ---------------------------------------------------------------------------
    @property
    def T_rect_from_velo(self) -> np.ndarray:
        """(4,4) velodyne -> rectified camera: R0_rect @ Tr_velo_to_cam."""
        return _hom(self.R0_rect) @ _hom(self.Tr_velo_to_cam)

    @property
    def T_velo_from_rect(self) -> np.ndarray:
        """(4,4) rectified camera -> velodyne."""
        return np.linalg.inv(self.T_rect_from_velo)

    def velo_to_rect(self, points: np.ndarray) -> np.ndarray:
        """(N,3+) velodyne points -> (N,3) rectified camera coordinates (metres)."""
        p = np.asarray(points, dtype=np.float64)[:, :3]
        T = self.T_rect_from_velo
        return p @ T[:3, :3].T + T[:3, 3]

    def rect_to_velo(self, points: np.ndarray) -> np.ndarray:
        """(N,3) rectified camera coordinates -> (N,3) velodyne coordinates (metres)."""
        p = np.asarray(points, dtype=np.float64)[:, :3]
        T = self.T_velo_from_rect
        return p @ T[:3, :3].T + T[:3, 3]

    def rect_to_image(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,3) rectified points -> ((N,2) pixel uv in image_2, (N,) depth = rectified z in metres).

        Points with depth <= 0 (behind the camera) get uv from the same formula, which is meaningless:
        callers keep ``depth > 0`` only.
        """
        p = np.asarray(points, dtype=np.float64)[:, :3]
        x = p @ self.P2[:, :3].T + self.P2[:, 3]
        w = x[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = x[:, :2] / w[:, None]
        return uv, p[:, 2].copy()

    def project_velo(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,3+) velodyne points -> ((N,2) uv in image_2 pixels, (N,) rectified depth in metres)."""
        return self.rect_to_image(self.velo_to_rect(points))

    def image_to_rect(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Back-project (N,2) pixels at (N,) rectified depths z (metres) -> (N,3) rectified points.

        Exact inverse of `rect_to_image` (P2's translation column included).
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        z = np.asarray(depth, dtype=np.float64).reshape(-1)
        P = self.P2
        # x_img * w = P[:, :3] @ X + P[:, 3], with X = (x, y, z) and z known: solve for x, y.
        fu, fv, cu, cv = P[0, 0], P[1, 1], P[0, 2], P[1, 2]
        w = z * P[2, 2] + P[2, 3]  # P2[2,0] = P2[2,1] = P2[0,1] = 0 in KITTI
        x = (uv[:, 0] * w - cu * z - P[0, 3]) / fu
        y = (uv[:, 1] * w - cv * z - P[1, 3]) / fv
        return np.stack([x, y, z], axis=1)

    def image_to_velo(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Back-project pixels at rectified depths into the velodyne frame, (N,3) metres."""
        return self.rect_to_velo(self.image_to_rect(uv, depth))


def _parse_values(path: Path, lineno: int, key: str, text: str) -> np.ndarray:
    try:
        return np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise KittiFormatError(path, f"key {key!r} has a value that is not a number", lineno) from None


def read_calib(path: str | Path) -> Calibration:
    """Read a KITTI calib file. Missing P2/R0_rect/Tr_velo_to_cam is a `KittiFormatError` naming the key."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise KittiFormatError(path, f"cannot read calib file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise KittiFormatError(path, f"calib file is not text (byte {e.start}: {e.reason})") from None
    values: dict[str, np.ndarray] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if ":" not in line:
            raise KittiFormatError(path, f"calib line has no 'KEY:' ({line[:40]!r})", lineno)
        key, rest = line.split(":", 1)
        key = key.strip()
        arr = _parse_values(path, lineno, key, rest)
        if key in _SHAPES and arr.size != _SHAPES[key][0] * _SHAPES[key][1]:
            n = _SHAPES[key][0] * _SHAPES[key][1]
            raise KittiFormatError(path, f"key {key!r} needs {n} values, got {arr.size}", lineno)
        values[key] = arr
    for key in _REQUIRED:
        if key not in values:
            raise KittiFormatError(path, f"calib file is missing key {key!r}")
    known = {k: values[k] for k in _SHAPES if k in values}
    extra = {k: v for k, v in values.items() if k not in _SHAPES}
    return Calibration(**known, extra=extra)


def write_calib(path: str | Path, calib: Calibration) -> None:
    """Write a calib file in KITTI's layout (``%.12e`` values); absent optional keys are written as
    KITTI-like defaults (P0/P1/P3 = P2, Tr_imu_to_velo = identity) so that other readers accept it."""
    lines = []
    for key in _KEY_ORDER:
        m = getattr(calib, key)
        if m is None:
            m = calib.P2 if key.startswith("P") else np.eye(4)[:3]
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(m).reshape(-1)))
    for key, m in calib.extra.items():
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(m).reshape(-1)))
    Path(path).write_text("\n".join(lines) + "\n")
