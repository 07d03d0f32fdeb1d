"""The box refinement: its frame, targets and outputs, its file, and correction of known boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from box_support import T, objects

from detector.box_stage import BoxStage, load_box_stage, save_box_stage
from detector.box_train import BoxData
from detector.boxnet import BoxNet, BoxNetConfig
from detector.refine import (
    RefineConfig,
    RefineNet,
    apply_outputs,
    refine_boxes,
    refine_targets,
    region_inputs,
)
from detector.refine_train import RefineJitter, RefineTrainConfig, evaluate_refiner, train_refiner
from kitti.boxes3d import Boxes3D, rotate_y, wrap_angle


def test_region_points_are_read_in_the_box_frame():
    """A point 1 m ahead of the centre along the box's length reads x = 1 in the box frame (and 1 / (l/2)
    scaled); a point 3 m off the side is outside the region; the camera lies where the box frame says."""
    centre = np.array([[2.0, 1.0, 20.0]])
    hwl = np.array([[1.5, 1.6, 4.0]])
    yaw = np.array([0.7])
    along = rotate_y(np.array([[1.0, 0.0, 0.0]]), 0.7)[0]  # the box's length axis in the given frame
    side = rotate_y(np.array([[0.0, 0.0, 3.0]]), 0.7)[0]
    pts = np.array([[*(centre[0] + along), 0.4], [*(centre[0] + side), 0.9]])
    feats, valid, ctx = region_inputs([pts], centre, hwl, yaw, RefineConfig(points=8))
    assert valid.all()
    np.testing.assert_allclose(feats[0, :, :3], np.tile([1.0, 0.0, 0.0], (8, 1)), atol=1e-6)
    np.testing.assert_allclose(feats[0, :, 3], 0.5, atol=1e-6)  # x / (l / 2)
    np.testing.assert_allclose(feats[0, :, 6], 0.4)
    np.testing.assert_allclose(ctx[0, :3], np.log(hwl[0]), atol=1e-6)
    cam = rotate_y(-centre, -yaw)[0]
    np.testing.assert_allclose(ctx[0, 3:5], cam[[0, 2]] / np.hypot(cam[0], cam[2]), atol=1e-6)
    # no point in the region: nothing valid, no correction
    feats, valid, _ = region_inputs([pts[1:]], centre, hwl, yaw, RefineConfig(points=8))
    assert not valid.any()


def _as_logits(t: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {
        "centre": torch.tensor(t["centre"]),
        "size": torch.tensor(t["size"]),
        "yaw": torch.tensor(t["yaw"]),
        "flip": torch.tensor(np.where(t["flip"] > 0, 5.0, -5.0)),
    }


def test_targets_applied_to_the_first_boxes_give_the_labelled_boxes():
    rng = np.random.default_rng(3)
    k = 50
    centre = rng.uniform(-5, 5, (k, 3))
    hwl = rng.uniform(1, 4, (k, 3))
    yaw = rng.uniform(-math.pi, math.pi, k)
    c0, h0, y0 = RefineJitter(flip=0.3, random_yaw=0.2).draw(centre, hwl, yaw, rng)
    t = refine_targets(c0, h0, y0, centre, hwl, yaw)
    assert (np.abs(t["yaw"]) <= math.pi / 2 + 1e-9).all()
    assert 0 < t["flip"].mean() < 1
    c, h, y = apply_outputs(_as_logits(t), c0, h0, y0)
    np.testing.assert_allclose(c, centre, atol=1e-9)
    np.testing.assert_allclose(h, hwl, atol=1e-9)
    np.testing.assert_allclose(wrap_angle(y - yaw), 0, atol=1e-9)


def test_a_box_stage_file_keeps_its_refinement(tmp_path):
    torch.manual_seed(0)
    stage = BoxStage(BoxNet(BoxNetConfig(num_classes=2, points=16)), ("Small Vehicle", "Human"))
    save_box_stage(tmp_path / "plain.pt", stage)
    assert load_box_stage(tmp_path / "plain.pt").refiner is None
    ref = RefineNet(RefineConfig(num_classes=2, points=16)).eval()
    stage.refiner = ref
    save_box_stage(tmp_path / "both.pt", stage)
    again = load_box_stage(tmp_path / "both.pt")
    assert again.refiner is not None and again.refiner.cfg == ref.cfg
    for k, v in ref.state_dict().items():
        assert torch.equal(v, again.refiner.state_dict()[k])
    # the format of the version before (no refinement) still reads
    blob = torch.load(tmp_path / "plain.pt", weights_only=True)
    blob["format_version"] = 1
    torch.save(blob, tmp_path / "v1.pt")
    assert load_box_stage(tmp_path / "v1.pt").refiner is None
    blob["format_version"] = 9
    torch.save(blob, tmp_path / "v9.pt")
    with pytest.raises(ValueError, match="format 9"):
        load_box_stage(tmp_path / "v9.pt")


def test_a_trained_refinement_corrects_hand_made_boxes():
    """Hand-made cars (two visible faces, ground and a wall as clutter), first boxes drawn around them:
    after a short training the refinement brings the median centre error down by at least a third and
    raises the share of boxes at 3D IoU >= 0.7; `refine_boxes` in the rectified frame does what the
    validation measured in the frustum frame."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    train, _ = objects(rng, 400)
    test, boxes = objects(rng, 60)
    data, val = BoxData.from_stores([train]), BoxData.from_stores([test])
    cfg = RefineTrainConfig(epochs=10, batch_size=32, jitter=RefineJitter(flip=0.0, random_yaw=0.0))
    net, history = train_refiner(
        data, val, RefineConfig(num_classes=2, points=64), cfg, progress=False, log=lambda *_: None
    )
    r = evaluate_refiner(net, val, cfg.jitter, cfg)
    assert r["after_centre_median_m"] < (2 / 3) * r["before_centre_median_m"], r
    assert r["after_iou3d_0.7"] > r["before_iou3d_0.7"], r
    # the same correction in the rectified frame, through refine_boxes
    truth = Boxes3D(
        np.concatenate([b.location for b in boxes]),
        np.concatenate([b.hwl for b in boxes]),
        np.concatenate([b.rotation_y for b in boxes]),
    )
    jr = np.random.default_rng(5)
    c0, h0, y0 = cfg.jitter.draw(truth.centers, truth.hwl, truth.rotation_y, jr)
    first = Boxes3D.from_centers(c0, h0, y0)
    clouds = []
    for i in range(len(test)):
        p = test.frustum_points(i).astype(np.float64)
        clouds.append(np.concatenate([p[:, :3] @ T[:, :3].T, p[:, 3:4]], axis=1))
    out, quality = refine_boxes(net, clouds, first, np.zeros(len(test), np.int64))
    assert np.isfinite(quality).all() and ((quality >= 0) & (quality <= 1)).all()
    before = np.median(np.linalg.norm(first.centers - truth.centers, axis=1))
    after = np.median(np.linalg.norm(out.centers - truth.centers, axis=1))
    assert after < (2 / 3) * before, (before, after)
    # a class the refinement cannot name (-1) keeps its box
    kept, quality = refine_boxes(net, clouds, first, np.full(len(test), -1))
    np.testing.assert_array_equal(kept.location, first.location)
    assert np.isnan(quality).all()
