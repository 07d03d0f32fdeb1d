"""Whether a person's box can be the object of its sample: the one check of an answer against its sample.

Used by every way an answer comes in: the labelling page (`active.labelling.desk.LabelDesk.submit`), the
file import (`active.annotators.read_answers`) and the Python API (`active.annotators.answer_from_kitti`),
all through `active.annotators.object_answer`.

The rules (`Rules`), each refusal naming its rule and by how much the box misses it:

- ``size``: w, l, h within the class's bounds (`kitti.classes.size_range`).
- ``range``: the centre within `kitti.classes.MAX_DISTANCE_M` of the LiDAR.
- ``in front``: the centre at least `Rules.min_depth_m` in front of the camera (rectified z).
- ``frustum``: the centre projects into the sample's proposal box padded by `Rules.pad_fraction` of its
  size (at least `Rules.pad_min_px` pixels) on each side.
- ``distance``: the centre's distance from the LiDAR within the span of the frustum's points' distances,
  widened by `Rules.distance_margin_m` and the box's half diagonal (a point may lie on any of its faces).
- ``ground``: the box's bottom (velodyne z of the centre less h/2) within `Rules.ground_tolerance_m` of
  the ground the frustum's points show around the box's range (their low percentile), or within
  `Rules.ground_band_m` of the nominal road height where the frustum has too few points there.

Frames: velodyne x forward, y left, z up (metres; the road about 1.73 m below the LiDAR); pixels of
image_2. The rules that need them are skipped where the sample has no points (a store without them) or
no proposal box area, or the answer no centre (a CSV answer gives d only).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from frustum.store import SampleStore
    from kitti import Calibration


@dataclass(frozen=True)
class Rules:
    """The tolerances of the checks (metres, pixels, fractions of the proposal box)."""

    pad_fraction: float = 0.5
    pad_min_px: float = 20.0
    min_depth_m: float = 0.5
    distance_margin_m: float = 3.0
    ground_z_m: float = -1.73
    ground_band_m: float = 3.0
    ground_tolerance_m: float = 1.5
    ground_window_m: float = 5.0
    ground_min_points: int = 10
    ground_percentile: float = 2.0


DEFAULT_RULES = Rules()


class Implausible(ValueError):
    """An answer that cannot be its sample's object: ``rule`` (its name), ``by`` (how far off, in
    ``unit``); the message says both."""

    def __init__(self, message: str, rule: str, by: float, unit: str = "m") -> None:
        super().__init__(f"{message} (rule {rule!r}: off by {by:.2f} {unit})")
        self.rule, self.by, self.unit = rule, float(by), unit


def _off(v: float, lo: float, hi: float) -> float:
    return max(lo - v, v - hi, 0.0)


def check_sizes(what: str, w: float, l: float, h: float) -> None:  # noqa: E741 (KITTI's name)
    """Sizes (metres) within the bounds of the KITTI type or paper class ``what``, else `Implausible`."""
    from kitti.classes import implausible_size, size_range

    why = implausible_size(what, l, w, h)
    if why:
        rng = size_range(what)
        by = max(_off(v, lo, hi) for v, (lo, hi) in zip((l, w, h), rng))
        raise Implausible(f"{what} box w l h = {w:g} {l:g} {h:g}: {why}", "size", by)


def sample_box(pool: SampleStore, sample: int) -> np.ndarray | None:
    """(4,) x1 y1 x2 y2 pixels of the sample's proposal, or None where the pool has no table or the
    box no area."""
    table = getattr(pool, "table", None)
    if table is None or "x1" not in (table.dtype.names or ()):
        return None
    r = table[int(sample)]
    b = np.array([r["x1"], r["y1"], r["x2"], r["y2"]], dtype=np.float64)
    return b if np.all(np.isfinite(b)) and b[2] > b[0] and b[3] > b[1] else None


def sample_points(pool: SampleStore, sample: int) -> np.ndarray | None:
    """(N, 3) float64 velodyne points of the sample's frustum, or None where the pool keeps none."""
    if not getattr(pool, "has_points", False):
        return None
    pts = np.asarray(pool.frustum_points(int(sample)))[:, :3].astype(np.float64)
    return pts[np.all(np.isfinite(pts), axis=1)]


