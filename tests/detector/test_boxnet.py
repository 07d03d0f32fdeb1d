"""The box stage: frames, targets and recovery of a known box on hand-made frustums."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from box_support import T, car_frustum, objects

from detector.box_stage import BoxStage, Frustums, box_spread, load_box_stage, predict_box3d, save_box_stage
from detector.box_train import BoxData, BoxTrainConfig, train_box_stage
from detector.boxnet import (
    BoxNet,
    BoxNetConfig,
    box_corners,
    frustum_inputs,
    frustum_targets,
    to_rect,
)
from detector.model import angle_bins, decode_bins
from kitti.boxes3d import Boxes3D
from kitti.labels import box3d_corners


def test_heading_bins_round_trip():
    h = torch.tensor([-3.1, -1.0, 0.0, 0.3, 2.0, 3.1])
    k, res = angle_bins(h, 12)
    logits = torch.nn.functional.one_hot(k, 12).float()
    residuals = res[:, None].expand(-1, 12)
    np.testing.assert_allclose(decode_bins(logits, residuals).numpy(), h.numpy(), atol=1e-5)
    assert (res.abs() <= 1.0 + 1e-6).all()


def test_box_corners_match_kitti():
    c = np.array([[1.0, 0.5, 12.0]])
    hwl = np.array([[1.5, 1.6, 3.9]])
    ry = np.array([0.6])
    b = Boxes3D.from_centers(c, hwl, ry)
    ours = box_corners(torch.tensor(c), torch.tensor(hwl), torch.tensor(ry)).numpy()
    np.testing.assert_allclose(ours, box3d_corners(b.hwl, b.location, b.rotation_y), atol=1e-9)


def test_frustum_targets_recover_the_box_and_its_points():
    rng = np.random.default_rng(1)
    velo, box = car_frustum(rng, centre=(3.0, 0.9, 18.0), yaw=0.5)
    theta = math.atan2(3.0, 18.0)
    pts, rows = frustum_inputs([velo], T[None], np.array([theta]), 256)
    seg, centre_f, heading_f = frustum_targets(pts, box.centers, box.hwl, box.rotation_y, np.array([theta]))
    # the box's own surface points are inside, the clutter (ground 5 cm below, the wall 8 m behind) is not
    inside = rows[0] < 300
    assert seg[0][inside].all() and not seg[0][~inside].any()
    # back to the rectified frame: the same centre and yaw
    back = to_rect(centre_f, box.hwl, heading_f, np.array([theta]))
    np.testing.assert_allclose(back.centers, box.centers, atol=1e-9)
    np.testing.assert_allclose(back.rotation_y, box.rotation_y, atol=1e-9)
    np.testing.assert_allclose(heading_f, [0.5 - theta], atol=1e-9)
    assert abs(centre_f[0, 0]) < 0.2  # the box lies on the frustum's axis


def test_a_trained_box_stage_recovers_hand_made_boxes(tmp_path):
    """Hand-made cars (two visible faces, ground and a wall as clutter): after a short training the box
    stage's centres are within 0.5 m of the truth in median, less than half the error of the frustum's
    point median (the centre lies behind the visible faces); the saved stage predicts the same boxes.
    (The heading needs more training than a unit test affords; its conventions are checked exactly
    above.)"""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    train, _ = objects(rng, 300)
    test, boxes = objects(rng, 40)
    data = BoxData.from_stores([train])
    val = BoxData.from_stores([test])
    net, history = train_box_stage(
        data, val, BoxNetConfig(num_classes=2, points=64), BoxTrainConfig(epochs=8, batch_size=32),
        progress=False, log=lambda *_: None,
    )  # fmt: skip
    stage = BoxStage(net, ("Small Vehicle", "Human"))
    fr = Frustums.from_store(test)
    out = predict_box3d(stage, fr, ["Small Vehicle", "Human"], np.zeros(len(test), np.int64))["box3d"]
    truth = np.concatenate([b.centers for b in boxes])
    err = np.linalg.norm(out[:, :3] - truth, axis=1)
    centroid = np.array([np.median((p[:, :3].astype(np.float64) @ T[:, :3].T), axis=0) for p in fr.points])
    assert np.median(err) < 0.5, history["epochs"][-1]
    assert np.median(err) < 0.5 * np.median(np.linalg.norm(centroid - truth, axis=1))
    save_box_stage(tmp_path / "box.pt", stage)
    again = load_box_stage(tmp_path / "box.pt")
    out2 = predict_box3d(again, fr, ["Small Vehicle", "Human"], np.zeros(len(test), np.int64))["box3d"]
    np.testing.assert_allclose(out2, out)


def test_classes_map_by_name_and_background_gets_no_box():
    net = BoxNet(BoxNetConfig(num_classes=2, points=16))
    stage = BoxStage(net, ("Small Vehicle", "Human"))
    assert stage.class_index(["Car", "Pedestrian", "Background", "Tram"]).tolist() == [0, 1, -1, -1]
    rng = np.random.default_rng(0)
    velo, _ = car_frustum(rng, (0.0, 0.9, 10.0), 0.0)
    fr = Frustums([velo, velo[:0]], np.stack([T, T]), np.zeros(2))
    res = predict_box3d(stage, fr, ["Small Vehicle", "Background"], np.array([0, 1]), mc_samples=4, seed=3)
    assert np.isfinite(res["box3d"][0]).all() and np.isnan(res["box3d"][1]).all()
    assert res["mc_box3d"].shape == (2, 7, 4)
    again = predict_box3d(stage, fr, ["Small Vehicle", "Background"], np.array([0, 1]), mc_samples=4, seed=3)
    np.testing.assert_array_equal(again["mc_box3d"], res["mc_box3d"])


def test_box_spread_of_known_samples():
    # two samples that disagree on the centre by 2 m in x and on the heading by 0.2 rad
    s = np.zeros((1, 7, 2))
    s[0, 0] = [-1.0, 1.0]
    s[0, 3:6] = 1.0
    s[0, 6] = [0.1, -0.1]
    sp = box_spread(s)
    assert sp["centre_std_m"][0] == pytest.approx(1.0)
    assert sp["size_std_m"][0] == pytest.approx(0.0)
    assert sp["heading_std_rad"][0] == pytest.approx(0.1, rel=0.02)
    # a flip by pi is no spread at all for an overlap
    s[0, 6] = [0.0, math.pi]
    assert box_spread(s)["heading_std_rad"][0] == pytest.approx(0.0, abs=1e-6)


def test_the_shipped_box_stage_loads_and_names_its_recipe():
    """`detect`'s default box stage is shipped: it loads, boxes the paper's classes, and records the command
    of detector/models/README.md with relative paths and its validation figures."""
    from detector.pipeline import DEFAULT_BOX_STAGE

    stage = load_box_stage(DEFAULT_BOX_STAGE)
    assert stage.class_names == ("Small Vehicle", "Human", "Truck", "Tram", "Misc")
    cmd = stage.meta["command"]
    assert cmd.startswith("frustal train-box data/b32_train data/b32j_train --val data/b32_val")
    assert not any(tok.startswith("/") for tok in cmd.split()), cmd
    best = stage.meta["history"]["epochs"][stage.meta["history"]["best_epoch"] - 1]
    assert 0 < best["val_centre_median_m"] < 0.3
    # its refinement: the recipe's command, and it brought the validation boxes closer than it found them
    assert stage.refiner is not None and stage.refiner.cfg.scene
    cmd = stage.meta["refine"]["command"]
    assert cmd.startswith("frustal train-refine box data/b32_train data/b32j_train --val data/b32_val"), cmd
    assert not any(tok.startswith("/") for tok in cmd.split()), cmd
    hist = stage.meta["refine"]["history"]
    best = hist["epochs"][hist["best_epoch"] - 1]
    assert best["val_after_centre_median_m"] < best["val_before_centre_median_m"]
    assert best["val_after_iou3d_0.7"] > best["val_before_iou3d_0.7"]


def test_point_layers_in_eval_mode_fold_the_normalisation_exactly():
    """`_PointMLP` in eval mode folds each BatchNorm into its Linear: the same output as the two layers
    one after the other (float32 rounding), and training mode is untouched."""
    from detector.boxnet import _PointMLP

    torch.manual_seed(0)
    mlp = _PointMLP([4, 16, 32])
    for bn in mlp.norms:  # running statistics far from the initial 0 / 1, and an affine part
        bn.running_mean.uniform_(-2, 2)
        bn.running_var.uniform_(0.1, 4)
        bn.weight.data.uniform_(0.5, 2)
        bn.bias.data.uniform_(-1, 1)
    x = torch.randn(3, 50, 4)
    mlp.eval()
    h = x.reshape(150, 4)
    for lin, bn in zip(mlp.linears, mlp.norms):
        h = torch.relu(bn(lin(h)))
    with torch.no_grad():
        torch.testing.assert_close(mlp(x), h.reshape(3, 50, 32), rtol=1e-5, atol=1e-5)
    mlp.train()
    assert mlp(x).shape == (3, 50, 32)  # batch statistics, as before
