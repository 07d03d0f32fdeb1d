"""Compiled (numba) kernels of the synthetic camera: primary-ray fill, per-pixel geometry, texturing,
shading, sky and the sensor's post-processing, one loop over the pixels each instead of numpy's
many passes over (H*W,) arrays.

Each kernel does the float32 / float64 operations of its numpy reference (`kitti.synth.camera`,
`kitti.synth.textures`) in the same order and precision, without fast-math (no reassociation, no
fused multiply-adds), so integer results (which triangle a pixel sees, cell noise, windows, road
markings) are identical and radiance differs by the last bit of a transcendental at most (numba's
exp/pow against numpy's SIMD ones). Positions and normals are in the world frame W (metres); pixel
arrays are flat, row-major over (v, u).

The kernels are compiled once and cached (``cache=True``): in ``__pycache__`` beside this file, or,
where the package directory cannot be written (a read-only install), under the user's cache
directory (``$XDG_CACHE_HOME/frustal/numba``, default ``~/.cache``); ``NUMBA_CACHE_DIR`` overrides
both. ``FRUSTAL_SYNTH_KERNELS=numpy`` renders with the numpy reference instead.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from kitti.synth.meshes import Mat
from kitti.synth.scene import Road
from kitti.synth.textures import GRAIN


def cache_dir(package_dir: Path, env, writable=lambda p: os.access(p, os.W_OK)) -> str | None:
    """Where numba should cache these kernels: None for numba's own choice (``__pycache__`` beside this
    file, or ``$NUMBA_CACHE_DIR`` when the user set one), else ``<user cache>/frustal/numba`` for a
    package directory that cannot be written (a read-only install)."""
    if env.get("NUMBA_CACHE_DIR"):
        return None
    pyc = package_dir / "__pycache__"
    if writable(package_dir) and (not pyc.exists() or writable(pyc)):
        return None
    base = Path(env.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return str(base / "frustal" / "numba")


_CACHE = cache_dir(Path(__file__).parent, os.environ)
if _CACHE is not None:
    os.environ["NUMBA_CACHE_DIR"] = _CACHE  # read by numba on import

import numba  # noqa: E402  (after the cache directory is chosen: numba reads it on import)

if _CACHE is not None:
    numba.config.CACHE_DIR = _CACHE  # in case numba was imported before this module

# per material: the albedo grain's cell size (-1: none) and amplitude (`textures.GRAIN`)
_GRAIN_SCALE = np.full(len(Mat), -1.0)
_GRAIN_AMP = np.zeros(len(Mat))
for _m, _s, _a in GRAIN:
    _GRAIN_SCALE[_m], _GRAIN_AMP[_m] = _s, _a

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# per-point helpers: inlined into the pixel loops (measured: a call per pixel costs more than the
# helper's work, for the sky and the parts' albedo too)
_jit_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")

F = np.float32
_TEX = 256
_INV_2_32 = np.float32(1.0 / 4294967296.0)
_GROUND, _PAVEMENT, _CURB, _FACADE, _ROOF = int(Mat.GROUND), int(Mat.PAVEMENT), int(Mat.CURB), 3, 4
_FOLIAGE, _TRUNK, _PAINT, _SKIN, _CLOTH, _WALL, _FAR = 5, 6, 9, 14, 15, 17, 18
assert (_FACADE, _ROOF, _FOLIAGE, _TRUNK, _PAINT, _SKIN, _CLOTH, _WALL, _FAR) == (
    Mat.FACADE,
    Mat.ROOF,
    Mat.FOLIAGE,
    Mat.TRUNK,
    Mat.PAINT,
    Mat.SKIN,
    Mat.CLOTH,
    Mat.WALL,
    Mat.FAR,
)


# ---- noise ------------------------------------------------------------------------------------


@_jit
def hash3(ix, iy, iz, seed):
    """`kitti.synth.textures.hash3` of one lattice cell (floats already floored) -> float32 [0, 1)."""
    h = (np.int64(ix) * 73856093) ^ (np.int64(iy) * 19349663) ^ (np.int64(iz) * 83492791)
    h ^= np.int64(seed) * 2654435761
    u = np.uint64(h & 0xFFFFFFFF)
    mask = np.uint64(0xFFFFFFFF)
    u ^= u >> np.uint64(15)
    u = (u * np.uint64(0x85EBCA6B)) & mask
    u ^= u >> np.uint64(13)
    u = (u * np.uint64(0xC2B2AE35)) & mask
    u ^= u >> np.uint64(16)
    return np.float32(u) * _INV_2_32


@_jit
def cell(x, y, z, scale, seed):
    """`cell_noise` at one float32 point: the lattice of `scale` metres (float32 x * (1/scale))."""
    inv = np.float32(1.0 / scale)
    return hash3(np.floor(x * inv), np.floor(y * inv), np.floor(z * inv), seed)


@_jit
def _fma32(a, b, c):
    # a * b + c rounded once to float32 (the float32 product is exact in float64): OpenCV's remap
    # interpolates with fused multiply-adds
    return np.float32(np.float64(a) * np.float64(b) + np.float64(c))


@_jit
def _wrap_tex(x):
    """np.mod(x, float32(256)) without fmod: x / 256, its floor and 256 * floor are exact, so the one
    rounding is the subtraction's, of the same exact value as numpy's fmod-then-add."""
    return x - np.float32(_TEX) * np.floor(x * np.float32(1.0 / _TEX))


@_jit_inline
def vnoise(tex, x, y, scale, seed):
    """`value_noise2` at one point: texture ``seed % 8`` sampled bilinearly with wrap-around, as
    OpenCV's remap does for float32 maps. tex: (8, 256, 256) float32; x, y float32."""
    off = ((seed * 0.61803398875) % 1.0) * _TEX
    mx = np.float32(x) / np.float32(scale) + np.float32(off)
    my = np.float32(y) / np.float32(scale) + np.float32(off * 0.7)
    mx = _wrap_tex(mx)
    my = _wrap_tex(my)
    fx0 = np.floor(mx)
    fy0 = np.floor(my)
    ax = mx - fx0
    ay = my - fy0
    x0 = int(fx0) % _TEX
    y0 = int(fy0) % _TEX
    x1 = (x0 + 1) % _TEX
    y1 = (y0 + 1) % _TEX
    t = tex[seed % 8]
    p00, p01, p10, p11 = t[y0, x0], t[y0, x1], t[y1, x0], t[y1, x1]
    a = _fma32(ax, p01 - p00, p00)
    b = _fma32(ax, p11 - p10, p10)
    return _fma32(ay, b - a, a)


