"""``frustal synth OUT --frames N --seed S [--workers W]``: write a synthetic KITTI-format dataset."""

from __future__ import annotations

import argparse
import collections
import json
import os
import time
from pathlib import Path


def configure_synth(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, help="dataset root to write (training/ and ImageSets/)")
    parser.add_argument("--frames", type=int, default=100, help="number of frames (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="worker processes (default: min(2, cores)); frames do not depend on it",
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="write into OUT even when it already holds frames"
    )
    parser.add_argument("--no-shadows", action="store_true", help="skip the camera's shadow rays")
    parser.add_argument(
        "--camera-step",
        type=int,
        choices=(1, 2),
        default=1,
        help="1: cast and shade every camera pixel (default); 2: shade 2x2 blocks and upsample "
        "(~1.7x faster frames, softer edges; same LiDAR and boxes, occlusion levels can differ "
        "at the margins)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run_synth(args: argparse.Namespace) -> int:
    from kitti.synth.generate import SynthConfig, generate_dataset

    if args.frames < 1:
        raise ValueError(f"--frames must be >= 1, got {args.frames}")
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    out: Path = args.out
    existing = out / "training" / "velodyne"
    if existing.is_dir() and any(existing.iterdir()) and not args.overwrite:
        raise FileExistsError(f"{out}: already holds frames (use --overwrite to write into it)")
    cfg = SynthConfig(shadows=not args.no_shadows, camera_step=args.camera_step)
    t0 = time.perf_counter()
    types: collections.Counter[str] = collections.Counter()
    n_dc = 0
    nbytes = 0
    for st in generate_dataset(out, args.frames, args.seed, args.workers, cfg, progress=not args.quiet):
        types.update(st["types"])
        n_dc += st["n_dontcare"]
        nbytes += st["bytes"]
    dt = time.perf_counter() - t0
    n_obj = sum(types.values())
    summary = {
        "frames": args.frames,
        "seconds": round(dt, 2),
        "frames_per_s": round(args.frames / dt, 2),
        "objects": n_obj,
        "objects_per_frame": round(n_obj / args.frames, 2),
        "dontcare": n_dc,
        "bytes_per_frame": int(nbytes / args.frames),
        "types": dict(sorted(types.items())),
    }
    print(
        f"frustal synth: wrote {args.frames} frames to {out} in {dt:.1f} s "
        f"({args.frames / dt:.2f} frames/s), {n_obj} objects ({n_obj / args.frames:.2f}/frame), "
        f"{n_dc} DontCare"
    )
    print(json.dumps(summary))
    return 0
