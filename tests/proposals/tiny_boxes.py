"""A tiny KITTI-layout dataset of drawn boxes (tests of the detector's training path only).

Frames are 248 x 75 grey images with bright "cars" (wide boxes) and dark "pedestrians" (tall boxes);
labels are exact, calib is identity-like, velodyne files are empty.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import kitti


def make_box_dataset(root: Path, n: int, seed: int, size: tuple[int, int] = (248, 75)) -> Path:
    rng = np.random.default_rng(seed)
    w, h = size
    part = root / "training"
    for sub in ("image_2", "label_2", "calib", "velodyne"):
        (part / sub).mkdir(parents=True, exist_ok=True)
    calib = kitti.Calibration(
        P2=np.hstack([np.eye(3), np.zeros((3, 1))]),
        R0_rect=np.eye(3),
        Tr_velo_to_cam=np.hstack([np.eye(3), np.zeros((3, 1))]),
    )
    ids = []
    for i in range(n):
        fid = f"{i:06d}"
        img = np.full((h, w, 3), 110, np.uint8) + rng.integers(0, 20, (h, w, 3), dtype=np.uint8)
        boxes, types = [], []
        for _ in range(rng.integers(1, 4)):
            if rng.random() < 0.5:
                bw, bh, t, col = rng.uniform(30, 60), rng.uniform(15, 30), "Car", (230, 60, 40)
            else:
                bw, bh, t, col = rng.uniform(6, 12), rng.uniform(18, 35), "Pedestrian", (20, 20, 90)
            x1, y1 = rng.uniform(0, w - bw), rng.uniform(0, h - bh)
            img[int(y1) : int(y1 + bh), int(x1) : int(x1 + bw)] = col
            boxes.append([int(x1), int(y1), int(x1 + bw), int(y1 + bh)])
            types.append(t)
        m = len(types)
        labels = kitti.Labels(
            np.array(types, dtype=object),
            np.zeros(m),
            np.zeros(m),
            np.zeros(m),
            np.array(boxes, float),
            np.ones((m, 3)),
            np.tile([0, 1, 10.0], (m, 1)),
            np.zeros(m),
        )
        kitti.write_image(part / "image_2" / f"{fid}.png", img)
        kitti.write_labels(part / "label_2" / f"{fid}.txt", labels)
        kitti.write_calib(part / "calib" / f"{fid}.txt", calib)
        (part / "velodyne" / f"{fid}.bin").write_bytes(b"")
        ids.append(fid)
    kitti.write_split(root / "ImageSets" / "train.txt", ids)
    return root