@_jit
def ipow(x, k):
    """`kitti.synth.camera._ipow` of one value (the same products in the same order)."""
    out = x
    have = False
    base = x
    while k:
        if k & 1:
            if have:
                out = out * base
            else:
                out = base
                have = True
        k >>= 1
        if k:
            base = base * base
    return out


@_jit
def _frac(x):
    """np.mod(x, 1.0) without fmod: the same single rounding of the same exact value."""
    return x - np.floor(x)


@_jit
def _pymod(a, b):
    """Python's / numpy's float modulo (the sign of the divisor)."""
    return a % b


# ---- texturing --------------------------------------------------------------------------------

# road_f layout (float64): the scalars of a `Road` the ground texture reads
_R_COS, _R_SIN, _R_TRIGHT, _R_TLEFT, _R_LANEW, _R_DASH, _R_GAP, _R_CENTRE = range(8)
_R_HASCROSS, _R_CS, _R_CW, _R_HASMED, _R_M0, _R_M1, _R_EDGE, _R_PARKR, _R_PARKL = range(8, 17)
_R_SOLID, _R_GROUND, _R_TONE = 17, 18, 19
_GROUND_KIND = {"pavement": 0.0, "grass": 1.0}  # anything else: dirt


def road_params(road: Road, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A road as the kernels take it: (scalars (20,) float64, lanes_same, lanes_opp, tracks) (float64).
    seed: the frame's texture seed (the asphalt's tone is drawn from it, as `ground_surface` does)."""
    f = np.zeros(20, dtype=np.float64)
    f[_R_COS], f[_R_SIN] = np.cos(road.phi), np.sin(road.phi)
    f[_R_TRIGHT], f[_R_TLEFT], f[_R_LANEW] = road.t_right, road.t_left, road.lane_width
    f[_R_DASH], f[_R_GAP], f[_R_CENTRE] = road.dash, road.gap, road.centre_line
    if road.cross is not None:
        f[_R_HASCROSS], f[_R_CS], f[_R_CW] = 1.0, road.cross[0], road.cross[1]
    if road.median is not None:
        f[_R_HASMED], f[_R_M0], f[_R_M1] = 1.0, road.median[0], road.median[1]
    f[_R_EDGE], f[_R_PARKR], f[_R_PARKL] = road.edge_lines, road.parking_right, road.parking_left
    f[_R_SOLID] = len(road.lanes_opp) > 1 or road.kind == "rural"
    f[_R_GROUND] = _GROUND_KIND.get(road.ground, 2.0)
    f[_R_TONE] = np.random.default_rng(seed).uniform(0.07, 0.12)
    arr = [
        np.asarray(a, dtype=np.float64).reshape(-1) for a in (road.lanes_same, road.lanes_opp, road.tracks)
    ]
    return f, arr[0], arr[1], arr[2]


@_jit
def _dashed(s, dash, gap):
    return _pymod(s, dash + gap) < dash


@_jit_inline
def _road_paint(s, t, rf, same, opp, cross):
    """Whether road-frame point (s, t) (float64, metres) of the asphalt is a painted marking: the
    reference's tests, ordered so that the dash pattern (a float modulo) is evaluated only near a lane
    or centre line (same result, a third less time on the asphalt)."""
    hit = False
    if not cross:  # the side street has its crossing's markings only
        hw = 0.07
        near = False  # a lane line
        for j in range(len(same) - 1):
            near |= abs(t - (same[j] + same[j + 1]) / 2) < hw
        for j in range(len(opp) - 1):
            near |= abs(t - (opp[j] + opp[j + 1]) / 2) < hw
        centre = abs(t - rf[_R_CENTRE]) < hw  # False where there is none (NaN)
        if rf[_R_EDGE] > 0:
            inner_r = rf[_R_TRIGHT] + (0.3 + (2.2 if rf[_R_PARKR] > 0 else 0.0))
            inner_l = rf[_R_TLEFT] - (0.3 + (2.2 if rf[_R_PARKL] > 0 else 0.0))
            hit = abs(t - inner_r) < 0.09 or abs(t - inner_l) < 0.09
        if not hit and (near or centre):
            dashed = _dashed(s, rf[_R_DASH], rf[_R_GAP])
            hit = (near and dashed) or (centre and (rf[_R_SOLID] > 0 or dashed))
    if not hit and rf[_R_HASCROSS] > 0:
        cs, cw = rf[_R_CS], rf[_R_CW]
        zebra = (s > cs - cw / 2 - 4.5) and (s < cs - cw / 2 - 1.0) and (_frac(t) < 0.5)
        zebra = zebra and (t > rf[_R_TRIGHT] + 0.3) and (t < rf[_R_TLEFT] - 0.3)
        stop = (abs(s - (cs - cw / 2 - 5.2)) < 0.25) and (t > rf[_R_TRIGHT] + 0.3) and (t < 1.6)
        hit = zebra or stop
    return hit


@_jit
def _facade(px, py, pz, nx, ny, nz, aux):
    """`_windows` at one facade point: (window, u along the wall, bay spacing, floor height, wall)."""
    u = px * -ny + py * nx
    floor_h = F(2.8) + F(0.7) * aux
    spacing = F(2.2) + F(1.6) * _frac(aux * F(7.3))
    win_w = spacing * (F(0.35) + F(0.3) * _frac(aux * F(3.1)))
    fz = pz % floor_h / floor_h
    fu = u % spacing
    wall = abs(nz) < F(0.5)
    window = wall and pz > F(0.9) and fz > F(0.3) and fz < F(0.8) and fu < win_w
    shop = wall and pz < F(3.2) and pz > F(0.3) and _frac(aux * F(13.7)) < F(0.35)
    window = window or (shop and fu < spacing * F(0.85))
    return window, u, spacing, floor_h, wall


@_jit_inline
def _ground_zone(px, py, rf):
    """Road-frame (s, t) (float64, metres) of a ground point, its zone (0 beyond the road, 1 asphalt,
    2 the tram median, which wins over the asphalt) and whether it lies on the side street."""
    s = rf[_R_COS] * px + rf[_R_SIN] * py
    t = -rf[_R_SIN] * px + rf[_R_COS] * py
    on_road = (t >= rf[_R_TRIGHT] - 0.05) and (t <= rf[_R_TLEFT] + 0.05)
    cross = False
    if rf[_R_HASCROSS] > 0:
        cross = abs(s - rf[_R_CS]) < rf[_R_CW] / 2
        on_road = on_road or cross
    if rf[_R_HASMED] > 0 and (t > rf[_R_M0] + 0.3) and (t < rf[_R_M1] - 0.3) and not cross:
        return s, t, 2, cross
    return s, t, (1 if on_road else 0), cross


@_jit_inline
def _ground(px, py, rf, same, opp, tracks, seed, tex):
    """`ground_surface`'s albedo at one point (px, py float32, W frame) -> (r, g, b) float32."""
    s, t, zone, cross = _ground_zone(px, py, rf)
    z0 = np.float32(0.0)
    if zone == 2:
        g = vnoise(tex, px, py, 1.5, seed + 7)
        k = F(0.6) + F(0.8) * g
        r, gg, b = F(0.06) * k, F(0.12) * k, F(0.035) * k
        for tc in tracks:
            if abs(t - tc) < 1.1:
                k2 = F(0.8) + F(0.4) * g
                r, gg, b = F(0.22) * k2, F(0.21) * k2, F(0.2) * k2
            for o in (-0.7175, 0.7175):
                if abs(t - (tc + o)) < 0.04:
                    r, gg, b = F(0.35), F(0.34), F(0.33)
        return r, gg, b
    if zone == 0:
        fine = cell(px, py, z0, 0.07, seed + 1)
        lo = vnoise(tex, px, py, 3.0, seed)
        kind = rf[_R_GROUND]
        if kind == 0.0:
            tile = cell(px, py, z0, 0.5, seed + 2)
            k = F(0.85) + F(0.3) * tile
            return F(0.26) * k, F(0.25) * k, F(0.23) * k
        if kind == 1.0:
            if lo > F(0.7):
                k = F(0.8) + F(0.4) * fine
                return F(0.16) * k, F(0.14) * k, F(0.08) * k
            k = F(0.5) + F(0.8) * lo * (F(0.6) + F(0.8) * fine)
            return F(0.07) * k, F(0.13) * k, F(0.035) * k
        k = F(0.7) + F(0.5) * lo * (F(0.7) + F(0.6) * fine)
        return F(0.20) * k, F(0.16) * k, F(0.11) * k
    # asphalt
    grain = cell(px, py, z0, 0.04, seed + 3)
    patch = vnoise(tex, px, py, 6.0, seed + 4)
    repair = vnoise(tex, px, py, 2.5, seed + 5) > F(0.82)
    tone = np.float32(rf[_R_TONE]) * (F(0.75) + F(0.5) * patch) * (F(0.85) + F(0.3) * grain)
    if repair:
        tone = tone * F(0.7)
    lw = rf[_R_LANEW]
    lane_rel = _pymod(t + lw / 2, lw) - lw / 2
    d = abs(lane_rel) - 0.8
    tone = np.float32(np.float64(tone) * (1.0 - 0.12 * np.exp(-(d * d) / 0.08)))
    r, gg, b = tone, tone * F(1.0), tone * F(1.04)
    paint = _road_paint(s, t, rf, same, opp, cross)
    if paint:
        wear = F(0.6) + F(0.4) * vnoise(tex, px, py, 0.7, seed + 6)
        w = F(0.75) * wear
        r, gg, b = w * F(1.0), w * F(1.0), w * F(0.97)
    for tc in tracks:
        for o in (-0.7175, 0.7175):
            if abs(t - (tc + o)) < 0.04:
                r, gg, b = F(0.30), F(0.29), F(0.28)
    return r, gg, b


