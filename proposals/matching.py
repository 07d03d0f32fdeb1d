"""Matching 2D proposals to ground truth, and the labelling rules of the paper's second setting.

Boxes are xyxy in image_2 pixels, continuous coordinates: a box covers [x1, x2) x [y1, y2) and its area
is (x2 - x1) * (y2 - y1), 0 for an empty box (x2 <= x1 or y2 <= y1).

Labelling (Feng et al. 2019, Sec. IV-C), for each proposal and its best-overlapping labelled object:

- IoU >= ``pos_iou`` (0.5): a positive of the object's class, or Background when that class is not one
  of the store's classes ("proposals ... from other object classes are marked as Background").
- training pool (``role="pool"``): IoU < ``neg_iou`` (0.2) is Background, ``neg_iou <= IoU < pos_iou``
  is left out ("ignored");
- test set (``role="test"``): every IoU < ``pos_iou`` is Background (the 0.2-0.5 band included).
- a proposal that is not a positive by IoU and has >= ``dontcare_frac`` of its area inside one DontCare
  region is neither ("dontcare", dropped): it may well be an unlabelled object.
- without a Background class (the "perfect" setting) a proposal below ``pos_iou`` is dropped
  ("unmatched").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

KIND_POSITIVE = 0
KIND_BACKGROUND = 1
KIND_IGNORED = 2
KIND_DONTCARE = 3
KIND_UNMATCHED = 4
KIND_NAMES: tuple[str, ...] = ("positive", "background", "ignored", "dontcare", "unmatched")


def _as_boxes(x: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return a.reshape(0, 4)
    if a.ndim != 2 or a.shape[1] != 4:
        raise ValueError(f"{name}: expected (N, 4) xyxy boxes, got shape {a.shape}")
    return a


def box_areas(boxes: np.ndarray) -> np.ndarray:
    """(N,4) xyxy -> (N,) areas in px^2, 0 for empty boxes."""
    b = _as_boxes(boxes, "boxes")
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def pairwise_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,4), (M,4) xyxy -> (N,M) intersection areas in px^2."""
    a = _as_boxes(a, "a")
    b = _as_boxes(b, "b")
    w = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    h = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    return np.clip(w, 0, None) * np.clip(h, 0, None)


def pairwise_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,4), (M,4) xyxy -> (N,M) intersection over union; 0 where the union is empty."""
    a = _as_boxes(a, "a")
    b = _as_boxes(b, "b")
    inter = pairwise_intersection(a, b)
    union = box_areas(a)[:, None] + box_areas(b)[None, :] - inter
    out = np.zeros_like(inter)
    np.divide(inter, union, out=out, where=union > 0)
    return out


def dontcare_fraction(boxes: np.ndarray, dontcare: np.ndarray | None) -> np.ndarray:
    """(N,) largest fraction of each box's area inside a single DontCare region (M,4); 0 without
    regions or for an empty box."""
    boxes = _as_boxes(boxes, "boxes")
    dc = _as_boxes(np.zeros((0, 4)) if dontcare is None else dontcare, "dontcare")
    if len(boxes) == 0 or len(dc) == 0:
        return np.zeros(len(boxes))
    inter = pairwise_intersection(boxes, dc).max(axis=1)
    area = box_areas(boxes)
    out = np.zeros(len(boxes))
    np.divide(inter, area, out=out, where=area > 0)
    return out


def match_boxes(proposals: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best ground truth of each proposal: ((N,) IoU, (N,) index into gt, -1 when no gt overlaps).

    Ties go to the lower gt index."""
    iou = pairwise_iou(proposals, gt)
    n = iou.shape[0]
    if iou.shape[1] == 0:
        return np.zeros(n), np.full(n, -1, dtype=np.int64)
    idx = iou.argmax(axis=1)
    best = iou[np.arange(n), idx]
    return best, np.where(best > 0, idx, -1).astype(np.int64)


