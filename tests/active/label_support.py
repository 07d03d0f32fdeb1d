"""A run that a person labels, on the real KITTI sample frames, and a headless Chromium for its page.

Shared by the labelling page's tests and ``benchmarks/bench_label.py``. The stores are hand-made (the
page never reads labels or maps): pool samples are the frames' labelled boxes and a few shifted copies,
with the frames' frustum points; maps are random, enough for the tiny network to train.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from frustum.store import empty_table, write_store

CLASSES = ["Small Vehicle", "Human", "Background"]
NORM = {"w_max": 3.0, "l_max": 20.0, "h_max": 4.0, "d_max": 80.0, "depth_max": 80.0}
TINY = [
    "--set", "extract.frustum.size=12", "--set", "extract.frustum.context=1",
    "--set", "net.channels=4", "--set", "net.pool_out=4", "--set", "net.fc=16", "--set", "net.pool_after=4",
    "--set", "train.epochs=2", "--set", "loop.query_size=3",
    "--set", "loop.min_updates=0",
]  # fmt: skip
CHROMIUM = Path(os.environ.get("FRUSTAL_CHROMIUM", "/usr/bin/chromium"))  # Debian's
CHROMEDRIVER = Path(os.environ.get("FRUSTAL_CHROMEDRIVER", "/usr/bin/chromedriver"))
CHROME_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (the dev extra)"
    for p in (CHROMIUM, CHROMEDRIVER):
        if not p.is_file():
            return f"{p} is not installed (Debian: apt-get install chromium chromium-driver)"
    return None


def chrome(width: int = 1360, height: int = 900):
    """A headless Chromium driven by Selenium, with a fresh profile folder (removed on quit)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="frustal-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for flag in CHROME_FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={profile}")
    opts.add_argument(f"--window-size={width},{height}")
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
    quit_ = driver.quit

    def quit_and_clean() -> None:
        try:
            quit_()
        finally:
            shutil.rmtree(profile, ignore_errors=True)

    driver.quit = quit_and_clean
    return driver


def _frame_boxes(data: Path) -> list[tuple[str, np.ndarray]]:
    from kitti import KittiDataset

    ds = KittiDataset(data)
    out = []
    for fid in ds.ids():
        lab = ds.labels(fid)
        out += [(fid, np.asarray(b, dtype=np.float64)) for b in lab.box2d]  # DontCare is kept apart
    return out


def frustum_points(data: Path, rows: list[tuple[str, np.ndarray]], n_points: int | None, seed: int):
    """((M, 4) float32, (N+1,) int64 offsets): each row's frustum points (velodyne x y z + reflectance,
    in front of the camera, projecting into the box); ``n_points``: exactly that many a sample (drawn
    from the frustum's, repeated ones moved by 2 cm), None: the frustum's own."""
    from kitti import KittiDataset

    ds, rng = KittiDataset(data), np.random.default_rng(seed)
    clouds: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    out = []
    for fid, b in rows:
        if fid not in clouds:
            pts = ds.points(fid)
            uv, depth = ds.calib(fid).project_velo(pts)
            clouds[fid] = (pts, uv, depth)
        pts, uv, depth = clouds[fid]
        u, v = uv[:, 0], uv[:, 1]
        inside = (depth > 0.5) & (u >= b[0]) & (u < b[2]) & (v >= b[1]) & (v < b[3])
        p = pts[inside, :4].astype(np.float32)
        if n_points is not None and len(p):
            pick = rng.choice(len(p), size=n_points, replace=len(p) < n_points)
            p = p[pick].copy()
            if len(pick) > len(np.unique(pick)):
                p[:, :3] += rng.normal(0.0, 0.02, (n_points, 3)).astype(np.float32)
        out.append(p)
    offsets = np.zeros(len(out) + 1, dtype=np.int64)
    np.cumsum([len(p) for p in out], out=offsets[1:])
    return np.concatenate(out).reshape(-1, 4), offsets


def _store(path: Path, rows: list[tuple[str, np.ndarray]], seed: int, data: Path, n_points: int | None):
    rng = np.random.default_rng(seed)
    n = len(rows)
    labels = rng.integers(0, len(CLASSES), n).astype(np.int64)
    maps = (rng.random((n, 2, 12, 12)) * 0.3).astype(np.float32)
    for i, c in enumerate(labels):  # a learnable pattern: class c lights a band of the depth map
        maps[i, 0, 4 * c : 4 * c + 4] += 0.6
    targets = np.where(labels[:, None] == 2, 0.0, 0.3 + 0.1 * rng.random((n, 4))).astype(np.float32)
    table = empty_table(n)
    table["frame_id"] = [fid for fid, _ in rows]
    boxes = np.stack([b for _, b in rows])
    table["x1"], table["y1"], table["x2"], table["y2"] = boxes.T
    table["score"] = 0.9
    meta = {
        "class_names": CLASSES,
        "background": 2,
        "setting": "pretrained",
        "split": "tiny",
        "size": 12,
        "context": 1,
        "normalisers": NORM,
        "counts": {},
        "config": {},
        "data": str(data),
        "frustal_version": "test",
    }
    points, offsets = frustum_points(data, rows, n_points, seed)
    write_store(path, np.clip(maps, 0, 1).astype(np.float16), targets, labels, table, meta,
                points=points, point_offsets=offsets)  # fmt: skip
    return path


def make_label_run(
    root: Path,
    data: Path,
    *,
    copies: int = 3,
    n_points: int | None = None,
    initial_per_class: int = 1,
    steps: int = 2,
) -> Path:
    """A run (one ledger: random__r0) that a person labels, on the frames of ``data``: its pool holds each
    labelled box of the frames and ``copies`` - 1 shifted copies, with their frustum points
    (`frustum_points`); its first batch is ``3 * initial_per_class`` samples. Returns the run folder."""
    from frustal.cli import main

    rng = np.random.default_rng(0)
    boxes = _frame_boxes(data)
    rows = []
    for k in range(copies):
        for fid, b in boxes:
            shift = 0.0 if k == 0 else rng.uniform(-0.15, 0.15) * (b[2] - b[0])
            rows.append((fid, b + np.array([shift, 0.0, shift, 0.0])))
    stores = root / "stores"
    _store(stores / "pool", rows, 1, data, n_points)
    _store(stores / "val", boxes, 2, data, None)
    _store(stores / "test", boxes, 3, data, None)
    run = root / "run"
    argv = ["active", str(run), "--stores", str(stores), "--setting", "pretrained", "--profile", "smoke",
            "--strategies", "random", "--repeats", "1", "--annotator", "file", "--quiet", *TINY,
            "--set", f"loop.initial_per_class={initial_per_class}",
            "--set", f"loop.steps={steps}"]  # fmt: skip
    if main(argv) != 0:
        raise RuntimeError("the labelling run could not be prepared")
    return run


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(run: Path, port: int, log: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    """``frustal label RUN --no-browser [extra options]`` in a subprocess on ``port``; returns (process,
    the page's URL)."""
    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")])}
    fh = open(log, "ab")
    proc = subprocess.Popen(
        [sys.executable, "-m", "frustal", "label", str(run), "--port", str(port), "--no-browser", *extra],
        stdout=fh,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=repo,
    )
    deadline = time.time() + 120
    while time.time() < deadline:
        text = log.read_text(errors="replace")
        for line in text.splitlines():
            if "open http://" in line and f":{port}/" in line:
                return proc, line.split("open ", 1)[1].strip()
        if proc.poll() is not None:
            raise RuntimeError(f"frustal label ended early:\n{text}")
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"frustal label did not start:\n{log.read_text(errors='replace')}")
