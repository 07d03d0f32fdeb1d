"""3D boxes: one type for the whole pipeline, and the geometry of a proposal's frustum.

Frames (`kitti` package doc): a box lives in the **rectified camera frame** (x right, y down, z forward,
metres), as KITTI's labels do. `Boxes3D.location` is KITTI's *bottom centre*; `centers` the centroid (the
bottom centre lifted by h/2, i.e. y - h/2). rotation_y (radians) is the yaw about the camera's y axis:
the box's length axis points along (cos ry, 0, -sin ry) (KITTI devkit convention, `box3d_corners`).

The **frustum frame** of a proposal (the box stage's frame, as frustum detectors use it): the rectified
frame rotated about y so that the ray through the 2D box's centre becomes +z. With theta = atan2(x, z) of
that ray (`frustum_angle`), a rectified point p has frustum coordinates R_y(-theta) p, and a box of yaw ry
has yaw ry - theta there: the observation angle alpha when the box centre lies on the ray.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from kitti.labels import box3d_corners

if TYPE_CHECKING:
    from kitti.calib import Calibration
    from kitti.labels import Labels


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles (radians, any range) wrapped to [-pi, pi)."""
    return np.remainder(np.asarray(a, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi


def rotate_y(points: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """(..., 3) points rotated by R_y(angle) (the rectified frame's yaw rotation), angle radians broadcast
    against points[..., 0] (one angle per point, per row or overall): x' = c x + s z, z' = -s x + c z, y
    unchanged."""
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    return np.stack([c * x + s * z, y, -s * x + c * z], axis=-1)


@dataclass(frozen=True)
class Boxes3D:
    """N boxes in the rectified camera frame. location (N,3) bottom centre, metres; hwl (N,3) height,
    width, length, metres; rotation_y (N,) radians."""

    location: np.ndarray
    hwl: np.ndarray
    rotation_y: np.ndarray

    def __post_init__(self) -> None:
        loc = np.asarray(self.location, dtype=np.float64).reshape(-1, 3)
        hwl = np.asarray(self.hwl, dtype=np.float64).reshape(-1, 3)
        ry = np.asarray(self.rotation_y, dtype=np.float64).reshape(-1)
        if not len(loc) == len(hwl) == len(ry):
            raise ValueError(f"Boxes3D: {len(loc)} locations, {len(hwl)} sizes, {len(ry)} yaws")
        object.__setattr__(self, "location", loc)
        object.__setattr__(self, "hwl", hwl)
        object.__setattr__(self, "rotation_y", ry)

    def __len__(self) -> int:
        return int(self.location.shape[0])

    def __getitem__(self, index: np.ndarray | slice | int) -> Boxes3D:
        idx = np.atleast_1d(np.arange(len(self))[index])
        return Boxes3D(self.location[idx], self.hwl[idx], self.rotation_y[idx])

    @staticmethod
    def from_labels(labels: Labels) -> Boxes3D:
        """The 3D boxes of KITTI label (or result) lines."""
        return Boxes3D(labels.location, labels.hwl, labels.rotation_y)

    @staticmethod
    def from_centers(centers: np.ndarray, hwl: np.ndarray, rotation_y: np.ndarray) -> Boxes3D:
        """Boxes from (N,3) centroids (rectified frame), sizes (N,3) h, w, l and yaws (N,)."""
        c = np.asarray(centers, dtype=np.float64).reshape(-1, 3).copy()
        hwl = np.asarray(hwl, dtype=np.float64).reshape(-1, 3)
        c[:, 1] += hwl[:, 0] / 2.0
        return Boxes3D(c, hwl, rotation_y)

    @property
    def centers(self) -> np.ndarray:
        """(N,3) centroids in the rectified frame (y is down: the bottom centre lifted by h/2)."""
        c = self.location.copy()
        c[:, 1] -= self.hwl[:, 0] / 2.0
        return c

    def corners(self) -> np.ndarray:
        """(N,8,3) corners in the rectified frame (KITTI devkit order: 0-3 bottom, 4-7 top)."""
        return box3d_corners(self.hwl, self.location, self.rotation_y)

    def distance(self, calib: Calibration) -> np.ndarray:
        """(N,) Euclidean distance in metres from the velodyne origin to each centroid (the stores' d)."""
        if not len(self):
            return np.zeros(0)
        return np.linalg.norm(calib.rect_to_velo(self.centers), axis=1)

    def wlhd(self, calib: Calibration) -> np.ndarray:
        """(N,4) w, l, h, d in metres: the paper's box target (`frustum.build`)."""
        return np.concatenate([self.hwl[:, [1, 2, 0]], self.distance(calib)[:, None]], axis=1)

    def alpha(self) -> np.ndarray:
        """(N,) KITTI's observation angle alpha = rotation_y - atan2(x, z) of the centroid, in [-pi, pi)."""
        c = self.centers
        return wrap_angle(self.rotation_y - np.arctan2(c[:, 0], c[:, 2]))

    def points_inside(self, points_rect: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N, P) bool: which of the (P,3) rectified points lie in each box (grown by `margin` metres on
        every side)."""
        p = np.asarray(points_rect, dtype=np.float64)[:, :3]
        rel = p[None, :, :] - self.centers[:, None, :]
        local = rotate_y(rel, -self.rotation_y[:, None])  # box frame: x along the length, z along the width
        half = self.hwl[:, [2, 0, 1]] / 2.0 + margin  # (l, h, w) halves
        return (np.abs(local) <= half[:, None, :]).all(axis=2)


def ray_directions(calib: Calibration, uv: np.ndarray) -> np.ndarray:
    """(K,3) unit vectors (rectified frame) of the camera rays through the image_2 pixels `uv` (K,2).

    The ray of a pixel is image_to_rect(uv, z) over the depth z; P2's translation column makes it pass
    beside the rectified origin by a few millimetres, so the direction is taken between depths 1 and 2 m."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    d = calib.image_to_rect(uv, np.full(len(uv), 2.0)) - calib.image_to_rect(uv, np.ones(len(uv)))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def frustum_angle(calib: Calibration, uv: np.ndarray) -> np.ndarray:
    """(K,) theta = atan2(x, z) (radians) of the rays through the pixels `uv` (K,2): the yaw of each
    proposal's frustum frame (module doc)."""
    d = ray_directions(calib, uv)
    return np.arctan2(d[:, 0], d[:, 2])


def box_centres_uv(xyxy: np.ndarray) -> np.ndarray:
    """(K,2) centres of image boxes (K,4) xyxy, pixels."""
    b = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    return (b[:, :2] + b[:, 2:]) / 2.0


def ray_points_at_distance(calib: Calibration, uv: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Points at Euclidean `distance` (K,) metres from the velodyne origin on the camera rays through the
    pixels `uv` (K,2) of image_2, in front of the camera -> (K,3) rectified-camera coordinates.

    The back-projection X(z) = image_to_rect(uv, z) is affine in the rectified depth z, hence so is its
    velodyne image V(z) = a + b z; |a + b z| = d is solved for the larger root (clamped to z >= 0.1 m when
    d is shorter than the ray's closest approach to the LiDAR).
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    if len(uv) == 0:
        return np.zeros((0, 3))
    v1 = calib.image_to_velo(uv, np.ones(len(uv)))
    v2 = calib.image_to_velo(uv, np.full(len(uv), 2.0))
    b = v2 - v1
    a = v1 - b
    bb = (b * b).sum(1)
    ab = (a * b).sum(1)
    aa = (a * a).sum(1)
    disc = np.clip(ab * ab - bb * (aa - d * d), 0.0, None)
    z = np.clip((-ab + np.sqrt(disc)) / bb, 0.1, None)
    return calib.image_to_rect(uv, z)


__all__ = [
    "Boxes3D",
    "box_centres_uv",
    "frustum_angle",
    "ray_directions",
    "ray_points_at_distance",
    "rotate_y",
    "wrap_angle",
]
