"""Shared fixtures: the real KITTI sample frames (kept in ../shared, never copied here)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
KITTI_SAMPLE = Path(os.environ.get("FRUSTAL_KITTI_SAMPLE", REPO.parent / "shared" / "kitti-sample"))


@pytest.fixture(scope="session")
def kitti_sample() -> Path:
    """Root of the four real KITTI frames (holds ``training/``)."""
    if not (KITTI_SAMPLE / "training" / "velodyne").is_dir():
        # In CI the sample must be there: tests have to hold on real frames, not only on ours.
        if os.environ.get("CI"):
            pytest.fail(f"real KITTI sample not found at {KITTI_SAMPLE} (set FRUSTAL_KITTI_SAMPLE)")
        pytest.skip(f"real KITTI sample not found at {KITTI_SAMPLE}")
    return KITTI_SAMPLE


@pytest.fixture(autouse=True, scope="session")
def _single_thread_torch() -> None:
    # 2-core machines: tests run with one intra-op thread so that parallel work stays predictable.
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)
