"""KITTI's official object metric: 2D, bird's-eye-view and 3D average precision, and AOS.

The rules are those of KITTI's object devkit (``evaluate_object``), restated here:

- Classes Car, Pedestrian, Cyclist. A ground-truth Van is neither a positive nor a negative for Car, nor a
  Person_sitting for Pedestrian: a Car detection on it is neither true nor false ("neighbour classes");
  objects of other types play no part for the class.
- Difficulty (cumulative: Hard counts Easy and Moderate objects too): an object counts at a level when its
  2D box is taller than 40 / 25 / 25 px, its occlusion <= 0 / 1 / 2 and its truncation <= 0.15 / 0.3 / 0.5;
  otherwise it is ignored there (a detection on it is neither true nor false). A detection shorter than the
  level's height (2D box) is ignored likewise: it may match, it is never a false positive.
- A detection is a true positive when its overlap with an object is above the class's threshold (strictly;
  official 0.7 Car, 0.5 Pedestrian and Cyclist, in 2D, BEV and 3D alike). Each object takes one detection:
  the highest-scored while the score thresholds are collected, the best-overlapping when a threshold is
  scored; a second detection of an object is a false positive.
- DontCare regions are image regions: a detection unassigned to any object whose 2D box lies inside one
  (intersection over the detection's area above the threshold) is not a false positive of the 2D metric
  (and AOS). They have no 3D box, so BEV and 3D do not use them (as in the devkit).
- Precision is measured at up to 41 score thresholds, taken from the sorted true-positive scores at recall
  steps of 1/40 of the class's object count; each precision is the maximum over the higher recalls.
  AP|R40 averages the thresholds 1..40 (recall 1/40 .. 1), AP|R11 the thresholds 0, 4, .., 40 (recall
  0, 0.1, .., 1). The threshold i stands for recall i/40 only when there are enough objects (about 40 or
  more): a class with few objects gets the devkit's coarse numbers (one perfectly found object: R11 9.09,
  R40 0).
- AOS (with the 2D matching) weighs each true positive by (1 + cos(alpha_gt - alpha_det)) / 2; it is
  computed only when no detection of the evaluated classes has the devkit's "no orientation" alpha -10.
- The heading error (beyond the devkit; only where AOS is computed): per class, |wrap(alpha_det -
  alpha_gt)| in degrees (0..180) over the detections matched to the objects counted at Hard (cumulative:
  Easy and Moderate objects too), matched as the first pass collects the score thresholds (each object,
  in label order, takes its highest-scored unassigned detection of the class) with 2D IoU above 0.5 for
  every class (`HEADING_IOU`). Not counted: a detection on no object, on a DontCare region, on a
  neighbour-class object (Van, Person_sitting) or on an object outside Hard (too occluded, truncated or
  short), and a detection shorter than Hard's 25 px. Reported as the median, the shares within 30 degrees
  and flipped (above 150), and the number of pairs.

Boxes: 2D xyxy image_2 pixels (area (x2-x1)*(y2-y1)); 3D KITTI boxes in the rectified camera frame
(`kitti.box_iou`). AP and AOS are in percent.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import DTypeLike

from kitti.box_iou import pair_iou
from kitti.errors import KittiFormatError
from kitti.labels import Labels, angle_error, read_labels
from proposals.matching import box_areas

CLASSES: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
NEIGHBOURS: dict[str, str] = {"Car": "Van", "Pedestrian": "Person_sitting"}
DIFFICULTIES: tuple[str, ...] = ("easy", "moderate", "hard")
MIN_HEIGHT: tuple[float, ...] = (40.0, 25.0, 25.0)
MAX_OCCLUSION: tuple[int, ...] = (0, 1, 2)
MAX_TRUNCATION: tuple[float, ...] = (0.15, 0.30, 0.50)
OFFICIAL_IOU: dict[str, float] = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
BOX_KINDS: tuple[str, ...] = ("2d", "bev", "3d")
METRICS: tuple[str, ...] = ("R40", "R11")
N_SAMPLE_PTS = 41
NO_ORIENTATION = -10.0
"""The devkit's alpha for "no orientation": a set with it anywhere gets no AOS."""
HEADING_IOU = 0.5
"""2D IoU a detection needs (strictly above) for its heading to be compared, every class alike."""
HEADING_LEVEL = DIFFICULTIES.index("hard")
WITHIN_DEG, FLIPPED_DEG = 30.0, 150.0


