"""The synthetic camera: KITTI's real calibration, the frames W <-> velodyne <-> rect, and the renderer.

The calibration is KITTI's own (training frames 000001-000005 share it): P2, R0_rect, Tr_velo_to_cam
as in their calib files. The scene lives in the world frame W (x forward, y left, z up, ground at
z = 0; see `kitti.synth.scene`) and is ray cast in the **velodyne frame** (LiDAR at the origin,
1.73 m above the ground). Camera rays start at image_2's centre and pass through pixel centres
(integer u, v) so that `Calibration.project_velo` of a hit point gives back its pixel; with the
ray direction's rect z set to 1, the hit distance is the rectified depth.

The image is shaded per pixel: procedural albedo (`kitti.synth.textures`), sun with cast shadows
(shadow rays through the same scene), sky light, glossy sky reflections on paint and glass, aerial
haze, a sky gradient with clouds, then exposure, tone curve, blur and sensor noise.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import numpy as np

from kitti.calib import Calibration
from kitti.synth.meshes import SMOOTH, SceneMesh
from kitti.synth.scene import Lighting, Road
from kitti.synth.textures import surface, value_noise2

IMAGE_SIZE = (1242, 375)  # (width, height) of image_2 in KITTI's common drives
LIDAR_HEIGHT = 1.73  # metres above the road

# KITTI training frame 000001's calibration (shared by 000001-000005), row-major.
_P0 = [721.5377, 0.0, 609.5593, 0.0, 0.0, 721.5377, 172.854, 0.0, 0.0, 0.0, 1.0, 0.0]
_P1 = [721.5377, 0.0, 609.5593, -387.5744, 0.0, 721.5377, 172.854, 0.0, 0.0, 0.0, 1.0, 0.0]
_P2 = [721.5377, 0.0, 609.5593, 44.85728, 0.0, 721.5377, 172.854, 0.2163791, 0.0, 0.0, 1.0, 0.002745884]
_P3 = [721.5377, 0.0, 609.5593, -339.5242, 0.0, 721.5377, 172.854, 2.199936, 0.0, 0.0, 1.0, 0.002729905]
_R0 = [
    0.9999239,
    0.00983776,
    -0.007445048,
    -0.009869795,
    0.9999421,
    -0.004278459,
    0.007402527,
    0.004351614,
    0.9999631,
]
_TR_VELO = [
    0.007533745,
    -0.9999714,
    -0.000616602,
    -0.004069766,
    0.01480249,
    0.0007280733,
    -0.9998902,
    -0.07631618,
    0.9998621,
    0.00752379,
    0.01480755,
    -0.2717806,
]
_TR_IMU = [
    0.9999976,
    0.0007553071,
    -0.002035826,
    -0.8086759,
    -0.0007854027,
    0.9998898,
    -0.01482298,
    0.3195559,
    0.002024406,
    0.01482454,
    0.9998881,
    -0.7997231,
]


def kitti_calibration() -> Calibration:
    """KITTI's real calibration (training frames 000001-000005)."""
    return Calibration(
        P2=np.array(_P2),
        R0_rect=np.array(_R0),
        Tr_velo_to_cam=np.array(_TR_VELO),
        P0=np.array(_P0),
        P1=np.array(_P1),
        P3=np.array(_P3),
        Tr_imu_to_velo=np.array(_TR_IMU),
    )


@dataclass(frozen=True)
class Frames:
    """Rigid transforms between W, rect and velodyne (4x4, homogeneous, metres).

    T_rect_from_W: x_rect = -y_W, y_rect = g - z_W, z_rect = x_W, with g the ground's rect y (the
    LiDAR is `LIDAR_HEIGHT` above it)."""

    calib: Calibration
    g: float
    T_rect_from_W: np.ndarray
    T_velo_from_W: np.ndarray
    T_W_from_velo: np.ndarray


@lru_cache(maxsize=4)
def _frames_cached(key: bytes) -> Frames:
    calib = kitti_calibration()
    lidar_rect = calib.T_rect_from_velo[:3, 3]
    g = float(lidar_rect[1] + LIDAR_HEIGHT)
    T = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, g], [1.0, 0.0, 0.0, 0.0], [0, 0, 0, 1.0]])
    T_velo_from_W = calib.T_velo_from_rect @ T
    return Frames(calib, g, T, T_velo_from_W, np.linalg.inv(T_velo_from_W))


