"""One frame + its proposals -> labelled samples (maps, raw targets, labels, table rows, counts).

Targets are kept raw here (metres: w, l, h and d, the Euclidean distance from the **velodyne origin**
to the object's 3D box centroid) and divided by the store's normalisers when the store is written,
because the "max" normaliser rule needs every frame first.

Classes: the "perfect" setting uses the five paper classes (`kitti.PAPER_CLASSES`) and no Background;
"pretrained" uses ("Small Vehicle", "Human", "Background"), and objects of the other paper classes
count as Background (paper Sec. IV-C). See `proposals.matching` for the labelling rules.

Role "unlabelled" (frames without label_2, a pool a person labels): no mining is possible, so every
proposal of non-zero size (with at least ``min_points``) is a sample, its label `UNKNOWN_LABEL` and its
target 0 until a person answers it; frames that do have label_2 are treated the same (their labels are
not read).

Labelled objects whose 3D box lies entirely behind the camera (every corner at rectified z <= min_depth)
cannot be seen in the image: they are left out of the matching (counted ``gt_behind_camera``). An
object that straddles the image plane (a truncated object beside the camera, centroid possibly behind
it) is kept: its visible part is in front and in its box.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from frustum.config import ExtractConfig
from frustum.extract import extract_frame
from frustum.store import TABLE_DTYPE, UNKNOWN_LABEL, empty_geometry, empty_table, gather_points
from kitti import BACKGROUND, KITTI_TYPES, PAPER_CLASSES, Boxes2D, Frame, Labels
from kitti.boxes3d import box_centres_uv, frustum_angle
from proposals.matching import KIND_NAMES, assign_labels

PRETRAINED_CLASSES: tuple[str, ...] = ("Small Vehicle", "Human", BACKGROUND)


def class_setup(setting: str, taxonomy: str = "paper") -> tuple[tuple[str, ...], str | None]:
    """(class names, Background name or None) of a setting; taxonomy "kitti": KITTI's eight types instead
    of the paper's classes (with Background in "pretrained")."""
    if setting == "perfect":
        return (KITTI_TYPES if taxonomy == "kitti" else PAPER_CLASSES), None
    if setting == "pretrained":
        return ((*KITTI_TYPES, BACKGROUND) if taxonomy == "kitti" else PRETRAINED_CLASSES), BACKGROUND
    raise ValueError(f"unknown setting {setting!r}; known: perfect, pretrained")


@dataclass
class FrameSamples:
    """The samples of one frame. maps: (k,2,S,S) float16; raw: (k,4) float64 w, l, h, d metres (NaN
    rows for Background); labels: (k,) int64; table: (k,) TABLE_DTYPE; counts: counters of this frame;
    gt_dims: (m,4) w, l, h, d of every labelled object in front of the camera (for the "max" rule);
    points (M,4) float32 and point_offsets (k+1,) int64: the samples' frustum points (velodyne frame,
    `frustum.store`), None unless asked for; geometry (k,) `frustum.store.GEOMETRY_DTYPE`: each sample's
    labelled 3D box and frustum frame."""

    maps: np.ndarray
    raw: np.ndarray
    labels: np.ndarray
    table: np.ndarray
    counts: Counter
    gt_dims: np.ndarray
    points: np.ndarray | None = None
    point_offsets: np.ndarray | None = None
    geometry: np.ndarray | None = None


def sample_geometry(frame: Frame, clipped: np.ndarray, gt_index: np.ndarray) -> np.ndarray:
    """(k,) `GEOMETRY_DTYPE` rows of k samples of `frame`: clipped (k,4) proposal boxes (image_2 pixels) and
    gt_index (k,) rows of the matched objects in `frame.labels` (-1: none, the box stays NaN)."""
    g = empty_geometry(len(clipped))
    if not len(clipped):
        return g
    g["frustum_angle"] = frustum_angle(frame.calib, box_centres_uv(clipped))
    g["rect_from_velo"] = frame.calib.T_rect_from_velo[:3]
    has = np.asarray(gt_index) >= 0
    if has.any() and frame.labels is not None:
        lab = frame.labels
        j = np.asarray(gt_index)[has]
        g["center"][has] = lab.centers_rect[j]
        g["hwl"][has] = lab.hwl[j]
        g["rotation_y"][has] = lab.rotation_y[j]
    return g