@_jit
def _clip01(x):
    return min(max(x, F(0.0)), F(1.0))


@_jit_inline
def _albedo_not_ground(m, c0, c1, c2, aux, px, py, pz, nx, ny, nz, seed, tex, gloss_tab):
    """`surface(want="albedo")` of one hit on anything but the ground -> (r, g, b, gloss) float32.
    m: `Mat` id; c0..c2: the part's colour; aux: its seed; p, n: float32 position and unit normal in W.
    The pixel loops call `_ground` themselves: numba compiles them several times faster than with
    the ground's body inlined into one branch of this function."""
    if m == _FACADE:
        return _facade_albedo(c0, c1, c2, aux, px, py, pz, nx, ny, nz, seed, tex, gloss_tab[m])
    return _part_albedo(m, c0, c1, c2, px, py, pz, seed, gloss_tab[m])


@_jit_inline
def _facade_albedo(c0, c1, c2, aux, px, py, pz, nx, ny, nz, seed, tex, gloss):
    """A facade's albedo and gloss: grime, windows (some lit) and roofs."""
    window, u, spacing, floor_h, wall = _facade(px, py, pz, nx, ny, nz, aux)
    grime = F(0.8) + F(0.3) * vnoise(tex, u, pz, 2.0, seed + 13)
    r, g, b = c0 * grime, c1 * grime, c2 * grime
    if window:
        lit = hash3(np.floor(u / spacing), np.floor(pz / floor_h), np.floor(aux * F(1000.0)), seed)
        if lit < F(0.15):
            r, g, b = F(0.10), F(0.09), F(0.07)
        else:
            r, g, b = F(0.025), F(0.03), F(0.035)
        gloss = F(0.85)
    elif not wall:  # roof
        r, g, b = F(0.2), F(0.2), F(0.21)
    return _clip01(r), _clip01(g), _clip01(b), gloss


@_jit_inline
def _part_albedo(m, r, g, b, px, py, pz, seed, gloss):
    """The albedo of the other materials: cell-noise grain, paving joints, leaves, cloth and skin."""
    if m == _FOLIAGE:
        n1 = cell(px, py, pz, 0.12, seed + 21)
        n2 = cell(px, py, pz, 0.45, seed + 22)
        k = F(0.35) + F(0.9) * n1 * (F(0.5) + F(0.7) * n2)
        if n2 > F(0.85):
            r, g, b = r * (k * F(1.6)), g * (k * F(1.3)), b * (k * F(0.8))
        else:
            r, g, b = r * (k * F(1.0)), g * (k * F(1.0)), b * (k * F(1.0))
    elif m == _CLOTH or m == _SKIN:
        k = F(0.88) + F(0.24) * cell(px, py, pz, 0.04, seed + 23)
        r, g, b = r * k, g * k, b * k
    else:
        scale, amp = _GRAIN_SCALE[m], _GRAIN_AMP[m]
        if scale > 0:
            k = np.float32(1 - amp / 2) + np.float32(amp) * cell(px, py, pz, scale, seed + m)
            if m == _PAVEMENT:
                sc = np.float32(scale)
                if px % sc < F(0.02) or py % sc < F(0.02):
                    k = k * F(0.6)
            r, g, b = r * k, g * k, b * k
    return _clip01(r), _clip01(g), _clip01(b), gloss