@dataclass(frozen=True)
class Assignment:
    """Result of `assign_labels` for N proposals.

    labels: (N,) int64 ids into the class names, -1 for a dropped proposal. kind: (N,) int8, one of the
    KIND_* codes. iou: (N,) best IoU with a labelled object. gt_index: (N,) that object's index, -1 none.
    counts: number of proposals of each kind, Background split by reason, positives per class.
    """

    labels: np.ndarray
    kind: np.ndarray
    iou: np.ndarray
    gt_index: np.ndarray
    counts: dict[str, Any] = field(default_factory=dict)

    @property
    def keep(self) -> np.ndarray:
        """(N,) bool: the proposal becomes a sample (a positive or Background)."""
        return self.labels >= 0


def assign_labels(
    proposals: np.ndarray,
    gt_boxes: np.ndarray,
    gt_classes: np.ndarray,
    class_names: tuple[str, ...],
    *,
    background: str | None = None,
    dontcare: np.ndarray | None = None,
    role: str = "pool",
    pos_iou: float = 0.5,
    neg_iou: float = 0.2,
    dontcare_frac: float = 0.5,
) -> Assignment:
    """Label N proposals (N,4) against M labelled objects (gt_boxes (M,4), gt_classes (M,) paper class
    names) by the rules in the module docstring.

    class_names: the store's classes (ids of `Assignment.labels`); background: the name of the
    Background class in class_names, or None (no Background: low-IoU proposals are "unmatched").
    role: "pool" or "test". dontcare: (D,4) DontCare regions of the frame.
    """
    if role not in ("pool", "test"):
        raise ValueError(f"assign_labels: role must be 'pool' or 'test', got {role!r}")
    if background is not None and background not in class_names:
        raise ValueError(f"assign_labels: background {background!r} is not in {class_names}")
    gt_classes = np.asarray(gt_classes, dtype=object).reshape(-1)
    proposals = _as_boxes(proposals, "proposals")
    gt_boxes = _as_boxes(gt_boxes, "gt_boxes")
    if len(gt_classes) != len(gt_boxes):
        raise ValueError(f"assign_labels: {len(gt_boxes)} gt boxes but {len(gt_classes)} gt classes")
    n = len(proposals)
    iou, gt_index = match_boxes(proposals, gt_boxes)
    name_to_id = {c: i for i, c in enumerate(class_names) if c != background}
    matched_id = np.array(
        [name_to_id.get(gt_classes[g], -1) if g >= 0 else -1 for g in gt_index], dtype=np.int64
    )
    positive_iou = iou >= pos_iou
    low = iou < neg_iou if role == "pool" else ~positive_iou
    in_dontcare = (dontcare_fraction(proposals, dontcare) >= dontcare_frac) & ~positive_iou

    bg_id = class_names.index(background) if background is not None else -1
    kind = np.full(n, KIND_IGNORED, dtype=np.int8)
    labels = np.full(n, -1, dtype=np.int64)
    pos = positive_iou & (matched_id >= 0)
    other_class = positive_iou & (matched_id < 0)
    kind[pos] = KIND_POSITIVE
    labels[pos] = matched_id[pos]
    if background is None:
        kind[~pos] = KIND_UNMATCHED
    else:
        bg_low = low & ~in_dontcare
        kind[other_class | bg_low] = KIND_BACKGROUND
        labels[other_class | bg_low] = bg_id
        kind[in_dontcare] = KIND_DONTCARE
    counts: dict[str, Any] = {name: int((kind == k).sum()) for k, name in enumerate(KIND_NAMES)}
    if background is not None:
        counts["background_other_class"] = int(other_class.sum())
        counts["background_low_iou"] = counts["background"] - counts["background_other_class"]
    counts["per_class"] = {c: int((labels == i).sum()) for i, c in enumerate(class_names)}
    return Assignment(labels=labels, kind=kind, iou=iou, gt_index=gt_index, counts=counts)
