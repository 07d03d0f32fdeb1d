"""`detect`'s speed with and without the box stage, in the same run: frames/s over the same frames.

    .venv/bin/python benchmarks/bench_box.py DATA --split SPLIT [--frames 200] [--proposals gt]
        [--box-stage box] [--threads 2]

The baseline is the paper's reading (``--box-stage none``: the ConvNet's (w, l, h, d) on the ray); the
others add the box stage, the geometric fit, or both. Each configuration runs `Detector.detect` over the
same frames after one warm-up frame (frames are read once, before timing, so disk reads are not counted).
Prints a table and writes benchmarks/results/box.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from detector.pipeline import Detector, default_checkpoint  # noqa: E402
from kitti import KittiDataset  # noqa: E402
from proposals import get_source  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--split", default="val")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--proposals", default="gt")
    ap.add_argument("--box-stage", default="box")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "box.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    ds = KittiDataset(args.data)
    ids = ds.ids(args.split)[: args.frames + 1]
    frames = [ds.frame(i) for i in ids]
    source = get_source(args.proposals)
    proposals = [source.propose(f) for f in frames]
    ckpts = default_checkpoint(args.proposals)
    configs = {
        "none (the ConvNet's box on the ray)": {"box_stage": None, "fit_to_points": False},
        "box stage": {"box_stage": args.box_stage, "fit_to_points": False},
        "ConvNet + fit to points": {"box_stage": None, "fit_to_points": True},
        "box stage + fit to points": {"box_stage": args.box_stage, "fit_to_points": True},
    }
    rows = []
    base = None
    for name, kw in configs.items():
        det = Detector.from_checkpoints(ckpts, **kw)
        det.detect(frames[0], proposals[0])  # warm-up
        t = time.perf_counter()
        for f, p in zip(frames[1:], proposals[1:]):
            det.detect(f, p)
        dt = time.perf_counter() - t
        rate = (len(frames) - 1) / dt
        base = base or rate
        rows.append(
            {"config": name, "frames": len(frames) - 1, "seconds": round(dt, 2), "frames_per_s": rate}
        )
        print(f"{name:40s} {rate:7.2f} frames/s  ({rate / base:.2f}x the baseline)", flush=True)
    out = {
        "data": str(args.data),
        "split": args.split,
        "proposals": args.proposals,
        "checkpoints": [str(c.name) for c in ckpts],
        "threads": args.threads,
        "cpu": platform.processor() or platform.machine(),
        "load": os.getloadavg(),
        "rows": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
