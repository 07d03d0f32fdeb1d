"""The labelling page's boxes: velodyne <-> rectified conversions, and fit to points."""

from __future__ import annotations

import math

import numpy as np

from active.labelling.boxes import fit_to_points, rect_to_velo_box, velo_to_rect_box
from active.labelling.desk import VeloBox, kitti_line
from kitti import Calibration
from kitti.boxes3d import rotate_y


def _calib() -> Calibration:
    P2 = np.array([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.2], [0, 0, 1, 0.003]])
    R0 = np.array([[0.9999, 0.0098, -0.0074], [-0.0099, 0.9999, -0.0043], [0.0074, 0.0044, 1.0]])
    Tr = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])
    return Calibration(P2=P2, R0_rect=R0, Tr_velo_to_cam=Tr)


def test_conversions_round_trip_and_match_the_label_line():
    calib = _calib()
    centre, wlh, yaw = np.array([15.0, 2.0, -0.9]), np.array([1.6, 3.9, 1.5]), 0.7
    rect = velo_to_rect_box(centre, wlh, yaw, calib)
    c, s, y = rect_to_velo_box(rect, calib)
    np.testing.assert_allclose(c, centre, atol=1e-9)
    np.testing.assert_allclose(s, wlh)
    assert abs(y - yaw) < 1e-4  # R0_rect tilts the axes a little out of the horizontal plane
    # the desk's KITTI line for the same box writes the same location and rotation_y
    line = kitti_line("Car", VeloBox(*centre, *wlh, yaw), np.array([0, 0, 10, 10.0]), calib).split()
    np.testing.assert_allclose([float(v) for v in line[11:14]], rect.location[0], atol=0.01)
    assert abs(float(line[14]) - rect.rotation_y[0]) < 0.01


def test_fit_to_points_in_the_page_frame():
    """A car's two visible faces in velodyne coordinates; a rough box 0.7 m off and 10 degrees off comes
    back within 0.15 m and 3 degrees."""
    calib = _calib()
    rng = np.random.default_rng(0)
    centre, wlh, yaw = np.array([14.0, 3.0, -0.93]), np.array([1.6, 3.9, 1.5]), 0.5
    truth = velo_to_rect_box(centre, wlh, yaw, calib)
    c, (h, w, l), ry = truth.centers[0], truth.hwl[0], truth.rotation_y[0]
    cam = rotate_y(-c[None, :], -ry)[0]
    u = rng.uniform(-0.5, 0.5, size=(300, 2))
    side = np.stack([u[:, 0] * l, u[:, 1] * h, np.full(300, np.sign(cam[2]) * w / 2)], 1)
    end = np.stack([np.full(300, np.sign(cam[0]) * l / 2), u[:, 1] * h, u[:, 0] * w], 1)
    pts_rect = rotate_y(np.concatenate([side, end]), ry) + c
    pts = np.concatenate([calib.rect_to_velo(pts_rect), np.zeros((600, 1))], axis=1)
    got_c, got_s, got_yaw = fit_to_points(
        centre + np.array([0.6, 0.3, 0.0]), wlh, yaw + math.radians(10), pts, calib
    )
    assert np.linalg.norm(got_c - centre) < 0.15
    assert abs((got_yaw - yaw + math.pi / 2) % math.pi - math.pi / 2) < math.radians(3)
    np.testing.assert_allclose(got_s, wlh)
