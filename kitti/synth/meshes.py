"""Triangle soup for a synthetic scene: unit trimesh primitives instanced with numpy, materials, and the
class-typical object meshes (car = body + cabin + wheels, cyclist = rider + bike, ...).

Frames: an object is built in its **local frame** (x forward along its length, y to its left, z up,
origin at the bottom centre, metres); `MeshBuilder` collects parts already placed in the **world
frame** W of the scene (x forward = rectified camera z, y left = -rect x, z up, ground at z = 0).

trimesh makes each unit primitive once per process (a box, cylinders, an icosphere, a cone); every
part of every frame is then a scaled, rotated, translated copy, which keeps frame building to a few
milliseconds and the triangle count low (an Embree scene of ~10-30k triangles).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import cache

import numpy as np


class Mat(IntEnum):
    """Surface materials. The camera shader and the LiDAR intensity model both switch on these."""

    GROUND = 0  # procedural: asphalt / pavement / grass by the road-frame position
    PAVEMENT = 1  # sidewalk top, tiled
    CURB = 2
    FACADE = 3  # building walls with procedural windows
    ROOF = 4
    FOLIAGE = 5
    TRUNK = 6
    METAL = 7  # poles, guard rails, bike frames
    SIGN = 8  # retro-reflective plates
    PAINT = 9  # vehicle body paint (glossy)
    GLASS = 10
    TYRE = 11
    PLATE = 12  # licence plates, reflectors (retro-reflective)
    LIGHT = 13  # head / tail lights
    SKIN = 14
    CLOTH = 15
    DARK = 16  # bumpers, grilles, chassis, bogies
    WALL = 17  # garden walls, fences, benches
    FAR = 18  # distant background silhouettes (hills, tree lines)


# Base LiDAR reflectance per material (fraction, before incidence and range terms). Retro-reflective
# plates and signs are the strongest returns, glass and tyres the weakest (as in real scans).
REFLECTANCE = np.array(
    [
        0.22,
        0.30,
        0.30,
        0.30,
        0.25,
        0.40,
        0.30,
        0.45,
        0.95,
        0.35,
        0.06,
        0.05,
        0.95,
        0.80,
        0.30,
        0.28,
        0.12,
        0.30,
        0.30,
    ],
    dtype=np.float32,
)
# Glossiness for the camera shader's sky reflection (0 = matte).
GLOSS = np.array(
    [0.0, 0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.3, 0.2, 0.45, 0.55, 0.05, 0.2, 0.3, 0.05, 0.0, 0.1, 0.0, 0.0],
    dtype=np.float32,
)
# Materials whose normals are smoothed across triangles in the camera shader (round things).
SMOOTH = np.zeros(len(Mat), dtype=bool)
SMOOTH[[Mat.FOLIAGE, Mat.TRUNK, Mat.SKIN, Mat.TYRE]] = True


@cache
def _templates() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Unit primitives (vertices (V,3) float64, faces (F,3) int64), made once with trimesh.

    box: [-0.5,0.5]^3. cyl / cyl6: radius 0.5, z in [-0.5,0.5] (12 / 6 sections). sphere: icosphere
    radius 0.5 (80 faces). cone: base radius 0.5 at z=0, apex at z=1.
    """
    import trimesh

    out = {
        "box": trimesh.creation.box(extents=(1.0, 1.0, 1.0)),
        "cyl": trimesh.creation.cylinder(radius=0.5, height=1.0, sections=12),
        "cyl6": trimesh.creation.cylinder(radius=0.5, height=1.0, sections=6),
        "sphere": trimesh.creation.icosphere(subdivisions=1, radius=0.5),
        "cone": trimesh.creation.cone(radius=0.5, height=1.0, sections=10),
        # bicycle tyre: a ring of outer radius 0.5 and tube radius 0.06 in the xy plane
        "ring": trimesh.creation.torus(
            major_radius=0.44, minor_radius=0.06, major_sections=16, minor_sections=4
        ),
    }
    return {
        k: (np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))
        for k, m in out.items()
    }


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


_AXIS_Y = rot_x(np.pi / 2)  # a z-axis cylinder turned to lie along y (wheels)
_AXIS_X = rot_y(np.pi / 2)  # ... along x


