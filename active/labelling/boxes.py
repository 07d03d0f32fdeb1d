"""The labelling page's 3D boxes: the prefill from the box stage and "fit to points", in the page's frame.

The page edits a box in the **velodyne frame** (`active.labelling.desk.VeloBox`: centroid x y z, sizes w l
h, yaw about z with 0 = +x, l along the heading); the box stage (`detector.box_stage`) and the fit
(`frustum.boxfit`) work in the **rectified camera frame** (`kitti.boxes3d.Boxes3D`). A box's heading is
its length axis: (cos yaw, sin yaw, 0) in the velodyne frame, (cos ry, 0, -sin ry) in the rectified one;
`calib`'s rotation takes one to the other.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from kitti.boxes3d import Boxes3D

if TYPE_CHECKING:
    from detector.box_stage import BoxStage
    from kitti.calib import Calibration


def velo_to_rect_box(centre: np.ndarray, wlh: np.ndarray, yaw: float, calib: Calibration) -> Boxes3D:
    """A velodyne-frame box (centroid (3,), w l h (3,), yaw radians) -> `Boxes3D` (rectified frame)."""
    c = calib.velo_to_rect(np.asarray(centre, dtype=np.float64).reshape(1, 3))
    axis = calib.T_rect_from_velo[:3, :3] @ np.array([math.cos(yaw), math.sin(yaw), 0.0])
    ry = math.atan2(-axis[2], axis[0])
    w, l, h = (float(v) for v in wlh)
    return Boxes3D.from_centers(c, np.array([[h, w, l]]), np.array([ry]))


def rect_to_velo_box(box: Boxes3D, calib: Calibration) -> tuple[np.ndarray, np.ndarray, float]:
    """`Boxes3D` of one box (rectified frame) -> (centroid (3,), w l h (3,), yaw radians) in the velodyne
    frame."""
    c = calib.rect_to_velo(box.centers)[0]
    ry = float(box.rotation_y[0])
    axis = calib.T_velo_from_rect[:3, :3] @ np.array([math.cos(ry), 0.0, -math.sin(ry)])
    h, w, l = box.hwl[0]
    return c, np.array([w, l, h]), math.atan2(axis[1], axis[0])


def stage_prefill(
    stage: BoxStage, points_velo: np.ndarray, box2d: np.ndarray, class_name: str, calib: Calibration
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The box stage's box for one sample (its frustum's (n,4) velodyne points, proposal box (4,) pixels,
    the class to box) in the page's frame -> (centroid, w l h, yaw), or None where the stage has no box
    for the class or the frustum is empty. The box is finished as `detect` finishes it
    (`detector.box_stage.finish_boxes`: a vehicle's fit to the points, then the stage's refinement)."""
    from detector.box_stage import Frustums, finish_boxes, predict_box3d

    pts = np.asarray(points_velo)
    box2d = np.asarray(box2d, dtype=np.float64).reshape(1, 4)
    fr = Frustums.from_frame(calib, box2d, pts, np.array([0, len(pts)]))
    out = predict_box3d(stage, fr, [class_name], np.array([0]))["box3d"][0]
    if not np.isfinite(out).all():
        return None
    cloud = np.concatenate([calib.velo_to_rect(pts[:, :3]), pts[:, 3:4]], axis=1)
    box, _ = finish_boxes(
        stage, [cloud], Boxes3D.from_centers(out[None, :3], out[None, 3:6], out[None, 6]), [class_name]
    )
    return rect_to_velo_box(box, calib)


def fit_to_points(
    centre: np.ndarray, wlh: np.ndarray, yaw: float, points_velo: np.ndarray, calib: Calibration
) -> tuple[np.ndarray, np.ndarray, float]:
    """The page's box (velodyne frame) fitted to the frustum's points (`frustum.boxfit.fit_box`: size
    kept, yaw within 30 degrees, the visible edges on the points) -> (centroid, w l h, yaw)."""
    from frustum.boxfit import fit_box

    box = velo_to_rect_box(centre, wlh, yaw, calib)
    fitted = fit_box(calib.velo_to_rect(np.asarray(points_velo)[:, :3]), box)
    return rect_to_velo_box(fitted, calib)


__all__ = ["fit_to_points", "rect_to_velo_box", "stage_prefill", "velo_to_rect_box"]
