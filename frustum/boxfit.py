"""A geometric fit of a 3D box to a frustum's points: "fit to points" of the labelling page, and the
non-learned alternative to the box stage.

Given a first box (a network's, or a person's rough one) and the frustum's points in the rectified camera
frame (x right, y down, z forward, metres), the fit keeps the box's size and height and moves it onto the
object's visible surface, as a person would:

1. the object's points: those within `margin` metres of the first box in bird's-eye view, above the
   ground (more than `ground_clearance` above the box's bottom) and below its top;
2. the yaw: the one within `yaw_range` of the first box's that lays the points closest to two
   perpendicular edges of their bounding rectangle (the closeness criterion of L-shape fitting, Zhang et
   al. 2017), searched in `yaw_step` steps and refined in `yaw_refine` steps around the best;
3. the centre: along each box axis, the edge the sensor sees (the one nearer the camera) is put on the
   points' extreme on that side, and the box's size reaches back from it; where the points spread wider
   than the box, the box is centred on them.

With fewer than `min_points` object points the first box is returned unchanged. The fit assumes a box
the sensor sees as an L (two perpendicular faces): `FIT_TYPES`, the vehicles; a pedestrian's or a
cyclist's points give no such edges, and `detect --fit-to-points` leaves their boxes as they are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kitti.boxes3d import Boxes3D, rotate_y, wrap_angle

FIT_TYPES: tuple[str, ...] = ("Car", "Van", "Truck", "Tram")
"""KITTI types whose boxes the fit moves (vehicles: their visible faces form an L)."""


@dataclass(frozen=True)
class FitConfig:
    """margin (metres, bird's-eye view) around the first box within which points are the object's;
    ground_clearance (metres): points lower than this above the box's bottom are ground; yaw_range and
    yaw_step (radians): the yaw search around the first box's, then refined in yaw_refine steps within one
    step of the best; min_points: fewer object points leave the box as it is; max_points: the yaw search
    reads at most this many of them (evenly spaced); closeness_floor (metres): the distance below which a
    point counts as on an edge."""

    margin: float = 0.6
    ground_clearance: float = 0.15
    yaw_range: float = np.radians(30.0)
    yaw_step: float = np.radians(2.0)
    yaw_refine: float = np.radians(0.25)
    min_points: int = 8
    max_points: int = 400
    closeness_floor: float = 0.05


def object_points(points_rect: np.ndarray, box: Boxes3D, cfg: FitConfig = FitConfig()) -> np.ndarray:
    """(n, 3) the points of (P, 3+) rectified `points_rect` taken as the object of one box (`box`, length
    1): within cfg.margin of it in bird's-eye view, above the ground clearance and below its top."""
    p = np.asarray(points_rect, dtype=np.float64)[:, :3]
    if len(box) != 1:
        raise ValueError(f"object_points: one box at a time, got {len(box)}")
    c, (h, w, l), ry = box.centers[0], box.hwl[0], box.rotation_y[0]
    local = rotate_y(p - c, -ry)
    bottom = c[1] + h / 2
    keep = (
        (np.abs(local[:, 0]) <= l / 2 + cfg.margin)
        & (np.abs(local[:, 2]) <= w / 2 + cfg.margin)
        & (p[:, 1] < bottom - cfg.ground_clearance)
        & (p[:, 1] > bottom - h - cfg.margin)
    )
    return p[keep]


def _closeness(xz: np.ndarray, yaws: np.ndarray, floor: float) -> np.ndarray:
    """(Y,) the closeness score of bird's-eye points xz (n, 2) in boxes rotated by each yaw."""
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    a = c * xz[None, :, 0] - s * xz[None, :, 1]  # the box's length axis (R_y(-yaw), x)
    b = s * xz[None, :, 0] + c * xz[None, :, 1]  # its width axis (z)
    da = np.minimum(a.max(1, keepdims=True) - a, a - a.min(1, keepdims=True))
    db = np.minimum(b.max(1, keepdims=True) - b, b - b.min(1, keepdims=True))
    d = np.maximum(np.minimum(da, db), floor)
    return (1.0 / d).sum(1)


def fit_box(points_rect: np.ndarray, box: Boxes3D, cfg: FitConfig = FitConfig()) -> Boxes3D:
    """The box `box` (length 1, rectified frame) fitted to the frustum points (P, 3+) (module doc)."""
    obj = object_points(points_rect, box, cfg)
    if len(obj) < cfg.min_points:
        return box
    h, w, l = box.hwl[0]
    ry0 = box.rotation_y[0]
    xz = obj[:: max(1, len(obj) // cfg.max_points), [0, 2]]
    yaws = ry0 + np.arange(-cfg.yaw_range, cfg.yaw_range + 1e-9, cfg.yaw_step)
    best = float(yaws[int(np.argmax(_closeness(xz, yaws, cfg.closeness_floor)))])
    fine = best + np.arange(-cfg.yaw_step, cfg.yaw_step + 1e-9, cfg.yaw_refine)
    ry = float(fine[int(np.argmax(_closeness(xz, fine, cfg.closeness_floor)))])
    centre = box.centers[0].copy()
    local = rotate_y(obj - centre, -ry)
    cam = rotate_y(-centre[None, :], -ry)[0]  # the camera in the box's frame
    shift = np.zeros(3)
    for axis, size in ((0, l), (2, w)):
        lo, hi = local[:, axis].min(), local[:, axis].max()
        if hi - lo >= size:
            shift[axis] = (lo + hi) / 2
        elif cam[axis] < 0:  # the sensor sees the box's low side: that edge lies on the points' low extreme
            shift[axis] = lo + size / 2
        else:
            shift[axis] = hi - size / 2
    centre = centre + rotate_y(shift[None, :], ry)[0]
    return Boxes3D.from_centers(centre[None, :], box.hwl, np.array([wrap_angle(np.array(ry))]))


def fit_boxes(points_rect: list[np.ndarray], boxes: Boxes3D, cfg: FitConfig = FitConfig()) -> Boxes3D:
    """`fit_box` of each box with its frustum's points (K arrays (P_k, 3+))."""
    if len(points_rect) != len(boxes):
        raise ValueError(f"fit_boxes: {len(points_rect)} point sets for {len(boxes)} boxes")
    if not len(boxes):
        return boxes
    fitted = [fit_box(p, boxes[i], cfg) for i, p in enumerate(points_rect)]
    return Boxes3D(
        np.concatenate([f.location for f in fitted]),
        np.concatenate([f.hwl for f in fitted]),
        np.concatenate([f.rotation_y for f in fitted]),
    )


__all__ = ["FIT_TYPES", "FitConfig", "fit_box", "fit_boxes", "object_points"]
