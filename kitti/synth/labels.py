"""KITTI labels of a rendered synthetic frame, every field derived from the data.

- box2d: the tight box of the object's mesh projected into image_2 (edges clipped at a near plane
  first), clipped to the image [0, W-1] x [0, H-1] -- the way KITTI's 2D boxes match their 3D boxes'
  projection.
- truncation: 1 - (area of the clipped box) / (area of the unclipped projected box).
- occlusion: from the rendered instance mask: visible pixels / pixels of the object's own silhouette
  (its triangles rasterised alone): >= 0.9 -> 0 (fully visible), >= 0.45 -> 1 (partly), >= 0.12 -> 2
  (largely occluded).
- h w l, location (the box's bottom centre, rect frame), rotation_y (about rect y), and
  alpha = rotation_y - atan2(x, z), both wrapped to [-pi, pi).
- DontCare: objects in view but too far (> 70 m), too small (< 12 px high), too hidden or without
  any LiDAR return in their box become DontCare regions (their visible box), as in KITTI.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kitti.calib import Calibration
from kitti.labels import Labels
from kitti.synth.build import PlacedObject
from kitti.synth.camera import Frames, kernels_backend, transform
from kitti.synth.meshes import SceneMesh

NEAR = 0.1  # metres: near clipping plane of the projection (rect z)


@dataclass(frozen=True)
class LabelRules:
    """Thresholds of the labelling rules (metres, pixels, fractions)."""

    max_distance: float = 70.0
    min_height: float = 12.0
    occ_levels: tuple[float, float, float] = (0.9, 0.45, 0.12)
    min_points: int = 1
    min_dontcare_px: float = 8.0


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return np.mod(np.asarray(a) + np.pi, 2 * np.pi) - np.pi


def projected_box(calib: Calibration, verts_rect: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """Tight (unclipped) xyxy box of a mesh's projection, or None when it is wholly behind the camera.

    verts_rect: (V,3) rect frame; faces: (F,3) into verts_rect. Edges crossing the near plane are cut
    at it, so objects reaching behind the camera get their true (large) extent."""
    z = verts_rect[:, 2]
    front = z > NEAR
    if not front.any():
        return None
    pts = [verts_rect[front]]
    if not front.all():
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        cut = front[e[:, 0]] != front[e[:, 1]]
        if cut.any():
            a, b = verts_rect[e[cut, 0]], verts_rect[e[cut, 1]]
            s = (NEAR - a[:, 2]) / (b[:, 2] - a[:, 2])
            pts.append(a + s[:, None] * (b - a))
    uv, _ = calib.rect_to_image(np.concatenate(pts))
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def _silhouette_pixels(
    calib: Calibration, verts_rect: np.ndarray, faces: np.ndarray, size: tuple[int, int]
) -> int:
    """Pixels of the image covered by the mesh alone (triangles rasterised, near-clamped)."""
    import cv2

    W, H = size
    v = verts_rect.copy()
    v[:, 2] = np.maximum(v[:, 2], NEAR)
    uv, _ = calib.rect_to_image(v)
    tri = np.round(np.clip(uv[faces], -4 * W, 4 * W) * 16).astype(np.int32)  # 4 bits sub-pixel
    # rasterised in the image window of the triangles' bounding box (a pixel of margin): a shift by
    # whole pixels (16 sub-pixel units) moves OpenCV's fixed-point edges exactly, so the same pixels
    lo = np.maximum(tri.reshape(-1, 2).min(axis=0) // 16 - 1, 0)
    hi = np.minimum(tri.reshape(-1, 2).max(axis=0) // 16 + 2, [W, H])
    if (hi <= lo).any():
        return 0
    mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), dtype=np.uint8)
    # the (F,3,2) array itself, not a list of F triangles: the same polygons, parsed faster
    cv2.fillPoly(mask, tri - (lo * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
    return int(cv2.countNonZero(mask))


def points_in_box(points_rect: np.ndarray, hwl: np.ndarray, loc: np.ndarray, ry: float) -> np.ndarray:
    """(N,) bool: rect-frame points inside one KITTI box (h, w, l; bottom centre loc; rotation_y)."""
    d = points_rect - loc
    c, s = np.cos(ry), np.sin(ry)
    xl = c * d[:, 0] - s * d[:, 2]
    zl = s * d[:, 0] + c * d[:, 2]
    h, w, l = hwl
    return (np.abs(xl) <= l / 2) & (np.abs(zl) <= w / 2) & (d[:, 1] <= 0) & (d[:, 1] >= -h)


class _PointIndex:
    """Rect-frame points sorted by x, so a box's candidates are one contiguous slice (searchsorted)
    instead of a rotation of every point of the frame per object: the exact test then runs on the few
    points within the box's circumradius in x. Counts are identical to testing all points."""

    def __init__(self, pts_rect: np.ndarray) -> None:
        order = np.argsort(pts_rect[:, 0], kind="stable")
        self.pts = pts_rect[order]
        self.x = self.pts[:, 0]

    def count_in_box(self, hwl: np.ndarray, loc: np.ndarray, ry: float) -> int:
        _, w, l = hwl
        r = 0.5 * float(np.hypot(l, w)) + 1e-6  # |x - loc_x| <= circumradius for every point inside
        a = int(np.searchsorted(self.x, loc[0] - r, side="left"))
        b = int(np.searchsorted(self.x, loc[0] + r, side="right"))
        if b <= a:
            return 0
        return int(points_in_box(self.pts[a:b], hwl, loc, ry).sum())