class Parts:
    """Parts of one object (or one static thing) in its own frame, before placing it in the world.

    Each part: template vertices scaled by `size` (metres, along the template's axes), rotated by `R`
    (3x3), translated to `center`; with a material, an RGB albedo in [0,1] and a free `aux` float
    (per-part seed the shader uses for textures).
    """

    def __init__(self) -> None:
        self.verts: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        # per part: its face count, material, colour (3,) float32 and aux (expanded per face by
        # `face_attributes`, once per object rather than once per part)
        self._n: list[int] = []
        self._mat: list[int] = []
        self._colour: list[np.ndarray] = []
        self._aux: list[float] = []
        self._one_colour = True  # every part has one colour (3,), none a colour a face
        self._nv = 0

    def add(
        self,
        template: str,
        center: tuple[float, float, float] | np.ndarray,
        size: tuple[float, float, float] | np.ndarray,
        mat: Mat,
        colour: tuple[float, float, float] | np.ndarray,
        R: np.ndarray | None = None,
        aux: float = 0.0,
        taper: tuple[float, float, float] | None = None,
        jitter: tuple[np.random.Generator, float] | None = None,
    ) -> None:
        """Add one primitive. taper=(kx, ky, dx): the top (z>0) vertices of the unit shape are scaled by
        kx along x and ky along y and shifted by dx (unit units) before sizing: a cabin, a windscreen.
        jitter=(rng, amount): radial noise on the vertices (foliage)."""
        v, f = _templates()[template]
        if taper is not None:
            v = v.copy()
            top = v[:, 2] > 0
            v[top, 0] = v[top, 0] * taper[0] + taper[2]
            v[top, 1] *= taper[1]
        if jitter is not None:
            rng, amount = jitter
            v = v * (1.0 + amount * rng.uniform(-1.0, 1.0, size=(len(v), 1)))
        v = v * np.asarray(size, dtype=np.float64)  # a new array: the template stays as it is
        if R is not None:
            v = v @ np.asarray(R).T
        v = v + np.asarray(center, dtype=np.float64)
        self._append(v, f, mat, colour, aux)

    def add_raw(self, verts: np.ndarray, faces: np.ndarray, mat: Mat, colour, aux: float = 0.0) -> None:
        """Add a custom triangle set (vertices (V,3) in this frame, faces (F,3) local indices)."""
        self._append(np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64), mat, colour, aux)

    def _append(self, v: np.ndarray, f: np.ndarray, mat: Mat, colour, aux: float) -> None:
        self.verts.append(v)
        self.faces.append(f + self._nv)
        self._nv += len(v)
        n = len(f)
        c = np.asarray(colour, dtype=np.float32)
        self._n.append(n)
        self._mat.append(int(mat))
        self._one_colour = self._one_colour and c.shape == (3,)
        self._colour.append(c if c.shape == (3,) else np.broadcast_to(c, (n, 3)))
        self._aux.append(aux)

    def face_attributes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per face of the parts, in order: material (F,) uint8, colour (F,3) float32, aux (F,) float32."""
        n = np.array(self._n, dtype=np.int64)
        mat = np.repeat(np.array(self._mat, dtype=np.uint8), n)
        aux = np.repeat(np.array(self._aux, dtype=np.float32), n)
        if self._one_colour:
            colour = np.repeat(np.array(self._colour, dtype=np.float32).reshape(-1, 3), n, axis=0)
        else:
            colour = np.concatenate([np.broadcast_to(c, (k, 3)) for c, k in zip(self._colour, self._n)])
        return mat, colour, aux

    def vertices(self) -> np.ndarray:
        return np.concatenate(self.verts) if self.verts else np.zeros((0, 3))

    def transformed(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(V,3) vertices mapped by x -> R x + t."""
        return self.vertices() @ R.T + t

    def recentre(self) -> tuple[float, float, float]:
        """Shift the parts so that their bounding box is centred at x = y = 0 with its bottom at z = 0;
        returns the tight extents (l, w, h) in metres (the object's 3D box)."""
        v = self.vertices()
        lo, hi = v.min(axis=0), v.max(axis=0)
        shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
        self.verts = [p + shift for p in self.verts]
        ext = hi - lo
        return float(ext[0]), float(ext[1]), float(ext[2])


@dataclass
class SceneMesh:
    """The whole frame as one triangle soup in the world frame W.

    vertices: (V,3) float64 metres, W frame. faces: (F,3) int64. mat: (F,) uint8 `Mat`.
    colour: (F,3) float32 linear RGB albedo. aux: (F,) float32 per-part seed. instance: (F,) int32,
    0 for static scenery, k+1 for the k-th labelled-candidate object. vertex_normals: (V,3) (for
    smooth shading of round parts).
    """

    vertices: np.ndarray
    faces: np.ndarray
    mat: np.ndarray
    colour: np.ndarray
    aux: np.ndarray
    instance: np.ndarray
    object_vertex_ranges: list[tuple[int, int]]  # per object: vertex index range [a, b)

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])