def frames() -> Frames:
    return _frames_cached(b"kitti")


def transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N,3) points mapped by a 4x4 rigid transform (no BLAS call: see `rotate`)."""
    return rotate(p, T[:3, :3].astype(p.dtype)) + T[:3, 3].astype(p.dtype)


def rotate(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N,3) vectors times R^T, i.e. each row mapped by R. einsum, not matmul: a multi-threaded BLAS
    spinning on tall-skinny products costs more than the product on a busy 2-core machine."""
    return np.einsum("nj,ij->ni", p, R)


def dot3(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) row-wise dot products of (N,3) vectors with one 3-vector (no BLAS call)."""
    return p[:, 0] * v[0] + p[:, 1] * v[1] + p[:, 2] * v[2]


@lru_cache(maxsize=4)
def camera_rays(width: int, height: int, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Primary rays of image_2 in the velodyne frame: (origin (3,), directions (H*W,3) float32).

    A direction has rect z = 1 (so the hit distance is the rectified depth minus the camera's tiny
    z offset), row-major over pixels (v, u) of a width x height grid. step 1: the rays pass through
    the integer pixel coordinates of image_2; step s: through the centres of s x s pixel blocks,
    u = s*i + (s-1)/2 (the convention of cv2.resize, so an s-times upsampled render lines up)."""
    fr = frames()
    P = fr.calib.P2
    K = P[:, :3]
    C_rect = -np.linalg.solve(K, P[:, 3])
    off = (step - 1) / 2.0
    u, v = np.meshgrid(
        np.arange(width, dtype=np.float64) * step + off,
        np.arange(height, dtype=np.float64) * step + off,
    )
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    d_rect = np.linalg.solve(K, pix.T).T
    d_rect /= d_rect[:, 2:3]
    T = fr.calib.T_velo_from_rect
    origin = T[:3, :3] @ C_rect + T[:3, 3]
    d_velo = d_rect @ T[:3, :3].T
    return origin.astype(np.float32), np.ascontiguousarray(d_velo.astype(np.float32))


@dataclass(frozen=True)
class _CameraCache:
    """Per-image-size constants: the ray tensor (zero-copy over `rays`), the camera centre in W,
    unit view directions in W (H*W,3), the vignetting map and the rays' lengths."""

    rays: np.ndarray
    tensor: object
    origin_W: np.ndarray
    dirs_W: np.ndarray
    dirs_W_unit: np.ndarray
    vignette: np.ndarray
    ray_len: np.ndarray


@lru_cache(maxsize=4)
def _camera_cache(width: int, height: int, step: int = 1) -> _CameraCache:
    import open3d as o3d

    origin, dirs = camera_rays(width, height, step)
    rays = np.empty((len(dirs), 6), dtype=np.float32)
    rays[:, :3] = origin
    rays[:, 3:] = dirs
    fr = frames()
    R = fr.T_W_from_velo[:3, :3]
    origin_W = (R @ origin.astype(np.float64) + fr.T_W_from_velo[:3, 3]).astype(np.float32)
    dirs_W = (dirs.astype(np.float64) @ R.T).astype(np.float32)
    unit = dirs_W / np.linalg.norm(dirs_W, axis=1, keepdims=True)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((xx - width / 2) / (width / 2)) ** 2 * 0.6 + ((yy - height / 2) / (height / 2)) ** 2 * 0.25
    vignette = (1.0 - 0.18 * r2).astype(np.float32)
    ray_len = np.linalg.norm(dirs_W, axis=1).astype(np.float32)
    return _CameraCache(rays, o3d.core.Tensor.from_numpy(rays), origin_W, dirs_W, unit, vignette, ray_len)


def _tone_lut() -> np.ndarray:
    """uint8 LUT over linear radiance in [0, 4) (4096 bins): soft shoulder, then gamma 2.2."""
    x = (np.arange(4096, dtype=np.float64) + 0.5) / 1024.0
    y = x / (1.0 + 0.35 * x)
    y = np.power(np.clip(y * 1.3, 0, 1), 1 / 2.2)
    return y.astype(np.float32)


