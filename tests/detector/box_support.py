"""Hand-made frustums of the box stage's and the box refinement's tests: cars seen as an L (two faces),
with ground and a wall as clutter, and sample stores of them."""

from __future__ import annotations

import math

import numpy as np

from frustum.store import GEOMETRY_DTYPE, SampleStore, empty_table
from kitti.boxes3d import Boxes3D, rotate_y

# velodyne -> rectified: x_rect = -y_velo, y_rect = -z_velo, z_rect = x_velo (no offsets: easy to read)
T = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])


def to_velo(rect: np.ndarray) -> np.ndarray:
    return np.stack([rect[:, 2], -rect[:, 0], -rect[:, 1]], axis=1)


def car_frustum(rng, centre, yaw, hwl=(1.5, 1.6, 3.9), clutter=60, surface=300):
    """Points on the two faces of a box the sensor sees (an L in bird's-eye view, 2 % inside the box, as a
    surface inside its label), plus ground and a wall behind it, in the velodyne frame; and its Boxes3D
    (rectified frame)."""
    box = Boxes3D.from_centers(np.array([centre]), np.array([hwl]), np.array([yaw]))
    h, w, l = (0.98 * v for v in hwl)
    u = rng.uniform(-0.5, 0.5, size=(surface, 2))
    face = rng.integers(0, 2, surface)
    local = np.where(
        face[:, None] == 0,
        np.stack([u[:, 0] * l, u[:, 1] * h, np.full(surface, -w / 2)], 1),  # the side facing the camera
        np.stack([np.full(surface, -l / 2), u[:, 1] * h, u[:, 0] * w], 1),  # the rear
    )
    rect = rotate_y(local, yaw) + box.centers[0]
    ground = np.stack(
        [rng.uniform(-4, 4, clutter) + centre[0], np.full(clutter, centre[1] + h / 2 + 0.05),
         rng.uniform(-4, 4, clutter) + centre[2]], 1,
    )  # fmt: skip
    wall = np.stack(
        [rng.uniform(-4, 4, clutter) + centre[0], rng.uniform(-1, 1, clutter) + centre[1],
         np.full(clutter, centre[2] + 8.0)], 1,
    )  # fmt: skip
    pts = np.concatenate([rect, ground, wall])
    velo = np.concatenate([to_velo(pts), rng.uniform(0, 1, (len(pts), 1))], 1).astype(np.float32)
    return velo, box


def make_store(frustums: list[np.ndarray], boxes: list[Boxes3D], thetas: list[float]) -> SampleStore:
    n = len(frustums)
    g = np.zeros(n, dtype=GEOMETRY_DTYPE)
    for i, (b, t) in enumerate(zip(boxes, thetas)):
        g[i] = (b.centers[0], b.hwl[0], b.rotation_y[0], t, T)
    offsets = np.concatenate([[0], np.cumsum([len(f) for f in frustums])]).astype(np.int64)
    meta = {"class_names": ["Small Vehicle", "Human"], "background": None, "size": 8, "normalisers": {}}
    return SampleStore(
        maps=np.zeros((n, 2, 8, 8), np.float16),
        targets=np.zeros((n, 4), np.float32),
        labels=np.zeros(n, np.int64),
        table=empty_table(n),
        meta=meta,
        points=np.concatenate(frustums),
        point_offsets=offsets,
        geometry=g,
    )


def objects(rng, n):
    fr, bx, th = [], [], []
    for _ in range(n):
        x, z, yaw = rng.uniform(-4, 4), rng.uniform(8, 30), rng.uniform(-math.pi, math.pi)
        velo, box = car_frustum(rng, (x, 0.9, z), yaw)
        fr.append(velo)
        bx.append(box)
        th.append(math.atan2(x, z))
    return make_store(fr, bx, th), bx
