"""The geometric box fit on hand-made points: a car's two visible faces, ground and a wall."""

from __future__ import annotations

import numpy as np

from frustum.boxfit import FitConfig, fit_box, object_points
from kitti.boxes3d import Boxes3D, rotate_y


def _l_shape(rng, centre, yaw, hwl=(1.5, 1.6, 3.9), n=400):
    """Points (rectified frame) on the two faces of a box that a camera at the origin sees, plus ground
    under it and a wall 6 m behind it; the box itself."""
    box = Boxes3D.from_centers(np.array([centre]), np.array([hwl]), np.array([yaw]))
    h, w, l = hwl
    c = box.centers[0]
    cam = rotate_y(-c[None, :], -yaw)[0]
    u = rng.uniform(-0.5, 0.5, size=(n, 2))
    side = np.stack([u[:, 0] * l, u[:, 1] * h, np.full(n, np.sign(cam[2]) * w / 2)], 1)
    end = np.stack([np.full(n, np.sign(cam[0]) * l / 2), u[:, 1] * h, u[:, 0] * w], 1)
    faces = rotate_y(np.concatenate([side, end]), yaw) + c
    ground = np.stack(
        [rng.uniform(-4, 4, 200) + c[0], np.full(200, c[1] + h / 2), rng.uniform(-4, 4, 200) + c[2]], 1
    )
    wall = np.stack([rng.uniform(-4, 4, 200) + c[0], rng.uniform(-1, 1, 200), np.full(200, c[2] + 6)], 1)
    return np.concatenate([faces, ground, wall]), box


def test_fit_moves_a_rough_box_onto_the_points():
    """From a first box 0.8 m off along the ray, 0.3 m sideways and 12 degrees off in yaw, the fit puts the
    centre within 0.15 m and the yaw within 3 degrees of the true box (its size known)."""
    rng = np.random.default_rng(0)
    for centre, yaw in [((3.0, 1.0, 15.0), 0.4), ((-5.0, 1.0, 22.0), -1.2), ((1.0, 1.0, 9.0), 2.5)]:
        pts, truth = _l_shape(rng, centre, yaw)
        ray = truth.centers[0] / np.linalg.norm(truth.centers[0])
        rough = Boxes3D.from_centers(
            truth.centers + 0.8 * ray + np.array([0.3, 0.0, 0.0]),
            truth.hwl,
            truth.rotation_y + np.radians(12),
        )
        fitted = fit_box(pts, rough)
        assert np.linalg.norm(fitted.centers[0] - truth.centers[0]) < 0.15, (centre, fitted.centers)
        d = abs((fitted.rotation_y[0] - yaw + np.pi / 2) % np.pi - np.pi / 2)
        assert np.degrees(d) < 3, (centre, np.degrees(fitted.rotation_y[0]), np.degrees(yaw))
        np.testing.assert_allclose(fitted.hwl, truth.hwl)


def test_ground_and_far_points_are_not_the_object():
    rng = np.random.default_rng(1)
    pts, truth = _l_shape(rng, (2.0, 1.0, 12.0), 0.3)
    obj = object_points(pts, truth)
    faces = pts[:800]
    above = faces[faces[:, 1] < truth.location[0, 1] - FitConfig().ground_clearance]
    # the faces above the ground clearance only: not the ground under the box, not the wall behind it
    assert len(obj) == len(above) > 600
    np.testing.assert_array_equal(np.sort(obj, axis=0), np.sort(above, axis=0))


def test_too_few_points_leave_the_box_alone():
    box = Boxes3D.from_centers(np.array([[0.0, 1.0, 10.0]]), np.array([[1.5, 1.6, 3.9]]), np.array([0.0]))
    out = fit_box(np.zeros((3, 3)) + box.centers, box, FitConfig(min_points=8))
    assert out is box
