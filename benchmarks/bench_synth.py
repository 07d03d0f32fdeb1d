"""Synthetic KITTI generator throughput: frames/s with 2 workers against 1 worker (the baseline,
measured in the same run), CPU seconds per frame and its stages, and bytes per frame on disk.

    python benchmarks/bench_synth.py [--frames 16] [--workers 2] [--camera-step 1|2]
                                     [--out benchmarks/results/synth.json]

Wall-clock frames/s depend on what else runs on the machine; the CPU seconds per frame (measured in
the 1-worker run, in-process, and per stage with process_time) do not much, and
``cores / cpu_s_per_frame`` is the rate the generator would reach with that many free cores.
``t_rays`` is the CPU time of Open3D's ray queries alone (LiDAR, camera and shadow rays): the frame rate
two cores could not exceed even if everything else cost nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _run(root: Path, frames: int, workers: int, seed: int, step: int) -> dict:
    from kitti.synth.generate import SynthConfig, generate_dataset

    if root.exists():
        shutil.rmtree(root)
    t0 = time.perf_counter()
    c0 = time.process_time()
    stats = list(generate_dataset(root, frames, seed, workers, SynthConfig(camera_step=step), progress=False))
    wall = time.perf_counter() - t0
    cpu_main = time.process_time() - c0
    return {"wall": wall, "cpu_main": cpu_main, "stats": stats}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--camera-step", type=int, choices=(1, 2), default=1)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "synth.json")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from kitti.synth.generate import SynthConfig, generate_frame

    # warm-up: imports, ray/beam caches (not timed)
    generate_frame(args.seed, 10_000, SynthConfig(camera_step=args.camera_step))
    tmp = Path(tempfile.mkdtemp(prefix="bench_synth_"))
    try:
        base = _run(tmp / "w1", args.frames, 1, args.seed, args.camera_step)
        par = _run(tmp / f"w{args.workers}", args.frames, args.workers, args.seed, args.camera_step)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    st = base["stats"]
    stages = {
        k: float(np.mean([s[k] for s in st]))
        for k in (
            "t_build",
            "t_lidar",
            "t_camera",
            "t_labels",
            "t_write",
            "cam_cast",
            "cam_texture",
            "cam_shadow",
            "cam_shade",
            "cam_post",
            "t_rays",
        )
    }
    rays_per_frame = float(np.mean([s["n_rays"] for s in st]))
    cpu_per_frame = base["cpu_main"] / args.frames  # in-process: generation + writing
    bytes_per_frame = float(np.mean([s["bytes"] for s in st]))
    fps1 = args.frames / base["wall"]
    fpsN = args.frames / par["wall"]
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    result = {
        "frames": args.frames,
        "workers": args.workers,
        "camera_step": args.camera_step,
        "fps_1_worker": round(fps1, 3),
        f"fps_{args.workers}_workers": round(fpsN, 3),
        "speedup": round(fpsN / fps1, 3),
        "cpu_s_per_frame": round(cpu_per_frame, 4),
        "fps_if_free_cores": {str(c): round(c / cpu_per_frame, 2) for c in (1, 2)},
        "bytes_per_frame": int(bytes_per_frame),
        "points_per_frame": int(np.mean([s["n_points"] for s in st])),
        "triangles_per_frame": int(np.mean([s["n_triangles"] for s in st])),
        "labelled_per_frame": round(float(np.mean([len(s["types"]) for s in st])), 2),
        "stage_seconds_1_worker": {k: round(v, 4) for k, v in stages.items()},
        # Embree's own share (LiDAR, camera and shadow ray queries): the frame rate 2 cores could not
        # exceed even if everything else cost nothing
        "rays_per_frame": int(rays_per_frame),
        "fps_bound_ray_queries_2_cores": round(2 / stages["t_rays"], 2),
        "load_average_1min": round(load, 2),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
    }
    print(f"{'setting':<28}{'value':>14}")
    print("-" * 42)
    print(f"{'frames/s, 1 worker':<28}{fps1:>14.2f}")
    print(f"{f'frames/s, {args.workers} workers':<28}{fpsN:>14.2f}")
    print(f"{'speed-up':<28}{fpsN / fps1:>14.2f}")
    print(f"{'CPU s / frame (1 worker)':<28}{cpu_per_frame:>14.3f}")
    print(f"{'frames/s if 2 cores free':<28}{2 / cpu_per_frame:>14.2f}")
    print(f"{'bytes / frame':<28}{bytes_per_frame:>14.0f}")
    print(f"{'ray queries / frame':<28}{rays_per_frame:>14.0f}")
    print(f"{'frames/s bound, rays only':<28}{2 / stages['t_rays']:>14.2f}")
    print(f"{'load average (1 min)':<28}{load:>14.2f}")
    for k, v in stages.items():
        print(f"  {k:<26}{v:>14.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
