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
- Intensity in [0, 1] (KITTI's 0.01 steps): gain x material reflectance x (0.6 + 0.4 cos(incidence))
  x exp(-range / 30 m), with noise and a small offset (weak far returns read 0, as in KITTI); tuned
  so that the mean (~0.25) and the fall-off with range match the real sample frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from kitti.synth.camera import rotate
from kitti.synth.meshes import Mat, SceneMesh
from kitti.synth.scene import Road
from kitti.synth.textures import surface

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
    intensity_range: float = 30.0
    intensity_gain: float = 1.8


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
    ok = np.isfinite(t) & (t <= cfg.max_range) & (t >= cfg.min_range)
    idx = np.nonzero(ok)[0]
    r = t[idx]
    tri = ans["primitive_ids"].numpy()[idx].astype(np.int64)
    n = ans["primitive_normals"].numpy()[idx]
    di = d[idx]
    cos_inc = np.abs(np.einsum("ij,ij->i", n, di))
    p_velo = di * r[:, None]
    R = T_W_from_velo[:3, :3].astype(np.float32)
    p_W = rotate(p_velo, R) + T_W_from_velo[:3, 3].astype(np.float32)
    n_W = rotate(n, R)
    mat = mesh.mat[tri]
    refl = surface(mat, mesh.colour[tri], mesh.aux[tri], p_W, n_W, road, tex_seed, want="reflectance")
    # detection: received power ~ reflectance * cos(incidence) / range^2
    power = refl * cos_inc / (1.0 + (r / cfg.power_range) ** 2)
    p_keep = (1.0 - np.exp(-power / cfg.detect_power)) * (1.0 - cfg.random_dropout)
    p_keep[mat == Mat.GLASS] *= 0.3
    keep = rng.random(len(r)) < p_keep
    # range errors: noise + the laser's fixed bias; foliage returns from inside the crown
    bias = _laser_bias(cfg.bias_sigma)
    dr = rng.normal(0.0, cfg.range_sigma, len(r)).astype(np.float32) + bias[laser[idx]]
    fol = mat == Mat.FOLIAGE
    dr[fol] += rng.exponential(0.12, int(fol.sum())).astype(np.float32)
    r2 = r + dr
    inten = refl * (0.6 + 0.4 * cos_inc) * np.exp(-r / cfg.intensity_range) * cfg.intensity_gain
    inten += rng.normal(-0.03, 0.02, len(r)).astype(np.float32)  # weak returns read as 0, as in KITTI
    inten = np.clip(np.round(inten, 2), 0.0, 0.99)
    pts = np.empty((int(keep.sum()), 4), dtype=np.float32)
    pts[:, :3] = di[keep] * r2[keep, None]
    pts[:, 3] = inten[keep]
    inst = mesh.instance[tri[keep]].astype(np.int32)
    return pts, inst


@lru_cache(maxsize=4)
def _laser_bias(sigma: float) -> np.ndarray:
    """(64,) fixed range bias of each laser (metres)."""
    return np.random.default_rng(_SENSOR_SEED + 2).normal(0.0, sigma, 64).astype(np.float32)
