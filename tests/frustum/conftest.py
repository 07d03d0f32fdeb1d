"""Hand-built frames with exactly known projections for the frustum tests.

The camera: focal length 100 px, principal point (200, 150), a 400 x 300 image, rectified camera =
camera 0, and the velodyne frame rotated into it with no offset (cam x = -velo y, cam y = -velo z,
cam z = velo x). A point seen at pixel (u, v) at depth z is velodyne (z, -(u-200) z/100, -(v-150) z/100),
and with integer-friendly values every step of the projection is exact in floating point.
"""

from __future__ import annotations

import numpy as np
import pytest

from kitti import Calibration, Frame, Labels

F, CU, CV, W, H = 100.0, 200.0, 150.0, 400, 300


def toy_calib() -> Calibration:
    P2 = np.array([[F, 0, CU, 0], [0, F, CV, 0], [0, 0, 1, 0]], dtype=float)
    Tr = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]], dtype=float)
    return Calibration(P2=P2, R0_rect=np.eye(3), Tr_velo_to_cam=Tr)


def velo_at(u: float, v: float, z: float, intensity: float = 0.5) -> list[float]:
    """The velodyne point (x, y, z, r) that projects to pixel (u, v) at rectified depth z."""
    return [z, -(u - CU) * z / F, -(v - CV) * z / F, intensity]


def toy_frame(points: list[list[float]], labels: Labels | None = None, frame_id: str = "000042") -> Frame:
    pts = np.array(points, dtype=np.float32).reshape(-1, 4)
    image = np.zeros((H, W, 3), dtype=np.uint8)
    return Frame(frame_id, image, pts, toy_calib(), labels)


def toy_labels(boxes, types, locations, hwl=None, dontcare=None) -> Labels:
    n = len(types)
    hwl = np.tile([1.5, 1.6, 3.9], (n, 1)) if hwl is None else hwl
    return Labels(
        type=np.array(types, dtype=object),
        truncation=np.zeros(n),
        occlusion=np.zeros(n, dtype=int),
        alpha=np.zeros(n),
        box2d=np.array(boxes, dtype=float).reshape(n, 4),
        hwl=np.asarray(hwl, dtype=float).reshape(n, 3),
        location=np.asarray(locations, dtype=float).reshape(n, 3),
        rotation_y=np.zeros(n),
        dontcare=dontcare,
    )


@pytest.fixture
def toy():
    """The helpers as a namespace: toy.frame, toy.velo_at, toy.labels, toy.calib, toy.W, toy.H."""

    class _T:
        frame = staticmethod(toy_frame)
        velo_at = staticmethod(velo_at)
        labels = staticmethod(toy_labels)
        calib = staticmethod(toy_calib)

    _T.W, _T.H = W, H
    return _T
