"""The optional heading output: its encodings, the fit on a frozen trunk, and what `detect` writes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from detector.heading import angle_error, fit_heading, trunk_features, with_heading
from detector.infer import predict
from detector.model import FrustumNet, NetConfig, decode_heading, heading_loss
from detector.pipeline import rotation_from_alpha

ALPHAS = torch.tensor([-math.pi, -2.0, -0.3, 0.0, 0.01, 1.0, 2.9, math.pi - 1e-4])


def test_sincos_decodes_its_own_encoding():
    cfg = NetConfig(size=16, heading="sincos")
    raw = torch.stack([torch.sin(ALPHAS), torch.cos(ALPHAS)], 1)
    back = decode_heading(raw, cfg).numpy()
    assert angle_error(back, ALPHAS.numpy()).max() < 1e-5
    assert float(heading_loss(raw, ALPHAS, cfg)) < 1e-10


def test_bins_decode_the_bin_and_residual_the_loss_trains_towards():
    cfg = NetConfig(size=16, heading="bins", heading_bins=12)
    raw = torch.zeros(len(ALPHAS), 24, requires_grad=True)
    opt = torch.optim.Adam([raw], lr=0.1)
    for _ in range(300):
        opt.zero_grad()
        heading_loss(raw, ALPHAS, cfg).backward()
        opt.step()
    back = decode_heading(raw.detach(), cfg).numpy()
    assert angle_error(back, ALPHAS.numpy()).max() < 0.02  # radians
    assert ((back >= -math.pi) & (back < math.pi)).all()


def test_rotation_from_alpha_is_kittis_relation(kitti_sample):
    from kitti import KittiDataset

    ds = KittiDataset(kitti_sample)
    for fid in ds.ids():
        lab = ds.labels(fid)
        ry = rotation_from_alpha(lab.alpha, lab.location)
        assert angle_error(ry, lab.rotation_y).max() < 0.015  # alpha, x, z, rotation_y in 2 decimals
    far = ds.labels("000001")  # a car 16.5 m to the left: the ray's angle matters
    assert angle_error(far.alpha, far.rotation_y).max() > 0.2


def _angle_maps(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Maps whose two channels hold 0.5 + 0.4 sin(alpha), 0.5 + 0.4 cos(alpha): the heading is readable."""
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(-math.pi, math.pi, n)
    maps = np.zeros((n, 2, 16, 16), np.float32)
    maps[:, 0, 4:12, 4:12] = (0.5 + 0.4 * np.sin(alpha))[:, None, None]
    maps[:, 1, 4:12, 4:12] = (0.5 + 0.4 * np.cos(alpha))[:, None, None]
    return maps, alpha


@pytest.mark.parametrize("kind", ["bins", "sincos"])
def test_fit_heading_learns_on_the_frozen_trunk_and_leaves_the_rest(kind):
    torch.manual_seed(0)
    base = FrustumNet(NetConfig(size=16, channels=8, fc=64, pool_out=4, init="kaiming")).eval()
    maps, alpha = _angle_maps(600, 0)
    vmaps, valpha = _angle_maps(200, 1)
    net = with_heading(base, kind, bins=12, seed=0)
    before = np.median(
        angle_error(decode_heading(net.heading(trunk_features(net, vmaps)), net.cfg).detach().numpy(), valpha)
    )
    alpha[:50] = np.nan  # samples on no object are left out
    fit = fit_heading(net, maps, alpha, vmaps, valpha, epochs=30, lr=3e-3, seed=0)
    assert fit.n_train == 550 and len(fit.val_median_deg) == 30
    out, ref = predict(net, vmaps), predict(base, vmaps)
    after = np.median(angle_error(out["alpha"], valpha))
    assert math.degrees(after) < 5 and math.degrees(before) > 30
    assert math.degrees(after) == pytest.approx(min(fit.val_median_deg), abs=1e-3)  # the best epoch kept
    np.testing.assert_array_equal(out["probs"], ref["probs"])  # the network's own outputs are untouched
    np.testing.assert_array_equal(out["boxes"], ref["boxes"])
    assert "alpha" not in ref


def test_train_network_refuses_a_heading(tiny):
    from detector.train import NetTrainConfig, train_network

    maps, labels, targets = tiny.make(20)
    with pytest.raises(ValueError, match="train-heading"):
        net = NetConfig(size=16, heading="bins")
        train_network(tiny.Data(maps, labels, targets), None, net, NetTrainConfig(epochs=1))


def test_train_heading_then_detect_writes_alpha_and_rotation_y(kitti_sample, tiny_checkpoint, tmp_path):
    from detector.checkpoint import load_checkpoint
    from eval.kitti_metric import evaluate, read_results
    from frustal.cli import main
    from kitti import KittiDataset

    store = tmp_path / "store"
    rc = main(
        [
            "extract",
            str(kitti_sample),
            "--proposals",
            "gt",
            "--out",
            str(store),
            "--size",
            "16",
            "--context",
            "1",
        ]
    )
    assert rc == 0
    ckpt = tmp_path / "heading.pt"
    rc = main(["train-heading", str(tiny_checkpoint), str(store), "--out", str(ckpt), "--epochs", "3"])
    assert rc == 0
    model, meta = load_checkpoint(ckpt)
    assert model.cfg.heading == "bins" and meta["heading_fit"]["n_train"] == 7
    pred = tmp_path / "pred"
    assert (
        main(
            [
                "detect",
                str(kitti_sample),
                "--proposals",
                "gt",
                "--checkpoint",
                str(ckpt),
                "--out",
                str(pred),
                "--quiet",
            ]
        )
        == 0
    )
    ds = KittiDataset(kitti_sample)
    dets = [read_results(pred / f"{fid}.txt") for fid in ds.ids()]
    for d in dets:
        assert (d.alpha != -10).all()
        assert angle_error(rotation_from_alpha(d.alpha, d.location), d.rotation_y).max() < 0.015
    doc = evaluate([ds.labels(f) for f in ds.ids()], dets)
    assert doc["classes"]["Car"]["aos"] is not None  # orientation given: AOS is scored


def test_the_shipped_networks_carry_a_heading_fitted_on_their_frozen_trunks():
    """`detect`'s default networks write an orientation: each has the bins heading, fitted by
    `frustal train-heading` (the command recorded as run, with relative paths, as detector/models/README.md
    gives it), and its median validation error is recorded."""
    from detector.checkpoint import load_checkpoint
    from detector.pipeline import DEFAULT_ENSEMBLE, DEFAULT_PRETRAINED_CHECKPOINT, shipped_checkpoint

    for path in (*DEFAULT_ENSEMBLE, DEFAULT_PRETRAINED_CHECKPOINT, shipped_checkpoint("kitti")):
        model, meta = load_checkpoint(path)
        assert model.cfg.heading == "bins", path.name
        fit = meta["heading_fit"]
        recipe = f"frustal train-heading detector/models/{path.name} data/"
        assert fit["command"].startswith(recipe), path.name
        assert not any(tok.startswith("/") for tok in fit["command"].split()), fit["command"]
        assert 0 < min(fit["val_median_deg"]) < 10, path.name
