"""The generator's compiled kernels (`kitti.synth.kernels`) against their numpy reference: the same
LiDAR points and labels for the same seed, images equal up to rounding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kitti.synth import kernels as K
from kitti.synth.camera import KERNELS_ENV, kernels_backend, sky_colour
from kitti.synth.generate import SynthConfig, generate_frame
from kitti.synth.meshes import GLOSS, Mat
from kitti.synth.scene import sample_layout
from kitti.synth.textures import _noise_textures, surface, value_noise2

ROAD_SEEDS = range(12)  # urban, residential and rural roads, with and without medians, rails, crossings


def _points(rng: np.random.Generator, n: int) -> dict:
    """n random hits around the ego car (W frame): every material, facade-like and roof-like normals."""
    p = np.stack([rng.uniform(-10, 70, n), rng.uniform(-25, 25, n), rng.uniform(0, 12, n)], 1)
    nrm = rng.normal(size=(n, 3))
    nrm[: n // 3, 2] *= 0.1  # walls
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return {
        "mat": rng.integers(0, len(Mat), n).astype(np.uint8),
        "colour": rng.uniform(0, 1, (n, 3)).astype(np.float32),
        "aux": rng.uniform(0, 1, n).astype(np.float32),
        "p": p.astype(np.float32),
        "n": nrm.astype(np.float32),
    }


@pytest.mark.parametrize("scale", [0.7, 2.0, 120.0])
def test_value_noise_kernel_equals_opencv_remap(scale: float) -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-3000, 3000, 5000).astype(np.float32)
    y = rng.uniform(-3000, 3000, 5000).astype(np.float32)
    for seed in (0, 5, 123456789):
        ref = value_noise2(x, y, scale, seed)
        np.testing.assert_array_equal(K.value_noise_points(x, y, scale, seed, _noise_textures()), ref)


def test_albedo_kernel_equals_numpy_surface() -> None:
    rng = np.random.default_rng(2)
    worst = 0.0
    for s in ROAD_SEEDS:
        road = sample_layout(np.random.default_rng([7, s])).road
        pts = _points(rng, 3000)
        seed = int(rng.integers(2**30))
        ref_albedo, ref_gloss = surface(pts["mat"], pts["colour"], pts["aux"], pts["p"], pts["n"], road, seed)
        albedo, gloss = K.albedo_points(
            pts["mat"], pts["colour"], pts["aux"], pts["p"], pts["n"], *K.road_params(road, seed), seed,
            _noise_textures(), GLOSS,
        )  # fmt: skip
        np.testing.assert_array_equal(gloss, ref_gloss)
        worst = max(worst, float(np.abs(albedo - ref_albedo).max()))
    # the asphalt's wheel tracks go through exp in float64: numba's and numpy's may differ in the last bit
    assert worst <= 1e-6, worst


def test_road_markings_kernel_equals_numpy_ground() -> None:
    """Ground points packed around every marking (lane, centre and edge lines, crossings, rails): the
    kernel's asphalt paint test against `ground_surface`'s."""
    rng = np.random.default_rng(8)
    painted = 0
    for s in range(40):
        road = sample_layout(np.random.default_rng([9, s])).road
        lines = [*road.lanes_same, *road.lanes_opp, road.t_right, road.t_left, *road.tracks]
        if np.isfinite(road.centre_line):
            lines.append(road.centre_line)
        t = rng.choice(np.array(lines, dtype=np.float64), 4000) + rng.uniform(-2.5, 2.5, 4000)
        sr = rng.uniform(-30, 80, 4000)
        if road.cross is not None:
            sr[:1000] = road.cross[0] - road.cross[1] / 2 - rng.uniform(-1, 7, 1000)
        c, si = np.cos(road.phi), np.sin(road.phi)
        p = np.stack([c * sr - si * t, si * sr + c * t, np.zeros(4000)], 1).astype(np.float32)
        n = np.tile(np.array([0, 0, 1], np.float32), (4000, 1))
        mat = np.full(4000, Mat.GROUND, np.uint8)
        colour, aux = np.full((4000, 3), 0.1, np.float32), np.zeros(4000, np.float32)
        seed = 100 + s
        ref, _ = surface(mat, colour, aux, p, n, road, seed)
        got, _ = K.albedo_points(
            mat, colour, aux, p, n, *K.road_params(road, seed), seed, _noise_textures(), GLOSS
        )
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6)  # paint is 0.45-0.75, asphalt under 0.2
        painted += int((ref[:, 0] > 0.4).sum())
    assert painted > 4000


def test_sky_kernel_equals_numpy_sky() -> None:
    rng = np.random.default_rng(3)
    d = rng.normal(size=(4000, 3))
    d[:, 2] = np.abs(d[:, 2]) * 0.3
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    for s in ROAD_SEEDS:
        light = sample_layout(np.random.default_rng([7, s])).lighting
        ref = sky_colour(light, d, 1000 + s)
        got = K.sky_points(d, K.light_params(light), 1000 + s, _noise_textures())
        np.testing.assert_allclose(got, ref, rtol=0, atol=2e-6)  # exp: numba's against numpy's SIMD one


def _frame(backend: str, monkeypatch: pytest.MonkeyPatch, index: int, step: int = 1):
    monkeypatch.setenv(KERNELS_ENV, backend)
    return generate_frame(11, index, SynthConfig(camera_step=step))


@pytest.mark.parametrize(("index", "step"), [(0, 1), (1, 1), (2, 2)])
def test_frames_identical_to_the_numpy_reference(
    monkeypatch: pytest.MonkeyPatch, index: int, step: int
) -> None:
    ref = _frame("numpy", monkeypatch, index, step)
    new = _frame("numba", monkeypatch, index, step)
    np.testing.assert_array_equal(new.points, ref.points)
    np.testing.assert_array_equal(new.instance, ref.instance)
    for field in ("type", "truncation", "occlusion", "alpha", "box2d", "hwl", "location", "rotation_y"):
        np.testing.assert_array_equal(getattr(new.labels, field), getattr(ref.labels, field), err_msg=field)
    np.testing.assert_array_equal(new.labels.dontcare, ref.labels.dontcare)
    diff = np.abs(new.image.astype(np.int16) - ref.image.astype(np.int16))
    assert diff.max() <= 2, diff.max()
    assert (diff > 0).mean() < 1e-3


def test_backend_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(KERNELS_ENV, raising=False)
    assert kernels_backend() == "numba"
    monkeypatch.setenv(KERNELS_ENV, "NumPy")
    assert kernels_backend() == "numpy"
    monkeypatch.setenv(KERNELS_ENV, "fortran")
    with pytest.raises(ValueError, match="FRUSTAL_SYNTH_KERNELS"):
        kernels_backend()


def test_cache_dir_falls_back_to_the_user_cache(tmp_path: Path) -> None:
    pkg = tmp_path / "site-packages" / "kitti" / "synth"
    pkg.mkdir(parents=True)
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    assert K.cache_dir(pkg, env, writable=lambda p: True) is None  # numba's default: __pycache__ beside
    read_only = K.cache_dir(pkg, env, writable=lambda p: False)
    assert read_only == str(tmp_path / "cache" / "frustal" / "numba")
    assert K.cache_dir(pkg, {"NUMBA_CACHE_DIR": "/x", **env}, writable=lambda p: False) is None  # user's own


def test_silhouette_window_counts_the_full_image_pixels() -> None:
    import cv2

    from kitti.synth.build import build_scene
    from kitti.synth.camera import IMAGE_SIZE, frames, transform
    from kitti.synth.labels import NEAR, _silhouette_pixels

    fr = frames()
    W, H = IMAGE_SIZE
    checked = 0
    for s in range(4):
        mesh, placed = build_scene(sample_layout(np.random.default_rng([3, s])))
        for ob in placed:
            faces = mesh.faces[ob.faces[0] : ob.faces[1]]
            vid = np.unique(faces)
            verts = transform(fr.T_rect_from_W, mesh.vertices[vid])
            local = np.searchsorted(vid, faces)
            v = verts.copy()
            v[:, 2] = np.maximum(v[:, 2], NEAR)
            uv, _ = fr.calib.rect_to_image(v)
            tri = np.round(np.clip(uv[local], -4 * W, 4 * W) * 16).astype(np.int32)
            full = np.zeros((H, W), dtype=np.uint8)  # the whole image, as the count was first made
            cv2.fillPoly(full, list(tri), 1, lineType=cv2.LINE_8, shift=4)
            assert _silhouette_pixels(fr.calib, verts, local, (W, H)) == int(full.sum())
            checked += int(full.sum() > 0)
    assert checked >= 10


def test_box_count_and_visible_boxes_equal_numpy() -> None:
    from kitti.synth.labels import points_in_box

    rng = np.random.default_rng(5)
    pts = rng.uniform(-5, 5, (20000, 3)) + [0, 0, 15]
    for _ in range(20):
        hwl, loc, ry = rng.uniform(0.5, 5, 3), rng.uniform(-3, 3, 3) + [0, 0, 15], float(rng.uniform(-4, 4))
        ref = int(points_in_box(pts, hwl, loc, ry).sum())
        assert K.count_in_box(pts, *hwl, loc, np.cos(ry), np.sin(ry)) == ref
    inst = rng.integers(0, 6, (40, 70)).astype(np.int32)
    inst[inst == 4] = 0
    counts, boxes = K.instance_stats(inst, 7)
    np.testing.assert_array_equal(counts, np.bincount(inst.ravel(), minlength=7))
    assert K.instance_stats(inst, 3)[0].tolist() == np.bincount(inst.ravel(), minlength=3).tolist()
    for k in range(7):
        ys, xs = np.nonzero(inst == k)
        want = [xs.min(), ys.min(), xs.max(), ys.max()] if len(xs) else [-1, -1, -1, -1]
        assert boxes[k].tolist() == want


@pytest.mark.parametrize(("W", "H", "ss"), [(7, 5, 2), (8, 6, 2), (5, 3, 1)])
def test_shadow_rays_pick_the_grid_pixels_that_face_the_sun(W: int, H: int, ss: int) -> None:
    rng = np.random.default_rng(W * H)
    n = W * H
    tri = np.where(rng.random(n) < 0.7, rng.integers(0, 9, n), -1).astype(np.int64)
    ndl = np.where(rng.random(n) < 0.6, rng.random(n), 0.0).astype(np.float32)
    p = rng.normal(size=(n, 3)).astype(np.float32)
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    R, T = np.eye(3, dtype=np.float32)[[1, 2, 0]], np.array([0.5, -1.0, 2.0], np.float32)
    sun = np.array([0.6, 0.0, 0.8], np.float32)
    pix, rays = K.shadow_rays(tri, ndl, p, nrm, W, ss, R, T, sun)
    org = rays[:, :3]
    np.testing.assert_array_equal(rays[:, 3:], np.broadcast_to(sun, (len(pix), 3)))
    v, u = np.divmod(np.arange(n), W)
    want = np.nonzero((tri >= 0) & (v % ss == 0) & (u % ss == 0) & (ndl > 0))[0]
    np.testing.assert_array_equal(pix, want)
    q = p[want] + np.float32(0.03) * nrm[want]
    np.testing.assert_allclose(org, q @ R.T + T, rtol=0, atol=1e-6)


def test_normals_and_surface_hash_equal_numpy() -> None:
    from kitti.synth.build import build_scene
    from kitti.synth.camera import _normals, _plane_offsets, _surface_groups, _surface_hash

    for s in range(3):
        mesh, _ = build_scene(sample_layout(np.random.default_rng([4, s])))
        fn, vn = K.normals(mesh.vertices, mesh.faces)
        ref_fn, ref_vn = _normals(mesh)
        np.testing.assert_array_equal(fn, ref_fn)
        np.testing.assert_array_equal(vn, ref_vn)
        off, ref_h = _surface_hash(mesh, fn)
        np.testing.assert_array_equal(off, _plane_offsets(mesh, fn))
        h = K.surface_hash(fn, off, mesh.mat, mesh.instance, mesh.colour)
        np.testing.assert_array_equal(h, ref_h)
        # the same partition of the triangles into flat surfaces as the reference's group numbers
        _, group = _surface_groups(mesh, fn)
        pairs = np.unique(np.stack([h, group], 1), axis=0)
        assert len(pairs) == len(np.unique(h)) == group.max() + 1 > 10


def test_rect_points_and_lidar_points_equal_numpy() -> None:
    from kitti.synth.camera import frames, transform

    rng = np.random.default_rng(6)
    pts = np.concatenate([rng.normal(0, 30, (50000, 3)), rng.random((50000, 1))], 1).astype(np.float32)
    T = frames().calib.T_rect_from_velo
    got = K.rect_points(pts, np.ascontiguousarray(T[:3, :3]), T[:3, 3].copy())
    np.testing.assert_array_equal(got, transform(T, pts[:, :3].astype(np.float64)))  # bit for bit
    di = rng.normal(size=(3000, 3)).astype(np.float32)
    r2, inten = rng.uniform(1, 80, 3000).astype(np.float32), rng.random(3000).astype(np.float32)
    keep, tri = rng.random(3000) < 0.8, rng.integers(0, 50, 3000)
    inst_f = rng.integers(0, 7, 50).astype(np.int32)
    p, inst = K.lidar_points(di, r2, inten, keep, tri, inst_f)
    np.testing.assert_array_equal(p[:, :3], di[keep] * r2[keep, None])
    np.testing.assert_array_equal(p[:, 3], inten[keep])
    np.testing.assert_array_equal(inst, inst_f[tri[keep]])


def test_object_vertices_equal_unique_and_searchsorted() -> None:
    from kitti.synth.labels import _object_vertices

    rng = np.random.default_rng(7)
    for lo in (0, 513):
        faces = lo + rng.choice(np.arange(0, 400, 3), (250, 3))  # ids with gaps between them
        vid, local = K.object_vertices(faces)
        ref_vid, ref_local = _object_vertices(faces)
        np.testing.assert_array_equal(vid, ref_vid)
        np.testing.assert_array_equal(local, ref_local)
        assert vid.dtype == ref_vid.dtype and local.dtype == ref_local.dtype


def test_finish_equals_numpy() -> None:
    rng = np.random.default_rng(9)
    img = rng.uniform(-0.05, 1.05, (7, 11, 3)).astype(np.float32)
    noise = rng.normal(size=(7 + 32, 11 + 32, 3)).astype(np.float32)
    ref = np.clip((img + noise[3 : 3 + 7, 5 : 5 + 11] * 0.012) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(K.finish(img, noise, 3, 5), ref)
