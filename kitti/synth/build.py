"""Scene layout -> one triangle soup (`SceneMesh`) in the world frame W (x forward, y left, z up,
ground at z = 0, metres): the ground plane, sidewalks, buildings, vegetation, street furniture and
the objects (each recentred on its exact tight box, whose size becomes its label)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kitti.synth.meshes import (
    LOOSE_BOX_TYPES,
    OBJECT_BUILDERS,
    Mat,
    MeshBuilder,
    Parts,
    SceneMesh,
    rot_z,
)
from kitti.synth.scene import Road, SceneLayout, StaticSpec, road_to_world

_FACADES = np.array(
    [
        [0.70, 0.66, 0.58],
        [0.80, 0.78, 0.72],
        [0.55, 0.30, 0.22],
        [0.62, 0.58, 0.50],
        [0.45, 0.45, 0.46],
        [0.75, 0.65, 0.45],
        [0.60, 0.62, 0.64],
        [0.50, 0.40, 0.32],
        [0.85, 0.84, 0.80],
        [0.70, 0.55, 0.45],
    ],
    dtype=np.float32,
)
_ROOFS = np.array(
    [[0.30, 0.10, 0.07], [0.18, 0.18, 0.19], [0.35, 0.20, 0.12], [0.10, 0.10, 0.11]], dtype=np.float32
)
_SIGNS = np.array(
    [[0.70, 0.05, 0.04], [0.04, 0.15, 0.55], [0.85, 0.85, 0.82], [0.80, 0.60, 0.02]], dtype=np.float32
)


@dataclass(frozen=True)
class PlacedObject:
    """An object as built: its label box and where its triangles are in the scene mesh.

    kitti_type; l, w, h: the label box size (metres; the mesh's tight extents, or the looser
    annotator-style size for people); x, y, z, yaw: bottom centre and heading in W; faces: (a, b) face
    index range of its triangles in the `SceneMesh`; instance: its id in `SceneMesh.instance`;
    candidate: as in `ObjectSpec`.
    """

    kitti_type: str
    l: float
    w: float
    h: float
    x: float
    y: float
    yaw: float
    z: float
    faces: tuple[int, int]
    instance: int
    candidate: bool


def _pick(rng: np.random.Generator, table: np.ndarray, spread: float = 0.12) -> np.ndarray:
    return np.clip(table[rng.integers(len(table))] * rng.uniform(1 - spread, 1 + spread), 0, 1)


def static_parts(spec: StaticSpec) -> Parts:
    """Parts of one piece of scenery in its own frame (x along its length, footprint centred)."""
    rng = np.random.default_rng(spec.seed)
    l, w, h = spec.size
    p = Parts()
    k = spec.kind
    aux = float(rng.random())
    if k == "building":
        c = _pick(rng, _FACADES)
        p.add("box", (0, 0, h / 2), (l, w, h), Mat.FACADE, c, aux=aux)
        if rng.random() < 0.5:  # roof cornice
            p.add("box", (0, 0, h + 0.2), (l + 0.3, w + 0.3, 0.4), Mat.ROOF, _pick(rng, _ROOFS))
    elif k == "house":
        c = _pick(rng, _FACADES)
        p.add("box", (0, 0, h / 2), (l, w, h), Mat.FACADE, c, aux=aux)
        rh = rng.uniform(2.0, 4.0)
        p.add(
            "box",
            (0, 0, h + rh / 2),
            (l + 0.6, w + 0.8, rh),
            Mat.ROOF,
            _pick(rng, _ROOFS),
            taper=(1.0, 0.02, 0.0),
        )
    elif k in ("tree", "conifer", "bush"):
        green = np.array([rng.uniform(0.03, 0.08), rng.uniform(0.08, 0.16), rng.uniform(0.02, 0.05)])
        if k == "bush":
            for _ in range(rng.integers(1, 3)):
                p.add(
                    "sphere",
                    (rng.normal(0, l * 0.15), rng.normal(0, w * 0.15), h * 0.45),
                    (l * rng.uniform(0.7, 1.0), w * rng.uniform(0.7, 1.0), h),
                    Mat.FOLIAGE,
                    green,
                    aux=aux,
                    jitter=(rng, 0.12),
                )
        else:
            trunk_h = h * (0.35 if k == "tree" else 0.15)
            tr = rng.uniform(0.12, 0.22) * (1 + h / 20)
            p.add(
                "cyl6",
                (0, 0, trunk_h / 2 + 0.2),
                (2 * tr, 2 * tr, trunk_h + 0.4),
                Mat.TRUNK,
                (0.12, 0.08, 0.05),
            )
            if k == "tree":
                crown_h = h - trunk_h
                for _ in range(rng.integers(1, 4)):
                    sz = np.array([l, w, crown_h]) * rng.uniform(0.6, 0.9)
                    c = np.array(
                        [
                            rng.normal(0, l * 0.12),
                            rng.normal(0, w * 0.12),
                            trunk_h + crown_h * rng.uniform(0.45, 0.55),
                        ]
                    )
                    p.add(
                        "sphere",
                        c,
                        sz,
                        Mat.FOLIAGE,
                        green * rng.uniform(0.8, 1.2),
                        aux=aux,
                        jitter=(rng, 0.15),
                    )
            else:
                p.add(
                    "cone",
                    (0, 0, trunk_h),
                    (l * 0.7, w * 0.7, h - trunk_h),
                    Mat.FOLIAGE,
                    green * 0.7,
                    aux=aux,
                    jitter=(rng, 0.06),
                )
    elif k == "hedge":
        green = np.array([rng.uniform(0.03, 0.07), rng.uniform(0.08, 0.14), rng.uniform(0.02, 0.04)])
        p.add("box", (0, 0, h / 2), (l, w, h), Mat.FOLIAGE, green, aux=aux, taper=(1.0, 0.8, 0.0))
    elif k == "wall":
        p.add("box", (0, 0, h / 2), (l, w, h), Mat.WALL, _pick(rng, _FACADES), aux=aux)
    elif k == "lamp":
        grey = (0.35, 0.36, 0.37)
        p.add("cyl6", (0, 0, h / 2), (0.16, 0.16, h), Mat.METAL, grey)
        arm = rng.uniform(1.2, 2.2)
        p.add("box", (arm / 2, 0, h - 0.1), (arm, 0.08, 0.08), Mat.METAL, grey)
        p.add("box", (arm, 0, h - 0.2), (0.6, 0.3, 0.15), Mat.METAL, (0.25, 0.25, 0.26))
    elif k == "sign":
        grey = (0.45, 0.46, 0.47)
        p.add("cyl6", (0, 0, h / 2), (0.07, 0.07, h), Mat.METAL, grey)
        c = _pick(rng, _SIGNS, 0.05)
        shape = rng.integers(3)
        if shape == 0:  # round sign
            p.add("cyl", (0, 0.04, h - 0.35), (0.62, 0.62, 0.03), Mat.SIGN, c, R=_rx90())
        elif shape == 1:  # rectangular sign
            p.add("box", (0, 0.04, h - 0.4), (0.7, 0.03, 0.55), Mat.SIGN, c)
        else:  # triangle-ish: tapered box
            p.add("box", (0, 0.04, h - 0.4), (0.75, 0.03, 0.65), Mat.SIGN, c, taper=(0.05, 1.0, 0.0))
    elif k == "guardrail":
        grey = (0.55, 0.56, 0.57)
        p.add("box", (0, 0, 0.6), (l, 0.08, 0.3), Mat.METAL, grey)
        n = int(l // 4.0)
        for i in range(n):
            p.add("box", (-l / 2 + 2.0 + 4.0 * i, 0.12, 0.3), (0.1, 0.1, 0.6), Mat.METAL, (0.4, 0.4, 0.4))
    elif k == "chair":
        c = _pick(rng, np.array([[0.3, 0.3, 0.32], [0.45, 0.3, 0.15], [0.7, 0.7, 0.7]], np.float32))
        p.add("box", (0, 0, h - 0.03), (l, w, 0.05), Mat.WALL, c)
        p.add("box", (-l / 2 + 0.02, 0, h + 0.25), (0.04, w, 0.5), Mat.WALL, c)
        p.add("box", (0, 0, h / 2), (0.05, 0.05, h), Mat.METAL, (0.3, 0.3, 0.3))
    elif k == "far":
        c = np.array([0.05, 0.09, 0.05]) if rng.random() < 0.6 else np.array([0.25, 0.27, 0.3])
        p.add("box", (0, 0, h / 2 - 1.0), (l, w, h), Mat.FAR, c, aux=aux, taper=(0.9, 0.7, 0.0))
    else:
        raise ValueError(f"unknown scenery kind {k!r}")
    return p


def _rx90() -> np.ndarray:
    from kitti.synth.meshes import rot_x

    return rot_x(np.pi / 2)


def _sidewalk_parts(road: Road, rng: np.random.Generator, s_lo: float, s_hi: float) -> list[Parts]:
    """Raised sidewalks (kerb stone + paved top) in the road frame, interrupted by a side street."""
    spans = [(s_lo, s_hi)]
    if road.cross is not None:
        cs, cw = road.cross
        spans = [(s_lo, cs - cw / 2), (cs + cw / 2, s_hi)]
    out = []
    for t_edge, width, side in ((road.t_right, road.walk_right, -1.0), (road.t_left, road.walk_left, 1.0)):
        if width <= 0:
            continue
        for a, b in spans:
            p = Parts()
            ln = b - a
            sc = (a + b) / 2
            kerb = 0.15
            p.add(
                "box",
                (sc, t_edge + side * kerb / 2, road.curb / 2),
                (ln, kerb, road.curb),
                Mat.CURB,
                (0.42, 0.42, 0.41),
            )
            p.add(
                "box",
                (sc, t_edge + side * (kerb + (width - kerb) / 2), road.curb / 2),
                (ln, width - kerb, road.curb),
                Mat.PAVEMENT,
                (0.3, 0.3, 0.3),
            )
            out.append(p)
    return out


def build_scene(layout: SceneLayout) -> tuple[SceneMesh, list[PlacedObject]]:
    """Triangles of the whole frame in W and the objects as built (label sizes, face ranges).

    Object k (in `layout.objects` order) gets instance id k + 1; scenery is instance 0.
    """
    rng = np.random.default_rng(layout.seed + 7)
    road = layout.road
    mb = MeshBuilder()
    # ground: two large triangles (the shader paints road, markings, grass by position)
    g = Parts()
    S = 420.0
    g.add_raw(
        np.array([[-S, -S, 0], [S, -S, 0], [S, S, 0], [-S, S, 0]], dtype=np.float64),
        np.array([[0, 1, 2], [0, 2, 3]]),
        Mat.GROUND,
        (0.1, 0.1, 0.1),
    )
    mb.place(g, np.eye(3), np.zeros(3))
    R_road = rot_z(road.phi)
    for p in _sidewalk_parts(road, rng, -90.0, 140.0):
        mb.place(p, R_road, np.zeros(3))
    for st in layout.statics:
        mb.place(static_parts(st), rot_z(st.yaw), np.array([st.x, st.y, 0.0]))
    placed: list[PlacedObject] = []
    for k, ob in enumerate(layout.objects):
        orng = np.random.default_rng(ob.seed)
        parts = OBJECT_BUILDERS[ob.kitti_type](orng, ob.l, ob.w, ob.h)
        l, w, h = parts.recentre()
        if ob.kitti_type in LOOSE_BOX_TYPES:
            l, w, h = max(l, ob.l), max(w, ob.w), max(h, ob.h)
        f0 = mb.n_faces
        # objects stand on the sidewalk when they are on it
        z0 = _support_height(road, ob.x, ob.y)
        mb.place(parts, rot_z(ob.yaw), np.array([ob.x, ob.y, z0]), instance=k + 1)
        f1 = mb.n_faces
        placed.append(
            PlacedObject(ob.kitti_type, l, w, h, ob.x, ob.y, ob.yaw, z0, (f0, f1), k + 1, ob.candidate)
        )
    mesh = mb.build()
    return mesh, placed


def _support_height(road: Road, x: float, y: float) -> float:
    """Height of the surface under (x, y) in W: the kerb height on a sidewalk, else 0."""
    c, s = np.cos(-road.phi), np.sin(-road.phi)
    sr, tr = c * x - s * y, s * x + c * y
    if road.cross is not None and abs(sr - road.cross[0]) < road.cross[1] / 2:
        return 0.0
    if road.walk_right > 0 and road.t_right - road.walk_right <= tr <= road.t_right:
        return road.curb
    if road.walk_left > 0 and road.t_left <= tr <= road.t_left + road.walk_left:
        return road.curb
    return 0.0


__all__ = ["PlacedObject", "build_scene", "road_to_world", "static_parts"]