@dataclass(frozen=True)
class MetricConfig:
    """metric: "R40" or "R11". iou: overlap threshold per class (2D, BEV and 3D alike); classes missing
    from it take `OFFICIAL_IOU`."""

    metric: str = "R40"
    iou: Mapping[str, float] = field(default_factory=dict)
    classes: tuple[str, ...] = CLASSES

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise ValueError(f"metric {self.metric!r}: expected one of {', '.join(METRICS)}")
        for name, value in self.iou.items():
            if name not in CLASSES:
                raise ValueError(f"IoU for {name!r}: KITTI's evaluated classes are {', '.join(CLASSES)}")
            if not 0.0 < float(value) < 1.0:
                raise ValueError(f"IoU for {name} must be in (0, 1), got {value}")

    def threshold(self, name: str) -> float:
        return float(self.iou.get(name, OFFICIAL_IOU[name]))


def parse_iou(text: str | None) -> dict[str, float]:
    """``"Car=0.5,Pedestrian=0.25"`` -> {"Car": 0.5, "Pedestrian": 0.25}; ValueError naming the bad item."""
    out: dict[str, float] = {}
    for item in (text or "").split(","):
        item = item.strip()
        if not item:
            continue
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--iou item {item!r}: expected CLASS=VALUE, e.g. Car=0.5")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--iou item {item!r}: {value!r} is not a number") from None
    return out


# --- reading a result folder -------------------------------------------------------------------------


def read_results(path: str | Path) -> Labels:
    """A KITTI result file (16 fields a line, the last the score); an empty file is no detections.

    Errors (`KittiFormatError`, naming file and line): a line of another field count, a non-number, an
    unknown type, a line without a score.
    """
    path = Path(path)
    det = read_labels(path)
    if len(det) and det.score is None:
        lineno = next(i for i, raw in enumerate(path.read_text().splitlines(), 1) if raw.split())
        raise KittiFormatError(path, "result line has 15 fields, expected 16 (the last the score)", lineno)
    if det.score is None:
        det = replace(det, score=np.zeros(0))  # an empty result file
    return det


# --- the devkit's per-frame statistics, compiled ------------------------------------------------------