_LUT = _tone_lut()


def _ipow(x: np.ndarray, k: int) -> np.ndarray:
    """x ** k for a positive integer k by repeated squaring (numpy's pow is slow for big arrays)."""
    out: np.ndarray | None = None
    base = x
    while k:
        if k & 1:
            out = base if out is None else out * base
        k >>= 1
        if k:
            base = base * base
    return cast(np.ndarray, out)  # set by the first bit of k (k > 0)


def sky_colour(light: Lighting, d_W: np.ndarray, rng_seed: int, clouds: bool = True) -> np.ndarray:
    """(N,3) linear sky radiance for unit view directions d_W (N,3) in W."""
    el = np.clip(d_W[:, 2], -0.2, 1.0)
    t = 1.0 - np.exp(-np.maximum(el, 0.0) * 5.0)
    hz = np.array(light.sky_horizon, np.float32)
    zn = np.array(light.sky_zenith, np.float32)
    c = hz[None] * (1 - t[:, None]) + zn[None] * t[:, None]
    sun = np.array(light.sun_dir, np.float32)
    cs = np.clip(dot3(d_W, sun), 0, 1)
    c8 = _ipow(cs, 8)
    c += np.array(light.sun_rgb, np.float32)[None] * (0.25 * c8 + 1.5 * _ipow(c8, 25))[:, None]
    if clouds:
        # clouds on a plane 1 km up, seen through the direction
        k = 1000.0 / np.maximum(el, 0.02)
        x, y = d_W[:, 0] * k, d_W[:, 1] * k
        n1 = value_noise2(x, y, 400.0, rng_seed)
        n2 = value_noise2(x, y, 120.0, rng_seed + 1)
        cov = np.clip((0.6 * n1 + 0.4 * n2 - (0.55 if not light.overcast else 0.2)) * 3.0, 0, 1)
        cloud = np.array([0.95, 0.95, 0.97], np.float32) * (0.8 + 0.3 * n2)[:, None]
        c = c * (1 - cov[:, None]) + cloud * cov[:, None]
    return c


def _normals(mesh: SceneMesh) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals (F,3) and area-weighted unit vertex normals (V,3), float32, W frame."""
    f = mesh.faces
    v = mesh.vertices
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for k in range(3):
        vn += np.stack([np.bincount(f[:, k], weights=fn[:, c], minlength=len(v)) for c in range(3)], 1)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    return fn.astype(np.float32), vn.astype(np.float32)


@lru_cache(maxsize=4)
def _coarse_index(width: int, height: int, step: int = 1):
    """Index arrays of the 2x-subsampled primary-ray grid: the coarse pixels' flat full-res indices
    (Nc,), the coarse grid shape, and for every full-res pixel its 4 coarse neighbours (4, H*W)."""
    import open3d as o3d

    Hc, Wc = (height + 1) // 2, (width + 1) // 2
    v, u = np.mgrid[0:height, 0:width]
    coarse_full = (v[::2, ::2] * width + u[::2, ::2]).ravel()
    r0, r1 = v // 2, np.minimum((v + 1) // 2, Hc - 1)
    c0, c1 = u // 2, np.minimum((u + 1) // 2, Wc - 1)
    nb = np.stack(
        [(r0 * Wc + c0).ravel(), (r0 * Wc + c1).ravel(), (r1 * Wc + c0).ravel(), (r1 * Wc + c1).ravel()]
    )
    rays = np.ascontiguousarray(_camera_cache(width, height, step).rays[coarse_full])
    return coarse_full, (Hc, Wc), nb, rays, o3d.core.Tensor.from_numpy(rays)


def _plane_offsets(mesh: SceneMesh, fn: np.ndarray) -> np.ndarray:
    """Each triangle's plane offset n . v0 (F,) float64 (W frame, metres), n its unit normal (F,3)."""
    return np.einsum("ij,ij->i", fn.astype(np.float64), mesh.vertices[mesh.faces[:, 0]])


