"""Checkpoints: round trip, and clear errors for corrupt, foreign, other-version or mismatched files."""

from __future__ import annotations

import pytest
import torch

import detector.checkpoint as ck
from detector.checkpoint import load_checkpoint, save_checkpoint
from detector.model import FrustumNet, NetConfig

META = {
    "class_names": ["a", "b", "c"],
    "background": None,
    "normalisers": {"w_max": 3.0, "l_max": 20.0, "h_max": 4.0, "d_max": 80.0},
}


def _saved(tmp_path):
    torch.manual_seed(0)
    cfg = NetConfig(size=16, num_classes=3, pool_after=2)
    net = FrustumNet(cfg).eval()
    path = tmp_path / "m.pt"
    save_checkpoint(path, net, cfg, META)
    return net, cfg, path


def test_round_trip(tmp_path):
    net, cfg, path = _saved(tmp_path)
    model, meta = load_checkpoint(path)
    assert meta["net_config"] == cfg
    assert meta["class_names"] == META["class_names"]
    assert meta["normalisers"] == META["normalisers"]
    assert meta["version"] == ck.__version__
    assert not model.training
    x = torch.rand(2, 2, 16, 16)
    a, b = net(x)
    c, d = model(x)
    assert torch.equal(a, c) and torch.equal(b, d)
    assert not list(tmp_path.glob("*.tmp"))  # atomic write left nothing behind


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")


@pytest.mark.parametrize("content", [b"", b"garbage bytes, not a zip", b"PK\x03\x04truncated"])
def test_corrupt_file(tmp_path, content):
    p = tmp_path / "bad.pt"
    p.write_bytes(content)
    with pytest.raises(ValueError, match="bad.pt"):
        load_checkpoint(p)


def test_truncated_file(tmp_path):
    _, _, path = _saved(tmp_path)
    data = path.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="cut.pt"):
        load_checkpoint(cut)


def test_foreign_torch_file(tmp_path):
    p = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, p)
    with pytest.raises(ValueError, match="not a frustal detector checkpoint"):
        load_checkpoint(p)


def test_other_version(tmp_path, monkeypatch):
    _, _, path = _saved(tmp_path)
    monkeypatch.setattr(ck, "__version__", "99.0.0")
    with pytest.raises(ValueError, match=r"m.pt.*frustal 99.0.0"):
        load_checkpoint(path)
    model, _ = load_checkpoint(path, allow_other_version=True)
    assert isinstance(model, FrustumNet)


def test_mismatched_shape(tmp_path):
    _, _, path = _saved(tmp_path)
    blob = torch.load(path, weights_only=True)
    blob["net_config"]["num_classes"] = 5  # config now disagrees with the stored weights
    bad = tmp_path / "mismatch.pt"
    torch.save(blob, bad)
    with pytest.raises(ValueError, match=r"mismatch.pt.*do not fit"):
        load_checkpoint(bad)
    blob["net_config"]["num_classes"] = 3
    blob["net_config"]["bogus"] = 1
    torch.save(blob, bad)
    with pytest.raises(ValueError, match=r"mismatch.pt.*config"):
        load_checkpoint(bad)
