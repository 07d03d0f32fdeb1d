"""Pixel placement, z-buffering and the degenerate cases of `frustum.extract` on hand-built frames."""

from __future__ import annotations

import numpy as np
import pytest

from frustum.config import FrustumConfig
from frustum.extract import extract_frame, extract_points
from kitti import Boxes2D

CFG = FrustumConfig(size=100, context=5, depth_max=80.0)
# w = h = 90 px: with S=100, p=5 the box maps onto 90 x 90 map pixels, one image pixel a map pixel,
# so a point at (u, v) lands at column 5 + floor(u - 100), row 5 + floor(v - 50).
BOX = [100.0, 50.0, 190.0, 140.0]


def boxes(*xyxy) -> Boxes2D:
    n = len(xyxy)
    return Boxes2D(np.array(xyxy, dtype=float).reshape(n, 4), np.ones(n), np.zeros(n, dtype=int))


def nonzero_pixels(m: np.ndarray) -> set[tuple[int, int]]:
    return {(int(r), int(c)) for r, c in zip(*np.nonzero(m[0]))}


def test_exact_pixel_placement(toy) -> None:
    pts = [
        toy.velo_at(100.5, 50.5, 10.0, 0.25),  # top-left corner of the box -> (5, 5)
        toy.velo_at(189.5, 139.5, 20.0, 0.75),  # bottom-right corner -> (94, 94)
        toy.velo_at(95.5, 45.5, 30.0, 0.5),  # in the context padding -> (0, 0)
        toy.velo_at(194.5, 144.5, 40.0, 1.0),  # last context pixel -> (99, 99)
        toy.velo_at(94.5, 100.5, 10.0),  # one pixel left of the padded box: unused
        toy.velo_at(150.5, 144.9, 10.0),  # row 99 (last)
        toy.velo_at(150.5, 145.1, 10.0),  # row 100: outside
    ]
    maps, info = extract_frame(toy.frame(pts), boxes(BOX), CFG)
    assert maps.shape == (1, 2, 100, 100) and maps.dtype == np.float32
    m = maps[0]
    assert nonzero_pixels(m) == {(5, 5), (94, 94), (0, 0), (99, 99), (99, 55)}
    assert m[0, 5, 5] == pytest.approx(10 / 80) and m[1, 5, 5] == 0.25
    assert m[0, 94, 94] == pytest.approx(20 / 80) and m[1, 94, 94] == 0.75
    assert m[0, 0, 0] == pytest.approx(30 / 80) and m[1, 0, 0] == 0.5
    assert m[0, 99, 99] == pytest.approx(40 / 80) and m[1, 99, 99] == 1.0
    # n_points counts the unpadded box only; n_padded every rasterised point.
    assert info["n_points"][0] == 2 and info["n_padded"][0] == 5
    assert not info["empty"][0] and not info["zero_size"][0]
    assert np.all(m[:, m[0] == 0] == 0)  # empty pixels are 0 in both channels


def test_anisotropic_warp_and_context(toy) -> None:
    # w = 45, h = 180: 2 map px per image px horizontally, 0.5 vertically.
    box = [100.0, 60.0, 145.0, 240.0]
    pts = [toy.velo_at(110.25, 100.0 + 1e-3, 10.0), toy.velo_at(98.2, 58.4, 10.0)]
    maps, info = extract_frame(toy.frame(pts), boxes(box), CFG)
    # col = 5 + (110.25-100)*2 = 25.5 -> 25; row = 5 + (100.001-60)*0.5 = 25.0005 -> 25
    # col = 5 + (98.2-100)*2 = 1.4 -> 1, row = 5 + (58.4-60)*0.5 = 4.2 -> 4 (context)
    assert nonzero_pixels(maps[0]) == {(25, 25), (4, 1)}
    assert info["n_points"][0] == 1


def test_zbuffer_nearest_wins_in_any_order(toy) -> None:
    near = toy.velo_at(120.5, 70.5, 5.0, 0.9)
    far = toy.velo_at(120.6, 70.4, 50.0, 0.1)  # same pixel (25, 25)
    for pts in ([near, far], [far, near]):
        maps, info = extract_frame(toy.frame(pts), boxes(BOX), CFG)
        assert nonzero_pixels(maps[0]) == {(25, 25)}
        assert maps[0, 0, 25, 25] == pytest.approx(5 / 80)
        assert maps[0, 1, 25, 25] == pytest.approx(0.9)
        assert info["n_points"][0] == 2
    # equal depth: the lower point index wins (both channels from the same point)
    a = toy.velo_at(120.5, 70.5, 8.0, 0.2)
    b = toy.velo_at(120.7, 70.7, 8.0, 0.8)
    maps, _ = extract_frame(toy.frame([a, b]), boxes(BOX), CFG)
    assert maps[0, 1, 25, 25] == pytest.approx(0.2)


