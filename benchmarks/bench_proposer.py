"""Benchmark of frustal's default 2D detector: cv2.dnn against onnxruntime on the same ONNX file.

Full pipeline per frame at full KITTI resolution (letterbox, blob, forward, decode, NMS, boxes back in
image pixels) and the network forward alone, with the same thread count for both backends, in the same
run on the same images. onnxruntime is a benchmark-only extra (``pip install onnxruntime``); without it
only cv2.dnn is timed.

    python benchmarks/bench_proposer.py                      # real KITTI sample frames, 2 threads
    python benchmarks/bench_proposer.py --card proposals/models/frustal_det.yaml --threads 2 --runs 50

Prints a table and writes benchmarks/results/proposer.json. Targets: >= 10 frames/s (pipeline, cv2.dnn)
and cv2.dnn's forward within 1.5x of onnxruntime's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kitti import KittiDataset  # noqa: E402
from proposals.dnn import DECODERS, DEFAULT_CARD, DnnSource, postprocess  # noqa: E402


def _images(data: Path | None) -> list[np.ndarray]:
    """Full-resolution frames: the dataset's first 4 images, else 1242x375 noise."""
    if data is not None and data.is_dir():
        ds = KittiDataset(data)
        ids = ds.ids("all")[:4]
        if ids:
            return [ds.image(i) for i in ids]
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (375, 1242, 3), dtype=np.uint8) for _ in range(4)]


def _time(fn, runs: int, warmup: int = 5) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--card", type=Path, default=DEFAULT_CARD)
    p.add_argument("--data", type=Path, default=REPO.parent / "shared" / "kitti-sample")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=40)
    p.add_argument("--json", type=Path, default=REPO / "benchmarks" / "results" / "proposer.json")
    args = p.parse_args(argv)

    import cv2

    cv2.setNumThreads(args.threads)
    src = DnnSource(args.card)
    card = src.card
    images = _images(args.data)
    k = {"i": 0}

    def next_image() -> np.ndarray:
        k["i"] = (k["i"] + 1) % len(images)
        return images[k["i"]]

    blob, t = src.blob(images[0])
    rows = []

    def record(backend: str, stage: str, times: list[float]) -> None:
        ms = np.array(times) * 1e3
        rows.append(
            {
                "backend": backend,
                "stage": stage,
                "median_ms": float(np.median(ms)),
                "p90_ms": float(np.percentile(ms, 90)),
                "fps": float(1e3 / np.median(ms)),
            }
        )

    record("cv2.dnn", "forward", _time(lambda: src.forward(blob), args.runs))
    record("cv2.dnn", "pipeline", _time(lambda: src.detect(next_image()), args.runs))
    record("cv2.dnn", "preprocess", _time(lambda: src.blob(next_image()), args.runs))

    ort_note = None
    try:
        import onnxruntime as ort
        import onnxruntime.backend  # noqa: F401  (the submodule, reached as ort.backend)
    except ImportError:
        ort = None
        ort_note = "onnxruntime not installed (pip install onnxruntime): cv2.dnn only"
    if ort is not None:
        # the ONNX backend API: the CPU provider (the only one of a CPU build) with the same thread count
        rep = ort.backend.prepare(
            str(card.model), device="CPU", intra_op_num_threads=args.threads, inter_op_num_threads=1
        )

        def ort_detect(img: np.ndarray):
            b, tr = src.blob(img)
            outs = rep.run(b)
            xyxy, scores, cls = DECODERS.get(card.decoder)(outs, card)
            return postprocess(xyxy, scores, cls, tr, card, img.shape[1], img.shape[0])

        record("onnxruntime", "forward", _time(lambda: rep.run(blob), args.runs))
        record("onnxruntime", "pipeline", _time(lambda: ort_detect(next_image()), args.runs))
        # same answers from both backends
        ref = src.forward(blob)[0]
        got = rep.run(blob)[0]
        max_diff = float(np.abs(ref - got).max())
    else:
        max_diff = None

    by = {(r["backend"], r["stage"]): r for r in rows}
    ratio = None
    if ("onnxruntime", "forward") in by:
        ratio = by[("cv2.dnn", "forward")]["median_ms"] / by[("onnxruntime", "forward")]["median_ms"]
    pipe_fps = by[("cv2.dnn", "pipeline")]["fps"]
    print(
        f"frustal default detector {card.model.name} ({card.model.stat().st_size / 1e6:.2f} MB), "
        f"input {card.input_size[0]}x{card.input_size[1]}, images {images[0].shape[1]}x{images[0].shape[0]}, "
        f"{args.threads} threads, {args.runs} runs, load average {os.getloadavg()[0]:.1f}"
    )
    print(f"{'backend':<12} {'stage':<11} {'median ms':>10} {'p90 ms':>8} {'frames/s':>9}")
    for r in rows:
        ms = f"{r['median_ms']:>10.2f} {r['p90_ms']:>8.2f}"
        print(f"{r['backend']:<12} {r['stage']:<11} {ms} {r['fps']:>9.1f}")
    if ratio is not None:
        print(f"cv2.dnn / onnxruntime forward time: {ratio:.2f}x (target <= 1.5x); max |diff| {max_diff:.2e}")
    if ort_note:
        print(ort_note)
    print(f"cv2.dnn pipeline: {pipe_fps:.1f} frames/s (target >= 10)")
    result = {
        "model": str(card.model.relative_to(REPO)) if card.model.is_relative_to(REPO) else str(card.model),
        "input_size": list(card.input_size),
        "image_size": [images[0].shape[1], images[0].shape[0]],
        "threads": args.threads,
        "runs": args.runs,
        "rows": rows,
        "cv2_over_ort_forward": ratio,
        "max_abs_output_diff": max_diff,
        "cv2_pipeline_fps": pipe_fps,
        "targets": {"fps": 10, "ratio": 1.5},
        "meets": {"fps": pipe_fps >= 10, "ratio": None if ratio is None else ratio <= 1.5},
        "load_average": os.getloadavg()[0],
        "cv2": cv2.__version__,
        "onnxruntime": None if ort is None else ort.__version__,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "note": ort_note,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
