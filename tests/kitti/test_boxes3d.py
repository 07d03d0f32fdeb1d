"""The 3D box type and the frustum frame: conventions checked on hand-made boxes and calibrations."""

from __future__ import annotations

import numpy as np
import pytest

from kitti import Calibration
from kitti.boxes3d import (
    Boxes3D,
    box_centres_uv,
    frustum_angle,
    ray_points_at_distance,
    rotate_y,
    wrap_angle,
)
from kitti.labels import box3d_corners


def _calib() -> Calibration:
    # KITTI-like: camera 0.27 m behind the LiDAR's x, 0.08 m below; rectification a small rotation
    P2 = np.array([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.2], [0, 0, 1, 0.003]])
    R0 = np.array([[0.9999, 0.0098, -0.0074], [-0.0099, 0.9999, -0.0043], [0.0074, 0.0044, 1.0]])
    Tr = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])
    return Calibration(P2=P2, R0_rect=R0, Tr_velo_to_cam=Tr)


def test_rotate_y_is_kitti_yaw_rotation():
    # R_y(pi/2) takes the box's length axis (1, 0, 0) to (0, 0, -1): KITTI's (cos ry, 0, -sin ry)
    v = rotate_y(np.array([[1.0, 0.0, 0.0]]), np.pi / 2)
    np.testing.assert_allclose(v, [[0.0, 0.0, -1.0]], atol=1e-12)
    pts = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(rotate_y(rotate_y(pts, 0.7), -0.7), pts, atol=1e-12)


def test_corners_centres_and_points_inside_agree():
    b = Boxes3D(location=[[2.0, 1.6, 20.0]], hwl=[[1.5, 1.6, 3.9]], rotation_y=[0.4])
    np.testing.assert_allclose(b.centers, [[2.0, 0.85, 20.0]])
    corners = b.corners()
    np.testing.assert_allclose(corners, box3d_corners(b.hwl, b.location, b.rotation_y))
    np.testing.assert_allclose(corners[0].mean(axis=0), b.centers[0], atol=1e-12)
    inside = (corners[0] - b.centers[0]) * 0.99 + b.centers[0]
    outside = (corners[0] - b.centers[0]) * 1.01 + b.centers[0]
    assert b.points_inside(inside).all()
    assert not b.points_inside(outside).any()
    again = Boxes3D.from_centers(b.centers, b.hwl, b.rotation_y)
    np.testing.assert_allclose(again.location, b.location)


def test_alpha_is_rotation_minus_ray_angle():
    b = Boxes3D(location=[[5.0, 1.6, 5.0]], hwl=[[1.5, 1.6, 3.9]], rotation_y=[0.0])
    # the centroid is 45 degrees to the right: a box pointing along x is seen at alpha = -pi/4
    np.testing.assert_allclose(b.alpha(), [-np.pi / 4], atol=1e-12)
    assert wrap_angle(np.array([np.pi]))[0] == pytest.approx(-np.pi)


def test_frustum_angle_points_the_frame_at_the_box_centre():
    calib = _calib()
    box = np.array([[700.0, 150.0, 760.0, 200.0]])
    uv = box_centres_uv(box)
    theta = frustum_angle(calib, uv)
    far = calib.image_to_rect(uv, np.array([40.0]))
    # the ray's point, in the frustum frame, lies (almost) on +z: P2's offset moves it a few cm at most
    f = rotate_y(far, -theta)
    assert abs(f[0, 0]) < 0.1 and f[0, 2] > 39
    # a point at a distance from the LiDAR on that ray projects back to the pixel
    p = ray_points_at_distance(calib, uv, np.array([25.0]))
    back, depth = calib.rect_to_image(p)
    np.testing.assert_allclose(back, uv, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(calib.rect_to_velo(p)), 25.0, atol=1e-6)
    assert depth[0] > 0