def _surface_hash(mesh: SceneMesh, fn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle's plane offset (`_plane_offsets`) and a hash (F,) int64 of its rounded plane,
    material, colour and instance (`kernels.surface_hash` computes the same from the offsets)."""
    off = _plane_offsets(mesh, fn)
    cols = [
        np.round(fn * 2000).astype(np.int64),
        np.round(off * 200)[:, None].astype(np.int64),
        mesh.mat[:, None].astype(np.int64),
        mesh.instance[:, None].astype(np.int64),
        np.round(mesh.colour * 255).astype(np.int64),
    ]
    h = np.zeros(len(fn), dtype=np.int64)
    with np.errstate(over="ignore"):
        for c in np.concatenate(cols, axis=1).T:  # polynomial hash of the row (collisions ~2^-64)
            h = h * np.int64(1000003) + c
    return off, h


def _surface_groups(mesh: SceneMesh, fn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle's plane offset (`_surface_hash`) and surface group (F,) int64: triangles of one
    group share plane, material, colour and instance (a flat surface whose interior pixels need no ray
    of their own)."""
    off, h = _surface_hash(mesh, fn)
    _, group = np.unique(h, return_inverse=True)
    return off, group.astype(np.int64)


def _coarse_hits(scene, ctensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast the coarse grid: (t (Nc,) float32, triangle (Nc,) int64 (-1 = miss), uv (Nc,2))."""
    ans = scene.cast_rays(ctensor, nthreads=1)
    ct = ans["t_hit"].numpy()
    cprim = ans["primitive_ids"].numpy().astype(np.int64)
    cprim[~np.isfinite(ct)] = -1
    return ct, cprim, ans["primitive_uvs"].numpy()


def _cast_primary(scene, cc: _CameraCache, mesh: SceneMesh, fn: np.ndarray, W_: int, H_: int, step: int = 1):
    """First hits of every pixel's ray: (t (H*W,) float32, triangle (H*W,) int64 (-1 = sky),
    barycentric uv (H*W,2) float32, valid where a ray was actually cast).

    Rays are cast on a 2x-subsampled grid first; a pixel whose four coarse neighbours all hit the same
    flat surface (same plane, material, colour and instance; never a smooth-shaded part) gets its
    hit by intersecting its ray with that plane; every other pixel (edges, round parts) is cast
    exactly. About 40% of the rays for the same picture."""
    import open3d as o3d

    coarse_full, (Hc, Wc), nb, _, ctensor = _coarse_index(W_, H_, step)
    ct, cprim, cuv = _coarse_hits(scene, ctensor)
    chit = cprim >= 0
    off, group = _surface_groups(mesh, fn)
    key = np.full(len(ct), -1, dtype=np.int64)
    key[chit] = group[cprim[chit]]
    sm = chit & SMOOTH[mesh.mat[np.maximum(cprim, 0)]]
    key[sm] = -2 - np.nonzero(sm)[0]  # never equal to a neighbour: cast exactly
    k0 = key[nb[0]]
    same = (k0 == key[nb[1]]) & (k0 == key[nb[2]]) & (k0 == key[nb[3]]) & (k0 >= -1)
    n = W_ * H_
    t = np.full(n, np.inf, dtype=np.float32)
    tri = np.full(n, -1, dtype=np.int64)
    uv = np.zeros((n, 2), dtype=np.float32)
    # coarse pixels are exact
    t[coarse_full] = ct
    tri[coarse_full] = cprim
    uv[coarse_full] = cuv
    is_coarse = np.zeros(n, dtype=bool)
    is_coarse[coarse_full] = True
    # flat interiors: ray-plane intersection
    flat = np.nonzero(same & ~is_coarse & (k0 >= 0))[0]
    if len(flat):
        ftri = cprim[nb[0, flat]]
        nrm = fn[ftri]
        denom = np.einsum("ij,ij->i", nrm, cc.dirs_W[flat])
        tt = (off[ftri] - dot3(nrm, cc.origin_W.astype(np.float64))) / np.where(
            np.abs(denom) > 1e-9, denom, 1e-9
        )
        t[flat] = tt
        tri[flat] = ftri
    # everything else: cast
    rest = np.nonzero(~same & ~is_coarse)[0]
    if len(rest):
        rays = cc.rays[rest]
        a2 = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=1)
        rt = a2["t_hit"].numpy()
        rp = a2["primitive_ids"].numpy().astype(np.int64)
        rh = np.isfinite(rt)
        rp[~rh] = -1
        t[rest] = rt
        tri[rest] = rp
        uv[rest] = a2["primitive_uvs"].numpy()
    t[tri < 0] = np.inf
    return t, tri, uv


def _sun_occluded(scene, origins: np.ndarray, sun_velo: np.ndarray) -> np.ndarray:
    """Shadow rays from origins (K,3) float32 (velodyne frame) towards the sun (unit, velodyne frame):
    (K,) whether each one is blocked within 300 m."""
    srays = np.empty((len(origins), 6), dtype=np.float32)
    srays[:, :3] = origins
    srays[:, 3:] = sun_velo
    return _occluded(scene, srays)


def _occluded(scene, rays: np.ndarray) -> np.ndarray:
    """(K,) whether each ray (K,6) float32 (origin, direction; velodyne frame) is blocked within 300 m."""
    import open3d as o3d

    return scene.test_occlusions(o3d.core.Tensor.from_numpy(rays), tnear=0.0, tfar=300.0, nthreads=1).numpy()


@dataclass
class Rendered:
    """image: (H,W,3) uint8 RGB. instance: (H,W) int32 (0 = sky or scenery, k+1 = object k).
    depth: (H,W) float32 rectified depth in metres (inf for sky)."""

    image: np.ndarray
    instance: np.ndarray
    depth: np.ndarray


def render(
    scene,
    mesh: SceneMesh,
    road: Road,
    light: Lighting,
    seed: int,
    size: tuple[int, int] = IMAGE_SIZE,
    shadows: bool = True,
    timings: dict | None = None,
    step: int = 1,
) -> Rendered:
    """Render image_2 of a frame.

    scene: an `open3d.t.geometry.RaycastingScene` holding the mesh in the velodyne frame.
    road, light: the layout's; seed: texture / noise seed of the frame. timings: filled with the
    CPU seconds of each step when given. step: 1 casts and shades every pixel; 2 casts and shades
    the centres of 2x2 blocks (a quarter of the work) and upsamples the radiance bilinearly (the
    instance and depth maps by nearest neighbour) before the full-resolution sensor noise, which
    stands in for the 3x3 blur of step 1. The result is always `size`.
    """
    if step not in (1, 2):
        raise ValueError(f"render step must be 1 or 2, got {step}")
    args = (scene, mesh, road, light, seed, size, shadows, timings, step)
    return _render_compiled(*args) if kernels_backend() == "numba" else _render_reference(*args)


KERNELS_ENV = "FRUSTAL_SYNTH_KERNELS"


def kernels_backend() -> str:
    """The renderer's backend from ``$FRUSTAL_SYNTH_KERNELS``: "numba" (default: the compiled
    kernels of `kitti.synth.kernels`) or "numpy" (the reference they are tested against)."""
    name = os.environ.get(KERNELS_ENV, "numba").strip().lower() or "numba"
    if name not in ("numba", "numpy"):
        raise ValueError(f"${KERNELS_ENV} must be 'numba' or 'numpy', got {name!r}")
    return name


def _render_reference(scene, mesh, road, light, seed, size, shadows, timings, step) -> Rendered:
    """`render` in numpy (the reference of the compiled kernels)."""
    import time

    import cv2

    tic = time.process_time()
    W_out, H_out = size
    W_, H_ = -(-W_out // step), -(-H_out // step)
    cc = _camera_cache(W_, H_, step)
    fn, vn = _normals(mesh)
    t, tri_all, uv_all = _cast_primary(scene, cc, mesh, fn, W_, H_, step)
    hit = tri_all >= 0
    idx = np.nonzero(hit)[0]
    tri = tri_all[idx]
    th = t[idx]
    toc = time.process_time()
    fr = frames()
    # hit points and normals in W (the camera is fixed: cached directions, no per-pixel transform)
    p_W = cc.origin_W[None] + th[:, None] * cc.dirs_W[idx]
    view_W = cc.dirs_W_unit[idx]
    n_W = fn[tri]
    mat = mesh.mat[tri]
    smooth = SMOOTH[mat]
    if smooth.any():
        uvw = uv_all[idx[smooth]]
        fs = mesh.faces[tri[smooth]]
        b0 = 1.0 - uvw[:, 0] - uvw[:, 1]
        ns = vn[fs[:, 0]] * b0[:, None] + vn[fs[:, 1]] * uvw[:, 0:1] + vn[fs[:, 2]] * uvw[:, 1:2]
        ns /= np.maximum(np.linalg.norm(ns, axis=1, keepdims=True), 1e-9)
        n_W[smooth] = ns
    facing = np.einsum("ij,ij->i", n_W, view_W)
    n_W[facing > 0] *= -1.0
    facing = -np.abs(facing)
    albedo, gloss = surface(mat, mesh.colour[tri], mesh.aux[tri], p_W, n_W, road, seed, want="albedo")
    t_tex = time.process_time()

    sun = np.array(light.sun_dir, np.float32)
    ndl = np.clip(dot3(n_W, sun), 0.0, 1.0)
    shadow = np.ones(len(idx), dtype=np.float32)
    if shadows and not light.overcast:
        # shadow rays on every other pixel and row, bilinearly spread: a soft penumbra for a quarter
        # of the rays (step 2: every grid pixel, i.e. the same rays per image pixel area)
        ss = 2 if step == 1 else 1
        sub = np.zeros((H_ * W_,), dtype=bool)
        sub.reshape(H_, W_)[::ss, ::ss] = True
        pick = sub[idx] & (ndl > 0)
        li = np.nonzero(pick)[0]
        if len(li):
            R_vW = fr.T_velo_from_W[:3, :3].astype(np.float32)
            p_velo = rotate(p_W[li] + 0.03 * n_W[li], R_vW) + fr.T_velo_from_W[:3, 3].astype(np.float32)
            occl = _sun_occluded(scene, p_velo, R_vW @ sun)
            lit_full = np.zeros(H_ * W_, dtype=np.float32)
            lit_full[idx[li]] = (~occl.astype(bool)).astype(np.float32)
            small = lit_full.reshape(H_, W_)[::ss, ::ss]
            wsum = np.zeros(H_ * W_, dtype=np.float32)
            wsum[idx[sub[idx]]] = 1.0  # pixels that could cast
            ws = wsum.reshape(H_, W_)[::ss, ::ss]
            up = cv2.resize(small, (W_, H_), interpolation=cv2.INTER_LINEAR)
            upw = cv2.resize(ws, (W_, H_), interpolation=cv2.INTER_LINEAR)
            full = (up / np.maximum(upw, 1e-3)).ravel()
            shadow = np.clip(full[idx], 0.0, 1.0)
            shadow[ndl <= 0] = 0.0
    t_sh = time.process_time()
    sun_rgb = np.array(light.sun_rgb, np.float32)
    sky_amb = np.array(light.sky_zenith, np.float32) * 0.5 + np.array(light.sky_horizon, np.float32) * 0.5
    light_rgb = (light.ambient * (0.55 + 0.45 * n_W[:, 2]))[:, None] * sky_amb[None]
    light_rgb += (0.08 * (0.5 - 0.5 * n_W[:, 2]))[:, None]
    light_rgb += (ndl * shadow * (0.35 if light.overcast else 1.0))[:, None] * sun_rgb[None]
    col = albedo * light_rgb
    # glossy reflection of the sky (paint, glass, windows) with Schlick's Fresnel term
    g = np.nonzero(gloss > 0)[0]
    if len(g):
        v = view_W[g]
        n = n_W[g]
        cos = np.clip(-facing[g], 0, 1)  # |n.v| (facing was made negative with the flip)
        refl_dir = v + (2 * cos)[:, None] * n
        F = 0.04 + 0.96 * _ipow(1 - cos, 5)
        # the reflected sky: horizon -> zenith blend by elevation, dark ground below the horizon
        rz = refl_dir[:, 2]
        tz = np.clip(rz * 2.5, 0, 1)[:, None]
        hz = np.array(light.sky_horizon, np.float32)
        env = hz + (np.array(light.sky_zenith, np.float32) - hz) * tz
        env[rz < 0] = 0.08
        spec = _ipow(np.clip(dot3(refl_dir, sun), 0, 1), 80) * shadow[g] * 4.0
        gg = gloss[g]
        col[g] += (gg * (F + 0.1 * gg))[:, None] * env + (gg * spec)[:, None] * sun_rgb
    # aerial haze towards the horizon colour
    dist = th * cc.ray_len[idx]
    T_h = np.exp(-light.haze * dist)[:, None]
    col = col * T_h + (np.array(light.sky_horizon, np.float32) * 0.9)[None] * (1 - T_h)

    img = np.empty((H_ * W_, 3), dtype=np.float32)
    img[idx] = col
    miss = np.nonzero(~hit)[0]
    if len(miss):
        img[miss] = sky_colour(light, cc.dirs_W_unit[miss], seed + 3)
    img = img.reshape(H_, W_, 3)
    t_shade = time.process_time()
    # camera: exposure, vignetting, white balance, tone curve + gamma (LUT), slight blur, noise
    rng = np.random.default_rng(seed + 99)
    tint = np.array([rng.uniform(0.95, 1.05), 1.0, rng.uniform(0.93, 1.05)], np.float32)
    img *= (cc.vignette * light.exposure)[..., None]
    img *= tint
    q = np.clip(img * 1024.0, 0, 4095).astype(np.int32)
    img = _LUT[q]
    if step == 1:
        img = cv2.GaussianBlur(img, (3, 3), 0.6)
    else:
        up = cv2.resize(img, (W_ * step, H_ * step), interpolation=cv2.INTER_LINEAR)
        img = np.ascontiguousarray(up[:H_out, :W_out])
    oy, ox = rng.integers(0, 32, 2)
    img += _noise_tile(W_out, H_out)[oy : oy + H_out, ox : ox + W_out] * 0.012
    image = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)

    inst = np.zeros(H_ * W_, dtype=np.int32)
    inst[idx] = mesh.instance[tri]
    depth = np.full(H_ * W_, np.inf, dtype=np.float32)
    depth[idx] = th
    inst = _nearest_up(inst.reshape(H_, W_), step, H_out, W_out)
    depth = _nearest_up(depth.reshape(H_, W_), step, H_out, W_out)
    if timings is not None:
        t_end = time.process_time()
        timings.update(
            cam_cast=toc - tic,
            cam_texture=t_tex - toc,
            cam_shadow=t_sh - t_tex,
            cam_shade=t_shade - t_sh,
            cam_post=t_end - t_shade,
        )
    return Rendered(image, inst, depth)


def _render_compiled(scene, mesh, road, light, seed, size, shadows, timings, step) -> Rendered:
    """`render` with the compiled kernels: the same rays, the same pixels up to float rounding."""
    import time

    import cv2
    import open3d as o3d

    from kitti.synth import kernels as K
    from kitti.synth.meshes import GLOSS
    from kitti.synth.textures import _noise_textures

    tic = time.process_time()
    W_out, H_out = size
    W_, H_ = -(-W_out // step), -(-H_out // step)
    n = W_ * H_
    cc = _camera_cache(W_, H_, step)
    fn, vn = K.normals(mesh.vertices, mesh.faces)
    smooth_f = SMOOTH[mesh.mat]
    # primary rays: the coarse grid, plane intersections of flat interiors, exact casts of the rest
    _, _, _, _, ctensor = _coarse_index(W_, H_, step)
    ct, cprim, cuv = _coarse_hits(scene, ctensor)
    # the plane offsets by numpy's einsum (its order of the three products), the surface hash compiled:
    # fill_primary needs only which triangles share a surface, not `_surface_groups`' numbering
    off = _plane_offsets(mesh, fn)
    group = K.surface_hash(fn, off, mesh.mat, mesh.instance, mesh.colour)
    t = np.empty(n, dtype=np.float32)
    tri = np.empty(n, dtype=np.int64)
    uv = np.empty((n, 2), dtype=np.float32)
    o64 = cc.origin_W.astype(np.float64)
    rest = K.fill_primary(W_, H_, ct, cprim, cuv, group, smooth_f, fn, off, cc.dirs_W, o64, t, tri, uv)
    if len(rest):
        a2 = scene.cast_rays(o3d.core.Tensor.from_numpy(cc.rays[rest]), nthreads=1)
        rp = a2["primitive_ids"].numpy().astype(np.int64)
        K.fill_rest(rest, a2["t_hit"].numpy(), rp, a2["primitive_uvs"].numpy(), t, tri, uv)
    toc = time.process_time()
    p = np.empty((n, 3), dtype=np.float32)
    nrm = np.empty((n, 3), dtype=np.float32)
    facing = np.empty(n, dtype=np.float32)
    sun = np.array(light.sun_dir, np.float32)
    inst, depth, ndl = K.hit_geometry(
        t, tri, uv, cc.origin_W, cc.dirs_W, cc.dirs_W_unit, fn, vn, mesh.faces, smooth_f, mesh.instance,
        sun, p, nrm, facing,
    )  # fmt: skip
    t_geo = time.process_time()
    shadow_mode = 0
    up = upw = ndl  # unread unless shadow_mode is 1
    if shadows and not light.overcast:
        ss = 2 if step == 1 else 1  # as `_render_reference`: a quarter of the rays, bilinearly spread
        fr = frames()
        R_vW = fr.T_velo_from_W[:3, :3].astype(np.float32)
        T_vW = fr.T_velo_from_W[:3, 3].astype(np.float32)
        pix, srays = K.shadow_rays(tri, ndl, p, nrm, W_, ss, R_vW, T_vW, R_vW @ sun)
        if len(pix):
            lit, ws = K.shadow_grid(pix, _occluded(scene, srays).astype(np.bool_), tri, W_, H_, ss)
            up = cv2.resize(lit, (W_, H_), interpolation=cv2.INTER_LINEAR).reshape(-1)
            upw = cv2.resize(ws, (W_, H_), interpolation=cv2.INTER_LINEAR).reshape(-1)
            shadow_mode = 1
    t_sh = time.process_time()
    rng = np.random.default_rng(seed + 99)
    tint = np.array([rng.uniform(0.95, 1.05), 1.0, rng.uniform(0.93, 1.05)], np.float32)
    rf, same, opp, tracks = K.road_params(road, seed)
    img = np.empty((n, 3), dtype=np.float32)
    K.shade(
        tri, t, p, nrm, facing, ndl, up, upw, shadow_mode,
        mesh.mat, mesh.colour, mesh.aux, cc.dirs_W_unit, cc.ray_len, K.light_params(light),
        rf, same, opp, tracks, seed, _noise_textures(), GLOSS, cc.vignette.reshape(-1), tint, _LUT, img,
    )  # fmt: skip
    t_shade = time.process_time()
    img = img.reshape(H_, W_, 3)
    if step == 1:
        img = cv2.GaussianBlur(img, (3, 3), 0.6)
    else:
        img = np.ascontiguousarray(
            cv2.resize(img, (W_ * step, H_ * step), interpolation=cv2.INTER_LINEAR)[:H_out, :W_out]
        )
    oy, ox = rng.integers(0, 32, 2)
    image = K.finish(img, _noise_tile(W_out, H_out), int(oy), int(ox))
    inst = _nearest_up(inst.reshape(H_, W_), step, H_out, W_out)
    depth = _nearest_up(depth.reshape(H_, W_), step, H_out, W_out)
    if timings is not None:
        timings.update(
            cam_cast=toc - tic,
            cam_texture=t_geo - toc,  # hit points and normals only: the textures are shaded in cam_shade
            cam_shadow=t_sh - t_geo,
            cam_shade=t_shade - t_sh,
            cam_post=time.process_time() - t_shade,
        )
    return Rendered(image, inst, depth)


def _nearest_up(a: np.ndarray, step: int, H: int, W: int) -> np.ndarray:
    """(h,w) map repeated step x step and cropped to (H,W)."""
    if step == 1:
        return a
    return np.ascontiguousarray(np.repeat(np.repeat(a, step, 0), step, 1)[:H, :W])


@lru_cache(maxsize=2)
def _noise_tile(width: int, height: int) -> np.ndarray:
    """(height+32, width+32, 3) float32 unit Gaussian sensor noise, fixed (a random window of it
    is used per frame)."""
    return np.random.default_rng(12345).normal(0, 1.0, (height + 32, width + 32, 3)).astype(np.float32)