class MeshBuilder:
    """Accumulates placed `Parts` into one `SceneMesh`."""

    def __init__(self) -> None:
        self._v: list[np.ndarray] = []
        self._f: list[np.ndarray] = []
        self._m: list[np.ndarray] = []
        self._c: list[np.ndarray] = []
        self._a: list[np.ndarray] = []
        self._i: list[np.ndarray] = []
        self._nv = 0
        self.n_faces = 0
        self.object_ranges: list[tuple[int, int]] = []

    def place(self, parts: Parts, R: np.ndarray, t: np.ndarray, instance: int = 0) -> tuple[int, int]:
        """Place parts (in their own frame) into the world with x -> R x + t; returns the vertex range."""
        if not parts.verts:
            return (self._nv, self._nv)
        v = parts.transformed(R, np.asarray(t, dtype=np.float64))
        f = np.concatenate(parts.faces) + self._nv
        self._v.append(v)
        self._f.append(f)
        m, c, a = parts.face_attributes()
        self._m.append(m)
        self._c.append(c)
        self._a.append(a)
        self._i.append(np.full(len(f), instance, dtype=np.int32))
        rng = (self._nv, self._nv + len(v))
        self._nv += len(v)
        self.n_faces += len(f)
        return rng

    def build(self) -> SceneMesh:
        return SceneMesh(
            vertices=np.concatenate(self._v),
            faces=np.concatenate(self._f),
            mat=np.concatenate(self._m),
            colour=np.concatenate(self._c).astype(np.float32),
            aux=np.concatenate(self._a),
            instance=np.concatenate(self._i),
            object_vertex_ranges=list(self.object_ranges),
        )


# --------------------------------------------------------------------------------------------------
# Colours (linear RGB albedo)
_CAR_PAINTS = np.array(
    [
        [0.80, 0.80, 0.80],
        [0.62, 0.63, 0.65],
        [0.40, 0.41, 0.43],
        [0.04, 0.04, 0.045],
        [0.16, 0.16, 0.17],
        [0.55, 0.05, 0.04],
        [0.05, 0.12, 0.40],
        [0.10, 0.22, 0.55],
        [0.07, 0.20, 0.10],
        [0.45, 0.40, 0.30],
        [0.70, 0.55, 0.10],
        [0.85, 0.85, 0.80],
        [0.25, 0.07, 0.06],
        [0.30, 0.33, 0.38],
    ],
    dtype=np.float32,
)
_PAINT_P = np.array([18, 14, 12, 14, 8, 6, 5, 4, 2, 3, 2, 6, 2, 4], dtype=np.float64)
_PAINT_P /= _PAINT_P.sum()
_CLOTHES = np.array(
    [
        [0.03, 0.03, 0.035],
        [0.10, 0.10, 0.12],
        [0.05, 0.08, 0.20],
        [0.35, 0.35, 0.36],
        [0.60, 0.58, 0.55],
        [0.45, 0.05, 0.05],
        [0.05, 0.20, 0.08],
        [0.40, 0.28, 0.15],
        [0.70, 0.45, 0.05],
        [0.15, 0.25, 0.45],
        [0.75, 0.75, 0.72],
        [0.35, 0.10, 0.30],
    ],
    dtype=np.float32,
)
_TROUSERS = np.array(
    [[0.04, 0.05, 0.10], [0.02, 0.02, 0.025], [0.15, 0.15, 0.16], [0.25, 0.20, 0.14], [0.08, 0.12, 0.25]],
    dtype=np.float32,
)
_SKIN = np.array(
    [[0.60, 0.40, 0.30], [0.45, 0.28, 0.18], [0.25, 0.14, 0.08], [0.70, 0.50, 0.40]], dtype=np.float32
)
GLASS_RGB = (0.02, 0.025, 0.03)
TYRE_RGB = (0.015, 0.015, 0.015)
DARK_RGB = (0.03, 0.03, 0.03)
PLATE_RGB = (0.75, 0.75, 0.70)


def car_paint(rng: np.random.Generator) -> np.ndarray:
    c = _CAR_PAINTS[rng.choice(len(_CAR_PAINTS), p=_PAINT_P)]
    return np.clip(c * rng.uniform(0.9, 1.1), 0, 1).astype(np.float32)


def _pick(rng: np.random.Generator, table: np.ndarray) -> np.ndarray:
    return np.clip(table[rng.integers(len(table))] * rng.uniform(0.85, 1.15), 0, 1).astype(np.float32)


# --------------------------------------------------------------------------------------------------
# Class-typical object meshes. Each takes the target (l, w, h) in metres and returns Parts in the
# object's local frame (x forward, y left, z up); `Parts.recentre` then gives the exact tight box.


def _wheels(p: Parts, xs: list[float], half_track: float, r: float, tw: float) -> None:
    for x in xs:
        for side in (-1.0, 1.0):
            y = side * (half_track - tw / 2)
            p.add("cyl", (x, y, r), (2 * r, 2 * r, tw), Mat.TYRE, TYRE_RGB, R=_AXIS_Y)
            # rim: a smaller metallic disc just outside the tyre
            p.add(
                "cyl6",
                (x, y + side * (tw / 2 + 0.005), r),
                (1.1 * r, 1.1 * r, 0.01),
                Mat.METAL,
                (0.5, 0.5, 0.52),
                R=_AXIS_Y,
            )