@_jit
def albedo_points(mat, colour, aux, p, n, rf, same, opp, tracks, seed, tex, gloss_tab):
    """(albedo (N,3), gloss (N,)) float32 of N hits: `surface(want="albedo")` point by point."""
    out = np.empty((len(mat), 3), dtype=np.float32)
    gl = np.empty(len(mat), dtype=np.float32)
    for i in range(len(mat)):
        if mat[i] == _GROUND:
            r, g, b = _ground(p[i, 0], p[i, 1], rf, same, opp, tracks, seed, tex)
            r, g, b, gloss = _clip01(r), _clip01(g), _clip01(b), gloss_tab[_GROUND]
        else:
            r, g, b, gloss = _albedo_not_ground(
                mat[i], colour[i, 0], colour[i, 1], colour[i, 2], aux[i],
                p[i, 0], p[i, 1], p[i, 2], n[i, 0], n[i, 1], n[i, 2], seed, tex, gloss_tab,
            )  # fmt: skip
        out[i, 0], out[i, 1], out[i, 2], gl[i] = r, g, b, gloss
    return out, gl


# ---- sky --------------------------------------------------------------------------------------

# light layout (float64): sun_dir, sun_rgb, sky_zenith, sky_horizon (3 each), ambient, exposure, haze,
# overcast
_L_SUN, _L_SUNRGB, _L_ZEN, _L_HOR, _L_AMB, _L_EXP, _L_HAZE, _L_OVER = 0, 3, 6, 9, 12, 13, 14, 15


def light_params(light) -> np.ndarray:
    """A `Lighting` as the kernels take it: (16,) float64 (see the _L_ offsets)."""
    return np.array(
        [
            *light.sun_dir,
            *light.sun_rgb,
            *light.sky_zenith,
            *light.sky_horizon,
            light.ambient,
            light.exposure,
            light.haze,
            float(light.overcast),
        ],
        dtype=np.float64,
    )


@_jit_inline
def sky_at(d0, d1, d2, lp, seed, tex):
    """`kitti.synth.camera.sky_colour` (with clouds) of one unit view direction -> (r, g, b)."""
    el = min(max(d2, F(-0.2)), F(1.0))
    t = F(1.0) - np.exp(-max(el, F(0.0)) * F(5.0))
    s0, s1, s2 = np.float32(lp[_L_SUN]), np.float32(lp[_L_SUN + 1]), np.float32(lp[_L_SUN + 2])
    cs = min(max(d0 * s0 + d1 * s1 + d2 * s2, F(0.0)), F(1.0))
    c8 = ipow(cs, 8)
    sk = F(0.25) * c8 + F(1.5) * ipow(c8, 25)
    k = F(1000.0) / max(el, F(0.02))
    x, y = d0 * k, d1 * k
    n1 = vnoise(tex, x, y, 400.0, seed)
    n2 = vnoise(tex, x, y, 120.0, seed + 1)
    thr = F(0.2) if lp[_L_OVER] > 0 else F(0.55)
    cov = min(max((F(0.6) * n1 + F(0.4) * n2 - thr) * F(3.0), F(0.0)), F(1.0))
    cl = F(0.8) + F(0.3) * n2
    # three scalars, not a small array: an allocation a sky pixel cost more than its shading
    return (
        _sky_channel(lp, 0, t, sk, F(0.95) * cl, cov),
        _sky_channel(lp, 1, t, sk, F(0.95) * cl, cov),
        _sky_channel(lp, 2, t, sk, F(0.97) * cl, cov),
    )


@_jit_inline
def _sky_channel(lp, c, t, sk, cloud, cov):
    """One colour channel of `sky_at`: the horizon -> zenith blend, the sun's glow, the clouds."""
    hz = np.float32(lp[_L_HOR + c])
    zn = np.float32(lp[_L_ZEN + c])
    v = hz * (F(1.0) - t) + zn * t
    v += np.float32(lp[_L_SUNRGB + c]) * sk
    return v * (F(1.0) - cov) + cloud * cov


@_jit
def sky_points(d, lp, seed, tex):
    """(N,3) float32 sky radiance of N unit view directions in W (`sky_colour` point by point)."""
    out = np.empty((len(d), 3), dtype=np.float32)
    for i in range(len(d)):
        out[i, 0], out[i, 1], out[i, 2] = sky_at(d[i, 0], d[i, 1], d[i, 2], lp, seed, tex)
    return out


@_jit
def value_noise_points(x, y, scale, seed, tex):
    """(N,) `value_noise2` of float32 coordinates point by point."""
    out = np.empty(len(x), dtype=np.float32)
    for i in range(len(x)):
        out[i] = vnoise(tex, x[i], y[i], scale, seed)
    return out


# ---- the camera's passes ----------------------------------------------------------------------


@_jit
def normals(vertices, faces):
    """`kitti.synth.camera._normals`: unit face normals (F,3) and area-weighted unit vertex normals
    (V,3), float32, of vertices (V,3) float64 and faces (F,3) (the same float64 sums in the same order:
    np.cross's products, bincount's face order a vertex slot at a time, the norm's (x0² + x1²) + x2²)."""
    nf, nv = len(faces), len(vertices)
    fn = np.empty((nf, 3))
    for i in range(nf):
        i0, i1, i2 = faces[i, 0], faces[i, 1], faces[i, 2]
        a0 = vertices[i1, 0] - vertices[i0, 0]
        a1 = vertices[i1, 1] - vertices[i0, 1]
        a2 = vertices[i1, 2] - vertices[i0, 2]
        b0 = vertices[i2, 0] - vertices[i0, 0]
        b1 = vertices[i2, 1] - vertices[i0, 1]
        b2 = vertices[i2, 2] - vertices[i0, 2]
        fn[i, 0] = a1 * b2 - a2 * b1
        fn[i, 1] = a2 * b0 - a0 * b2
        fn[i, 2] = a0 * b1 - a1 * b0
    vn = np.zeros((nv, 3))
    part = np.empty((nv, 3))
    for k in range(3):  # the reference adds one bincount a vertex slot of the faces
        part[:] = 0.0
        for i in range(nf):
            j = faces[i, k]
            for c in range(3):
                part[j, c] += fn[i, c]
        for j in range(nv):
            for c in range(3):
                vn[j, c] += part[j, c]
    return _unit_rows(fn), _unit_rows(vn)


