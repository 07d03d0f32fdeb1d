"""Recall of the proposal stage (the paper's Table II): how many labelled objects get a proposal.

For every labelled object (DontCare excluded) and every proposal of a frame, with IoU from
`proposals.matching.pairwise_iou` (xyxy image pixels):

- ``recall``: fraction of objects with a proposal of **any** class at IoU >= ``iou`` (the pipeline's
  sense: the object gets a frustum, and the LiDAR ConvNet decides its class);
  ``recall_same_class``: the proposal must also carry the object's paper class.
- ``mean_best_iou``: mean over objects of the best IoU with any proposal (0 when none overlaps).
- ``precision``: fraction of a class's proposals that reach IoU >= ``iou`` with some object (of any class);
  ``precision_same_class``: with an object of the proposal's class. Proposals that match no object and lie
  mostly (>= 50 % of their area) inside one DontCare region are left out of precision, as KITTI's
  evaluation does. Matching is by best IoU, not one-to-one (duplicates each count).
- ``by_difficulty``: KITTI's cumulative levels over objects: Easy (difficulty 0), Moderate (0-1), Hard
  (0-2); objects outside all levels count only in the class totals.
- ``by_height`` (2D box height in pixels: `HEIGHT_BINS`, KITTI's 25 and 40 px thresholds and 80) and
  ``by_occlusion`` (KITTI's occlusion 0-3) per class, and ``types``: the same object statistics per KITTI
  type (Car, Van, Pedestrian, ...), where a detector's misses are; ``frustal recall --breakdown`` prints them.

`evaluate_recall` returns the JSON document of ``frustal recall --json``:
``{"iou", "source", "split", "n_frames", "classes": {name: {...}}, "overall": {...}}``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import DTypeLike

from kitti import DIFFICULTY_NAMES, PAPER_CLASSES, Boxes2D, Labels

#: 2D box height bins (pixels) of ``by_height``: KITTI's 25 px (Moderate/Hard) and 40 px (Easy) limits, 80.
HEIGHT_BINS: dict[str, tuple[float, float]] = {
    "<25": (0.0, 25.0),
    "25-40": (25.0, 40.0),
    "40-80": (40.0, 80.0),
    ">=80": (80.0, float("inf")),
}


@dataclass
class RecallAccumulator:
    """Per-object and per-proposal match records, gathered frame by frame."""

    iou: float = 0.5
    gt_class: list[np.ndarray] = field(default_factory=list)
    gt_difficulty: list[np.ndarray] = field(default_factory=list)
    gt_best: list[np.ndarray] = field(default_factory=list)
    gt_best_same: list[np.ndarray] = field(default_factory=list)
    gt_type: list[np.ndarray] = field(default_factory=list)
    gt_height: list[np.ndarray] = field(default_factory=list)
    gt_occlusion: list[np.ndarray] = field(default_factory=list)
    p_class: list[np.ndarray] = field(default_factory=list)
    p_best: list[np.ndarray] = field(default_factory=list)
    p_best_same: list[np.ndarray] = field(default_factory=list)
    p_ignored: list[np.ndarray] = field(default_factory=list)
    n_frames: int = 0

    def add(self, labels: Labels, boxes: Boxes2D) -> None:
        """Add one frame: its labels and its proposals (classes ids into PAPER_CLASSES)."""
        from proposals.matching import dontcare_fraction, pairwise_iou

        gt_cls = labels.paper_class_ids
        iou = pairwise_iou(labels.box2d, boxes.xyxy)  # (M objects, N proposals)
        same = gt_cls[:, None] == boxes.classes[None, :]
        m, n = iou.shape
        self.gt_class.append(gt_cls)
        self.gt_difficulty.append(labels.difficulty)
        self.gt_best.append(iou.max(axis=1) if n else np.zeros(m))
        self.gt_best_same.append(np.where(same, iou, 0).max(axis=1) if n else np.zeros(m))
        self.gt_type.append(np.asarray(labels.type, dtype=object).reshape(-1))
        self.gt_height.append(np.asarray(labels.box2d[:, 3] - labels.box2d[:, 1], dtype=np.float64))
        self.gt_occlusion.append(np.asarray(labels.occlusion, dtype=np.int64).reshape(-1))
        p_best = iou.max(axis=0) if m else np.zeros(n)
        self.p_class.append(boxes.classes)
        self.p_best.append(p_best)
        self.p_best_same.append(np.where(same, iou, 0).max(axis=0) if m else np.zeros(n))
        dc = labels.dontcare if labels.dontcare is not None else np.zeros((0, 4))
        in_dc = dontcare_fraction(boxes.xyxy, dc) >= 0.5 if len(dc) and n else np.zeros(n, bool)
        self.p_ignored.append(in_dc & (p_best < self.iou))
        self.n_frames += 1

    def result(self, source: str = "", split: str = "") -> dict:
        """The recall document (see the module docstring)."""

        def cat(xs: list[np.ndarray], dt: DTypeLike = np.float64) -> np.ndarray:
            return np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)

        g_cls, g_diff = cat(self.gt_class, np.int64), cat(self.gt_difficulty, np.int64)
        g_best, g_same = cat(self.gt_best), cat(self.gt_best_same)
        g_type = np.concatenate(self.gt_type) if self.gt_type else np.zeros(0, object)
        g_h, g_occ = cat(self.gt_height), cat(self.gt_occlusion, np.int64)
        p_cls, p_best, p_same = cat(self.p_class, np.int64), cat(self.p_best), cat(self.p_best_same)
        p_ign = cat(self.p_ignored, bool)
        thr = self.iou

        def gt_stats(mask: np.ndarray) -> dict:
            n = int(mask.sum())
            return {
                "n_gt": n,
                "recall": float((g_best[mask] >= thr).mean()) if n else None,
                "recall_same_class": float((g_same[mask] >= thr).mean()) if n else None,
                "mean_best_iou": float(g_best[mask].mean()) if n else None,
            }

        def p_stats(mask: np.ndarray) -> dict:
            counted = mask & ~p_ign
            n = int(counted.sum())
            return {
                "n_proposals": int(mask.sum()),
                "precision": float((p_best[counted] >= thr).mean()) if n else None,
                "precision_same_class": float((p_same[counted] >= thr).mean()) if n else None,
            }

        def by_difficulty(mask: np.ndarray) -> dict:
            return {
                name: gt_stats(mask & (g_diff >= 0) & (g_diff <= level))
                for level, name in enumerate(DIFFICULTY_NAMES)
            }

        classes = {}
        for c, name in enumerate(PAPER_CLASSES):
            gm, pm = g_cls == c, p_cls == c
            if not gm.any() and not pm.any():
                continue
            classes[name] = {
                **gt_stats(gm),
                **p_stats(pm),
                "by_difficulty": by_difficulty(gm),
                "by_height": {
                    b: gt_stats(gm & (g_h >= lo) & (g_h < hi)) for b, (lo, hi) in HEIGHT_BINS.items()
                },
                "by_occlusion": {str(o): gt_stats(gm & (g_occ == o)) for o in range(4)},
            }
        types = {str(t): gt_stats(g_type == t) for t in sorted(set(g_type.tolist()))}
        every_g, every_p = np.ones(len(g_cls), bool), np.ones(len(p_cls), bool)
        overall = {**gt_stats(every_g), **p_stats(every_p), "by_difficulty": by_difficulty(every_g)}
        return {
            "iou": thr,
            "source": source,
            "split": split,
            "n_frames": self.n_frames,
            "classes": classes,
            "overall": overall,
            "types": types,
        }


def evaluate_recall(
    frames: Iterable[tuple[Labels, Boxes2D]], iou: float = 0.5, source: str = "", split: str = ""
) -> dict:
    """Recall document of (labels, proposals) pairs, one a frame."""
    acc = RecallAccumulator(iou=iou)
    for labels, boxes in frames:
        acc.add(labels, boxes)
    return acc.result(source, split)


def source_recall(
    data,
    source: str,
    split,
    iou: float = 0.5,
    progress: bool = True,
    scores: Sequence[float] | None = None,
    min_score: float = 0.0,
) -> dict:
    """Recall document (`RecallAccumulator.result`) of the proposal source spec ``source`` (e.g.
    ``pretrained``) on the labelled ``split`` of the KITTI-layout dataset root ``data``: what
    ``frustal recall --json`` writes. A frame without labels is a ValueError naming its label file.

    scores: also measure the source at each of these score thresholds, from the same single pass, into
    ``result["sweep"]`` (a list, one entry a threshold: ``score``, ``boxes_per_frame``, ``classes``
    {name: recall, precision, n_gt, n_proposals}). A cv2.dnn source then runs at the lowest of them
    when that is below its card's threshold; its boxes at or above the card's threshold are exactly its
    usual output (NMS keeps a box or not by the higher-scored boxes only), so the main table does not
    change. For other sources a threshold filters the boxes they return by score.

    min_score: the main table counts only the proposals scored at least this (an operating point above
    the source's own threshold, e.g. the second setting's ``data.pretrained_min_score``; recorded as
    ``result["min_score"]`` when > 0). The sweep is measured on everything the source returns."""
    import dataclasses
    import sys

    from tqdm import tqdm

    import proposals
    from kitti import KittiDataset
    from proposals.dnn import DnnSource

    ds = KittiDataset(data)
    ids = ds.ids(split)
    src = proposals.get_source(source)
    own = None  # the threshold of the source's usual output, when we lower it for the sweep
    sweep = sorted({float(t) for t in scores}) if scores else []
    bad = [t for t in [*sweep, min_score] if not 0.0 <= t <= 1.0]
    if bad:
        raise ValueError(f"score thresholds must be in [0, 1], got {bad}")
    if sweep and isinstance(src, DnnSource) and sweep[0] < src.card.score_threshold:
        own = src.card.score_threshold
        src.card = dataclasses.replace(src.card, score_threshold=sweep[0])
    floor = max(own or 0.0, min_score)  # the main table's threshold, when above what the source returns
    acc = RecallAccumulator(iou=iou)
    accs = [RecallAccumulator(iou=iou) for _ in sweep]
    bar = tqdm(ids, desc="recall", unit="frame", disable=not (progress and sys.stderr.isatty()), leave=False)
    for fid in bar:
        frame = ds.frame(fid)
        if frame.labels is None:
            raise ValueError(f"frame {fid}: recall needs labels, and {ds.path('label_2', fid)} is missing")
        boxes = src.propose(frame)
        acc.add(frame.labels, _at_least(boxes, floor) if floor > 0 else boxes)
        for t, a in zip(sweep, accs):
            a.add(frame.labels, _at_least(boxes, t))
    result = acc.result(source=source, split=str(split))
    if min_score > 0:
        result["min_score"] = float(min_score)
    if sweep:
        result["sweep"] = [_sweep_entry(t, a.result(), len(ids)) for t, a in zip(sweep, accs)]
    return result


def _at_least(boxes: Boxes2D, score: float) -> Boxes2D:
    return boxes[boxes.scores >= score]


def _sweep_entry(score: float, r: dict, n_frames: int) -> dict:
    keys = ("recall", "precision", "n_gt", "n_proposals")
    return {
        "score": score,
        "boxes_per_frame": r["overall"]["n_proposals"] / max(n_frames, 1),
        "classes": {name: {k: c[k] for k in keys} for name, c in r["classes"].items()},
    }


def format_sweep(result: dict) -> str:
    """The score sweep as text: one row a threshold, recall / precision per class that has proposals."""
    sweep = result.get("sweep") or []
    names = [
        n
        for n, c in result["classes"].items()
        if any(e["classes"].get(n, {}).get("n_proposals") for e in sweep)
    ]
    head = f"{'score':>6} {'boxes/frame':>11} | " + " ".join(f"{n + ' rec / prec':>24}" for n in names)
    lines = [f"recall / precision by score threshold (IoU >= {result['iou']})", head, "-" * len(head)]
    for e in sweep:
        cells = []
        for n in names:
            c = e["classes"].get(n, {})
            cells.append(f"{_f(c.get('recall')) + ' / ' + _f(c.get('precision')):>24}")
        lines.append(f"{e['score']:>6.3f} {e['boxes_per_frame']:>11.1f} | " + " ".join(cells))
    return "\n".join(lines)


def _f(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def format_table(result: dict) -> str:
    """Table II as text: one row a class (and 'All'), then recall per difficulty."""
    head = (
        f"{'class':<14} {'n_gt':>6} {'n_prop':>7} {'recall':>7} {'rec_cls':>7} {'mBestIoU':>8} "
        f"{'prec':>6} {'prec_cls':>8} | " + " ".join(f"{d:>8}" for d in DIFFICULTY_NAMES)
    )
    lines = [
        f"proposal recall at IoU >= {result['iou']} ({result['source']}"
        + (f", score >= {result['min_score']:g}" if result.get("min_score") else "")
        + f", split {result['split']}, {result['n_frames']} frames)",
        head,
        "-" * len(head),
    ]
    rows = list(result["classes"].items()) + [("All", result["overall"])]
    for name, r in rows:
        diff = " ".join(f"{_f(r['by_difficulty'][d]['recall']):>8}" for d in DIFFICULTY_NAMES)
        lines.append(
            f"{name:<14} {r['n_gt']:>6} {r['n_proposals']:>7} {_f(r['recall']):>7} "
            f"{_f(r['recall_same_class']):>7} {_f(r['mean_best_iou']):>8} {_f(r['precision']):>6} "
            f"{_f(r['precision_same_class']):>8} | {diff}"
        )
    lines.append(
        "recall per difficulty: KITTI's cumulative levels (Moderate includes Easy); "
        "rec_cls/prec_cls: class must match"
    )
    return "\n".join(lines)


def format_breakdown(result: dict) -> str:
    """Where the objects without a proposal are: recall (and n_gt) per class by 2D box height and by
    occlusion, then per KITTI type."""
    hb, oc = list(HEIGHT_BINS), [str(o) for o in range(4)]

    def cell(r: dict) -> str:
        return f"{_f(r['recall']):>5} ({r['n_gt']:>4})"

    head = f"{'class':<14} | " + " ".join(f"{'h ' + b:>12}" for b in hb) + " | "
    head += " ".join(f"{'occ ' + o:>12}" for o in oc)
    lines = ["recall (n_gt) by 2D box height in pixels and by KITTI occlusion", head, "-" * len(head)]
    for name, r in result["classes"].items():
        if "by_height" not in r or not r["n_gt"]:
            continue
        lines.append(
            f"{name:<14} | "
            + " ".join(f"{cell(r['by_height'][b]):>12}" for b in hb)
            + " | "
            + " ".join(f"{cell(r['by_occlusion'][o]):>12}" for o in oc)
        )
    lines += ["", f"{'KITTI type':<15} {'n_gt':>6} {'recall':>7} {'mBestIoU':>8}"]
    for t, r in result.get("types", {}).items():
        lines.append(f"{t:<15} {r['n_gt']:>6} {_f(r['recall']):>7} {_f(r['mean_best_iou']):>8}")
    return "\n".join(lines)