def _lights_and_plates(p: Parts, l: float, w: float, z: float, front_x: float, rear_x: float) -> None:
    for side in (-1.0, 1.0):
        p.add(
            "box", (front_x - 0.02, side * w * 0.36, z), (0.06, w * 0.18, 0.10), Mat.LIGHT, (0.9, 0.9, 0.85)
        )
        p.add(
            "box", (rear_x + 0.02, side * w * 0.38, z), (0.06, w * 0.14, 0.10), Mat.LIGHT, (0.7, 0.05, 0.03)
        )
    p.add("box", (front_x - 0.01, 0.0, z - 0.16), (0.03, 0.52, 0.12), Mat.PLATE, PLATE_RGB)
    p.add("box", (rear_x + 0.01, 0.0, z - 0.10), (0.03, 0.52, 0.12), Mat.PLATE, PLATE_RGB)


def make_car(rng: np.random.Generator, l: float, w: float, h: float) -> Parts:
    """Sedan / hatchback / estate: wheels, body with bumpers, a tapered glass cabin and a roof."""
    p = Parts()
    paint = car_paint(rng)
    r = rng.uniform(0.29, 0.34)
    clearance = 0.16
    body_top = h * rng.uniform(0.55, 0.62)
    hx = l / 2
    # body: a slightly tapered box (narrower on top), full length and width
    p.add(
        "box",
        (0, 0, (clearance + body_top) / 2),
        (l * 0.98, w, body_top - clearance),
        Mat.PAINT,
        paint,
        taper=(1.0, 0.96, 0.0),
    )
    # bumpers
    for sx in (-1.0, 1.0):  # bumpers in body colour with a dark lip close to the ground
        p.add("box", (sx * (hx - 0.07), 0, 0.33), (0.14, w * 0.97, 0.24), Mat.PAINT, paint * 0.9)
        p.add("box", (sx * (hx - 0.08), 0, 0.14), (0.12, w * 0.9, 0.14), Mat.DARK, DARK_RGB)
    # cabin: glass, tapered (windscreen slopes), shifted backwards; the roof is paint
    style = rng.integers(3)  # 0 sedan, 1 hatchback, 2 estate
    cab_len = l * (0.50, 0.55, 0.62)[style]
    cab_x = -l * (0.06, 0.12, 0.14)[style]
    cab_h = h - body_top - 0.04
    top_k = (0.62, 0.72, 0.80)[style]
    dx = (0.10, 0.16, 0.12)[style]
    p.add(
        "box",
        (cab_x, 0, body_top + cab_h / 2),
        (cab_len, w * 0.9, cab_h),
        Mat.GLASS,
        GLASS_RGB,
        taper=(top_k, 0.86, -dx),
    )
    roof_len = cab_len * top_k * 0.92
    p.add(
        "box", (cab_x - dx * cab_len, 0, h - 0.02), (roof_len, w * 0.9 * 0.86 * 0.95, 0.04), Mat.PAINT, paint
    )
    # pillars in paint between the side windows
    p.add(
        "box",
        (cab_x - dx * cab_len * 0.5, 0, body_top + cab_h * 0.5),
        (0.08, w * 0.905, cab_h * 0.9),
        Mat.PAINT,
        paint,
        taper=(1.0, 0.88, 0.0),
    )
    _wheels(p, [hx - l * 0.19, -hx + l * 0.20], w / 2, r, 0.2)
    _lights_and_plates(p, l, w, body_top - 0.12, hx, -hx)
    # side mirrors
    for side in (-1.0, 1.0):
        p.add(
            "box",
            (cab_x + cab_len * 0.45, side * (w / 2 - 0.02), body_top + 0.12),
            (0.1, 0.06, 0.08),
            Mat.PAINT,
            paint,
        )
    return p


