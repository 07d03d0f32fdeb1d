"""Fixtures of the detector tests: tiny hand-made sample stores and a tiny trained checkpoint."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

if str(Path(__file__).resolve().parent) not in sys.path:  # box_support.py, the hand-made frustums
    sys.path.insert(0, str(Path(__file__).resolve().parent))

CLASSES = ("Small Vehicle", "Human", "Truck", "Tram", "Misc")
SIZE = 16


@dataclass
class TinyData:
    """A SampleData-shaped set (what train_network accepts besides a SampleStore)."""

    maps: np.ndarray
    labels: np.ndarray
    targets: np.ndarray
    background: int | None = None


def make_tiny(n: int, size: int = SIZE, seed: int = 0, num_classes: int = 5, background: int | None = None):
    """Maps with an exactly known answer: class k lights a horizontal band of rows [3k, 3k+3) (mod S) at a
    depth that encodes the distance target d, so both outputs are learnable from the input alone.
    Returns maps (n,2,S,S) float16, labels (n,), targets (n,4) float32 (zeros for Background)."""
    rng = np.random.default_rng(seed)
    labels = np.arange(n) % num_classes
    rng.shuffle(labels)
    d = rng.uniform(0.1, 0.6, n).astype(np.float32)
    maps = np.zeros((n, 2, size, size), np.float16)
    targets = np.zeros((n, 4), np.float32)
    sizes = np.array(
        [[0.5, 0.2, 0.4], [0.2, 0.05, 0.45], [0.85, 0.5, 0.8], [0.8, 0.8, 0.9], [0.5, 0.15, 0.5]]
    )
    for i, k in enumerate(labels):
        rows = [(3 * k + j) % size for j in range(3)]
        maps[i, 0, rows, 2 : size - 2] = d[i] * 0.9
        maps[i, 1, rows, 2 : size - 2] = 0.2 + 0.1 * k
        if background is not None and k == background:
            continue
        targets[i, :3] = sizes[k % 5]
        targets[i, 3] = d[i]
    return maps, labels.astype(np.int64), targets


def write_tiny_store(path: Path, n: int, size: int = SIZE, seed: int = 0, split: str = "train") -> Path:
    from core.version import __version__
    from frustum.store import empty_table, write_store

    maps, labels, targets = make_tiny(n, size, seed)
    table = empty_table(n)
    table["frame_id"] = [f"{i:06d}" for i in range(n)]
    table["gt_class"] = [CLASSES[k] for k in labels]
    table["distance"] = targets[:, 3] * 80.0
    meta = {
        "class_names": list(CLASSES),
        "background": None,
        "setting": "perfect",
        "split": split,
        "size": size,
        "context": 1,
        "normalisers": {"w_max": 3.0, "l_max": 20.0, "h_max": 4.0, "d_max": 80.0, "depth_max": 80.0},
        "counts": {c: int((labels == k).sum()) for k, c in enumerate(CLASSES)},
        "config": {"frustum": {"size": size, "context": 1, "depth_max": 80.0}},
        "frustal_version": __version__,
    }
    return write_store(path, maps, targets, labels, table, meta)


@pytest.fixture(scope="session")
def tiny_stores(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("stores")
    return {
        "train": write_tiny_store(root / "train", 60, seed=0),
        "val": write_tiny_store(root / "val", 20, seed=1, split="val"),
        "test": write_tiny_store(root / "test", 20, seed=2, split="test"),
    }


@pytest.fixture(scope="session")
def tiny_checkpoint(tiny_stores, tmp_path_factory) -> Path:
    """A checkpoint trained by `frustal train` on the tiny stores (S=16: fast)."""
    from frustal.cli import main

    out = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    rc = main(
        [
            "train",
            str(tiny_stores["train"]),
            "--val",
            str(tiny_stores["val"]),
            "--test",
            str(tiny_stores["test"]),
            "--out",
            str(out),
            "--epochs",
            "3",
            "--batch-size",
            "16",
            "--quiet",
        ]
    )
    assert rc == 0
    return out


@pytest.fixture(scope="session")
def tiny():
    """The helpers above for test modules (importlib import mode: conftest is not importable)."""
    import types

    return types.SimpleNamespace(make=make_tiny, Data=TinyData, size=SIZE)