def test_many_boxes_overlapping_share_points(toy) -> None:
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [400, 300], size=(3000, 2))
    z = rng.uniform(1, 60, size=3000)
    pts = [toy.velo_at(u, v, d, 0.5) for (u, v), d in zip(uv, z)]
    bx = [[50, 40, 250, 200], [100, 50, 190, 140], [0, 0, 400, 300], [300, 200, 310, 210]]
    maps, info = extract_frame(toy.frame(pts), boxes(*bx), CFG)
    # every box alone gives the same maps as in the batch
    for k, b in enumerate(bx):
        alone, inf1 = extract_frame(toy.frame(pts), boxes(b), CFG)
        np.testing.assert_array_equal(alone[0], maps[k])
        assert inf1["n_points"][0] == info["n_points"][k]
    # a plain count of the unpadded boxes, from the float32 points' projection
    fr = toy.frame(pts)
    puv, d = fr.calib.project_velo(fr.points)
    for k, (x1, y1, x2, y2) in enumerate(bx):
        inside = (d > 0.1) & (puv[:, 0] >= x1) & (puv[:, 0] < x2) & (puv[:, 1] >= y1) & (puv[:, 1] < y2)
        assert info["n_points"][k] == inside.sum()


def test_half_open_box_edges_for_n_points(toy) -> None:
    # u = 100 (= x1) and v = 50 (= y1) are inside; u = 190 (= x2) is not; all exact in float32.
    pts = [toy.velo_at(100.0, 50.0, 10.0), toy.velo_at(190.0, 60.0, 10.0), toy.velo_at(150.0, 140.0, 10.0)]
    fr = toy.frame(pts)
    uv, _ = fr.calib.project_velo(fr.points)
    assert uv[0].tolist() == [100.0, 50.0] and uv[1, 0] == 190.0 and uv[2, 1] == 140.0
    _, info = extract_frame(fr, boxes(BOX), CFG)
    assert info["n_points"][0] == 1
    assert info["n_padded"][0] == 3  # the other two fall into the context padding


def test_box_partly_off_image_is_clipped(toy) -> None:
    box = [-50.0, 10.0, 40.0, 100.0]  # clipped to [0, 10, 40, 100]: w 40, h 90
    pts = [toy.velo_at(0.5, 50.5, 10.0), toy.velo_at(39.5, 99.5, 12.0)]
    maps, info = extract_frame(toy.frame(pts), boxes(box), CFG)
    assert [info[k][0] for k in ("x1", "y1", "x2", "y2")] == [0.0, 10.0, 40.0, 100.0]
    # col = 5 + 0.5 * 90/40 = 6.125 -> 6, row = 5 + 40.5 -> 45; col = 5 + 39.5*2.25 = 93.875 -> 93
    assert nonzero_pixels(maps[0]) == {(45, 6), (94, 93)}
    assert info["n_points"][0] == 2


def test_points_outside_the_image_are_not_context(toy) -> None:
    pts2 = [toy.velo_at(-0.5, 50.5, 10.0)]  # left of the image but inside the padded box
    _, info = extract_frame(toy.frame(pts2), boxes([0.0, 10.0, 90.0, 100.0]), CFG)
    assert info["n_padded"][0] == 0 and info["empty"][0]
    cfg = FrustumConfig(clip_to_image=False)
    maps, info = extract_frame(toy.frame(pts2), boxes([0.0, 10.0, 90.0, 100.0]), cfg)
    assert info["n_padded"][0] == 1 and nonzero_pixels(maps[0]) == {(45, 4)}


def test_zero_size_boxes(toy) -> None:
    pts = [toy.velo_at(150.5, 100.5, 10.0)]
    bx = boxes([150.0, 90.0, 150.0, 120.0], [140, 100, 160, 100], [500, 10, 600, 50], [160, 120, 150, 130])
    maps, info = extract_frame(toy.frame(pts), bx, CFG)
    assert maps.shape == (4, 2, 100, 100)
    assert info["zero_size"].all() and info["empty"].all()
    assert (info["n_points"] == 0).all() and not maps.any()
    assert info["x1"][2] == info["x2"][2] == 400.0  # entirely off the image: clipped to the edge