def make_van(rng: np.random.Generator, l: float, w: float, h: float) -> Parts:
    """Van / minibus: short sloped nose, tall box body, glass windscreen and side windows in front."""
    p = Parts()
    paint = car_paint(rng) if rng.random() < 0.6 else np.array([0.85, 0.85, 0.83], np.float32)
    r = rng.uniform(0.32, 0.37)
    clearance = 0.2
    nose = rng.uniform(0.7, 1.0)
    hx = l / 2
    belt = h * 0.45
    p.add("box", (0, 0, (clearance + belt) / 2), (l, w, belt - clearance), Mat.PAINT, paint)
    # upper body behind the windscreen
    up_len = l - nose
    p.add(
        "box",
        (-hx + up_len / 2, 0, (belt + h) / 2),
        (up_len, w * 0.98, h - belt),
        Mat.PAINT,
        paint,
        taper=(1.0, 0.95, 0.0),
    )
    # windscreen block: tapered glass leaning back into the body
    p.add(
        "box",
        (hx - nose - 0.35, 0, (belt + h - 0.05) / 2),
        (1.2, w * 0.96, h - belt - 0.05),
        Mat.GLASS,
        GLASS_RGB,
        taper=(0.5, 0.92, -0.25),
    )
    # side windows of the cab: glass slightly outside the body in the front third
    for side in (-1.0, 1.0):
        p.add(
            "box",
            (hx - nose - 0.9, side * (w * 0.49), belt + (h - belt) * 0.55),
            (1.2, 0.02, (h - belt) * 0.55),
            Mat.GLASS,
            GLASS_RGB,
        )
    for sx in (-1.0, 1.0):
        p.add("box", (sx * (hx - 0.07), 0, 0.36), (0.14, w * 0.98, 0.24), Mat.PAINT, paint * 0.9)
        p.add("box", (sx * (hx - 0.08), 0, 0.16), (0.12, w * 0.92, 0.16), Mat.DARK, DARK_RGB)
    _wheels(p, [hx - 0.95, -hx + 0.95], w / 2, r, 0.22)
    _lights_and_plates(p, l, w, belt - 0.15, hx, -hx)
    return p


def make_truck(rng: np.random.Generator, l: float, w: float, h: float) -> Parts:
    """Lorry: cab with windscreen in front, tall cargo box behind, chassis, 6 wheels."""
    p = Parts()
    cab_c = _pick(
        rng,
        np.array(
            [[0.8, 0.8, 0.8], [0.6, 0.05, 0.04], [0.08, 0.15, 0.45], [0.85, 0.6, 0.1], [0.12, 0.12, 0.12]],
            np.float32,
        ),
    )
    box_c = _pick(
        rng,
        np.array([[0.82, 0.82, 0.80], [0.55, 0.56, 0.58], [0.15, 0.25, 0.5], [0.6, 0.5, 0.3]], np.float32),
    )
    r = rng.uniform(0.48, 0.53)
    hx = l / 2
    cab_len = rng.uniform(2.0, 2.4)
    cab_h = h * rng.uniform(0.93, 0.98)  # cab roof (with its wind deflector) near the box height
    # chassis
    p.add("box", (0, 0, 0.85), (l * 0.98, w * 0.8, 0.35), Mat.DARK, DARK_RGB)
    # cab
    p.add(
        "box",
        (hx - cab_len / 2, 0, 0.7 + (cab_h - 0.7) / 2),
        (cab_len, w, cab_h - 0.7),
        Mat.PAINT,
        cab_c,
        taper=(0.92, 0.98, -0.04),
    )
    p.add("box", (hx - 0.05, 0, cab_h * 0.72), (0.12, w * 0.88, cab_h * 0.3), Mat.GLASS, GLASS_RGB)
    for side in (-1.0, 1.0):
        p.add(
            "box",
            (hx - cab_len * 0.35, side * w * 0.495, cab_h * 0.72),
            (cab_len * 0.45, 0.02, cab_h * 0.26),
            Mat.GLASS,
            GLASS_RGB,
        )
    # cargo box
    box_len = l - cab_len - 0.3
    p.add(
        "box",
        (-hx + box_len / 2, 0, 1.05 + (h - 1.05) / 2),
        (box_len, w, h - 1.05),
        Mat.PAINT,
        box_c,
        aux=float(rng.random()),
    )
    p.add("box", (hx - 0.05, 0, 0.5), (0.1, w * 0.95, 0.6), Mat.DARK, DARK_RGB)  # front bumper
    p.add("box", (-hx + 0.05, 0, 0.55), (0.1, w * 0.9, 0.14), Mat.METAL, (0.4, 0.4, 0.4))  # underrun bar
    _wheels(p, [hx - 1.2, -hx + 2.2, -hx + 1.0], w / 2, r, 0.35)
    _lights_and_plates(p, l, w, 1.0, hx, -hx)
    return p


