"""`detect`'s speed with and without the box stage, in the same run: frames/s over the same frames.

    .venv/bin/python benchmarks/bench_box.py DATA --split SPLIT [--frames 200] [--proposals gt]
        [--box-stage box] [--threads 2]

The baseline is the paper's reading (``--box-stage none``: the ConvNet's (w, l, h, d) on the ray); the
others add the box stage, the geometric fit, both, or the box stage with its refinement (`detect`'s
default when the stage carries one). Each configuration runs `Detector.detect` over the
same frames after one warm-up frame, interleaved frame by frame (frames are read once, before timing, so
disk reads are not counted).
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
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the four configurations")
    ap.add_argument(
        "--one-thread",
        action="store_true",
        help="add the paper's reading, the box stage + fit and the box stage + refinement at 1 torch thread",
    )
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "box.json"))
    args = ap.parse_args(argv)
    ds = KittiDataset(args.data)
    ids = ds.ids(args.split)[: args.frames + 1]
    frames = [ds.frame(i) for i in ids]
    source = get_source(args.proposals)
    proposals = [source.propose(f) for f in frames]
    ckpts = default_checkpoint(args.proposals)
    stage, fit, refine = args.box_stage, "box stage + fit to points", "box stage + refinement"
    configs: dict[str, dict] = {
        "none (the ConvNet's box on the ray)": {"box_stage": None, "fit_to_points": False},
        "box stage": {"box_stage": stage, "fit_to_points": False, "refine": False},
        "ConvNet + fit to points": {"box_stage": None, "fit_to_points": True},
        fit: {"box_stage": stage, "fit_to_points": True, "refine": False},
        refine: {"box_stage": stage, "fit_to_points": None, "refine": True},
    }
    threads = dict.fromkeys(configs, args.threads)
    if args.one_thread and args.threads != 1:
        for name in ("none (the ConvNet's box on the ray)", fit, refine):
            configs[f"{name}, 1 thread"] = configs[name]
            threads[f"{name}, 1 thread"] = 1
    # Interleaved: every frame runs through every configuration in turn, so that the machine's drift
    # (other jobs, frequency) falls on all of them alike; configurations one after another differed by
    # up to 30 % between runs on a shared machine.
    dets = {name: Detector.from_checkpoints(ckpts, **kw) for name, kw in configs.items()}
    for name, det in dets.items():
        torch.set_num_threads(threads[name])
        det.detect(frames[0], proposals[0])  # warm-up
    seconds = dict.fromkeys(configs, 0.0)
    cpu = dict.fromkeys(configs, 0.0)  # this process's CPU time: what a shared machine's steal does not move
    for f, p in zip(frames[1:], proposals[1:]):
        for name, det in dets.items():
            torch.set_num_threads(threads[name])
            t, c = time.perf_counter(), time.process_time()
            det.detect(f, p)
            seconds[name] += time.perf_counter() - t
            cpu[name] += time.process_time() - c
    rows = []
    base = base_cpu = None
    n = len(frames) - 1
    for name, dt in seconds.items():
        rate, cpu_ms = n / dt, 1000.0 * cpu[name] / n
        base, base_cpu = base or rate, base_cpu or cpu_ms
        rows.append(
            {
                "config": name,
                "threads": threads[name],
                "frames": n,
                "seconds": round(dt, 2),
                "frames_per_s": rate,
                "cpu_ms_per_frame": round(cpu_ms, 2),
            }
        )
        print(
            f"{name:40s} {rate:7.2f} frames/s ({rate / base:.2f}x the baseline)  "
            f"{cpu_ms:6.1f} CPU ms a frame ({base_cpu / cpu_ms:.2f}x)",
            flush=True,
        )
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