@_jit
def _unit_rows(x):
    """(N,3) float64 rows divided by max(their norm, 1e-12), as float32."""
    out = np.empty((len(x), 3), dtype=np.float32)
    for i in range(len(x)):
        ln = max(np.sqrt((x[i, 0] * x[i, 0] + x[i, 1] * x[i, 1]) + x[i, 2] * x[i, 2]), 1e-12)
        for c in range(3):
            out[i, c] = x[i, c] / ln
    return out


@_jit
def surface_hash(fn, off, mat, inst, colour):
    """`kitti.synth.camera._surface_hash` of unit face normals fn (F,3) float32 and plane offsets off
    (F,) float64: (F,) int64, equal for the triangles of one flat surface (rounded plane, material,
    instance and colour)."""
    h = np.empty(len(fn), dtype=np.int64)
    for i in range(len(fn)):
        x = np.int64(0)
        for c in range(3):
            x = x * 1000003 + np.int64(np.rint(fn[i, c] * F(2000.0)))
        x = x * 1000003 + np.int64(np.rint(off[i] * 200.0))
        x = x * 1000003 + np.int64(mat[i])
        x = x * 1000003 + np.int64(inst[i])
        for c in range(3):
            x = x * 1000003 + np.int64(np.rint(colour[i, c] * F(255.0)))
        h[i] = x
    return h