@njit(cache=True)
def _frame_statistics(
    ov: np.ndarray,
    nd: int,
    ng: int,
    gt_ign: np.ndarray,
    det_ign: np.ndarray,
    score: np.ndarray,
    dc_ov: np.ndarray,
    ndc: int,
    min_ov: float,
    compute_fp: bool,
    thresh: float,
    compute_aos: bool,
    gt_alpha: np.ndarray,
    det_alpha: np.ndarray,
    tp_det: np.ndarray,
    tp_gt: np.ndarray,
) -> tuple[int, int, int, float, int]:
    """One frame, one class and difficulty. ov: (nd*ng,) det-major overlaps; gt_ign / det_ign: 0 counts,
    1 ignored; dc_ov: (ndc*nd,) share of each detection inside each DontCare region.
    Returns tp, fp, fn, orientation similarity, and the number of true positives written to tp_det /
    tp_gt (their frame-local detection and object indices; only when not compute_fp)."""
    no_det = -np.inf
    assigned = np.zeros(nd, np.bool_)
    below = np.zeros(nd, np.bool_)
    if compute_fp:
        for j in range(nd):
            below[j] = score[j] < thresh
    tp = 0
    fp = 0
    fn = 0
    sim = 0.0
    n_scores = 0
    for i in range(ng):
        det_idx = -1
        valid = no_det
        max_iou = 0.0
        assigned_ignored = False
        for j in range(nd):
            if assigned[j] or below[j]:
                continue
            o = ov[j * ng + i]
            if o <= min_ov:
                continue
            if not compute_fp:
                if score[j] > valid:  # while collecting thresholds: the highest-scored detection
                    det_idx = j
                    valid = score[j]
            elif det_ign[j] == 0 and (o > max_iou or assigned_ignored):
                max_iou = o  # at a threshold: the best overlap, a counted detection before an ignored one
                det_idx = j
                valid = 1.0
                assigned_ignored = False
            elif valid == no_det and det_ign[j] == 1:
                det_idx = j
                valid = 1.0
                assigned_ignored = True
        if valid == no_det:
            if gt_ign[i] == 0:
                fn += 1
        elif gt_ign[i] == 1 or det_ign[det_idx] == 1:
            assigned[det_idx] = True  # an ignored object or detection: neither true nor false
        else:
            tp += 1
            if compute_aos:
                sim += (1.0 + math.cos(gt_alpha[i] - det_alpha[det_idx])) / 2.0
            if not compute_fp:
                tp_det[n_scores] = det_idx
                tp_gt[n_scores] = i
                n_scores += 1
            assigned[det_idx] = True
    if compute_fp:
        for j in range(nd):
            if not (assigned[j] or det_ign[j] != 0 or below[j]):
                fp += 1
        n_stuff = 0
        for k in range(ndc):
            for j in range(nd):
                if assigned[j] or det_ign[j] != 0 or below[j]:
                    continue
                if dc_ov[k * nd + j] > min_ov:
                    assigned[j] = True
                    n_stuff += 1
        fp -= n_stuff
    return tp, fp, fn, sim, n_scores


@njit(cache=True)
def _sweep(
    ov, ov_off, gt_off, det_off, gt_ign, det_ign, score, dc_ov, dc_off, ndc, min_ov, fp, aos, ga, da, th
):
    """`_frame_statistics` over all frames (offsets gt_off, det_off, ov_off, dc_off (F+1,)) at each score
    threshold th (T,): ((T, 4) tp, fp, fn, similarity summed over frames, and when not fp (the first
    pass, th = [0]) the true positives' (detection, object) index pairs (K,) (K,) into the flat arrays,
    each object with its highest-scored overlapping detection)."""
    out = np.zeros((len(th), 4))
    tp_det = np.empty(0 if fp else len(gt_ign), np.int64)
    tp_gt = np.empty_like(tp_det)
    n = 0
    for f in range(len(gt_off) - 1):
        g0, g1 = gt_off[f], gt_off[f + 1]
        d0, d1 = det_off[f], det_off[f + 1]
        for t in range(len(th)):
            res = _frame_statistics(
                ov[ov_off[f] : ov_off[f + 1]],
                d1 - d0,
                g1 - g0,
                gt_ign[g0:g1],
                det_ign[d0:d1],
                score[d0:d1],
                dc_ov[dc_off[f] : dc_off[f + 1]],
                ndc[f],
                min_ov,
                fp,
                th[t],
                aos,
                ga[g0:g1],
                da[d0:d1],
                tp_det[n:],
                tp_gt[n:],
            )
            out[t, 0] += res[0]
            out[t, 1] += res[1]
            out[t, 2] += res[2]
            out[t, 3] += res[3]
            tp_det[n : n + res[4]] += d0
            tp_gt[n : n + res[4]] += g0
            n += res[4]
    return out, tp_det[:n], tp_gt[:n]


def score_thresholds(tp_scores: np.ndarray, n_gt: int) -> np.ndarray:
    """The devkit's score thresholds: from the true-positive scores sorted high to low, the one nearest
    each recall step of 1/(N_SAMPLE_PTS - 1), the last always kept."""
    v = np.sort(np.asarray(tp_scores, dtype=np.float64))[::-1]
    out = []
    current = 0.0
    for i, s in enumerate(v):
        left = (i + 1) / n_gt
        right = (i + 2) / n_gt if i < len(v) - 1 else left
        if right - current < current - left and i < len(v) - 1:
            continue
        out.append(s)
        current += 1.0 / (N_SAMPLE_PTS - 1.0)
    return np.array(out, dtype=np.float64)


