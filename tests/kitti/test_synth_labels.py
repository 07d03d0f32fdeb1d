"""The synthetic labeller's point index counts exactly what the brute-force box test counts."""

from __future__ import annotations

import numpy as np

from kitti.synth.labels import _PointIndex, points_in_box


def test_point_index_counts_equal_brute_force():
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-30, 30, 20000), rng.uniform(-3, 2, 20000), rng.uniform(0, 60, 20000)])
    index = _PointIndex(pts)
    nonzero = 0
    for _ in range(200):
        hwl = rng.uniform([1.0, 0.5, 0.5], [4.0, 3.0, 15.0])
        loc = np.array([rng.uniform(-30, 30), rng.uniform(0.0, 2.0), rng.uniform(0, 60)])
        ry = float(rng.uniform(-np.pi, np.pi))
        want = int(points_in_box(pts, hwl, loc, ry).sum())
        assert index.count_in_box(hwl, loc, ry) == want
        nonzero += want > 0
    assert nonzero > 50  # the boxes do hold points: the comparison is not between zeros
    # a point exactly on a corner of the box is inside, as in the brute-force test
    corner = np.array([[2.0, -0.5, 1.0]])
    assert _PointIndex(corner).count_in_box(np.array([1.0, 2.0, 4.0]), np.zeros(3), 0.0) == 1
