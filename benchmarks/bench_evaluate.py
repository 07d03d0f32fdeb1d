"""Benchmark of `frustal evaluate`'s metric (`eval.kitti_metric.evaluate`) on a KITTI-val-size set (3,769
frames) against a naive per-frame Python loop of the same rules (pure-Python box clipping and matching),
in the same run, on the same frames; the two must give the same numbers (AP, AOS and the heading error).

The frames are synthesised here: objects of KITTI's types at random places in front of a KITTI-like camera
(2D boxes projected from the 3D boxes), DontCare regions, and detections that are jittered copies of the
objects (some missed, some duplicated, some of the neighbour class) plus false positives.

    .venv/bin/python benchmarks/bench_evaluate.py [--frames 3769] [--naive-frames 3769] [--seed 0]

The naive loop runs on the first --naive-frames frames (all by default); the rate ratio is per frame, and
the numbers of both are compared on those frames. Prints a table and writes
benchmarks/results/evaluate.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from eval.kitti_metric import (  # noqa: E402
    BOX_KINDS,
    CLASSES,
    DIFFICULTIES,
    HEADING_IOU,
    HEADING_LEVEL,
    MAX_OCCLUSION,
    MAX_TRUNCATION,
    MIN_HEIGHT,
    N_SAMPLE_PTS,
    NEIGHBOURS,
    MetricConfig,
    average_precision,
    evaluate,
    has_orientation,
    heading_summary,
    score_thresholds,
)
from kitti.labels import Labels, box3d_corners  # noqa: E402

FOCAL, CU, CV = 721.5, 609.6, 172.9  # KITTI's P2
WIDTH, HEIGHT = 1242, 375
SIZES = {  # mean h, w, l (metres) and the share of objects per type (roughly KITTI's)
    "Car": ((1.53, 1.63, 3.88), 0.55),
    "Van": ((2.21, 1.90, 5.08), 0.06),
    "Truck": ((3.25, 2.59, 10.1), 0.03),
    "Pedestrian": ((1.76, 0.66, 0.84), 0.12),
    "Person_sitting": ((1.27, 0.59, 0.80), 0.01),
    "Cyclist": ((1.74, 0.60, 1.76), 0.05),
    "Misc": ((1.91, 1.51, 3.58), 0.03),
    "DontCare": (None, 0.15),
}


def _project(hwl: np.ndarray, loc: np.ndarray, ry: np.ndarray) -> np.ndarray:
    """(N,4) image boxes of 3D boxes in front of the camera, clipped to the image."""
    c = box3d_corners(hwl, loc, ry)
    z = np.clip(c[..., 2], 0.5, None)
    u = FOCAL * c[..., 0] / z + CU
    v = FOCAL * c[..., 1] / z + CV
    box = np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], axis=1)
    box[:, [0, 2]] = np.clip(box[:, [0, 2]], 0, WIDTH - 1)
    box[:, [1, 3]] = np.clip(box[:, [1, 3]], 0, HEIGHT - 1)
    return box


def _frame(rng: np.random.Generator) -> tuple[Labels, Labels]:
    names = list(SIZES)
    share = np.array([SIZES[n][1] for n in names])
    n = int(rng.poisson(7))
    types = rng.choice(names, size=n, p=share / share.sum())
    dontcare = types == "DontCare"
    types = types[~dontcare]
    n = len(types)
    hwl = np.array([SIZES[t][0] for t in types]).reshape(-1, 3) * rng.normal(1, 0.08, (n, 3))
    z = rng.uniform(4, 70, n)
    x = rng.uniform(-0.6, 0.6, n) * z
    loc = np.stack([x, rng.normal(1.65, 0.1, n), z], axis=1)
    ry = rng.uniform(-math.pi, math.pi, n)
    box = _project(hwl, loc, ry)
    alpha = ry - np.arctan2(loc[:, 0], loc[:, 2])
    gt = Labels(
        type=types,
        truncation=rng.choice([0.0, 0.0, 0.0, 0.2, 0.4, 0.7], n),
        occlusion=rng.choice([0, 0, 1, 2, 3], n),
        alpha=alpha,
        box2d=box,
        hwl=hwl,
        location=loc,
        rotation_y=ry,
        dontcare=_random_boxes(rng, int(dontcare.sum())),
    )
    # detections: most objects found with jitter, some twice, a Van sometimes called Car; false positives
    found = rng.random(n) < 0.85
    extra = rng.random(n) < 0.08
    src = np.concatenate([np.flatnonzero(found), np.flatnonzero(found & extra)])
    m = len(src)
    d_type = gt.type[src].copy()
    d_type[(d_type == "Van") & (rng.random(m) < 0.3)] = "Car"
    d_hwl = gt.hwl[src] * rng.normal(1, 0.05, (m, 3))
    d_loc = gt.location[src] + rng.normal(0, 1, (m, 3)) * [0.25, 0.06, 0.4]
    d_ry = gt.rotation_y[src] + rng.normal(0, 0.15, m)
    n_fp = int(rng.poisson(3))
    fp_type = rng.choice(list(CLASSES), n_fp)
    fp_hwl = np.array([SIZES[t][0] for t in fp_type]).reshape(-1, 3)
    fp_z = rng.uniform(4, 70, n_fp)
    fp_loc = np.stack([rng.uniform(-0.6, 0.6, n_fp) * fp_z, np.full(n_fp, 1.65), fp_z], axis=1)
    fp_ry = rng.uniform(-math.pi, math.pi, n_fp)
    all_loc = np.concatenate([d_loc, fp_loc])
    all_ry = np.concatenate([d_ry, fp_ry])
    all_hwl = np.concatenate([d_hwl, fp_hwl])
    det = Labels(
        type=np.concatenate([d_type, fp_type]).astype(object),
        truncation=np.full(m + n_fp, -1.0),
        occlusion=np.full(m + n_fp, -1),
        alpha=all_ry - np.arctan2(all_loc[:, 0], all_loc[:, 2]),
        box2d=_project(all_hwl, all_loc, all_ry) + rng.normal(0, 2, (m + n_fp, 4)),
        hwl=all_hwl,
        location=all_loc,
        rotation_y=all_ry,
        score=np.concatenate([rng.uniform(0.3, 1.0, m), rng.uniform(0.0, 0.7, n_fp)]),
    )
    return gt, det


def _random_boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    x1 = rng.uniform(0, WIDTH - 80, n)
    y1 = rng.uniform(100, HEIGHT - 40, n)
    return np.stack([x1, y1, x1 + rng.uniform(20, 80, n), y1 + rng.uniform(15, 40, n)], axis=1)


# --- the naive loop: the same rules, one frame at a time, in plain Python ----------------------------


def _clip_area(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> float:
    def area(p):
        return 0.5 * sum(
            p[i][0] * p[(i + 1) % len(p)][1] - p[(i + 1) % len(p)][0] * p[i][1] for i in range(len(p))
        )

    if area(a) < 0:
        a = a[::-1]
    if area(b) < 0:
        b = b[::-1]
    poly = a
    for e in range(len(b)):
        (x0, y0), (x1, y1) = b[e], b[(e + 1) % len(b)]
        out = []
        for i in range(len(poly)):
            (cx, cy), (nx, ny) = poly[i], poly[(i + 1) % len(poly)]
            sc = (x1 - x0) * (cy - y0) - (y1 - y0) * (cx - x0)
            sn = (x1 - x0) * (ny - y0) - (y1 - y0) * (nx - x0)
            if sc >= 0:
                out.append((cx, cy))
            if (sc >= 0) != (sn >= 0):
                t = sc / (sc - sn)
                out.append((cx + t * (nx - cx), cy + t * (ny - cy)))
        poly = out
        if len(poly) < 3:
            return 0.0
    return abs(area(poly))


def _naive_overlap(kind: str, d: Labels, j: int, g: Labels, i: int) -> float:
    if kind == "2d":
        a, b = d.box2d[j], g.box2d[i]
        iw = min(a[2], b[2]) - max(a[0], b[0])
        ih = min(a[3], b[3]) - max(a[1], b[1])
        if iw <= 0 or ih <= 0:
            return 0.0
        inter = iw * ih
        return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)
    ca = [
        tuple(p)
        for p in box3d_corners(d.hwl[j : j + 1], d.location[j : j + 1], d.rotation_y[j : j + 1])[0, :4][
            :, [0, 2]
        ]
    ]
    cb = [
        tuple(p)
        for p in box3d_corners(g.hwl[i : i + 1], g.location[i : i + 1], g.rotation_y[i : i + 1])[0, :4][
            :, [0, 2]
        ]
    ]
    inter = _clip_area(ca, cb)
    (ha, wa, la), (hb, wb, lb) = d.hwl[j], g.hwl[i]
    if kind == "bev":
        union = wa * la + wb * lb - inter
    else:
        ya, yb = d.location[j, 1], g.location[i, 1]
        inter *= max(0.0, min(ya, yb) - max(ya - ha, yb - hb))
        union = ha * wa * la + hb * wb * lb - inter
    return inter / union if union > 0 else 0.0


def _naive_stats(ov, gt_ign, det_ign, score, dc_share, min_ov, compute_fp, thresh, aos, g_alpha, d_alpha):
    nd, ng = len(det_ign), len(gt_ign)
    assigned = [False] * nd
    below = [compute_fp and score[j] < thresh for j in range(nd)]
    tp = fp = fn = 0
    sim = 0.0
    scores, pairs = [], []
    for i in range(ng):
        best, valid, max_iou, took_ignored = -1, None, 0.0, False
        for j in range(nd):
            if assigned[j] or below[j] or ov[j][i] <= min_ov:
                continue
            if not compute_fp:
                if valid is None or score[j] > valid:
                    best, valid = j, score[j]
            elif det_ign[j] == 0 and (ov[j][i] > max_iou or took_ignored):
                best, valid, max_iou, took_ignored = j, 1.0, ov[j][i], False
            elif valid is None and det_ign[j] == 1:
                best, valid, took_ignored = j, 1.0, True
        if valid is None:
            fn += gt_ign[i] == 0
        elif gt_ign[i] == 1 or det_ign[best] == 1:
            assigned[best] = True
        else:
            tp += 1
            if aos:
                sim += (1 + math.cos(g_alpha[i] - d_alpha[best])) / 2
            scores.append(score[best])
            pairs.append((best, i))
            assigned[best] = True
    if compute_fp:
        fp = sum(1 for j in range(nd) if not (assigned[j] or det_ign[j] != 0 or below[j]))
        for share in dc_share:
            for j in range(nd):
                if not (assigned[j] or det_ign[j] != 0 or below[j]) and share[j] > min_ov:
                    assigned[j] = True
                    fp -= 1
    return tp, fp, fn, sim, scores, pairs


def naive_evaluate(gts: list[Labels], dets: list[Labels], cfg: MetricConfig) -> dict:
    aos_on = has_orientation(dets)
    out: dict = {}
    for name in CLASSES:
        keep = {name, NEIGHBOURS.get(name, name)}
        frames = []
        for gt, det in zip(gts, dets):
            g = gt[np.array([t in keep for t in gt.type], dtype=bool)]
            d = det[np.array([t == name for t in det.type], dtype=bool)]
            ov = {
                k: [[_naive_overlap(k, d, j, g, i) for i in range(len(g))] for j in range(len(d))]
                for k in BOX_KINDS
            }
            share = []
            for b in gt.dontcare:
                row = []
                for a in d.box2d:
                    iw = min(a[2], b[2]) - max(a[0], b[0])
                    ih = min(a[3], b[3]) - max(a[1], b[1])
                    area = (a[2] - a[0]) * (a[3] - a[1])
                    row.append(max(iw, 0) * max(ih, 0) / area if area > 0 else 0.0)
                share.append(row)
            frames.append((g, d, ov, share))
        res: dict = {k: {} for k in (*BOX_KINDS, "aos")}
        for level, diff in enumerate(DIFFICULTIES):
            flags = []
            for g, d, _, _ in frames:
                gi = [
                    0
                    if (
                        g.type[i] == name
                        and g.occlusion[i] <= MAX_OCCLUSION[level]
                        and g.truncation[i] <= MAX_TRUNCATION[level]
                        and g.box2d[i, 3] - g.box2d[i, 1] > MIN_HEIGHT[level]
                    )
                    else 1
                    for i in range(len(g))
                ]
                di = [0 if d.box2d[j, 3] - d.box2d[j, 1] >= MIN_HEIGHT[level] else 1 for j in range(len(d))]
                flags.append((gi, di))
            n_gt = sum(gi.count(0) for gi, _ in flags)
            for kind in BOX_KINDS:
                if n_gt == 0:
                    res[kind][diff] = None
                    continue
                thr = cfg.threshold(name)
                v = []
                for (g, d, ov, _share), (gi, di) in zip(frames, flags):
                    v += _naive_stats(
                        ov[kind], gi, di, d.score, [], thr, False, 0.0, False, g.alpha, d.alpha
                    )[4]
                th = score_thresholds(np.array(v), n_gt)
                counts = np.zeros((len(th), 4))
                with_aos = aos_on and kind == "2d"
                for t, thresh in enumerate(th):
                    for (g, d, ov, share), (gi, di) in zip(frames, flags):
                        dc = share if kind == "2d" else []
                        tp, fp, fn, sim, _, _ = _naive_stats(
                            ov[kind], gi, di, d.score, dc, thr, True, thresh, with_aos, g.alpha, d.alpha
                        )
                        counts[t] += (tp, fp, fn, sim)
                ap, orient = average_precision(counts, cfg.metric)
                res[kind][diff] = ap
                if kind == "2d":
                    res["aos"][diff] = orient if with_aos else None
            if level == HEADING_LEVEL and aos_on:
                errs = []
                for (g, d, ov, _share), (gi, di) in zip(frames, flags):
                    pairs = _naive_stats(
                        ov["2d"], gi, di, d.score, [], HEADING_IOU, False, 0.0, False, g.alpha, d.alpha
                    )[5]
                    for j, i in pairs:
                        e = (d.alpha[j] - g.alpha[i] + math.pi) % (2 * math.pi) - math.pi
                        errs.append(abs(math.degrees(e)))
                res["heading"] = heading_summary(np.array(errs))
        out[name] = res
    return out


def _same(fast: dict, naive: dict) -> float:
    """Largest difference between the two evaluators' numbers (AP points; the heading's median degrees
    and shares); inf where one has a number the other lacks."""
    worst = 0.0
    for name in CLASSES:
        for kind in (*BOX_KINDS, "aos"):
            for diff in DIFFICULTIES:
                a = (fast[name].get(kind) or {}).get(diff)
                b = naive[name][kind].get(diff)
                if (a is None) != (b is None):
                    return math.inf
                if a is not None:
                    worst = max(worst, abs(a - b))
        a, b = fast[name].get("heading"), naive[name].get("heading")
        if (a is None) != (b is None) or (a is not None and a["n"] != b["n"]):
            return math.inf
        if a is not None and a["n"]:
            worst = max(worst, *(abs(a[k] - b[k]) for k in ("median_deg", "within_30", "flipped")))
    return worst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3769, help="frames (default 3,769: KITTI's val split)")
    ap.add_argument("--naive-frames", type=int, default=None, help="frames for the naive loop (default all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "evaluate.json")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    pairs = [_frame(rng) for _ in range(args.frames)]
    gts, dets = [p[0] for p in pairs], [p[1] for p in pairs]
    n_naive = min(args.naive_frames or args.frames, args.frames)
    cfg = MetricConfig()

    t0 = time.perf_counter()
    evaluate(gts[:2], dets[:2], cfg)  # numba compiles (or loads its cache) once
    warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast_doc = evaluate(gts, dets, cfg)
    fast_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast_sub = (
        evaluate(gts[:n_naive], dets[:n_naive], cfg)["classes"]
        if n_naive < args.frames
        else fast_doc["classes"]
    )
    fast_sub_s = time.perf_counter() - t0 if n_naive < args.frames else fast_s
    t0 = time.perf_counter()
    naive = naive_evaluate(gts[:n_naive], dets[:n_naive], cfg)
    naive_s = time.perf_counter() - t0
    diff = _same(fast_sub, naive)

    n_obj = sum(len(g) for g in gts)
    n_det = sum(len(d) for d in dets)
    result = {
        "frames": args.frames,
        "objects": n_obj,
        "detections": n_det,
        "seed": args.seed,
        "load_1min": os.getloadavg()[0],
        "frustal_first_call_s": warm,
        "frustal_s": fast_s,
        "frustal_frames_per_s": args.frames / fast_s,
        "naive_frames": n_naive,
        "naive_s": naive_s,
        "naive_frames_per_s": n_naive / naive_s,
        "frustal_s_on_naive_frames": fast_sub_s,
        "speedup_per_frame": (naive_s / n_naive) / (fast_s / args.frames),
        "max_ap_difference": diff,
        "car_moderate_3d_ap": fast_doc["classes"]["Car"]["3d"]["moderate"],
        "car_heading": fast_doc["classes"]["Car"]["heading"],
        "n_sample_pts": N_SAMPLE_PTS,
    }
    print(f"{args.frames} frames, {n_obj} objects, {n_det} detections (load {result['load_1min']:.2f})")
    print(f"{'evaluator':<26}{'frames':>8}{'seconds':>10}{'frames/s':>11}")
    print(f"{'frustal (numba)':<26}{args.frames:>8}{fast_s:>10.2f}{result['frustal_frames_per_s']:>11.0f}")
    print(f"{'naive per-frame loop':<26}{n_naive:>8}{naive_s:>10.2f}{result['naive_frames_per_s']:>11.1f}")
    print(
        f"speed-up per frame: {result['speedup_per_frame']:.0f}x; first call (compile/cache) {warm:.1f} s; "
        f"largest difference between the two (AP, heading): {diff:.2e}"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if diff < 1e-6 else 1


if __name__ == "__main__":
    sys.exit(main())