def check_answer(
    what: str,
    sizes: Sequence[float | None],
    pool: SampleStore,
    sample: int,
    centre_velo: np.ndarray | None = None,
    calib: Calibration | None = None,
    rules: Rules = DEFAULT_RULES,
) -> None:
    """Check one object answer against its sample; `Implausible` (a ValueError) names the first rule
    it breaks. what: a KITTI type or paper class; sizes: w, l, h, d metres (d None: unknown);
    centre_velo: (3,) the box centre, velodyne frame, metres (None: the rules that need it are
    skipped); calib: the frame's `kitti.Calibration` (needed with centre_velo)."""
    from kitti.classes import MAX_DISTANCE_M

    w, l_, h, d = sizes
    check_sizes(what, float(w), float(l_), float(h))  # type: ignore[arg-type]
    if d is not None and not 0 < d <= MAX_DISTANCE_M:
        raise Implausible(
            f"the box centre is {d:.1f} m from the LiDAR, outside (0, {MAX_DISTANCE_M:g}] m",
            "range",
            _off(d, 0.0, MAX_DISTANCE_M),
        )
    c = None if centre_velo is None else np.asarray(centre_velo, dtype=np.float64).reshape(3)
    if c is not None and calib is not None:
        uv, depth = calib.project_velo(c[None, :])
        if not depth[0] >= rules.min_depth_m:
            raise Implausible(
                f"the box centre is {depth[0]:.1f} m in front of the camera (at least {rules.min_depth_m:g})",
                "in front",
                rules.min_depth_m - depth[0],
            )
        b = sample_box(pool, sample)
        if b is not None:
            pu = max(rules.pad_fraction * (b[2] - b[0]), rules.pad_min_px)
            pv = max(rules.pad_fraction * (b[3] - b[1]), rules.pad_min_px)
            u, v = uv[0]
            off = max(_off(u, b[0] - pu, b[2] + pu), _off(v, b[1] - pv, b[3] + pv))
            if off > 0:
                raise Implausible(
                    f"the box centre projects to pixel ({u:.0f}, {v:.0f}), outside the sample's proposal "
                    f"box ({b[0]:.0f}, {b[1]:.0f}, {b[2]:.0f}, {b[3]:.0f}) padded by {pu:.0f} x {pv:.0f} px",
                    "frustum",
                    off,
                    "px",
                )
    pts = sample_points(pool, sample)
    if d is None and c is not None:
        d = float(np.linalg.norm(c))
    if pts is not None and len(pts) and d is not None:
        dist = np.linalg.norm(pts, axis=1)
        margin = rules.distance_margin_m + 0.5 * float(np.sqrt(w**2 + l_**2 + h**2))  # type: ignore[operator]
        lo, hi = float(dist.min()) - margin, float(dist.max()) + margin
        if not lo <= d <= hi:
            raise Implausible(
                f"the box centre is {d:.1f} m from the LiDAR; its frustum's points allow "
                f"{max(lo, 0.0):.1f} to {hi:.1f} m",
                "distance",
                _off(d, lo, hi),
            )
    if c is not None:
        bottom = c[2] - float(h) / 2  # type: ignore[arg-type]
        ground, tol = rules.ground_z_m, rules.ground_band_m
        if pts is not None:
            near = np.abs(np.hypot(pts[:, 0], pts[:, 1]) - np.hypot(c[0], c[1])) <= rules.ground_window_m
            if near.sum() >= rules.ground_min_points:
                ground = float(np.percentile(pts[near, 2], rules.ground_percentile))
                tol = rules.ground_tolerance_m
        if abs(bottom - ground) > tol:
            raise Implausible(
                f"the box's bottom is at z = {bottom:.2f} m (velodyne), the ground near it at "
                f"{ground:.2f} m (within {tol:g} m allowed)",
                "ground",
                abs(bottom - ground) - tol,
            )