def test_box_without_points_is_empty(toy) -> None:
    pts = [toy.velo_at(350.5, 250.5, 10.0)]
    maps, info = extract_frame(toy.frame(pts), boxes(BOX), CFG)
    assert info["empty"][0] and info["n_points"][0] == 0 and not info["zero_size"][0]
    assert not maps.any()
    # no boxes at all and no points at all are fine too
    maps, info = extract_frame(toy.frame(pts), Boxes2D.empty(), CFG)
    assert maps.shape == (0, 2, 100, 100) and len(info["n_points"]) == 0
    maps, info = extract_frame(toy.frame([]), boxes(BOX), CFG)
    assert info["empty"][0] and not maps.any()


def test_points_behind_the_camera_are_never_used(toy) -> None:
    # A point behind the camera (velodyne x < 0) whose mirrored projection lands inside the box.
    behind = toy.velo_at(150.5, 100.5, -10.0)
    fr = toy.frame([behind])
    uv, depth = fr.calib.project_velo(fr.points)
    assert depth[0] < 0 and 100 <= uv[0, 0] < 190 and 50 <= uv[0, 1] < 140
    maps, info = extract_frame(fr, boxes(BOX), CFG)
    assert info["n_points"][0] == 0 and info["empty"][0] and not maps.any()
    # ... and so is a point closer than min_depth
    close = toy.velo_at(150.5, 100.5, 0.05)
    _, info = extract_frame(toy.frame([close]), boxes(BOX), CFG)
    assert info["n_points"][0] == 0
    _, info = extract_frame(toy.frame([close]), boxes(BOX), FrustumConfig(min_depth=0.01))
    assert info["n_points"][0] == 1


def test_depth_is_clipped_at_depth_max_and_size_is_configurable(toy) -> None:
    pts = [toy.velo_at(100.5, 50.5, 120.0), toy.velo_at(189.5, 139.5, 40.0)]
    cfg = FrustumConfig(size=32, context=2, depth_max=60.0)
    maps, _ = extract_frame(toy.frame(pts), boxes(BOX), cfg)
    assert maps.shape == (1, 2, 32, 32)
    # sx = 28 / 90: col = 2 + 0.5 * 28/90 -> 2; col = 2 + 89.5 * 28/90 = 29.84 -> 29
    assert maps[0, 0, 2, 2] == 1.0 and maps[0, 0, 29, 29] == pytest.approx(40 / 60)
    with pytest.raises(ValueError, match="context"):
        FrustumConfig(size=10, context=5)


def test_extract_points_rejects_bad_clouds(toy) -> None:
    with pytest.raises(ValueError, match="points must be"):
        extract_points(np.zeros((5, 3)), toy.calib(), (400, 300), np.zeros((0, 4)), CFG)


def test_project_cloud_keeps_exactly_the_points_in_view(kitti_sample) -> None:
    # The float32 pre-selection must never lose a point the float64 tests keep: compare with the
    # data layer's projection of the whole cloud, plus points placed right at the image border and
    # right at min_depth.
    from frustum.extract import project_cloud
    from kitti import KittiDataset

    ds = KittiDataset(kitti_sample)
    calib, pts = ds.calib("000001"), ds.points("000001")
    W, H = ds.image_size("000001")
    rng = np.random.default_rng(1)
    z = np.concatenate([rng.uniform(0.09, 0.11, 500), rng.uniform(0.1, 80, 2000)])
    u = np.concatenate([rng.uniform(-5, W + 5, 500), rng.choice([0.0, W - 1e-6, W, -1e-6], 2000)])
    v = rng.uniform(-5, H + 5, len(z))
    extra = calib.image_to_velo(np.stack([u, v], axis=1), z)
    cloud = np.vstack([pts, np.hstack([extra, np.full((len(z), 1), 0.5)]).astype(np.float32)])
    got = project_cloud(cloud, calib, (W, H), CFG)
    uv, depth = calib.project_velo(cloud)
    want = np.flatnonzero((depth > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H))
    np.testing.assert_array_equal(got.index, want)
    np.testing.assert_allclose(got.uv, uv[want], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.depth, depth[want], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got.intensity, cloud[want, 3])