def _compiled_counter(pts_rect: np.ndarray):
    """`_PointIndex.count_in_box` by the compiled kernel: every point tested, no sort (same counts)."""
    from kitti.synth import kernels as K

    pts = np.ascontiguousarray(pts_rect)

    def count(hwl: np.ndarray, loc: np.ndarray, ry: float) -> int:
        h, w, l = (float(x) for x in hwl)
        return int(K.count_in_box(pts, h, w, l, np.asarray(loc, np.float64), np.cos(ry), np.sin(ry)))

    return count


def _object_vertices(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vertex ids (K,) an object's faces (F,3) use, ascending, and the faces as indices into them."""
    vid = np.unique(faces)
    return vid, np.searchsorted(vid, faces)


def derive_labels(
    objects: list[PlacedObject],
    mesh: SceneMesh,
    fr: Frames,
    instance: np.ndarray,
    points: np.ndarray,
    rules: LabelRules = LabelRules(),
) -> tuple[Labels, dict]:
    """Labels of a frame from its objects, scene mesh (W frame), rendered instance mask (H,W) and
    LiDAR points (N,4) velodyne. Returns (Labels with DontCare regions, stats dict)."""
    calib = fr.calib
    H, W = instance.shape
    compiled = kernels_backend() == "numba"
    if compiled:
        from kitti.synth import kernels as K

        T = calib.T_rect_from_velo
        pts_rect = K.rect_points(points, np.ascontiguousarray(T[:3, :3]), T[:3, 3].copy())
        counts, vis_boxes = K.instance_stats(instance, len(objects) + 2)
        count_in_box = _compiled_counter(pts_rect)
        object_vertices = K.object_vertices
    else:
        pts_rect = transform(calib.T_rect_from_velo, points[:, :3].astype(np.float64))
        counts = np.bincount(instance.ravel(), minlength=len(objects) + 2)
        count_in_box = _PointIndex(pts_rect).count_in_box
        object_vertices = _object_vertices
    rows: list[tuple] = []
    dontcare: list[np.ndarray] = []
    stats = {"in_view": 0, "labelled": 0, "dontcare": 0, "hidden": 0}
    for ob in objects:
        visible_px = int(counts[ob.instance]) if ob.instance < len(counts) else 0
        a, b = ob.faces
        faces = mesh.faces[a:b]
        vid, local = object_vertices(faces)
        verts_rect = transform(fr.T_rect_from_W, mesh.vertices[vid])
        full = projected_box(calib, verts_rect, local)
        if full is None:
            continue
        box = np.clip(full, [0, 0, 0, 0], [W - 1, H - 1, W - 1, H - 1])
        bw, bh = box[2] - box[0], box[3] - box[1]
        if bw <= 0 or bh <= 0:
            continue
        stats["in_view"] += 1
        full_area = max((full[2] - full[0]) * (full[3] - full[1]), 1e-9)
        trunc = float(np.clip(1.0 - bw * bh / full_area, 0.0, 1.0))
        sil = _silhouette_pixels(calib, verts_rect, local, (W, H))
        vis = visible_px / max(sil, 1)
        loc = transform(fr.T_rect_from_W, np.array([[ob.x, ob.y, ob.z]]))[0]
        ry = float(wrap_angle(-ob.yaw - np.pi / 2))
        hwl = np.array([ob.h, ob.w, ob.l])
        n_pts = count_in_box(hwl, loc, ry)
        occ_levels = rules.occ_levels
        if vis >= occ_levels[0]:
            occ = 0
        elif vis >= occ_levels[1]:
            occ = 1
        elif vis >= occ_levels[2]:
            occ = 2
        else:
            occ = -1
        if occ < 0 or loc[2] > rules.max_distance or bh < rules.min_height or n_pts < rules.min_points:
            if visible_px == 0:
                stats["hidden"] += 1
                continue
            if compiled:
                vb = vis_boxes[ob.instance].astype(np.float64) + [0, 0, 1, 1]
            else:
                ys, xs = np.nonzero(instance == ob.instance)
                vb = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.float64)
            vb = np.clip(vb, [0, 0, 0, 0], [W - 1, H - 1, W - 1, H - 1])
            if (vb[2] - vb[0]) >= rules.min_dontcare_px and (vb[3] - vb[1]) >= rules.min_dontcare_px:
                dontcare.append(vb)
                stats["dontcare"] += 1
            else:
                stats["hidden"] += 1
            continue
        alpha = float(wrap_angle(ry - np.arctan2(loc[0], loc[2])))
        rows.append((ob.kitti_type, trunc, occ, alpha, box, hwl, loc, ry))
        stats["labelled"] += 1
    if rows:
        labels = Labels(
            type=np.array([r[0] for r in rows], dtype=object),
            truncation=np.array([r[1] for r in rows]),
            occlusion=np.array([r[2] for r in rows]),
            alpha=np.array([r[3] for r in rows]),
            box2d=np.stack([r[4] for r in rows]),
            hwl=np.stack([r[5] for r in rows]),
            location=np.stack([r[6] for r in rows]),
            rotation_y=np.array([r[7] for r in rows]),
            dontcare=np.array(dontcare).reshape(-1, 4),
        )
    else:
        e = Labels.empty()
        labels = Labels(
            e.type,
            e.truncation,
            e.occlusion,
            e.alpha,
            e.box2d,
            e.hwl,
            e.location,
            e.rotation_y,
            None,
            np.array(dontcare).reshape(-1, 4),
        )
    return labels, stats