@_jit
def fill_primary(W, H, ct, cprim, cuv, surface, smooth_f, fn, off, dirs_W, o64, t, tri, uv):
    """`_cast_primary` after the coarse cast: fill t (H*W,) float32, tri (H*W,) int64 and uv (H*W,2)
    from the coarse hits (ct, cprim (-1 = miss), cuv over the 2x-subsampled grid), intersect the
    pixels whose four coarse neighbours see one flat surface (triangles of equal `surface_hash`,
    `surface`) with its plane, and return the flat indices of the pixels left to cast (ascending)."""
    Hc, Wc = (H + 1) // 2, (W + 1) // 2
    # a coarse pixel's kind: 0 a flat surface (key: its hash), 1 sky, 2 a smooth part (never equal to
    # a neighbour: its pixels are cast exactly)
    kind = np.empty(Hc * Wc, dtype=np.int8)
    key = np.zeros(Hc * Wc, dtype=np.int64)
    for c in range(Hc * Wc):
        p = cprim[c]
        if p < 0:
            kind[c] = 1
        elif smooth_f[p]:
            kind[c] = 2
        else:
            kind[c] = 0
            key[c] = surface[p]
    rest = np.empty(W * H, dtype=np.int64)
    nrest = 0
    for v in range(H):
        r0 = v // 2
        r1 = min((v + 1) // 2, Hc - 1)
        for u in range(W):
            i = v * W + u
            c0 = u // 2
            c1 = min((u + 1) // 2, Wc - 1)
            uv[i, 0] = 0.0
            uv[i, 1] = 0.0
            if v % 2 == 0 and u % 2 == 0:
                c = r0 * Wc + c0
                tri[i] = cprim[c]
                t[i] = ct[c] if cprim[c] >= 0 else np.inf
                uv[i, 0] = cuv[c, 0]
                uv[i, 1] = cuv[c, 1]
                continue
            a, b, d, e = r0 * Wc + c0, r0 * Wc + c1, r1 * Wc + c0, r1 * Wc + c1
            k0 = kind[a]
            same = k0 != 2 and k0 == kind[b] and k0 == kind[d] and k0 == kind[e]
            if same and k0 == 0:
                same = key[a] == key[b] and key[a] == key[d] and key[a] == key[e]
            if same:
                if k0 == 0:
                    f = cprim[a]
                    n0, n1, n2 = fn[f, 0], fn[f, 1], fn[f, 2]
                    denom = n0 * dirs_W[i, 0] + n1 * dirs_W[i, 1] + n2 * dirs_W[i, 2]
                    if not abs(denom) > F(1e-9):
                        denom = F(1e-9)
                    tt = (off[f] - (n0 * o64[0] + n1 * o64[1] + n2 * o64[2])) / denom
                    t[i] = np.float32(tt)
                    tri[i] = f
                else:
                    t[i] = np.inf
                    tri[i] = -1
            else:
                rest[nrest] = i
                nrest += 1
    return rest[:nrest]


@_jit
def fill_rest(rest, rt, rp, ruv, t, tri, uv):
    """Scatter the exact casts of `rest` into t, tri (-1 and inf where the ray missed) and uv."""
    for j in range(len(rest)):
        i = rest[j]
        if np.isfinite(rt[j]):
            t[i] = rt[j]
            tri[i] = rp[j]
        else:
            t[i] = np.inf
            tri[i] = -1
        uv[i, 0] = ruv[j, 0]
        uv[i, 1] = ruv[j, 1]


@_jit
def hit_geometry(
    t, tri, uv, origin_W, dirs_W, dirs_unit, fn, vn, faces, smooth_f, inst_f, sun, p, nrm, facing
):
    """Per pixel of (H*W,): hit point p (W, float32), its shading normal nrm (flat, or the vertex
    normals interpolated on smooth parts; turned to face the camera), facing = -|n . view|.
    Returns (instance (H*W,) int32 (0 for sky), depth (H*W,) float32 (inf for sky), ndl (H*W,) the
    sun's clipped cosine)."""
    n = len(t)
    inst = np.zeros(n, dtype=np.int32)
    depth = np.full(n, np.inf, dtype=np.float32)
    ndl = np.zeros(n, dtype=np.float32)
    s0, s1, s2 = sun[0], sun[1], sun[2]
    for i in range(n):
        f = tri[i]
        if f < 0:
            continue
        th = t[i]
        depth[i] = th
        inst[i] = inst_f[f]
        for c in range(3):
            p[i, c] = origin_W[c] + th * dirs_W[i, c]
        n0, n1, n2 = fn[f, 0], fn[f, 1], fn[f, 2]
        if smooth_f[f]:
            a, b = uv[i, 0], uv[i, 1]
            b0 = F(1.0) - a - b
            i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
            n0 = vn[i0, 0] * b0 + vn[i1, 0] * a + vn[i2, 0] * b
            n1 = vn[i0, 1] * b0 + vn[i1, 1] * a + vn[i2, 1] * b
            n2 = vn[i0, 2] * b0 + vn[i1, 2] * a + vn[i2, 2] * b
            ln = max(np.sqrt(n0 * n0 + n1 * n1 + n2 * n2), F(1e-9))
            n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
        fc = n0 * dirs_unit[i, 0] + n1 * dirs_unit[i, 1] + n2 * dirs_unit[i, 2]
        if fc > 0:
            n0, n1, n2 = n0 * F(-1.0), n1 * F(-1.0), n2 * F(-1.0)
        facing[i] = -abs(fc)
        nrm[i, 0], nrm[i, 1], nrm[i, 2] = n0, n1, n2
        ndl[i] = min(max(n0 * s0 + n1 * s1 + n2 * s2, F(0.0)), F(1.0))
    return inst, depth, ndl


@_jit
def shadow_rays(tri, ndl, p, nrm, W, ss, R, T, sun):
    """Shadow rays of the hit pixels on every ss-th row and column that face the sun: (pixel (K,)
    int64, rays (K,6) float32 in the velodyne frame: origins 3 cm off the surface, then the sun's
    direction sun (3,))."""
    n = len(tri)
    H = n // W
    pix = np.empty(-(-H // ss) * -(-W // ss), dtype=np.int64)
    k = 0
    for v in range(0, H, ss):  # the grid's pixels only: no division a pixel
        for i in range(v * W, (v + 1) * W, ss):
            if tri[i] >= 0 and ndl[i] > 0:
                pix[k] = i
                k += 1
    rays = np.empty((k, 6), dtype=np.float32)
    off = F(0.03)
    for j in range(k):
        i = pix[j]
        q0 = p[i, 0] + off * nrm[i, 0]
        q1 = p[i, 1] + off * nrm[i, 1]
        q2 = p[i, 2] + off * nrm[i, 2]
        for c in range(3):
            rays[j, c] = q0 * R[c, 0] + q1 * R[c, 1] + q2 * R[c, 2] + T[c]
            rays[j, 3 + c] = sun[c]
    return pix[:k], rays


@_jit
def shadow_grid(pix, occluded, tri, W, H, ss):
    """The sun's visibility on the ss-subsampled grid (lit (Hs,Ws) float32: 1 where a shadow ray got
    through) and the weights of the grid pixels that could cast (hits)."""
    Hs, Ws = -(-H // ss), -(-W // ss)
    lit = np.zeros((Hs, Ws), dtype=np.float32)
    w = np.zeros((Hs, Ws), dtype=np.float32)
    for v in range(0, H, ss):
        for u in range(0, W, ss):
            if tri[v * W + u] >= 0:
                w[v // ss, u // ss] = 1.0
    for j in range(len(pix)):
        if not occluded[j]:
            i = pix[j]
            lit[(i // W) // ss, (i % W) // ss] = 1.0
    return lit, w


@_jit
def shade(
    tri, t, p, nrm, facing, ndl, up, upw, shadow_mode,
    mat_f, colour_f, aux_f, dirs_unit, ray_len, lp, rf, same, opp, tracks, seed, tex, gloss_tab,
    vignette, tint, lut, img,
):  # fmt: skip
    """Radiance of every pixel through the camera's exposure, vignetting, white balance and tone
    curve: img (H*W,3) float32 tone-mapped, before blur and noise. Hits: albedo, sky and sun light
    (shadow_mode 0: lit everywhere; 1: the upsampled shadow-ray visibility up / upw), glossy sky
    reflections, aerial haze. Misses: the sky with clouds (seed + 3)."""
    sun = np.empty(3, dtype=np.float32)
    srgb = np.empty(3, dtype=np.float32)
    zen = np.empty(3, dtype=np.float32)
    hor = np.empty(3, dtype=np.float32)
    amb = np.empty(3, dtype=np.float32)
    for c in range(3):
        sun[c] = lp[_L_SUN + c]
        srgb[c] = lp[_L_SUNRGB + c]
        zen[c] = lp[_L_ZEN + c]
        hor[c] = lp[_L_HOR + c]
        amb[c] = zen[c] * F(0.5) + hor[c] * F(0.5)
    ambient = np.float32(lp[_L_AMB])
    expo = np.float32(lp[_L_EXP])
    haze = np.float32(-lp[_L_HAZE])
    sun_k = F(0.35) if lp[_L_OVER] > 0 else F(1.0)
    s0, s1, s2 = sun[0], sun[1], sun[2]
    # per-channel constants and the pixel's colour as scalars, not small arrays (kept in registers)
    g0, g1, g2 = srgb[0], srgb[1], srgb[2]
    z0, z1, z2 = zen[0], zen[1], zen[2]
    h0, h1, h2 = hor[0], hor[1], hor[2]
    a0, a1, a2 = amb[0], amb[1], amb[2]
    for i in range(len(tri)):
        f = tri[i]
        if f < 0:
            c0, c1, c2 = sky_at(dirs_unit[i, 0], dirs_unit[i, 1], dirs_unit[i, 2], lp, seed + 3, tex)
        else:
            n0, n1, n2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
            m = mat_f[f]
            if m == _GROUND:
                r, g, b = _ground(p[i, 0], p[i, 1], rf, same, opp, tracks, seed, tex)
                r, g, b, gloss = _clip01(r), _clip01(g), _clip01(b), gloss_tab[_GROUND]
            else:
                r, g, b, gloss = _albedo_not_ground(
                    m, colour_f[f, 0], colour_f[f, 1], colour_f[f, 2], aux_f[f],
                    p[i, 0], p[i, 1], p[i, 2], n0, n1, n2, seed, tex, gloss_tab,
                )  # fmt: skip
            sh = F(1.0)
            if shadow_mode == 1:
                sh = F(0.0)
                if ndl[i] > 0:
                    sh = min(max(up[i] / max(upw[i], F(1e-3)), F(0.0)), F(1.0))
            la = ambient * (F(0.55) + F(0.45) * n2)
            lb = F(0.08) * (F(0.5) - F(0.5) * n2)
            ls = ndl[i] * sh * sun_k
            c0 = r * (la * a0 + lb + ls * g0)
            c1 = g * (la * a1 + lb + ls * g1)
            c2 = b * (la * a2 + lb + ls * g2)
            if gloss > 0:
                cos = min(max(-facing[i], F(0.0)), F(1.0))
                d0, d1, d2 = dirs_unit[i, 0], dirs_unit[i, 1], dirs_unit[i, 2]
                k2 = F(2.0) * cos
                q0, q1, q2 = d0 + k2 * n0, d1 + k2 * n1, d2 + k2 * n2
                fres = F(0.04) + F(0.96) * ipow(F(1.0) - cos, 5)
                tz = min(max(q2 * F(2.5), F(0.0)), F(1.0))
                cs = min(max(q0 * s0 + q1 * s1 + q2 * s2, F(0.0)), F(1.0))
                spec = ipow(cs, 80) * sh * F(4.0)
                kg = gloss * (fres + F(0.1) * gloss)
                ks = gloss * spec
                c0 += kg * _sky_env(q2, h0, z0, tz) + ks * g0
                c1 += kg * _sky_env(q2, h1, z1, tz) + ks * g1
                c2 += kg * _sky_env(q2, h2, z2, tz) + ks * g2
            th = np.exp(haze * (t[i] * ray_len[i]))
            c0 = c0 * th + (h0 * F(0.9)) * (F(1.0) - th)
            c1 = c1 * th + (h1 * F(0.9)) * (F(1.0) - th)
            c2 = c2 * th + (h2 * F(0.9)) * (F(1.0) - th)
        vk = vignette[i] * expo
        img[i, 0] = _tone(c0, vk, tint[0], lut)
        img[i, 1] = _tone(c1, vk, tint[1], lut)
        img[i, 2] = _tone(c2, vk, tint[2], lut)


@_jit_inline
def _sky_env(q2, hor, zen, tz):
    """The sky a glossy surface reflects in one channel: horizon -> zenith by the reflected ray's
    elevation, dark ground below the horizon."""
    return F(0.08) if q2 < 0 else hor + (zen - hor) * tz


@_jit_inline
def _tone(x, vk, tint, lut):
    """One channel's radiance through exposure x vignetting (vk), white balance and the tone LUT."""
    x = x * vk * tint * F(1024.0)
    x = min(max(x, F(0.0)), F(4095.0))
    return lut[np.int32(x)]


@_jit
def finish(img, noise, oy, ox):
    """(H,W,3) uint8 of a tone-mapped (H,W,3) float32 image plus the window (oy, ox) of the fixed
    sensor-noise tile times 0.012, rounded and clipped. Row by row over contiguous (W*3,) runs: the
    inner loop vectorises."""
    H, W = img.shape[0], img.shape[1]
    n = W * 3
    src = img.reshape(H, n)
    tile = noise.reshape(noise.shape[0], noise.shape[1] * 3)
    out = np.empty((H, W, 3), dtype=np.uint8)
    dst = out.reshape(H, n)
    for v in range(H):
        a = src[v]
        b = tile[oy + v, ox * 3 : ox * 3 + n]
        o = dst[v]
        for k in range(n):
            x = a[k] + b[k] * F(0.012)
            x = min(max(x * F(255.0) + F(0.5), F(0.0)), F(255.0))
            o[k] = np.uint8(x)
    return out


# ---- LiDAR ------------------------------------------------------------------------------------


@_jit_inline
def _ground_reflectance(px, py, rf, same, opp, tracks, seed, tex):
    """`ground_surface`'s LiDAR reflectance at one point (float32)."""
    s, t, zone, cross = _ground_zone(px, py, rf)
    z0 = np.float32(0.0)
    if zone == 2:
        out = F(0.42)
        for tc in tracks:
            if abs(t - tc) < 1.1:
                out = F(0.3)
            for o in (-0.7175, 0.7175):
                if abs(t - (tc + o)) < 0.04:
                    out = F(0.55)
        return out
    if zone == 0:
        r_off = 0.30 if rf[_R_GROUND] == 0.0 else (0.34 if rf[_R_GROUND] == 1.0 else 0.3)
        return np.float32(r_off) * (F(0.8) + F(0.4) * cell(px, py, z0, 0.07, seed + 1))
    out = F(0.18) * (F(0.8) + F(0.4) * cell(px, py, z0, 0.04, seed + 3))
    if _road_paint(s, t, rf, same, opp, cross):
        out = F(0.55) + F(0.2) * (F(0.6) + F(0.4) * vnoise(tex, px, py, 0.7, seed + 6))
    for tc in tracks:
        for o in (-0.7175, 0.7175):
            if abs(t - (tc + o)) < 0.04:
                out = F(0.5)
    return out


@_jit
def lidar_surface(t, prim, normals, dirs, laser, R, T, mesh_f, rf, same, opp, tracks, seed, tex, sensor):
    """The returns of a scan (t (R,) float32 ranges, prim (R,) uint32, normals (R,3), unit directions
    dirs (R,3) in the velodyne frame, laser (R,) their laser) as `lidar.scan`'s numpy reference makes
    them: the rays within [min_range, max_range] (K), with (range (K,), triangle (K,) int64, unit
    direction (K,3), |cos incidence| (K,), reflectance (K,) as `surface(want="reflectance")`, material
    (K,) uint8, received power (K,), the laser's range bias (K,) and the paint's tilt (K,) radians).

    R, T: float32 rotation and translation W <- velodyne. mesh_f: (mat (F,), colour (F,3), aux (F,),
    REFLECTANCE). sensor: (bias (64,) float32, min_range, max_range, power_range, paint_tilt)."""
    mat_f, colour_f, aux_f, refl_tab = mesh_f
    bias, min_range, max_range, power_range, paint_tilt = sensor
    lo, hi, pr, ptilt = np.float32(min_range), np.float32(max_range), np.float32(power_range), F(paint_tilt)
    k = 0
    idx = np.empty(len(t), dtype=np.int64)
    for i in range(len(t)):
        if np.isfinite(t[i]) and t[i] <= hi and t[i] >= lo:
            idx[k] = i
            k += 1
    r = np.empty(k, dtype=np.float32)
    tri = np.empty(k, dtype=np.int64)
    di = np.empty((k, 3), dtype=np.float32)
    cos_inc = np.empty(k, dtype=np.float32)
    refl = np.empty(k, dtype=np.float32)
    mat = np.empty(k, dtype=np.uint8)
    power = np.empty(k, dtype=np.float32)
    lbias = np.empty(k, dtype=np.float32)
    tilt = np.zeros(k, dtype=np.float32)
    for j in range(k):
        i = idx[j]
        rr = t[i]
        f = np.int64(prim[i])
        r[j], tri[j] = rr, f
        d0, d1, d2 = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        n0, n1, n2 = normals[i, 0], normals[i, 1], normals[i, 2]
        di[j, 0], di[j, 1], di[j, 2] = d0, d1, d2
        ci = abs(n0 * d0 + n1 * d1 + n2 * d2)
        cos_inc[j] = ci
        q0, q1, q2 = d0 * rr, d1 * rr, d2 * rr
        px = q0 * R[0, 0] + q1 * R[0, 1] + q2 * R[0, 2] + T[0]
        py = q0 * R[1, 0] + q1 * R[1, 1] + q2 * R[1, 2] + T[1]
        pz = q0 * R[2, 0] + q1 * R[2, 1] + q2 * R[2, 2] + T[2]
        m = mat_f[f]
        mat[j] = m
        v = np.float32(refl_tab[m]) * (F(0.85) + F(0.3) * cell(px, py, pz, 0.05, seed + 11))
        if m == _GROUND:
            v = _ground_reflectance(px, py, rf, same, opp, tracks, seed, tex)
        elif m == _FOLIAGE:
            v = v * (F(0.7) + F(0.6) * cell(px, py, pz, 0.2, seed + 12))
        elif m == _FACADE:
            wx = n0 * R[0, 0] + n1 * R[0, 1] + n2 * R[0, 2]
            wy = n0 * R[1, 0] + n1 * R[1, 1] + n2 * R[1, 2]
            wz = n0 * R[2, 0] + n1 * R[2, 1] + n2 * R[2, 2]
            if _facade(px, py, pz, wx, wy, wz, aux_f[f])[0]:
                v = F(0.08)
        elif m == _PAINT:
            mean = (colour_f[f, 0] + colour_f[f, 1] + colour_f[f, 2]) / F(3.0)
            v = F(0.15) + F(0.35) * mean
            # a car body is curved where the mesh is flat: its normal turns patch by patch
            tilt[j] = ptilt * cell(px, py, pz, 0.25, seed + 31)
        v = _clip01(v)
        refl[j] = v
        rq = rr / pr
        power[j] = v * ci / (F(1.0) + rq * rq)
        lbias[j] = bias[laser[i]]
    return r, tri, di, cos_inc, refl, mat, power, lbias, tilt


@_jit
def lidar_points(di, r2, inten, keep, tri, inst_f):
    """The kept returns of a scan as points (N,4) float32 (x, y, z = unit direction di (K,3) x range r2
    (K,), intensity) in the velodyne frame and the instance (N,) int32 of the triangle each one hit."""
    n = 0
    for j in range(len(keep)):
        n += keep[j]
    pts = np.empty((n, 4), dtype=np.float32)
    inst = np.empty(n, dtype=np.int32)
    k = 0
    for j in range(len(keep)):
        if keep[j]:
            for c in range(3):
                pts[k, c] = di[j, c] * r2[j]
            pts[k, 3] = inten[j]
            inst[k] = inst_f[tri[j]]
            k += 1
    return pts, inst


# ---- labels -----------------------------------------------------------------------------------


@_jit
def rect_points(points, R, T):
    """(N,3) float64 rect-frame positions of velodyne points (N,>=3) float32: R p + T (R (3,3), T (3,)
    float64) with `kitti.synth.camera.transform`'s float64 sums, which numpy's einsum adds as
    (x R_i0 + z R_i2) + y R_i1."""
    out = np.empty((len(points), 3))
    for n in range(len(points)):
        x, y, z = np.float64(points[n, 0]), np.float64(points[n, 1]), np.float64(points[n, 2])
        for i in range(3):
            out[n, i] = ((x * R[i, 0] + z * R[i, 2]) + y * R[i, 1]) + T[i]
    return out


@_jit
def count_in_box(pts, h, w, l, loc, c, s):
    """How many rect-frame points (N,3) float64 lie in one KITTI box: `labels.points_in_box`'s test
    (the same float64 operations) over every point. h, w, l: metres; loc: its bottom centre (3,);
    c, s: cos and sin of rotation_y."""
    k = 0
    hl, hw = l / 2, w / 2
    for i in range(len(pts)):
        d0 = pts[i, 0] - loc[0]
        d1 = pts[i, 1] - loc[1]
        d2 = pts[i, 2] - loc[2]
        # no short-circuit: the loop vectorises
        k += (d1 <= 0) & (d1 >= -h) & (abs(c * d0 - s * d2) <= hl) & (abs(s * d0 + c * d2) <= hw)
    return k


@_jit
def instance_stats(instance, minlength):
    """Pixel counts and boxes of the instance ids of an (H,W) int32 map of ids >= 0: (counts (n,)
    int64 as np.bincount(instance.ravel(), minlength) counts them, boxes (n, 4) int64 [u_min, v_min,
    u_max, v_max], -1 where an id has no pixel)."""
    n = minlength
    for v in range(instance.shape[0]):
        for u in range(instance.shape[1]):
            n = max(n, instance[v, u] + 1)
    counts = np.zeros(n, dtype=np.int64)
    out = np.full((n, 4), -1, dtype=np.int64)
    for v in range(instance.shape[0]):
        for u in range(instance.shape[1]):
            k = instance[v, u]
            counts[k] += 1
            if out[k, 0] < 0:
                out[k, 0], out[k, 1], out[k, 2], out[k, 3] = u, v, u, v
            else:
                out[k, 0] = min(out[k, 0], u)
                out[k, 2] = max(out[k, 2], u)
                out[k, 3] = v
    return counts, out


@_jit
def object_vertices(faces):
    """np.unique(faces) (the vertices an object's faces (F,3) use, ascending) and the faces in indices
    into it (np.searchsorted of them), without a sort: the ids marked on their [min, max] range."""
    lo, hi = faces.min(), faces.max()
    rank = np.full(hi - lo + 1, -1, dtype=np.int64)
    for i in range(faces.shape[0]):
        for j in range(faces.shape[1]):
            rank[faces[i, j] - lo] = 0
    n = 0
    for k in range(len(rank)):
        if rank[k] == 0:
            rank[k] = n
            n += 1
    vid = np.empty(n, dtype=np.int64)
    for k in range(len(rank)):
        if rank[k] >= 0:
            vid[rank[k]] = lo + k
    local = np.empty(faces.shape, dtype=np.int64)
    for i in range(faces.shape[0]):
        for j in range(faces.shape[1]):
            local[i, j] = rank[faces[i, j] - lo]
    return vid, local
