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

from dataclasses import dataclass
from functools import lru_cache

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
    """(N,3) points mapped by a 4x4 rigid transform."""
    return p @ T[:3, :3].T + T[:3, 3]


@lru_cache(maxsize=2)
def camera_rays(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Primary rays of image_2 in the velodyne frame: (origin (3,), directions (H*W,3) float32).

    A direction has rect z = 1 (so the hit distance is the rectified depth minus the camera's tiny
    z offset), row-major over pixels (v, u) at integer pixel coordinates."""
    fr = frames()
    P = fr.calib.P2
    K = P[:, :3]
    C_rect = -np.linalg.solve(K, P[:, 3])
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    d_rect = np.linalg.solve(K, pix.T).T
    d_rect /= d_rect[:, 2:3]
    T = fr.calib.T_velo_from_rect
    origin = T[:3, :3] @ C_rect + T[:3, 3]
    d_velo = d_rect @ T[:3, :3].T
    return origin.astype(np.float32), np.ascontiguousarray(d_velo.astype(np.float32))


def sky_colour(light: Lighting, d_W: np.ndarray, rng_seed: int, clouds: bool = True) -> np.ndarray:
    """(N,3) linear sky radiance for unit view directions d_W (N,3) in W."""
    el = np.clip(d_W[:, 2], -0.2, 1.0)
    t = 1.0 - np.exp(-np.maximum(el, 0.0) * 5.0)
    hz = np.array(light.sky_horizon, np.float32)
    zn = np.array(light.sky_zenith, np.float32)
    c = hz[None] * (1 - t[:, None]) + zn[None] * t[:, None]
    sun = np.array(light.sun_dir, np.float32)
    cs = np.clip(d_W @ sun, 0, 1)
    c += np.array(light.sun_rgb, np.float32)[None] * (0.25 * cs**8 + 1.5 * cs**200)[:, None]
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


def _vertex_normals(mesh: SceneMesh, verts_velo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face normals (F,3) and area-weighted vertex normals (V,3), velodyne frame."""
    f = mesh.faces
    a, b, c = verts_velo[f[:, 0]], verts_velo[f[:, 1]], verts_velo[f[:, 2]]
    fn = np.cross(b - a, c - a)
    vn = np.zeros_like(verts_velo)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    return fn, vn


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
    verts_velo: np.ndarray,
    road: Road,
    light: Lighting,
    seed: int,
    size: tuple[int, int] = IMAGE_SIZE,
    shadows: bool = True,
) -> Rendered:
    """Render image_2 of a frame.

    scene: an `open3d.t.geometry.RaycastingScene` holding `verts_velo` (V,3) and `mesh.faces`.
    road, light: the layout's; seed: texture / noise seed of the frame.
    """
    import cv2
    import open3d as o3d

    W_, H_ = size
    origin, dirs = camera_rays(W_, H_)
    rays = np.empty((len(dirs), 6), dtype=np.float32)
    rays[:, :3] = origin
    rays[:, 3:] = dirs
    ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)
    t = ans["t_hit"].numpy()
    prim = ans["primitive_ids"].numpy()
    hit = np.isfinite(t)
    idx = np.nonzero(hit)[0]
    tri = prim[idx].astype(np.int64)
    fr = frames()
    R_Wv = fr.T_W_from_velo[:3, :3]
    p_velo = origin[None].astype(np.float64) + t[idx, None].astype(np.float64) * dirs[idx]
    p_W = transform(fr.T_W_from_velo, p_velo)
    view = dirs[idx] / np.linalg.norm(dirs[idx], axis=1, keepdims=True)
    view_W = view @ R_Wv.T
    n_velo = ans["primitive_normals"].numpy()[idx]
    mat = mesh.mat[tri]
    smooth = SMOOTH[mat]
    if smooth.any():
        _, vn = _vertex_normals(mesh, verts_velo)
        uvw = ans["primitive_uvs"].numpy()[idx[smooth]]
        fs = mesh.faces[tri[smooth]]
        b0 = 1.0 - uvw[:, 0] - uvw[:, 1]
        ns = vn[fs[:, 0]] * b0[:, None] + vn[fs[:, 1]] * uvw[:, 0:1] + vn[fs[:, 2]] * uvw[:, 1:2]
        n_velo = n_velo.copy()
        n_velo[smooth] = ns
    n_W = n_velo @ R_Wv.T
    n_W /= np.maximum(np.linalg.norm(n_W, axis=1, keepdims=True), 1e-9)
    facing = np.einsum("ij,ij->i", n_W, view_W)
    n_W[facing > 0] *= -1.0
    albedo, _refl, gloss = surface(mat, mesh.colour[tri], mesh.aux[tri], p_W, n_W, road, seed)

    sun = np.array(light.sun_dir, np.float64)
    ndl = np.clip(n_W @ sun, 0.0, 1.0)
    lit = ndl > 0
    shadow = np.ones(len(idx), dtype=np.float32)
    if shadows and not light.overcast and lit.any():
        sun_velo = fr.T_velo_from_W[:3, :3] @ sun
        li = np.nonzero(lit)[0]
        srays = np.empty((len(li), 6), dtype=np.float32)
        srays[:, :3] = p_velo[li] + 0.03 * (n_W[li] @ R_Wv)  # n in velo frame: R_Wv^T n_W
        srays[:, 3:] = sun_velo
        occl = scene.test_occlusions(o3d.core.Tensor(srays), tnear=0.0, tfar=300.0, nthreads=1).numpy()
        shadow[li[occl.astype(bool)]] = 0.0
    sun_rgb = np.array(light.sun_rgb, np.float32)
    sky_amb = np.array(light.sky_zenith, np.float32) * 0.5 + np.array(light.sky_horizon, np.float32) * 0.5
    amb = light.ambient * (0.55 + 0.45 * n_W[:, 2])[:, None] * sky_amb[None]
    bounce = 0.08 * (0.5 - 0.5 * n_W[:, 2])[:, None]
    direct = (ndl * shadow)[:, None] * sun_rgb[None] * (0.35 if light.overcast else 1.0)
    col = albedo * (direct + amb + bounce)
    # glossy reflection of the sky (paint, glass, windows) with Schlick's Fresnel term
    g = gloss > 0
    if g.any():
        v = view_W[g]
        n = n_W[g]
        cos = np.clip(-np.einsum("ij,ij->i", v, n), 0, 1)
        refl_dir = v + 2 * cos[:, None] * n
        F = 0.04 + 0.96 * (1 - cos) ** 5
        env = sky_colour(light, refl_dir, seed + 5, clouds=False)
        env[refl_dir[:, 2] < 0] = 0.08
        spec = np.clip(refl_dir @ sun, 0, 1) ** 80 * shadow[g] * 4.0
        col[g] += (gloss[g] * (F + 0.1 * gloss[g]))[:, None] * env + (gloss[g] * spec)[:, None] * sun_rgb
    # aerial haze towards the horizon colour
    dist = np.linalg.norm(p_velo - origin[None], axis=1)
    T_h = np.exp(-light.haze * dist)[:, None]
    col = col * T_h + np.array(light.sky_horizon, np.float32)[None] * 0.9 * (1 - T_h)

    img = np.empty((H_ * W_, 3), dtype=np.float32)
    img[idx] = col
    miss = np.nonzero(~hit)[0]
    if len(miss):
        d_W = dirs[miss] @ R_Wv.T
        d_W /= np.linalg.norm(d_W, axis=1, keepdims=True)
        img[miss] = sky_colour(light, d_W, seed + 3)
    img = img.reshape(H_, W_, 3)
    # camera: exposure, vignetting, tone curve, gamma, slight blur, noise
    rng = np.random.default_rng(seed + 99)
    yy, xx = np.mgrid[0:H_, 0:W_]
    r2 = ((xx - W_ / 2) / (W_ / 2)) ** 2 * 0.6 + ((yy - H_ / 2) / (H_ / 2)) ** 2 * 0.25
    img *= (light.exposure * (1.0 - 0.18 * r2))[..., None]
    tint = np.array([rng.uniform(0.95, 1.05), 1.0, rng.uniform(0.93, 1.05)], np.float32)
    img = img * tint
    img = img / (1.0 + 0.35 * img)  # soft shoulder: bright sky saturates gracefully
    img = np.power(np.clip(img * 1.3, 0, 1), 1 / 2.2)
    img = cv2.GaussianBlur(img, (3, 3), 0.6)
    img += rng.normal(0, 0.012, size=img.shape).astype(np.float32)
    image = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)

    inst = np.zeros(H_ * W_, dtype=np.int32)
    inst[idx] = mesh.instance[tri]
    depth = np.full(H_ * W_, np.inf, dtype=np.float32)
    depth[idx] = t[idx]
    return Rendered(image, inst.reshape(H_, W_), depth.reshape(H_, W_))
