"""FrustumNet: shapes for several S, the trunk/head split, dropout only in training or MC mode."""

from __future__ import annotations

import pytest
import torch

from detector.model import FrustumNet, NetConfig


@pytest.mark.parametrize("size", [16, 32, 48, 100])
@pytest.mark.parametrize("pool_after", [4, 1])
def test_shapes(size, pool_after):
    cfg = NetConfig(size=size, num_classes=6, pool_after=pool_after)
    net = FrustumNet(cfg).eval()
    x = torch.rand(3, 2, size, size)
    f = net.trunk(x)
    assert f.shape == (3, cfg.feature_dim)
    logits, box = net.head(f)
    assert logits.shape == (3, 6) and box.shape == (3, 4)


def test_layers_as_in_the_paper():
    net = FrustumNet(NetConfig(size=32))
    convs = list(net.convs)
    assert len(convs) == 4
    assert all(c.out_channels == 32 and c.kernel_size == (3, 3) for c in convs)
    fcs = [net.fc1, *net.fcs]
    assert len(fcs) == 3 and all(fc.out_features == 256 for fc in fcs)
    assert net.p == 0.5


def test_parameter_count_does_not_depend_on_size():
    # The pooling layer pools to a fixed grid: FC1 (and the checkpoint) is the same at every S.
    n = {s: sum(p.numel() for p in FrustumNet(NetConfig(size=s)).parameters()) for s in (32, 100)}
    assert n[32] == n[100]


def test_wrong_input_shape_is_a_clear_error():
    net = FrustumNet(NetConfig(size=16))
    with pytest.raises(ValueError, match="expected input"):
        net(torch.zeros(2, 3, 16, 16))


def test_bad_config():
    with pytest.raises(ValueError, match="pool"):
        NetConfig(pool="median")
    with pytest.raises(ValueError, match="pool_after"):
        NetConfig(pool_after=5)


def test_dropout_only_in_training_or_mc_mode():
    torch.manual_seed(0)
    net = FrustumNet(NetConfig(size=16))
    x = torch.rand(8, 2, 16, 16)
    net.eval()
    a1, b1 = net(x)
    a2, b2 = net(x)
    assert torch.equal(a1, a2) and torch.equal(b1, b2)  # eval: deterministic
    # trunk + head == forward in eval mode
    la, lb = net.head(net.trunk(x))
    assert torch.allclose(la, a1) and torch.allclose(lb, b1)
    # MC mode: dropout active although the module is in eval mode
    m1, _ = net(x, mc=True)
    m2, _ = net(x, mc=True)
    assert not torch.allclose(m1, m2)
    assert not torch.allclose(m1, a1)
    assert not net.training
    # the trunk is deterministic even in MC mode (what lets MC-dropout cache it)
    assert torch.equal(net.trunk(x), net.trunk(x))
    # training mode: dropout active
    net.train()
    t1, _ = net(x)
    t2, _ = net(x)
    assert not torch.allclose(t1, t2)


def test_box_output_and_dropout():
    torch.manual_seed(0)
    x = torch.rand(6, 2, 16, 16)
    net = FrustumNet(NetConfig(size=16)).eval()  # box_dropout=False: the box reads the dropout-free path
    _, b_eval = net(x)
    l1, b1 = net(x, mc=True)
    l2, b2 = net(x, mc=True)
    assert torch.allclose(b1, b_eval) and torch.allclose(b2, b_eval)
    assert not torch.allclose(l1, l2)
    paper = FrustumNet(NetConfig(size=16, box_dropout=True)).eval()
    _, p1 = paper(x, mc=True)
    _, p2 = paper(x, mc=True)
    assert not torch.allclose(p1, p2)


def test_kaiming_init_keeps_the_activation_scale():
    # torch's default init shrinks the signal at every ReLU layer; He init keeps it, which is what lets a
    # small labelled set leave the uniform-prediction plateau quickly (see FrustumNet._kaiming_init).
    x = torch.rand(64, 2, 32, 32)
    scales = {}
    for init in ("torch", "kaiming"):
        torch.manual_seed(0)
        net = FrustumNet(NetConfig(size=32, init=init)).eval()
        f = net.trunk(x)
        g = f
        for fc in net.fcs:
            g = torch.relu(fc(g))
        scales[init] = float(g.detach().pow(2).mean().sqrt())
    assert scales["kaiming"] > 10 * scales["torch"], scales
    torch.manual_seed(0)
    net = FrustumNet(NetConfig(size=32, init="kaiming")).eval()
    with torch.no_grad():
        logits, box = net(x)
    # near-uniform first class scores, a box near its (zero) bias
    assert float(logits.abs().max()) < 0.5 and float(box.abs().max()) < 0.5
    with pytest.raises(ValueError, match="init"):
        NetConfig(init="xavier")
