"""An HDL-64E-like spinning LiDAR, ray cast with Open3D's RaycastingScene (velodyne frame, metres).

- 64 lasers in two blocks like the HDL-64E S2: 32 upper from +1.97 to -8.53 deg (~0.34 deg apart),
  32 lower from -8.87 to -24.87 deg (~0.52 deg apart), each with a fixed small elevation error and a
  fixed range bias (a "sensor" made once from a constant seed, the same for every frame).
- Firing grid of ~0.09 deg over 360 deg (4000 steps); the lasers are interleaved so each one fires on
  every other step (``interleave=2``): a ring holds ~2000 returns, as KITTI's scans do (~2000 points
  per laser ring in the real sample frames), and a scan has ~100k-130k returns.
- 120 m range; Gaussian range noise (sigma 2 cm) plus the per-laser bias; foliage returns lie a
  little inside the crown (leaves are porous).
- Drop-out: returns too weak to detect (the received power falls with range squared and with the
  incidence angle: far grazing asphalt vanishes, retro-reflectors never do), most glass returns, and a
  small random loss.
- Intensity in [0, 1] (KITTI's 0.01 steps), `intensity_reading`: gain x reflectance x
  (0.6 + 0.4 cos(incidence)) / (1 + (range / 30 m)^2) plus noise, and a reading under 0.12 reports 0 (as
  KITTI's weak returns do). Car paint is glossy at 905 nm: a small diffuse part and a narrow specular lobe
  around normal incidence, on panels whose curvature turns the normal from patch to patch. Tuned on the
  real sample frames: median reading of the points ahead 0.29 / 0.30 / 0.21 at 0-10 / 10-20 / 20-40 m
  (synthetic 0.30 / 0.34 / 0.23), mostly zeros beyond 40 m (67 %; synthetic 60 %), and 64-75 % zeros on
  the points of a car (synthetic 62-75 % by range).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from kitti.synth.camera import kernels_backend, rotate
from kitti.synth.meshes import REFLECTANCE, Mat, SceneMesh
from kitti.synth.scene import Road
from kitti.synth.textures import cell_noise, surface

_SENSOR_SEED = 64064  # the one simulated sensor: its per-laser errors never change between frames


@dataclass(frozen=True)
class LidarConfig:
    """Scan parameters. Angles in degrees, ranges in metres."""

    upper: tuple[float, float] = (1.97, -8.53)
    lower: tuple[float, float] = (-8.87, -24.87)
    azimuth_step: float = 0.09
    interleave: int = 2
    max_range: float = 120.0
    min_range: float = 1.5
    range_sigma: float = 0.02
    bias_sigma: float = 0.02
    random_dropout: float = 0.04
    detect_power: float = 0.004  # received-power scale of the detection threshold
    power_range: float = 40.0  # metres where the received power has halved (range-squared law)
    intensity_range: float = 30.0  # metres where the intensity reading has halved (range-squared law)
    intensity_gain: float = 2.2
    intensity_floor: float = 0.12  # readings below this are reported as 0
    paint_diffuse: float = 0.15  # share of the paint's reflectance scattered back off the specular lobe
    paint_specular: float = 0.55  # the lobe's peak reflectance at normal incidence
    paint_lobe: float = 16.0  # cos(incidence) exponent of the lobe (~20 deg half width)
    paint_tilt: float = 0.8  # radians: the most a curved panel's normal turns from the mesh's flat face


def elevations(cfg: LidarConfig = LidarConfig()) -> np.ndarray:
    """(64,) laser elevations in degrees, upper block first (with the sensor's fixed small errors)."""
    el = np.concatenate([np.linspace(*cfg.upper, 32), np.linspace(*cfg.lower, 32)])
    rng = np.random.default_rng(_SENSOR_SEED)
    return el + rng.normal(0.0, 0.015, 64)


@lru_cache(maxsize=2)
def _beams(cfg: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions (R,3) float32 in the velodyne frame and their laser index (R,)."""
    el = np.radians(elevations(cfg))
    n_az = int(round(360.0 / cfg.azimuth_step))
    rng = np.random.default_rng(_SENSOR_SEED + 1)
    az_off = rng.uniform(0, cfg.azimuth_step, 64)
    dirs, lasers = [], []
    steps = np.arange(n_az)
    for k in range(64):
        st = steps[(steps + k) % cfg.interleave == 0]
        az = np.radians(st * cfg.azimuth_step + az_off[k])
        ce = np.cos(el[k])
        dirs.append(np.stack([ce * np.cos(az), ce * np.sin(az), np.full_like(az, np.sin(el[k]))], axis=1))
        lasers.append(np.full(len(st), k, dtype=np.int16))
    d = np.concatenate(dirs).astype(np.float32)
    laser = np.concatenate(lasers)
    # velodyne packet order: by azimuth, then laser
    az_all = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi)
    order = np.lexsort((laser, np.round(az_all / np.radians(cfg.azimuth_step))))
    return np.ascontiguousarray(d[order]), laser[order]


@lru_cache(maxsize=2)
def _beam_tensor(cfg: LidarConfig):
    """Rays (R,6) float32 from the origin along `_beams` and a zero-copy Open3D tensor over them."""
    import open3d as o3d

    d, _ = _beams(cfg)
    rays = np.zeros((len(d), 6), dtype=np.float32)
    rays[:, 3:] = d
    return rays, o3d.core.Tensor.from_numpy(rays)


def scan(
    scene,
    mesh: SceneMesh,
    T_W_from_velo: np.ndarray,
    road: Road,
    rng: np.random.Generator,
    tex_seed: int,
    cfg: LidarConfig = LidarConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """Cast one revolution. Returns (points (N,4) float32 x, y, z, intensity in the velodyne frame,
    instance (N,) int32 of the object hit, 0 for scenery)."""
    d, laser = _beams(cfg)
    _, tensor = _beam_tensor(cfg)
    ans = scene.cast_rays(tensor, nthreads=1)
    t = ans["t_hit"].numpy()
    R = T_W_from_velo[:3, :3].astype(np.float32)
    bias = _laser_bias(cfg.bias_sigma)
    if kernels_backend() == "numba":
        from kitti.synth import kernels as K
        from kitti.synth.textures import _noise_textures

        sensor = (bias, cfg.min_range, cfg.max_range, cfg.power_range, cfg.paint_tilt)
        r, tri, di, cos_inc, refl, mat, power, laser_bias, tilt = K.lidar_surface(
            t, ans["primitive_ids"].numpy(), ans["primitive_normals"].numpy(), d, laser, R,
            T_W_from_velo[:3, 3].astype(np.float32), (mesh.mat, mesh.colour, mesh.aux, REFLECTANCE),
            *K.road_params(road, tex_seed), tex_seed, _noise_textures(), sensor,
        )  # fmt: skip
    else:  # the numpy reference of `kernels.lidar_surface`
        ok = np.isfinite(t) & (t <= cfg.max_range) & (t >= cfg.min_range)
        idx = np.nonzero(ok)[0]
        r = t[idx]
        tri = ans["primitive_ids"].numpy()[idx].astype(np.int64)
        n = ans["primitive_normals"].numpy()[idx]
        di = d[idx]
        cos_inc = np.abs(np.einsum("ij,ij->i", n, di))
        p_velo = di * r[:, None]
        p_W = rotate(p_velo, R) + T_W_from_velo[:3, 3].astype(np.float32)
        n_W = rotate(n, R)
        mat = mesh.mat[tri]
        refl = surface(mat, mesh.colour[tri], mesh.aux[tri], p_W, n_W, road, tex_seed, want="reflectance")
        # detection: received power ~ reflectance * cos(incidence) / range^2
        power = refl * cos_inc / (1.0 + (r / cfg.power_range) ** 2)
        laser_bias = bias[laser[idx]]
        # a car body is curved where our meshes are flat: each ~25 cm patch of paint turns its normal
        tilt = np.zeros(len(r), dtype=np.float32)
        pt = mat == Mat.PAINT
        tilt[pt] = cfg.paint_tilt * cell_noise(p_W[pt, 0], p_W[pt, 1], p_W[pt, 2], 0.25, tex_seed + 31)
    p_keep = (1.0 - np.exp(-power / cfg.detect_power)) * (1.0 - cfg.random_dropout)
    p_keep[mat == Mat.GLASS] *= 0.3
    keep = rng.random(len(r)) < p_keep
    # range errors: noise + the laser's fixed bias; foliage returns from inside the crown
    dr = rng.normal(0.0, cfg.range_sigma, len(r)).astype(np.float32) + laser_bias
    fol = mat == Mat.FOLIAGE
    dr[fol] += rng.exponential(0.12, int(fol.sum())).astype(np.float32)
    r2 = r + dr
    noise = rng.normal(0.0, 0.02, len(r)).astype(np.float32)
    inten = intensity_reading(mat, refl, cos_inc, r, noise, cfg, tilt=tilt)
    if kernels_backend() == "numba":
        from kitti.synth import kernels as K

        return K.lidar_points(di, r2, inten, keep, tri, mesh.instance)
    pts = np.empty((int(keep.sum()), 4), dtype=np.float32)  # the numpy reference of `lidar_points`
    pts[:, :3] = di[keep] * r2[keep, None]
    pts[:, 3] = inten[keep]
    inst = mesh.instance[tri[keep]].astype(np.int32)
    return pts, inst


def intensity_reading(
    mat: np.ndarray,
    refl: np.ndarray,
    cos_inc: np.ndarray,
    r: np.ndarray,
    noise: np.ndarray,
    cfg: LidarConfig = LidarConfig(),
    tilt: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) intensity readings in [0, 0.99] (0.01 steps) of N returns.

    mat: (N,) `Mat` ids; refl: (N,) surface reflectance (the detection model's); cos_inc: (N,) |cos| of
    the incidence angle; r: (N,) range in metres; noise: (N,) additive reading noise; tilt: (N,) radians
    added to the incidence angle of paint returns (the panel's curvature; None = flat).

    The reading is gain x reflectance x (0.6 + 0.4 cos) / (1 + (r / intensity_range)^2) + noise, and a
    reading under `intensity_floor` is reported as 0. Vehicle paint is glossy at 905 nm: it sends most of
    the light away unless the beam meets it near normal incidence, so its reading is a small diffuse part
    plus a narrow specular lobe. The detection model keeps the paint's full reflectance (a car is seen by
    the sensor: KITTI's cars are full of returns), only the reading changes. Why these numbers: on the
    real sample frames (`../shared/kitti-sample`, points ahead of the car) the median reading is 0.29-0.30
    out to 20 m and 0.21 at 20-40 m, with 6-17 % zeros; beyond 40 m 67 % are zeros. Points in the real
    car boxes are 64-75 % zeros; in the pedestrian's and the trailer's, 3 % and 9 %.
    """
    refl = refl.astype(np.float32, copy=True)
    paint = mat == Mat.PAINT
    cos_p = cos_inc[paint]
    if tilt is not None:
        cos_p = np.cos(np.minimum(np.arccos(np.clip(cos_p, 0.0, 1.0)) + tilt[paint], np.pi / 2))
    refl[paint] = cfg.paint_diffuse * refl[paint] + cfg.paint_specular * cos_p**cfg.paint_lobe
    inten = refl * (0.6 + 0.4 * cos_inc) * cfg.intensity_gain / (1.0 + (r / cfg.intensity_range) ** 2)
    inten = inten + noise
    inten[inten < cfg.intensity_floor] = 0.0
    return np.clip(np.round(inten, 2), 0.0, 0.99).astype(np.float32)


@lru_cache(maxsize=4)
def _laser_bias(sigma: float) -> np.ndarray:
    """(64,) fixed range bias of each laser (metres)."""
    return np.random.default_rng(_SENSOR_SEED + 2).normal(0.0, sigma, 64).astype(np.float32)
