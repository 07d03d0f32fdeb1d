"""Procedural surface appearance shared by the camera shader and the LiDAR intensity model.

Everything is evaluated per hit point, vectorised over arrays of N hits. Positions are in the world
frame W (x forward, y left, z up, ground z = 0, metres); normals are unit vectors in W. Albedo is
linear RGB in [0, 1]; reflectance is the LiDAR's (905 nm) surface reflectance in [0, 1].
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from kitti.synth.meshes import REFLECTANCE, Mat
from kitti.synth.scene import Road

_M1 = np.uint32(0x27D4EB2D)
_M2 = np.uint32(0x85EBCA6B)
_M3 = np.uint32(0xC2B2AE35)


def hash3(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray | int = 0, seed: int = 0) -> np.ndarray:
    """Deterministic per-lattice-cell random numbers in [0, 1) (integer hash, no state)."""
    with np.errstate(over="ignore"):
        h = (
            (np.asarray(ix).astype(np.int64) * 73856093)
            ^ (np.asarray(iy).astype(np.int64) * 19349663)
            ^ (np.asarray(iz).astype(np.int64) * 83492791)
            ^ np.int64(seed * 2654435761)
        )
        h = (h & 0xFFFFFFFF).astype(np.uint32)
        h ^= h >> np.uint32(15)
        h *= _M2
        h ^= h >> np.uint32(13)
        h *= _M3
        h ^= h >> np.uint32(16)
    return h.astype(np.float32) * np.float32(1.0 / 4294967296.0)


def cell_noise(
    x: np.ndarray, y: np.ndarray, z: np.ndarray | float, scale: float, seed: int = 0
) -> np.ndarray:
    """Piecewise-constant noise in [0,1) on a lattice of `scale` metres."""
    inv = 1.0 / scale
    return hash3(np.floor(x * inv), np.floor(y * inv), np.floor(np.asarray(z) * inv), seed)


_TEX = 256  # side of the tiling noise textures


@lru_cache(maxsize=1)
def _noise_textures() -> np.ndarray:
    """(8, 256, 256) float32 smooth-ish random textures in [0, 1), tiling (made once per process)."""
    rng = np.random.default_rng(20190601)
    return rng.random((8, _TEX, _TEX), dtype=np.float32)


def value_noise2(x: np.ndarray, y: np.ndarray, scale: float, seed: int = 0) -> np.ndarray:
    """Smooth 2D value noise in [0,1) with features of `scale` metres: one of the cached random
    textures (chosen and shifted by the seed) sampled bilinearly with wrap-around (OpenCV remap)."""
    import cv2

    tex = _noise_textures()[seed % 8]
    off = float((seed * 0.61803398875) % 1.0) * _TEX
    mx = (np.asarray(x, dtype=np.float32) / np.float32(scale) + np.float32(off)).reshape(-1, 1)
    my = (np.asarray(y, dtype=np.float32) / np.float32(scale) + np.float32(off * 0.7)).reshape(-1, 1)
    # remap wants coordinates that fit float32 precision: wrap them into the texture first
    mx = np.mod(mx, np.float32(_TEX))
    my = np.mod(my, np.float32(_TEX))
    out = np.empty((0,), dtype=np.float32)
    n = mx.shape[0]
    if n == 0:
        return out
    # remap takes at most 32767 rows: sample in a (rows, cols) layout
    cols = 1024
    rows = -(-n // cols)
    pad = rows * cols - n
    if pad:
        mx = np.concatenate([mx, np.zeros((pad, 1), np.float32)])
        my = np.concatenate([my, np.zeros((pad, 1), np.float32)])
    r = cv2.remap(
        tex, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP
    )
    return r.reshape(-1)[:n]


def _road_coords(road: Road, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(road.phi), np.sin(road.phi)
    return c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1]


def _dashed(s: np.ndarray, dash: float, gap: float) -> np.ndarray:
    return np.mod(s, dash + gap) < dash


def ground_surface(road: Road, p: np.ndarray, seed: int, want_albedo: bool = True):
    """The ground plane by position: asphalt with markings, tram rails, pavement or grass beyond.

    Returns albedo (N,3) (None unless want_albedo), LiDAR reflectance (N,), gloss (N,)."""
    s, t = _road_coords(road, p)
    n = len(s)
    rs = np.random.default_rng(seed)
    asphalt_tone = rs.uniform(0.07, 0.12)
    on_road = (t >= road.t_right - 0.05) & (t <= road.t_left + 0.05)
    cross = np.zeros(n, dtype=bool)
    if road.cross is not None:
        cs, cw = road.cross
        cross = np.abs(s - cs) < cw / 2
        on_road |= cross
    median = np.zeros(n, dtype=bool)
    if road.median is not None:
        median = (t > road.median[0] + 0.3) & (t < road.median[1] - 0.3) & ~cross
    albedo = np.empty((n, 3), dtype=np.float32) if want_albedo else None
    refl = np.empty(n, dtype=np.float32)
    gloss = np.zeros(n, dtype=np.float32)
    # beyond the road
    off = np.nonzero(~on_road & ~median)[0]
    if len(off):
        po = p[off]
        fine = cell_noise(po[:, 0], po[:, 1], 0.0, 0.07, seed + 1)
        r_off = {"pavement": 0.30, "grass": 0.34}.get(road.ground, 0.3)
        refl[off] = r_off * (0.8 + 0.4 * fine)
        if albedo is not None:
            lo = value_noise2(po[:, 0], po[:, 1], 3.0, seed)
            if road.ground == "pavement":
                tile = cell_noise(po[:, 0], po[:, 1], 0.0, 0.5, seed + 2)
                base = np.array([0.26, 0.25, 0.23], np.float32) * (0.85 + 0.3 * tile)[:, None]
            elif road.ground == "grass":
                base = (
                    np.array([0.07, 0.13, 0.035], np.float32) * (0.5 + 0.8 * lo * (0.6 + 0.8 * fine))[:, None]
                )
                dry = lo > 0.7
                base[dry] = np.array([0.16, 0.14, 0.08], np.float32) * (0.8 + 0.4 * fine[dry, None])
            else:
                base = (
                    np.array([0.20, 0.16, 0.11], np.float32) * (0.7 + 0.5 * lo * (0.7 + 0.6 * fine))[:, None]
                )
            albedo[off] = base
    # asphalt: fine grain, large-scale patches, darker wheel tracks
    if on_road.any():
        pr = p[on_road]
        sr, tr = s[on_road], t[on_road]
        grain = cell_noise(pr[:, 0], pr[:, 1], 0.0, 0.04, seed + 3)
        rf = 0.18 * (0.8 + 0.4 * grain)
        if want_albedo:
            patch = value_noise2(pr[:, 0], pr[:, 1], 6.0, seed + 4)
            repair = value_noise2(pr[:, 0], pr[:, 1], 2.5, seed + 5) > 0.82
            tone = asphalt_tone * (0.75 + 0.5 * patch) * (0.85 + 0.3 * grain)
            tone = np.where(repair, tone * 0.7, tone)
            lane_rel = np.mod(tr + road.lane_width / 2, road.lane_width) - road.lane_width / 2
            tracks = np.exp(-((np.abs(lane_rel) - 0.8) ** 2) / 0.08)
            tone *= 1.0 - 0.12 * tracks
            a = np.stack([tone, tone * 1.0, tone * 1.04], axis=1)
        # markings
        paint = np.zeros(len(sr), dtype=bool)
        hw = 0.07
        not_cross = np.ones(len(sr), dtype=bool) if road.cross is None else ~cross[on_road]
        same = road.lanes_same
        for a_, b_ in zip(same[:-1], same[1:]):
            paint |= (np.abs(tr - (a_ + b_) / 2) < hw) & _dashed(sr, road.dash, road.gap) & not_cross
        opp = road.lanes_opp
        for a_, b_ in zip(opp[:-1], opp[1:]):
            paint |= (np.abs(tr - (a_ + b_) / 2) < hw) & _dashed(sr, road.dash, road.gap) & not_cross
        if np.isfinite(road.centre_line):
            solid = len(opp) > 1 or road.kind == "rural"
            m = np.abs(tr - road.centre_line) < hw
            paint |= m & (np.ones_like(m) if solid else _dashed(sr, road.dash, road.gap)) & not_cross
        if road.edge_lines:
            for te, sg in ((road.t_right, 1.0), (road.t_left, -1.0)):
                inner = te + sg * (
                    0.3 + (2.2 if (sg > 0 and road.parking_right) or (sg < 0 and road.parking_left) else 0.0)
                )
                paint |= (np.abs(tr - inner) < 0.09) & not_cross
        if road.cross is not None:
            cs, cw = road.cross
            zebra = (sr > cs - cw / 2 - 4.5) & (sr < cs - cw / 2 - 1.0) & (np.mod(tr, 1.0) < 0.5)
            zebra &= (tr > road.t_right + 0.3) & (tr < road.t_left - 0.3)
            stop = (np.abs(sr - (cs - cw / 2 - 5.2)) < 0.25) & (tr > road.t_right + 0.3) & (tr < 1.6)
            paint |= zebra | stop
        pi = np.nonzero(paint)[0]
        if len(pi):
            wear = 0.6 + 0.4 * value_noise2(pr[pi, 0], pr[pi, 1], 0.7, seed + 6)
            rf[pi] = 0.55 + 0.2 * wear
            if want_albedo:
                a[pi] = (0.75 * wear)[:, None] * np.array([1.0, 1.0, 0.97], np.float32)
        # tram rails (in the road or on the median)
        for tc in road.tracks:
            for o in (-0.7175, 0.7175):
                rail = np.abs(tr - (tc + o)) < 0.04
                rf = np.where(rail, 0.5, rf)
                if want_albedo:
                    a[rail] = np.array([0.30, 0.29, 0.28], np.float32)
        if albedo is not None:
            albedo[on_road] = a
        refl[on_road] = rf
    if median.any():
        pm = p[median]
        tm = t[median]
        g = value_noise2(pm[:, 0], pm[:, 1], 1.5, seed + 7)
        a = np.array([0.06, 0.12, 0.035], np.float32) * (0.6 + 0.8 * g)[:, None]
        rf = np.full(len(tm), 0.42, np.float32)
        for tc in road.tracks:
            bed = np.abs(tm - tc) < 1.1
            a[bed] = np.array([0.22, 0.21, 0.2], np.float32) * (0.8 + 0.4 * g[bed, None])
            rf[bed] = 0.3
            for o in (-0.7175, 0.7175):
                rail = np.abs(tm - (tc + o)) < 0.04
                a[rail] = np.array([0.35, 0.34, 0.33], np.float32)
                rf[rail] = 0.55
        if albedo is not None:
            albedo[median] = a
        refl[median] = rf
    return albedo, refl, gloss


def _windows(p: np.ndarray, n: np.ndarray, aux: np.ndarray, full: bool = False):
    """Which facade points are windows (a grid of floors and bays set by the building's aux seed).
    With full=True also returns (u along the wall, bay spacing, floor height)."""
    u = p[:, 0] * -n[:, 1] + p[:, 1] * n[:, 0]  # horizontal coordinate along the wall
    z = p[:, 2]
    floor_h = 2.8 + 0.7 * aux
    spacing = 2.2 + 1.6 * np.mod(aux * 7.3, 1.0)
    win_w = spacing * (0.35 + 0.3 * np.mod(aux * 3.1, 1.0))
    fz = np.mod(z, floor_h) / floor_h
    fu = np.mod(u, spacing)
    wall = np.abs(n[:, 2]) < 0.5
    window = wall & (z > 0.9) & (fz > 0.3) & (fz < 0.8) & (fu < win_w)
    shop = wall & (z < 3.2) & (z > 0.3) & (np.mod(aux * 13.7, 1.0) < 0.35) & (fu < spacing * 0.85)
    window |= shop
    if full:
        return window, u, spacing, floor_h
    return window


# (material, cell size in metres, amplitude) of the albedo's cell-noise grain (paving stones too)
GRAIN = (
    (Mat.PAVEMENT, 0.35, 0.35),
    (Mat.CURB, 0.5, 0.2),
    (Mat.WALL, 0.25, 0.25),
    (Mat.TRUNK, 0.1, 0.5),
    (Mat.ROOF, 0.3, 0.3),
    (Mat.FAR, 8.0, 0.4),
)


def material_groups(mat: np.ndarray) -> dict[int, np.ndarray]:
    """Indices of the hits of each material present: {Mat id: (K,) int64}, from one stable sort."""
    order = np.argsort(mat, kind="stable")
    counts = np.bincount(mat, minlength=len(Mat))
    ends = np.cumsum(counts)
    return {m: order[ends[m] - counts[m] : ends[m]] for m in range(len(counts)) if counts[m]}


def surface(
    mat: np.ndarray,
    colour: np.ndarray,
    aux: np.ndarray,
    p: np.ndarray,
    n: np.ndarray,
    road: Road,
    seed: int,
    want: str = "albedo",
):
    """Appearance of N hit points: ``want="albedo"`` -> (albedo (N,3), gloss (N,)) for the camera,
    ``want="reflectance"`` -> LiDAR reflectance (N,) in [0, 1].

    mat: (N,) `Mat` ids; colour: (N,3) per-part base colour; aux: (N,) per-part seed; p: (N,3) hit
    positions in W; n: (N,3) unit normals in W."""
    from kitti.synth.meshes import GLOSS

    if want == "reflectance":
        refl = REFLECTANCE[mat].astype(np.float32)
        fine = cell_noise(p[:, 0], p[:, 1], p[:, 2], 0.05, seed + 11)
        refl = refl * (0.85 + 0.3 * fine)
        groups = material_groups(mat)
        g = groups.get(Mat.GROUND)
        if g is not None:
            refl[g] = ground_surface(road, p[g], seed, want_albedo=False)[1]
        f = groups.get(Mat.FOLIAGE)
        if f is not None:
            refl[f] *= 0.7 + 0.6 * cell_noise(p[f, 0], p[f, 1], p[f, 2], 0.2, seed + 12)
        fa = groups.get(Mat.FACADE)
        if fa is not None:  # windows return little
            refl[fa] = np.where(_windows(p[fa], n[fa], aux[fa]), 0.08, refl[fa])
        pt = groups.get(Mat.PAINT)
        if pt is not None:  # darker paint reflects less at 905 nm too (roughly)
            refl[pt] = 0.15 + 0.35 * colour[pt].mean(axis=1)
        return np.clip(refl, 0, 1)
    if want != "albedo":
        raise ValueError(f"surface: want must be 'albedo' or 'reflectance', got {want!r}")
    gloss = GLOSS[mat].astype(np.float32)
    albedo = colour.astype(np.float32)
    groups = material_groups(mat)
    g = groups.get(Mat.GROUND)
    if g is not None:
        albedo[g] = ground_surface(road, p[g], seed)[0]
    # facades: windows on a grid of floors, per building style from aux
    f = groups.get(Mat.FACADE)
    if f is not None:
        pf, nf, af = p[f], n[f], aux[f]
        window, u, spacing, floor_h = _windows(pf, nf, af, full=True)
        z = pf[:, 2]
        grime = 0.8 + 0.3 * value_noise2(u, z, 2.0, seed + 13)
        a = albedo[f] * grime[:, None]
        lit = hash3(np.floor(u / spacing), np.floor(z / floor_h), np.floor(af * 1000), seed) < 0.15
        a[window] = np.where(
            lit[window, None],
            np.array([0.10, 0.09, 0.07], np.float32),
            np.array([0.025, 0.03, 0.035], np.float32),
        )
        roof = np.abs(nf[:, 2]) >= 0.5
        a[roof] = np.array([0.2, 0.2, 0.21], np.float32)
        albedo[f] = a
        gloss[f[window]] = 0.85
    for m_id, scale, amp in GRAIN:
        m = groups.get(m_id)
        if m is None:
            continue
        pm = p[m]
        k = 1 - amp / 2 + amp * cell_noise(pm[:, 0], pm[:, 1], pm[:, 2], scale, seed + int(m_id))
        if m_id == Mat.PAVEMENT:  # joints between the paving stones
            joint = (np.mod(pm[:, 0], scale) < 0.02) | (np.mod(pm[:, 1], scale) < 0.02)
            k = np.where(joint, k * 0.6, k)
        albedo[m] *= k[:, None]
    fo = groups.get(Mat.FOLIAGE)
    if fo is not None:
        pf = p[fo]
        c1 = cell_noise(pf[:, 0], pf[:, 1], pf[:, 2], 0.12, seed + 21)
        c2 = cell_noise(pf[:, 0], pf[:, 1], pf[:, 2], 0.45, seed + 22)
        k = (0.35 + 0.9 * c1 * (0.5 + 0.7 * c2))[:, None] * np.where(
            (c2 > 0.85)[:, None], np.array([1.6, 1.3, 0.8], np.float32), np.float32(1.0)
        )
        albedo[fo] *= k
    for m_id in (Mat.CLOTH, Mat.SKIN):
        cl = groups.get(m_id)
        if cl is not None:
            c = cell_noise(p[cl, 0], p[cl, 1], p[cl, 2], 0.04, seed + 23)
            albedo[cl] *= (0.88 + 0.24 * c)[:, None]
    return np.clip(albedo, 0, 1), gloss


__all__ = ["cell_noise", "ground_surface", "hash3", "surface", "value_noise2"]