def object_dims(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """((m,4) w, l, h, d in metres, (m,) largest rectified z of the 3D box corners) of the frame's
    labelled objects.

    d: Euclidean distance from the velodyne origin to the 3D centroid (Labels.centers_rect taken to the
    velodyne frame with calib.rect_to_velo)."""
    labels = frame.labels
    if labels is None or len(labels) == 0:
        return np.zeros((0, 4)), np.zeros(0)
    centres = labels.centers_rect
    d = np.linalg.norm(frame.calib.rect_to_velo(centres), axis=1)
    dims = np.stack([labels.hwl[:, 1], labels.hwl[:, 2], labels.hwl[:, 0], d], axis=1)
    return dims, labels.corners_rect()[:, :, 2].max(axis=1)


def frame_samples(
    frame: Frame,
    boxes: Boxes2D,
    source_name: str,
    cfg: ExtractConfig,
    role: str,
    keep_points: bool = False,
) -> FrameSamples:
    """Extract, label and describe the proposals `boxes` of `frame` (which must have labels unless
    `role` is "unlabelled"); `keep_points` keeps each sample's frustum points.

    Drops, in this order and each counted: zero-size boxes (after clipping), proposals the labelling
    leaves out (ignored IoU band, DontCare, unmatched), samples with n_points < cfg.min_points."""
    if frame.labels is None and role != "unlabelled":
        raise ValueError(
            f"frame {frame.id}: has no labels (label_2); extract needs them to label samples "
            "(a pool of unlabelled frames: frustal active --annotator person --pool-split SPLIT)"
        )
    counts: Counter = Counter()
    maps, info = extract_frame(frame, boxes, cfg.frustum, keep_points=keep_points)
    clipped = np.stack([info["x1"], info["y1"], info["x2"], info["y2"]], axis=1)
    counts["proposals"] += len(boxes)
    zero = info["zero_size"]
    counts["zero_size"] += int(zero.sum())
    if role == "unlabelled":
        return _unlabelled_samples(frame, boxes, source_name, cfg, maps, info, clipped, counts)
    labels: Labels = frame.labels  # type: ignore[assignment]  # a labelled role has labels (checked above)
    class_names, background = class_setup(cfg.setting, cfg.taxonomy)
    dims, z_front = object_dims(frame)
    front = np.flatnonzero(z_front > cfg.frustum.min_depth)
    counts["gt_objects"] += len(labels)
    counts["gt_behind_camera"] += len(labels) - len(front)

    paper = labels.paper_classes
    a = assign_labels(
        clipped,
        labels.box2d[front],
        (labels.type if cfg.taxonomy == "kitti" else paper)[front],
        class_names,
        background=background,
        dontcare=labels.dontcare,
        role=role,
        pos_iou=cfg.mining.pos_iou,
        neg_iou=cfg.mining.neg_iou,
        dontcare_frac=cfg.mining.dontcare_frac,
    )
    live = ~zero
    for k, name in enumerate(KIND_NAMES):
        counts[name] += int(((a.kind == k) & live).sum())
    if background is not None:
        bg_other = live & (a.labels == class_names.index(background)) & (a.iou >= cfg.mining.pos_iou)
        counts["background_other_class"] += int(bg_other.sum())
    keep = a.keep & live
    few = keep & (info["n_points"] < cfg.min_points)
    counts["min_points"] += int(few.sum())
    keep &= ~few
    idx = np.flatnonzero(keep)
    counts["samples"] += len(idx)
    counts["empty"] += int(info["empty"][idx].sum())

    # the matched object's row in `labels` (-1: none); `front` may be empty (a frame whose labelled
    # objects are all behind the camera, or none at all, still gives Background proposals)
    gt_all = np.full(len(a.gt_index), -1, dtype=np.int64)
    matched = a.gt_index >= 0
    gt_all[matched] = front[a.gt_index[matched]]
    gt = gt_all[idx]
    lab = a.labels[idx]
    for i, c in enumerate(class_names):
        counts[f"class:{c}"] += int((lab == i).sum())
    is_obj = lab != (class_names.index(background) if background is not None else -1)
    raw = np.full((len(idx), 4), np.nan)
    raw[is_obj] = dims[gt[is_obj]]

    table = empty_table(len(idx))
    table["frame_id"] = frame.id
    table["x1"], table["y1"], table["x2"], table["y2"] = clipped[idx].T
    table["source"] = source_name
    table["score"] = boxes.scores[idx]
    table["iou"] = a.iou[idx]
    table["gt_index"] = gt
    has = gt >= 0
    if has.any():
        table["gt_class"][has] = paper[gt[has]].astype(str)
        table["kitti_type"][has] = labels.type[gt[has]].astype(str)
        table["difficulty"][has] = labels.difficulty[gt[has]]
    table["n_points"] = info["n_points"][idx]
    table["empty"] = info["empty"][idx]
    table["distance"] = raw[:, 3]
    return FrameSamples(
        maps=maps[idx].astype(np.float16),
        raw=raw,
        labels=lab.astype(np.int64),
        table=table,
        counts=counts,
        gt_dims=dims[front],
        geometry=sample_geometry(frame, clipped[idx], np.where(is_obj, gt, -1)),
        **_kept_points(info, idx),
    )


def _kept_points(info: dict[str, np.ndarray], idx: np.ndarray) -> dict[str, np.ndarray | None]:
    if "points" not in info:
        return {"points": None, "point_offsets": None}
    points, offsets = gather_points(info["points"], info["point_offsets"], idx)
    return {"points": points, "point_offsets": offsets}


def _unlabelled_samples(
    frame: Frame,
    boxes: Boxes2D,
    source_name: str,
    cfg: ExtractConfig,
    maps: np.ndarray,
    info: dict[str, np.ndarray],
    clipped: np.ndarray,
    counts: Counter,
) -> FrameSamples:
    """Role "unlabelled": every proposal of non-zero size with >= min_points is a sample of unknown
    label (module doc); table: the proposal's box, source and score, iou NaN, no matched object."""
    keep = ~info["zero_size"]
    few = keep & (info["n_points"] < cfg.min_points)
    counts["min_points"] += int(few.sum())
    idx = np.flatnonzero(keep & ~few)
    counts["samples"] += len(idx)
    counts["unlabelled"] += len(idx)
    counts["empty"] += int(info["empty"][idx].sum())
    table = empty_table(len(idx))
    table["frame_id"] = frame.id
    table["x1"], table["y1"], table["x2"], table["y2"] = clipped[idx].T
    table["source"] = source_name
    table["score"] = boxes.scores[idx]
    table["iou"] = np.nan
    table["n_points"] = info["n_points"][idx]
    table["empty"] = info["empty"][idx]
    return FrameSamples(
        maps=maps[idx].astype(np.float16),
        raw=np.full((len(idx), 4), np.nan),
        labels=np.full(len(idx), UNKNOWN_LABEL, dtype=np.int64),
        table=table,
        counts=counts,
        gt_dims=np.zeros((0, 4)),
        geometry=sample_geometry(frame, clipped[idx], np.full(len(idx), -1)),
        **_kept_points(info, idx),
    )


def summarise_counts(counts: Counter, class_names: tuple[str, ...]) -> dict[str, Any]:
    """Counters -> the meta.json ``counts`` dict (per-class counts nested)."""
    out: dict[str, Any] = {k: int(v) for k, v in counts.items() if not k.startswith("class:")}
    out["per_class"] = {c: int(counts.get(f"class:{c}", 0)) for c in class_names}
    return out


__all__ = [
    "PRETRAINED_CLASSES",
    "TABLE_DTYPE",
    "FrameSamples",
    "class_setup",
    "frame_samples",
    "object_dims",
    "sample_geometry",
    "summarise_counts",
]
