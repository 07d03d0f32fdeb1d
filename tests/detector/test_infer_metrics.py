"""Inference shapes (N, C, S), MC-dropout, evaluate()."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from detector.infer import predict, predict_boxes, predict_probs
from detector.metrics import evaluate, format_metrics
from detector.model import FrustumNet, NetConfig


def _net():
    torch.manual_seed(0)
    return FrustumNet(NetConfig(size=16, num_classes=5)).eval()


def test_predict_shapes_and_mc():
    net = _net()
    maps = np.random.default_rng(0).random((7, 2, 16, 16)).astype(np.float16)  # float16 like a store
    p1 = predict_probs(net, maps, batch_size=3)
    assert p1.shape == (7, 5, 1) and p1.dtype == np.float32
    assert np.allclose(p1.sum(1), 1, atol=1e-5)
    pm = predict_probs(net, maps, mc_samples=6, batch_size=3)
    assert pm.shape == (7, 5, 6)
    assert np.allclose(pm.sum(1), 1, atol=1e-5)
    assert pm.std(axis=2).max() > 0  # the samples differ
    assert predict_boxes(net, maps).shape == (7, 4)
    # batching does not change the deterministic pass
    assert np.allclose(predict_probs(net, maps, batch_size=7), p1, atol=1e-6)
    assert not net.training
    # a model in a mixed mode (a head fitted on a frozen trunk) comes back in that mode, module by module
    net.train(False)
    list(net.children())[-1].train(True)
    modes = [m.training for m in net.modules()]
    assert any(modes) and not all(modes)
    assert np.allclose(predict_probs(net, maps, batch_size=7), p1, atol=1e-6)  # the pass itself in eval mode
    assert [m.training for m in net.modules()] == modes
    net.train(False)
    out = predict(net, maps[:0])
    assert out["probs"].shape == (0, 5) and out["boxes"].shape == (0, 4)


def test_mc_reproducible_with_seed():
    net = _net()
    maps = np.random.default_rng(1).random((4, 2, 16, 16)).astype(np.float32)
    torch.manual_seed(1)
    before = torch.get_rng_state()
    a = predict(net, maps, mc_samples=5, seed=9)["mc_probs"]
    assert torch.equal(torch.get_rng_state(), before)  # torch's own stream is left as it was
    torch.manual_seed(2)  # and does not matter
    b = predict(net, maps, mc_samples=5, seed=9)["mc_probs"]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, predict(net, maps, mc_samples=5, seed=10)["mc_probs"])


def test_one_mc_path():
    """`predict` (detect's) draws the estimators' MC-dropout samples (`mc_dropout_probs`), and its
    deterministic pass is `deterministic_pass`'s."""
    from detector.infer import deterministic_pass, mc_dropout_probs

    net = _net()
    maps = np.random.default_rng(2).random((9, 2, 16, 16)).astype(np.float16)
    out = predict(net, maps, mc_samples=4, seed=3, batch_size=4)
    np.testing.assert_array_equal(out["mc_probs"], mc_dropout_probs(net, maps, 4, seed=3, batch_size=4))
    p, b = deterministic_pass(net, maps, batch_size=4)
    np.testing.assert_array_equal(out["probs"], p)
    np.testing.assert_array_equal(out["boxes"], b)
    assert out["mc_boxes"].shape == (9, 4, 4)


def test_wrong_map_size():
    with pytest.raises(ValueError, match="expects"):
        predict_probs(_net(), np.zeros((2, 2, 20, 20), np.float32))


def test_evaluate_known_answer():
    probs = np.eye(3)[[0, 1, 1, 2]]  # predictions 0 1 1 2
    labels = np.array([0, 1, 2, 2])
    targets = np.array([[0.1, 0.2, 0.3, 0.5]] * 3 + [[0, 0, 0, 0]])
    boxes = targets + np.array([[0.1, 0, 0, 0.05], [0, 0, 0, 0], [0, 0, 0, 0.5], [7, 7, 7, 7]])
    m = evaluate(probs, boxes, labels, targets, background=2, class_names=["a", "b", "Background"])
    assert m["accuracy"] == 0.75
    assert m["per_class_accuracy"] == {"a": 1.0, "b": 1.0, "Background": 0.5}
    assert m["confusion"] == [[1, 0, 0], [0, 1, 0], [0, 1, 1]]
    # MSE over the object rows 0 and 1 only (label 2 = Background is left out)
    assert m["mse_w"] == pytest.approx(0.01 / 2)
    assert m["mse_d"] == pytest.approx(0.0025 / 2)
    assert m["mse"] == pytest.approx((0.005 + 0.00125) / 4)
    assert m["median_rel_d"] == pytest.approx(0.05)  # 0.05/0.5 and 0 -> median 0.05
    assert m["n_objects"] == 2
    assert "accuracy 0.7500" in format_metrics(m)
    # (N, C, S) probs are averaged over S
    m3 = evaluate(np.repeat(probs[:, :, None], 2, axis=2), boxes, labels, targets, 2, ["a", "b", "c"])
    assert m3["accuracy"] == 0.75


def test_evaluate_distance_error_by_range():
    """The share within 15 % and the per-range rows, in metres of d_max = 80 (t_d = d / 80)."""
    d_true = np.array([5.0, 8.0, 15.0, 30.0, 60.0])
    d_pred = np.array([6.0, 8.4, 15.0, 36.0, 61.0])  # 20 %, 5 %, 0 %, 20 %, 1.7 %
    targets = np.zeros((5, 4))
    targets[:, 3] = d_true / 80
    boxes = targets.copy()
    boxes[:, 3] = d_pred / 80
    probs = np.eye(2)[[0, 0, 1, 1, 0]]
    m = evaluate(probs, boxes, np.array([0, 0, 1, 1, 0]), targets, None, ["a", "b"], d_max=80.0)
    assert m["rel_d_within_15"] == pytest.approx(3 / 5)
    rows = {r["range"]: r for r in m["rel_d_by_range"]}
    assert list(rows) == ["0-10 m", "10-20 m", "20-40 m", ">= 40 m"]
    assert rows["0-10 m"]["n"] == 2 and rows["0-10 m"]["within_15"] == pytest.approx(0.5)
    assert rows["0-10 m"]["median"] == pytest.approx((0.2 + 0.05) / 2)
    assert rows["20-40 m"]["within_15"] == 0.0 and rows[">= 40 m"]["within_15"] == 1.0
    assert "0-10 m" in format_metrics(m)
    assert "rel_d_by_range" not in evaluate(probs, boxes, np.zeros(5, int), targets, None, ["a", "b"])


def test_evaluate_shape_mismatch():
    with pytest.raises(ValueError, match="disagree"):
        evaluate(np.zeros((3, 2)), np.zeros((2, 4)), np.zeros(3), np.zeros((3, 4)), None)