def average_precision(counts: np.ndarray, metric: str) -> tuple[float, float]:
    """(AP, AOS) in percent from the (T, 4) tp, fp, fn, similarity counts of `_counts`."""
    prec = np.zeros(N_SAMPLE_PTS)
    orient = np.zeros(N_SAMPLE_PTS)
    t = len(counts)
    if t:
        tp, fp = counts[:, 0], counts[:, 1]
        den = tp + fp
        np.divide(tp, den, out=prec[:t], where=den > 0)
        np.divide(counts[:, 3], den, out=orient[:t], where=den > 0)
        prec = np.maximum.accumulate(prec[::-1])[::-1]
        orient = np.maximum.accumulate(orient[::-1])[::-1]
    if metric == "R40":
        pick = slice(1, N_SAMPLE_PTS)
    else:
        pick = slice(0, N_SAMPLE_PTS, 4)
    n = len(range(N_SAMPLE_PTS)[pick])
    return float(prec[pick].sum() / n * 100.0), float(orient[pick].sum() / n * 100.0)


# --- one class over all frames -----------------------------------------------------------------------


@dataclass(frozen=True)
class _Flat:
    """The boxes of all frames, one row a box, in frame order; frame: (N,) the frame index of each."""

    frame: np.ndarray
    type: np.ndarray
    box2d: np.ndarray
    hwl: np.ndarray
    location: np.ndarray
    rotation_y: np.ndarray
    alpha: np.ndarray
    occlusion: np.ndarray
    truncation: np.ndarray
    score: np.ndarray

    def take(self, mask: np.ndarray) -> _Flat:
        return _Flat(**{k: v[mask] for k, v in self.__dict__.items()})


def _flatten(sets: Sequence[Labels]) -> tuple[_Flat, np.ndarray, np.ndarray]:
    """(boxes, dontcare (K,4), dontcare frame index (K,)) of the frames' labels or results."""

    def cat(name: str, empty_shape: tuple[int, ...], dtype: DTypeLike = np.float64) -> np.ndarray:
        parts = [np.asarray(getattr(s, name)) for s in sets]
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(empty_shape, dtype)

    sizes = np.array([len(s) for s in sets], dtype=np.int64)
    flat = _Flat(
        frame=np.repeat(np.arange(len(sets)), sizes),
        type=cat("type", (0,), object),
        box2d=cat("box2d", (0, 4)).reshape(-1, 4),
        hwl=cat("hwl", (0, 3)).reshape(-1, 3),
        location=cat("location", (0, 3)).reshape(-1, 3),
        rotation_y=cat("rotation_y", (0,)),
        alpha=cat("alpha", (0,)),
        occlusion=cat("occlusion", (0,), np.int64),
        truncation=cat("truncation", (0,)),
        score=np.concatenate([np.zeros(len(s)) if s.score is None else s.score for s in sets])
        if len(sets)
        else np.zeros(0),
    )
    dc_sizes = np.array([len(s.dontcare) for s in sets], dtype=np.int64)
    dc = cat("dontcare", (0, 4)).reshape(-1, 4)
    return flat, dc, np.repeat(np.arange(len(sets)), dc_sizes)


