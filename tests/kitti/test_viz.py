"""`frustal viz` on real KITTI frames and on synthetic ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import kitti
from frustal.cli import main
from kitti.viz import CLASS_COLOURS, draw_bev, draw_image_panels, render_frame


def test_viz_real_frame(kitti_sample: Path, tmp_path: Path) -> None:
    out = tmp_path / "real.png"
    assert main(["viz", str(kitti_sample), "000001", "--out", str(out)]) == 0
    pic = kitti.read_image(out)
    # two image rows (375 px each) beside a square bird's-eye view of the same height
    assert pic.shape == (750, 1242 + 750, 3)


def test_viz_frame_0_other_size(kitti_sample: Path, tmp_path: Path) -> None:
    out = tmp_path / "real0.png"
    assert main(["viz", str(kitti_sample / "training"), "0", "--out", str(out)]) == 0
    assert kitti.read_image(out).shape == (740, 1224 + 740, 3)


def test_panels_draw_boxes_and_points(kitti_sample: Path) -> None:
    frame = kitti.KittiDataset(kitti_sample).frame("000003")
    boxes, lidar = draw_image_panels(frame)
    x1, y1, x2, y2 = frame.labels.box2d[0].round().astype(int)
    colour = np.array(CLASS_COLOURS["Small Vehicle"])
    # the box outline is drawn in the class colour
    assert (np.abs(boxes[y1, x1 + 5 : x2 - 5].astype(int) - colour).sum(axis=1) < 60).mean() > 0.8
    # the LiDAR panel holds depth-coloured points on the ground (saturated, unlike the dimmed photo)
    low = lidar[300:].astype(int)
    sat = low.max(axis=2) - low.min(axis=2)
    assert (sat > 120).mean() > 0.05
    bev = draw_bev(frame, size=400)
    assert bev.shape == (400, 400, 3) and (bev > 60).any()


def test_viz_synthetic_frame(tmp_path: Path) -> None:
    root = tmp_path / "syn"
    assert main(["synth", str(root), "--frames", "1", "--seed", "2", "--workers", "1", "--quiet"]) == 0
    out = tmp_path / "syn.png"
    assert main(["viz", str(root), "000000", "--out", str(out)]) == 0
    pic = kitti.read_image(out)
    assert pic.shape == (750, 1242 + 750, 3)
    assert pic.std() > 20


def test_viz_missing_frame(kitti_sample: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["viz", str(kitti_sample), "004242", "--out", str(tmp_path / "x.png")]) == 1
    assert "004242" in capsys.readouterr().err


def test_render_frame_without_labels(kitti_sample: Path) -> None:
    f = kitti.KittiDataset(kitti_sample).frame("000002")
    bare = kitti.Frame(f.id, f.image, f.points, f.calib, None)
    assert render_frame(bare).shape == (750, 1242 + 750, 3)
