"""``frustal synth OUT --frames N --seed S [--workers W] [--resume]``: write a synthetic KITTI-format dataset.

OUT/synth.json records what the frames are made with (seed, shadows, camera step, frustal's version), so
that ``--resume`` can finish a killed run, or make a set longer, without mixing frames of two settings:
frames already written whole are kept (frame i depends only on the seed and i) and the rest are made.
A longer set (a larger ``--frames``) gets the train/val split of its new size, drawn anew.
"""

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
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the frames OUT already holds whole (a killed run, or fewer frames) and make the rest; "
        "OUT/synth.json must show the same seed and options",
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
    if args.resume and args.overwrite:
        raise ValueError("--resume keeps frames and --overwrite remakes them: give one")
    out: Path = args.out
    cfg = SynthConfig(shadows=not args.no_shadows, camera_step=args.camera_step)
    manifest = synth_manifest(args.frames, args.seed, cfg)
    existing = out / "training" / "velodyne"
    has_frames = existing.is_dir() and any(existing.iterdir())
    if args.resume and (has_frames or (out / MANIFEST).is_file()):  # (nothing there yet: a new set)
        check_resumable(out, manifest)
    elif has_frames and not args.overwrite:
        raise FileExistsError(
            f"{out}: already holds frames (--resume to finish or extend it with the same seed and "
            "options, --overwrite to write into it)"
        )
    out.mkdir(parents=True, exist_ok=True)
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    t0 = time.perf_counter()
    types: collections.Counter[str] = collections.Counter()
    n_dc = 0
    nbytes = 0
    kept = 0
    frames = generate_dataset(
        out, args.frames, args.seed, args.workers, cfg, progress=not args.quiet, resume=args.resume
    )
    for st in frames:
        kept += bool(st.get("skipped"))
        types.update(st["types"])
        n_dc += st["n_dontcare"]
        nbytes += st["bytes"]
    dt = time.perf_counter() - t0
    n_obj = sum(types.values())
    summary = {
        "frames": args.frames,
        "kept": kept,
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
        f"{n_dc} DontCare" + (f"; {kept} frames were already there and kept" if args.resume else "")
    )
    print(json.dumps(summary))
    return 0


MANIFEST = "synth.json"
# what the frames depend on besides their index; --frames may grow on a resume
_IDENTITY = ("seed", "shadows", "camera_step", "frustal_version")


def synth_manifest(frames: int, seed: int, cfg) -> dict:
    """OUT/synth.json: the frame count, seed and generator options of a synthetic set."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("frustal")
    except PackageNotFoundError:  # a source tree that was never installed
        ver = "unknown"
    return {
        "frames": int(frames),
        "seed": int(seed),
        "shadows": bool(cfg.shadows),
        "camera_step": int(cfg.camera_step),
        "frustal_version": ver,
    }


def check_resumable(out: Path, manifest: dict) -> None:
    """Raise a ValueError naming the difference when OUT cannot be resumed with `manifest`: no synth.json
    (not a frustal set, or made before frustal recorded it), another seed or option, or fewer frames
    asked than it was made with."""
    path = Path(out) / MANIFEST
    if not path.is_file():
        raise ValueError(
            f"{out}: --resume needs {MANIFEST}, and this folder has none (made before frustal synth wrote "
            "it, or not by frustal synth); "
            "use --overwrite or a new OUT"
        )
    old = json.loads(path.read_text())
    diff = [
        f"{k}: made with {old.get(k)!r}, now {manifest[k]!r}" for k in _IDENTITY if old.get(k) != manifest[k]
    ]
    if diff:
        raise ValueError(
            f"{out}: --resume with other settings than the set was made with ({'; '.join(diff)})"
        )
    if manifest["frames"] < int(old.get("frames", 0)):
        raise ValueError(
            f"{out}: --resume with --frames {manifest['frames']}, fewer than the {old['frames']} it was made "
            "with (a shorter set: a new OUT)"
        )