def make_tram(rng: np.random.Generator, l: float, w: float, h: float) -> Parts:
    """Articulated low-floor tram: sections with a window band, skirt, roof equipment, a pantograph."""
    p = Parts()
    body = _pick(rng, np.array([[0.80, 0.80, 0.78], [0.75, 0.55, 0.05], [0.65, 0.06, 0.05]], np.float32))
    stripe = _pick(rng, np.array([[0.65, 0.06, 0.05], [0.10, 0.10, 0.10], [0.75, 0.55, 0.05]], np.float32))
    roof_h = h - rng.uniform(0.15, 0.22)  # body height; the lowered pantograph on top reaches h
    n_sec = rng.integers(3, 5)
    gap = 0.25
    sec_len = (l - gap * (n_sec - 1)) / n_sec
    x0 = -l / 2
    for k in range(n_sec):
        cx = x0 + sec_len / 2
        end_k = 0.98 if k in (0, n_sec - 1) else 1.0
        p.add("box", (cx, 0, 0.1 + 0.8 / 2), (sec_len, w, 0.8), Mat.PAINT, stripe)  # skirt
        p.add("box", (cx, 0, 0.9 + 0.45 / 2), (sec_len, w, 0.45), Mat.PAINT, body)
        p.add("box", (cx, 0, 1.35 + 1.05 / 2), (sec_len * 0.995, w * 0.985, 1.05), Mat.GLASS, GLASS_RGB)
        p.add(
            "box",
            (cx, 0, 2.4 + (roof_h - 2.4) / 2),
            (sec_len, w, roof_h - 2.4),
            Mat.PAINT,
            body,
            taper=(end_k, 0.92, 0.0),
        )
        p.add("box", (cx, 0, 0.2), (sec_len * 0.5, w * 0.7, 0.3), Mat.DARK, DARK_RGB)  # bogie
        x0 += sec_len + gap
    # gangways between sections
    for k in range(1, n_sec):
        gx = -l / 2 + k * sec_len + (k - 0.5) * gap
        p.add("box", (gx, 0, 1.6), (gap + 0.02, w * 0.85, 2.4), Mat.DARK, DARK_RGB)
    # roof box and pantograph (diamond of thin rods) on the middle section
    mid = -l / 2 + (n_sec // 2) * (sec_len + gap) + sec_len / 2
    p.add("box", (mid, 0, roof_h + 0.12), (2.5, w * 0.6, 0.24), Mat.METAL, (0.4, 0.4, 0.42))
    ph = h - roof_h - 0.26
    for sx in (-1.0, 1.0):
        p.add(
            "cyl6",
            (mid + sx * 0.35, 0, roof_h + 0.24 + ph / 2),
            (0.05, 0.05, ph / np.cos(0.6)),
            Mat.METAL,
            (0.25, 0.25, 0.25),
            R=rot_y(sx * 0.6),
        )
    p.add("box", (mid, 0, h - 0.02), (0.3, 1.6, 0.04), Mat.METAL, (0.25, 0.25, 0.25))
    for sx in (-1.0, 1.0):
        p.add("box", (sx * (l / 2 - 0.03), 0, 0.9), (0.06, w * 0.6, 0.12), Mat.LIGHT, (0.9, 0.9, 0.8))
    return p


def _person(
    p: Parts,
    rng: np.random.Generator,
    h: float,
    pose: str,
    top: np.ndarray,
    trousers: np.ndarray,
    skin: np.ndarray,
    lean: float = 0.0,
    stride: float = 0.3,
) -> None:
    """A person from primitives: legs, torso, arms, neck and head. Feet at z=0 (walking / standing) or
    a seated pose (thighs horizontal at seat height). pose: 'walk' | 'sit' | 'ride'."""
    head_r = 0.11 * h / 1.75
    shoulder = 0.40 * h / 1.75
    if pose == "walk":
        hip = 0.50 * h
        leg_len = hip
        a = np.arcsin(np.clip(stride / 2 / leg_len, 0, 0.6))
        for side, ang in ((-1.0, a), (1.0, -a)):
            c = np.array([np.sin(ang) * leg_len / 2, side * 0.09, hip - np.cos(ang) * leg_len / 2])
            p.add("cyl6", c, (0.14, 0.14, leg_len), Mat.CLOTH, trousers, R=rot_y(-ang))
            # shoe
            p.add(
                "box",
                (np.sin(ang) * leg_len + 0.05, side * 0.09, 0.04),
                (0.25, 0.10, 0.08),
                Mat.DARK,
                DARK_RGB,
            )
        torso_z0, torso_z1 = hip - 0.02, 0.82 * h
        torso_x = 0.0
    elif pose == "sit":
        seat = 0.46 * h / 1.27 * 1.0
        hip = seat
        for side in (-1.0, 1.0):
            p.add("box", (0.22, side * 0.09, seat), (0.44, 0.14, 0.14), Mat.CLOTH, trousers)  # thigh
            p.add("cyl6", (0.42, side * 0.09, seat / 2), (0.13, 0.13, seat), Mat.CLOTH, trousers)  # shin
            p.add("box", (0.48, side * 0.09, 0.04), (0.25, 0.10, 0.08), Mat.DARK, DARK_RGB)
        torso_z0 = seat
        torso_z1 = h - 2 * head_r - 0.06
        torso_x = 0.0
    else:  # ride: hips on a saddle at 0.52 h, torso leaning forward, legs to the pedals
        hip = 0.55 * h
        torso_z0 = hip
        torso_z1 = h - 2 * head_r - 0.05
        torso_x = 0.0
        for side, ph in ((-1.0, 0.0), (1.0, np.pi)):
            foot = np.array([0.12 + 0.17 * np.cos(ph + 1.0), side * 0.12, 0.33 + 0.17 * np.sin(ph + 1.0)])
            hipp = np.array([-0.05, side * 0.1, hip])
            knee = (foot + hipp) / 2 + np.array([0.22, 0, 0.08])
            for a_, b_ in ((hipp, knee), (knee, foot)):
                d = b_ - a_
                ln = float(np.linalg.norm(d))
                ang = np.arctan2(d[0], d[2])
                p.add("cyl6", (a_ + b_) / 2, (0.13, 0.13, ln), Mat.CLOTH, trousers, R=rot_y(ang))
    torso_len = torso_z1 - torso_z0
    R_t = rot_y(lean)
    tc = np.array([torso_x, 0, torso_z0]) + R_t @ np.array([0, 0, torso_len / 2])
    p.add("box", tc, (0.22, 0.36 * h / 1.75, torso_len), Mat.CLOTH, top, R=R_t, taper=(1.0, 1.1, 0.0))
    neck_top = np.array([torso_x, 0, torso_z0]) + R_t @ np.array([0, 0, torso_len + 0.05])
    p.add(
        "sphere",
        neck_top + np.array([0, 0, head_r * 0.95]),
        (1.7 * head_r, 1.6 * head_r, 2 * head_r),
        Mat.SKIN,
        skin,
    )
    if rng.random() < 0.7:  # hair / helmet cap
        hair = np.array([0.04, 0.03, 0.02], np.float32) if pose != "ride" else _pick(rng, _CLOTHES)
        p.add(
            "sphere",
            neck_top + np.array([-0.015, 0, head_r * 1.3]),
            (1.8 * head_r, 1.7 * head_r, 1.3 * head_r),
            Mat.CLOTH if pose == "ride" else Mat.DARK,
            hair,
        )
    # arms
    sh = np.array([torso_x, 0, torso_z0]) + R_t @ np.array([0, 0, torso_len - 0.05])
    for side in (-1.0, 1.0):
        s_pt = sh + np.array([0, side * shoulder / 2 * 1.1, 0])
        if pose == "ride":
            hand = np.array([0.55, side * 0.22, 0.95 * h / 1.74])
        elif pose == "sit":
            hand = s_pt + np.array([0.25, 0, -0.35])
        else:
            swing = -side * stride * 0.6
            hand = s_pt + np.array([swing, side * 0.05, -0.52 * h / 1.75])
        d = hand - s_pt
        ln = float(np.linalg.norm(d))
        R_a = _align_z(d / ln)
        p.add("cyl6", (s_pt + hand) / 2, (0.09, 0.09, ln), Mat.CLOTH, top, R=R_a)
        p.add("sphere", hand, (0.08, 0.07, 0.09), Mat.SKIN, skin)


def _align_z(d: np.ndarray) -> np.ndarray:
    """Rotation taking +z to the unit vector d."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, d)
    c = float(np.dot(z, d))
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3) if c > 0 else rot_x(np.pi)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


def make_pedestrian(rng: np.random.Generator, l: float, w: float, h: float) -> Parts:
    p = Parts()
    top, trousers, skin = _pick(rng, _CLOTHES), _pick(rng, _TROUSERS), _pick(rng, _SKIN)
    _person(
        p, rng, h, "walk", top, trousers, skin, lean=rng.uniform(-0.03, 0.08), stride=rng.uniform(0.0, 0.6)
    )
    if rng.random() < 0.3:  # a bag or backpack
        p.add("box", (-0.16, 0, 0.62 * h), (0.14, 0.28, 0.36), Mat.CLOTH, _pick(rng, _CLOTHES))
    return p


def make_person_sitting(rng: np.random.Generator, l: float, w: float, h: float) -> Parts:
    p = Parts()
    top, trousers, skin = _pick(rng, _CLOTHES), _pick(rng, _TROUSERS), _pick(rng, _SKIN)
    _person(p, rng, h, "sit", top, trousers, skin, lean=rng.uniform(-0.15, 0.05))
    return p


def make_cyclist(rng: np.random.Generator, l: float, w: float, h: float) -> Parts:
    """Bicycle (two thin wheels, diamond frame, handlebar) with a rider pedalling."""
    p = Parts()
    frame_c = _pick(rng, _CLOTHES)
    r = 0.34
    wb = max(l - 2 * r, 0.9)  # wheelbase
    fx, rx = wb / 2, -wb / 2
    for x in (fx, rx):
        # tyre ring (see-through wheel), hub and a few spokes
        p.add("ring", (x, 0, r), (2 * r, 2 * r, 0.6), Mat.TYRE, TYRE_RGB, R=_AXIS_Y)
        p.add("cyl6", (x, 0, r), (0.08, 0.08, 0.1), Mat.METAL, (0.5, 0.5, 0.5), R=_AXIS_Y)
        for a in (0.0, np.pi / 3, 2 * np.pi / 3):
            p.add("box", (x, 0, r), (2 * r * 0.85, 0.01, 0.012), Mat.METAL, (0.55, 0.55, 0.55), R=rot_y(a))
    bb = np.array([0.0, 0, 0.30])  # bottom bracket
    seat = np.array([-0.18, 0, 0.55 * h - 0.05])
    head = np.array([fx - 0.22, 0, 0.85])
    for a_, b_ in (
        (np.array([rx, 0, r]), bb),
        (bb, seat),
        (bb, head),
        (seat, head),
        (np.array([rx, 0, r]), seat),
        (head, np.array([fx, 0, r])),
    ):
        d = b_ - a_
        ln = float(np.linalg.norm(d))
        p.add("cyl6", (a_ + b_) / 2, (0.04, 0.04, ln), Mat.METAL, frame_c, R=_align_z(d / ln))
    p.add("box", (head[0] + 0.05, 0, 0.98 * h / 1.74), (0.05, 0.5, 0.04), Mat.METAL, (0.2, 0.2, 0.2))
    p.add("box", seat + np.array([0, 0, 0.03]), (0.24, 0.12, 0.05), Mat.DARK, DARK_RGB)
    top, trousers, skin = _pick(rng, _CLOTHES), _pick(rng, _TROUSERS), _pick(rng, _SKIN)
    _person(p, rng, h, "ride", top, trousers, skin, lean=rng.uniform(0.35, 0.6))
    return p


def make_misc(rng: np.random.Generator, l: float, w: float, h: float) -> Parts:
    """KITTI 'Misc': a box trailer with a drawbar, a small camper, or a tall cart on wheels."""
    p = Parts()
    kind = rng.integers(3)
    c = _pick(
        rng, np.array([[0.55, 0.56, 0.58], [0.8, 0.8, 0.78], [0.2, 0.3, 0.15], [0.6, 0.4, 0.1]], np.float32)
    )
    r = 0.3
    if kind == 0:  # box trailer with tarp
        bl = l - 0.9
        p.add("box", (-0.45, 0, 0.5 + 0.25), (bl, w, 0.5), Mat.METAL, (0.5, 0.5, 0.5))
        p.add(
            "box",
            (-0.45, 0, 1.0 + (h - 1.0) / 2),
            (bl, w * 0.98, h - 1.0),
            Mat.CLOTH,
            c,
            taper=(0.97, 0.9, 0.0),
        )
        p.add("box", (l / 2 - 0.45, 0, 0.55), (0.9, 0.08, 0.08), Mat.METAL, (0.3, 0.3, 0.3))
        _wheels(p, [-0.45], w / 2, r, 0.18)
    elif kind == 1:  # camper / caravan: rounded-ish box with a window band
        p.add("box", (0, 0, 0.35 + (h - 0.35) / 2), (l, w, h - 0.35), Mat.PAINT, c, taper=(0.94, 0.95, 0))
        for side in (-1.0, 1.0):
            p.add(
                "box",
                (0.2, side * w * 0.49, 0.35 + (h - 0.35) * 0.62),
                (l * 0.5, 0.03, 0.45),
                Mat.GLASS,
                GLASS_RGB,
            )
        _wheels(p, [-0.1], w / 2, r, 0.2)
    else:  # tall goods cart / container on casters
        p.add("box", (0, 0, 0.25 + (h - 0.25) / 2), (l, w, h - 0.25), Mat.WALL, c, aux=float(rng.random()))
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                p.add(
                    "cyl6",
                    (sx * (l / 2 - 0.2), sy * (w / 2 - 0.15), 0.12),
                    (0.24, 0.24, 0.1),
                    Mat.TYRE,
                    TYRE_RGB,
                    R=_AXIS_Y,
                )
    return p


OBJECT_BUILDERS = {
    "Car": make_car,
    "Van": make_van,
    "Truck": make_truck,
    "Tram": make_tram,
    "Pedestrian": make_pedestrian,
    "Person_sitting": make_person_sitting,
    "Cyclist": make_cyclist,
    "Misc": make_misc,
}
"""KITTI type -> builder(rng, l, w, h) -> Parts in the local frame."""

LOOSE_BOX_TYPES = ("Pedestrian", "Person_sitting", "Cyclist")
"""Types whose KITTI 3D box is looser than the body (annotators' boxes for people): the label keeps
the sampled l, w, h (at least the mesh extents) around the mesh, while the 2D box stays tight."""