def _offsets(counts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def _block_pairs(n_rows: np.ndarray, n_cols: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (row, column) pair within each frame, row-major per frame: (pair offsets (F+1,), global row
    index (P,), global column index (P,)) for n_rows / n_cols (F,) boxes a frame."""
    counts = n_rows * n_cols
    pair_off = _offsets(counts)
    fr = np.repeat(np.arange(len(counts)), counts)
    local = np.arange(pair_off[-1]) - pair_off[fr]
    cols = np.maximum(n_cols[fr], 1)
    return pair_off, _offsets(n_rows)[fr] + local // cols, _offsets(n_cols)[fr] + local % cols


def _intersection_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P,) intersection areas of the image boxes a[p] and b[p] (P,4 xyxy, px^2)."""
    w = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    h = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    return np.clip(w, 0, None) * np.clip(h, 0, None)


@dataclass(frozen=True)
class _ClassData:
    """The objects (the class and its neighbour) and detections (the class) of all frames, flat with
    per-frame offsets; overlaps per box kind flat, detection-major within a frame."""

    gt: _Flat
    det: _Flat
    gt_off: np.ndarray
    det_off: np.ndarray
    gt_valid: np.ndarray  # 1 the class itself, 0 its neighbour
    ov: dict[str, np.ndarray]
    ov_off: np.ndarray
    dc_ov: np.ndarray
    dc_off: np.ndarray
    n_dc: np.ndarray


def _class_data(
    name: str, gts: _Flat, dets: _Flat, dc: np.ndarray, dc_frame: np.ndarray, n: int
) -> _ClassData:
    g = gts.take(np.isin(gts.type, [name, NEIGHBOURS.get(name, name)]))
    d = dets.take(dets.type == name)
    ng = np.bincount(g.frame, minlength=n)
    nd = np.bincount(d.frame, minlength=n)
    ov_off, jj, ii = _block_pairs(nd, ng)
    inter = _intersection_2d(d.box2d[jj], g.box2d[ii])
    union = box_areas(d.box2d)[jj] + box_areas(g.box2d)[ii] - inter
    iou2d = np.zeros_like(inter)
    np.divide(inter, union, out=iou2d, where=union > 0)
    bev, iou3d = pair_iou((d.hwl, d.location, d.rotation_y), (g.hwl, g.location, g.rotation_y), jj, ii)
    n_dc = np.bincount(dc_frame, minlength=n) * (nd > 0)
    keep_dc = (nd > 0)[dc_frame]
    dc_off, kk, dj = _block_pairs(n_dc, nd)
    share = _intersection_2d(dc[keep_dc][kk], d.box2d[dj])
    area = box_areas(d.box2d)[dj]
    np.divide(share, area, out=share, where=area > 0)
    share[area <= 0] = 0.0
    return _ClassData(
        gt=g,
        det=d,
        gt_off=_offsets(ng),
        det_off=_offsets(nd),
        gt_valid=(g.type == name).astype(np.int8),
        ov={"2d": iou2d, "bev": bev, "3d": iou3d},
        ov_off=ov_off,
        dc_ov=share,
        dc_off=dc_off,
        n_dc=n_dc.astype(np.int64),
    )


def _ignore_flags(c: _ClassData, level: int) -> tuple[np.ndarray, np.ndarray]:
    """(gt_ign, det_ign) at a difficulty: 0 counts, 1 ignored (a neighbour-class object, an object
    outside the level, a detection shorter than the level's height)."""
    # An object exactly at the minimum height is ignored (the devkit's <=), a detection only below it.
    g, d = c.gt, c.det
    outside = (
        (g.occlusion > MAX_OCCLUSION[level])
        | (g.truncation > MAX_TRUNCATION[level])
        | (g.box2d[:, 3] - g.box2d[:, 1] <= MIN_HEIGHT[level])
    )
    gt_ign = ((c.gt_valid == 0) | outside).astype(np.int8)
    det_ign = (d.box2d[:, 3] - d.box2d[:, 1] < MIN_HEIGHT[level]).astype(np.int8)
    return gt_ign, det_ign


@dataclass(frozen=True)
class ClassResult:
    """AP per box kind and difficulty (percent; None where the class has no counted object), AOS and the
    heading error (`heading_summary`; both None without orientation), and the counted objects per
    difficulty."""

    ap: dict[str, dict[str, float | None]]
    aos: dict[str, float | None] | None
    n_gt: dict[str, int]
    heading: dict[str, float | int | None] | None = None


def heading_summary(err_deg: np.ndarray) -> dict[str, float | int | None]:
    """{"median_deg", "within_30", "flipped", "n"} of (K,) absolute heading errors in degrees (0..180):
    the median (degrees), the shares (0..1) at most 30 and above 150 degrees, and K; None but n where K
    is 0."""
    err = np.asarray(err_deg, dtype=np.float64)
    if len(err) == 0:
        return {"median_deg": None, "within_30": None, "flipped": None, "n": 0}
    return {
        "median_deg": float(np.median(err)),
        "within_30": float(np.mean(err <= WITHIN_DEG)),
        "flipped": float(np.mean(err > FLIPPED_DEG)),
        "n": len(err),
    }


def heading_errors(c: _ClassData, pairs: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(K,) |wrap(alpha_det - alpha_gt)| in degrees of the class's matched pairs (the module docstring's
    heading rule), in frame order. pairs: the (detection, object) indices of the first pass at Hard in
    2D at `HEADING_IOU`, where the AP's pass already made them."""
    if pairs is None:
        gt_ign, det_ign = _ignore_flags(c, HEADING_LEVEL)
        frames = (c.ov["2d"], c.ov_off, c.gt_off, c.det_off, gt_ign, det_ign, c.det.score, c.dc_ov, c.dc_off)
        no_dc = np.zeros_like(c.n_dc)  # the first pass never reads DontCare: unmatched detections stay out
        pairs = _sweep(*frames, no_dc, HEADING_IOU, False, False, c.gt.alpha, c.det.alpha, np.zeros(1))[1:]
    tp_det, tp_gt = pairs
    return np.degrees(angle_error(c.det.alpha[tp_det], c.gt.alpha[tp_gt]))


def _evaluate_class(name: str, c: _ClassData, cfg: MetricConfig, compute_aos: bool) -> ClassResult:
    """One class over all frames."""
    min_ov = cfg.threshold(name)
    ap: dict[str, dict[str, float | None]] = {k: {} for k in BOX_KINDS}
    aos: dict[str, float | None] = {}
    n_gt: dict[str, int] = {}
    no_dc = np.zeros_like(c.n_dc)
    pairs = None
    for level, diff in enumerate(DIFFICULTIES):
        gt_ign, det_ign = _ignore_flags(c, level)
        n = int((gt_ign == 0).sum())
        n_gt[diff] = n
        for kind in BOX_KINDS:
            if n == 0:
                ap[kind][diff] = None
                if kind == "2d":
                    aos[diff] = None
                continue
            frames = (
                c.ov[kind],
                c.ov_off,
                c.gt_off,
                c.det_off,
                gt_ign,
                det_ign,
                c.det.score,
                c.dc_ov,
                c.dc_off,
            )
            n_dc = c.n_dc if kind == "2d" else no_dc
            alphas = (c.gt.alpha, c.det.alpha)
            first = _sweep(*frames, n_dc, min_ov, False, False, *alphas, np.zeros(1))
            if kind == "2d" and level == HEADING_LEVEL and min_ov == HEADING_IOU:
                pairs = first[1:]  # the heading's matching exactly (Pedestrian, Cyclist at 0.5)
            th = score_thresholds(c.det.score[first[1]], n)
            with_aos = compute_aos and kind == "2d"
            counts = _sweep(*frames, n_dc, min_ov, True, with_aos, *alphas, th)[0]
            ap_value, aos_value = average_precision(counts, cfg.metric)
            ap[kind][diff] = ap_value
            if kind == "2d":
                aos[diff] = aos_value if with_aos else None
    heading = heading_summary(heading_errors(c, pairs)) if compute_aos else None
    return ClassResult(ap=ap, aos=aos if compute_aos else None, n_gt=n_gt, heading=heading)


def has_orientation(dets: Sequence[Labels], classes: Sequence[str] = CLASSES) -> bool:
    """True when no detection of the classes has alpha -10 (the devkit's test for AOS)."""
    for d in dets:
        a = d.alpha[np.isin(d.type, list(classes))]
        if np.any(np.abs(a - NO_ORIENTATION) < 1e-6):
            return False
    return True


def evaluate(
    gts: Sequence[Labels], dets: Sequence[Labels], cfg: MetricConfig | None = None
) -> dict[str, Any]:
    """KITTI's metric over frames (gts[i], dets[i] of the same frame; dets need scores).

    Returns ``{"metric": "AP_R40"|"AP_R11", "classes": {name: {"2d"|"bev"|"3d": {"easy", "moderate",
    "hard"}, "aos": {...} | None, "heading": {"median_deg", "within_30", "flipped", "n"} | None, "n_gt":
    {...}, "iou": t}}, "n_frames"}`` (AP in percent, None where no object counts; aos and heading None
    without orientation, see `heading_summary` for the heading's units)."""
    cfg = cfg or MetricConfig()
    if len(gts) != len(dets):
        raise ValueError(f"evaluate: {len(gts)} label sets but {len(dets)} result sets")
    compute_aos = has_orientation(dets, cfg.classes)
    g, dc, dc_frame = _flatten(gts)
    d, _, _ = _flatten(dets)
    classes: dict[str, Any] = {}
    for name in cfg.classes:
        r = _evaluate_class(name, _class_data(name, g, d, dc, dc_frame, len(gts)), cfg, compute_aos)
        head = {"aos": r.aos, "heading": r.heading, "n_gt": r.n_gt, "iou": cfg.threshold(name)}
        classes[name] = {**r.ap, **head}
    return {"metric": f"AP_{cfg.metric}", "classes": classes, "n_frames": len(gts)}


def format_table(doc: Mapping[str, Any]) -> str:
    """The usual KITTI table of an `evaluate` document: one row a class and box kind."""
    title = f"KITTI object metric, {doc['metric'].replace('_', '|')} in %"
    if doc.get("split"):
        title += f", split {doc['split']}"
    lines = [
        title + f", {doc['n_frames']} frames",
        f"{'class':<11}{'box':<5}{'IoU':>5}{'Easy':>9}{'Moderate':>10}{'Hard':>8}",
    ]

    def cell(v: float | None) -> str:
        return "-" if v is None else f"{v:.2f}"

    for name, res in doc["classes"].items():
        for kind in (*BOX_KINDS, "aos"):
            row = res.get(kind)
            if row is None:
                continue
            iou = f"{res['iou']:.2f}" if kind != "aos" else ""
            vals = [cell(row[d]) for d in DIFFICULTIES]
            lines.append(f"{name:<11}{kind:<5}{iou:>5}{vals[0]:>9}{vals[1]:>10}{vals[2]:>8}")
        n = res["n_gt"]
        lines.append(f"{'':<11}{'n':<5}{'':>5}{n['easy']:>9}{n['moderate']:>10}{n['hard']:>8}")
    return "\n".join([*lines, "", *format_heading(doc)])


def format_heading(doc: Mapping[str, Any]) -> list[str]:
    """The heading-error rows of an `evaluate` document (one a class), or one line saying why none."""
    rows = {name: res.get("heading") for name, res in doc["classes"].items()}
    if all(h is None for h in rows.values()):
        return [f"heading error: not measured (some detection has alpha {NO_ORIENTATION:g}, no orientation)"]
    lines = [
        f"heading error |alpha_det - alpha_gt|, detections on Hard-level objects (2D IoU > {HEADING_IOU:g})",
        f"{'class':<11}{'pairs':>7}{'median deg':>12}{'<= 30 deg':>11}{'> 150 deg':>11}",
    ]
    for name, h in rows.items():
        if h is None or h["n"] == 0:
            lines.append(f"{name:<11}{0 if h is None else h['n']:>7}{'-':>12}{'-':>11}{'-':>11}")
            continue
        share = [f"{100 * h[k]:.1f}%" for k in ("within_30", "flipped")]
        lines.append(f"{name:<11}{h['n']:>7}{h['median_deg']:>12.2f}{share[0]:>11}{share[1]:>11}")
    return lines
