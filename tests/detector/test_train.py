"""Training: overfits a tiny store, deterministic given a seed, box loss ignores Background, ensembles."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from detector.ensemble import train_ensemble
from detector.infer import predict
from detector.losses import detection_loss
from detector.model import NetConfig
from detector.train import NetTrainConfig, train_network


def test_overfits_a_tiny_store(tiny_stores, tiny):
    from frustum.store import open_store

    store = open_store(tiny_stores["train"])
    cfg = NetConfig(size=tiny.size)
    model, hist = train_network(store, None, cfg, NetTrainConfig(epochs=60, batch_size=8, patience=0), seed=0)
    out = predict(model, store.maps)
    acc = (out["probs"].argmax(1) == store.labels).mean()
    mse = ((out["boxes"] - store.targets) ** 2).mean()
    assert acc == 1.0
    # far below the MSE of always predicting the mean target (what an untrained head converges to)
    baseline = ((store.targets - store.targets.mean(0)) ** 2).mean()
    assert mse < 0.2 * baseline, (mse, baseline)
    assert hist["train_loss"][-1] < hist["train_loss"][0] / 5
    assert hist["epochs_run"] == 60


def test_deterministic_given_a_seed(tiny):
    maps, labels, targets = tiny.make(30)
    data = tiny.Data(maps, labels, targets)
    cfg, tc = NetConfig(size=tiny.size), NetTrainConfig(epochs=2, batch_size=8, num_threads=1)
    m1, h1 = train_network(data, data, cfg, tc, seed=3)
    m2, h2 = train_network(data, data, cfg, tc, seed=3)
    m3, _ = train_network(data, data, cfg, tc, seed=4)
    s1, s2, s3 = m1.state_dict(), m2.state_dict(), m3.state_dict()
    assert all(torch.equal(s1[k], s2[k]) for k in s1)
    assert h1["train_loss"] == h2["train_loss"]
    assert not all(torch.equal(s1[k], s3[k]) for k in s1)


def test_early_stopping_returns_best_epoch(tiny):
    maps, labels, targets = tiny.make(30)
    rng = np.random.default_rng(5)
    # validation labels are noise: the validation loss rises soon, so patience 2 stops the run early
    val = tiny.Data(maps, rng.permutation(labels), targets)
    _, hist = train_network(
        tiny.Data(maps, labels, targets),
        val,
        NetConfig(size=tiny.size),
        NetTrainConfig(epochs=60, batch_size=8, patience=2),
        seed=0,
    )
    assert hist["epochs_run"] < 60
    assert hist["best_epoch"] == int(np.argmin(hist["val_loss"])) + 1
    assert hist["epochs_run"] == hist["best_epoch"] + 2


def test_box_loss_only_on_objects():
    logits = torch.zeros(4, 3)
    box = torch.zeros(4, 4)
    labels = torch.tensor([0, 1, 2, 2])
    targets = torch.tensor([[0.5] * 4, [0.5] * 4, [9.0] * 4, [9.0] * 4])
    _, _, mse = detection_loss(logits, box, labels, targets, background=2, box_weight=1.0)
    assert torch.isclose(mse, torch.tensor(0.25))  # Background rows (target 9) are ignored
    _, _, mse_all_bg = detection_loss(logits, box, torch.tensor([2, 2, 2, 2]), targets, 2, 1.0)
    assert float(mse_all_bg) == 0.0
    _, _, mse_no_bg = detection_loss(logits, box, labels, targets, background=None, box_weight=1.0)
    assert float(mse_no_bg) > 1.0


def test_relative_distance_loss_weights_near_objects():
    """A 0.05 miss on t_d costs (ref / t_d)^2 times the plain one ("relative"), max(1, that) in
    "relative-near"; w, l, h are untouched."""
    logits = torch.zeros(2, 3)
    labels = torch.tensor([0, 1])
    targets = torch.tensor([[0.5, 0.5, 0.5, 0.1], [0.5, 0.5, 0.5, 0.5]])  # 8 m and 40 m at d_max 80
    miss_d = targets.clone()
    miss_d[:, 3] += 0.05
    _, _, plain = detection_loss(logits, miss_d, labels, targets, None, 1.0)
    _, _, same = detection_loss(logits, miss_d, labels, targets, None, 1.0, distance_loss="mse")
    _, _, rel = detection_loss(logits, miss_d, labels, targets, None, 1.0, distance_loss="relative")
    _, _, near = detection_loss(logits, miss_d, labels, targets, None, 1.0, distance_loss="relative-near")
    assert torch.isclose(plain, torch.tensor(2 * 0.05**2 / 8))
    assert float(same) == float(plain)
    expected = (0.05**2 * (0.25 / 0.1) ** 2 + 0.05**2 * (0.25 / 0.5) ** 2) / 8
    assert torch.isclose(rel, torch.tensor(expected))
    expected_near = (0.05**2 * (0.25 / 0.1) ** 2 + 0.05**2 * 1.0) / 8  # 40 m keeps its plain weight
    assert torch.isclose(near, torch.tensor(expected_near))
    miss_w = targets.clone()
    miss_w[:, 0] += 0.05
    _, _, w_plain = detection_loss(logits, miss_w, labels, targets, None, 1.0)
    _, _, w_rel = detection_loss(logits, miss_w, labels, targets, None, 1.0, distance_loss="relative")
    assert torch.isclose(w_plain, w_rel)
    with pytest.raises(ValueError, match="distance_ref"):
        NetTrainConfig(distance_loss="relative", distance_ref=0.0)
    with pytest.raises(ValueError, match="distance_loss"):
        NetTrainConfig(distance_loss="log")


def test_trains_with_background_class(tiny):
    maps, labels, targets = tiny.make(36, num_classes=6, background=5)
    data = tiny.Data(maps, labels, targets, background=5)
    model, _ = train_network(
        data, None, NetConfig(size=tiny.size, num_classes=6), NetTrainConfig(epochs=2, batch_size=8), seed=0
    )
    assert predict(model, maps)["probs"].shape == (36, 6)


def test_label_out_of_range_is_a_clear_error(tiny):
    maps, labels, targets = tiny.make(10)
    import pytest

    with pytest.raises(ValueError, match="classes"):
        train_network(
            tiny.Data(maps, labels, targets),
            None,
            NetConfig(size=tiny.size, num_classes=3),
            NetTrainConfig(epochs=1),
            seed=0,
        )


def test_ensemble_processes_match_sequential(tiny):
    # Same seeds, one thread each: the worker processes train exactly the sequential networks.
    maps, labels, targets = tiny.make(20)
    data = tiny.Data(maps, labels, targets)
    cfg, tc = NetConfig(size=tiny.size), NetTrainConfig(epochs=1, batch_size=10, num_threads=1)
    seq = train_ensemble(data, data, cfg, tc, members=2, seeds=[1, 2], strategy="sequential").models
    par = train_ensemble(data, data, cfg, tc, members=2, seeds=[1, 2], strategy="processes", workers=2).models
    assert len(seq) == len(par) == 2
    for a, b in zip(seq, par):
        sa, sb = a.state_dict(), b.state_dict()
        assert all(torch.allclose(sa[k], sb[k]) for k in sa)
    sa, sb = seq[0].state_dict(), seq[1].state_dict()
    assert not all(torch.equal(sa[k], sb[k]) for k in sa)


def test_cosine_schedule_decays_to_zero_and_constant_does_not(tiny):
    maps, labels, targets = tiny.make(40)
    data = tiny.Data(maps, labels, targets)
    cfg = NetConfig(size=tiny.size)
    cosine = NetTrainConfig(epochs=5, batch_size=8, lr_schedule="cosine")
    _, hc = train_network(data, None, cfg, cosine, seed=0)
    _, hk = train_network(data, None, cfg, NetTrainConfig(epochs=5, batch_size=8), seed=0)
    assert all(a > b for a, b in zip(hc["lr"], hc["lr"][1:])), hc["lr"]
    assert hc["lr"][-1] < 0.05 * 1e-3 and hc["lr"][0] > 0.5 * 1e-3
    assert hk["lr"] == [1e-3] * 5


def test_adamw_decouples_weight_decay(tiny):
    maps, labels, targets = tiny.make(30)
    data = tiny.Data(maps, labels, targets)
    cfg = NetConfig(size=tiny.size)
    tc = NetTrainConfig(epochs=2, batch_size=8, num_threads=1, weight_decay=0.1)
    m1, _ = train_network(data, None, cfg, tc, seed=0)
    m2, _ = train_network(data, None, cfg, dataclasses.replace(tc, optimizer="adamw"), seed=0)
    s1, s2 = m1.state_dict(), m2.state_dict()
    assert not all(torch.equal(s1[k], s2[k]) for k in s1)


def test_unknown_optimizer_or_schedule_is_a_clear_error():
    with pytest.raises(ValueError, match="optimizer.*sgd"):
        NetTrainConfig(optimizer="sgd")
    with pytest.raises(ValueError, match="lr_schedule.*step"):
        NetTrainConfig(lr_schedule="step")


def test_box_bias_init_starts_at_the_mean_target(tiny):
    maps, labels, targets = tiny.make(40)
    data = tiny.Data(maps, labels, targets)
    cfg = NetConfig(size=tiny.size, init="kaiming")
    # lr 0: the trained network is the initial one, so its box bias is what the start set
    tc = NetTrainConfig(epochs=1, batch_size=8, lr=0.0, box_bias_init=True)
    m, _ = train_network(data, None, cfg, tc, seed=0)
    assert torch.allclose(m.box_out.bias, torch.from_numpy(targets.mean(0)), atol=1e-6)
    m0, _ = train_network(data, None, cfg, dataclasses.replace(tc, box_bias_init=False), seed=0)
    assert float(m0.box_out.bias.detach().abs().max()) == 0.0


def test_intensity_augmentation_touches_only_returns_and_stays_in_range():
    from detector.train_data import augment_intensity

    g = torch.Generator().manual_seed(0)
    maps = torch.zeros(64, 2, 8, 8)
    maps[:, 0, :4] = 0.3  # returns in the top half only
    maps[:, 1, :4] = 0.5
    maps[:, 1, 6] = 0.7  # intensity without a return (not a real map; must stay as it is)
    out = augment_intensity(maps, gain=0.5, speckle=0.3, generator=g)
    assert torch.equal(out[:, 0], maps[:, 0])  # depth unchanged
    assert torch.equal(out[:, 1, 4:], maps[:, 1, 4:])  # empty pixels unchanged
    hit = out[:, 1, :4]
    assert float(hit.min()) >= 0.0 and float(hit.max()) <= 1.0
    # gains vary between samples and speckle within a sample
    per_sample = hit.mean(dim=(1, 2))
    assert float(per_sample.std()) > 0.05
    assert float(hit[0].std()) > 0.05
    assert torch.equal(maps[:, 1, :4], torch.full((64, 4, 8), 0.5))  # the input is not modified


def test_intensity_augmentation_is_deterministic_and_off_by_default(tiny):
    maps, labels, targets = tiny.make(30)
    data = tiny.Data(maps, labels, targets)
    cfg = NetConfig(size=tiny.size)
    base = NetTrainConfig(epochs=2, batch_size=8, num_threads=1)
    aug = dataclasses.replace(base, intensity_gain=0.4, intensity_speckle=0.3)
    _, h0 = train_network(data, None, cfg, base, seed=1)
    _, h1 = train_network(data, None, cfg, aug, seed=1)
    _, h2 = train_network(data, None, cfg, aug, seed=1)
    assert h1["train_loss"] == h2["train_loss"]
    assert h1["train_loss"] != h0["train_loss"]
    with pytest.raises(ValueError, match="intensity_gain"):
        NetTrainConfig(intensity_gain=-0.1)


# --- a killed training goes on from its last saved epoch ----------------------------------------


class _Killed(Exception):
    pass


def _resumable_setup(tiny):
    maps, labels, targets = tiny.make(40, seed=5)
    data = tiny.Data(maps, labels, targets)
    val = tiny.Data(*tiny.make(20, seed=6))
    # dropout, augmentation draws, a cosine rate and early stopping: every piece of state a resume restores
    tc = NetTrainConfig(
        epochs=6, batch_size=8, num_threads=1, patience=4, lr_schedule="cosine", intensity_gain=0.3,
        intensity_speckle=0.2,
    )  # fmt: skip
    return data, val, NetConfig(size=tiny.size), tc


def test_killed_training_resumes_to_the_uninterrupted_network(tiny, tmp_path, monkeypatch):
    import detector.train_state as dt

    data, val, cfg, tc = _resumable_setup(tiny)
    ref, ref_hist = train_network(data, val, cfg, tc, seed=3)
    state = tmp_path / "state.pt"
    real_save = dt.save_resume_state
    saves = []

    def save_then_die(path, st):
        real_save(path, st)
        saves.append(st["epoch"])
        if st["epoch"] == 3:
            raise _Killed  # as if the process were killed right after this save

    monkeypatch.setattr(dt, "save_resume_state", save_then_die)
    with pytest.raises(_Killed):
        train_network(data, val, cfg, tc, seed=3, resume_path=state, resume_every_s=0)
    assert saves == [1, 2, 3]
    monkeypatch.setattr(dt, "save_resume_state", real_save)
    model, hist = train_network(data, val, cfg, tc, seed=3, resume_path=state, resume_every_s=0)
    assert hist["resumed_from_epoch"] == 3 and ref_hist["resumed_from_epoch"] == 0
    for k, v in ref.state_dict().items():
        assert torch.equal(v, model.state_dict()[k]), k
    for k in ("train_loss", "val_loss", "lr", "best_epoch", "epochs_run"):
        assert hist[k] == ref_hist[k], k
    # the finished state is kept until the caller discards it: asked again, the same network, no training
    again, h2 = train_network(data, val, cfg, tc, seed=3, resume_path=state)
    assert h2["resumed_from_epoch"] == ref_hist["epochs_run"]
    for k, v in ref.state_dict().items():
        assert torch.equal(v, again.state_dict()[k]), k
    dt.discard_resume_state(state)
    assert not state.exists()


def test_a_state_of_other_settings_is_not_resumed(tiny, tmp_path):
    data, val, cfg, tc = _resumable_setup(tiny)
    state = tmp_path / "state.pt"
    train_network(data, val, cfg, tc, seed=3, resume_path=state)
    ref, _ = train_network(data, val, cfg, tc, seed=4)
    with pytest.warns(UserWarning, match="other data or settings"):
        model, hist = train_network(data, val, cfg, tc, seed=4, resume_path=state)
    assert hist["resumed_from_epoch"] == 0
    for k, v in ref.state_dict().items():
        assert torch.equal(v, model.state_dict()[k]), k
    state.write_bytes(b"torn")
    with pytest.warns(UserWarning, match="unreadable training state"):
        _, hist = train_network(data, val, cfg, tc, seed=4, resume_path=state)
    assert hist["resumed_from_epoch"] == 0


@pytest.mark.parametrize("strategy", ["sequential", "processes"])
def test_killed_ensemble_keeps_its_finished_members(tiny, tmp_path, monkeypatch, strategy):
    import detector.train_state as dt

    data, val, cfg, tc = _resumable_setup(tiny)
    tc = dataclasses.replace(tc, epochs=3)
    kw = dict(members=3, seeds=[5, 6, 7])
    ref = train_ensemble(data, val, cfg, tc, strategy="sequential", **kw).models
    folder = tmp_path / "members"
    if strategy == "sequential":  # killed in-process right after the second member's last save
        real_save = dt.save_resume_state

        def save_then_die(path, st):
            real_save(path, st)
            if st["finished"] and str(path).endswith("member_seed6.state"):
                raise _Killed

        monkeypatch.setattr(dt, "save_resume_state", save_then_die)
        with pytest.raises(_Killed):
            train_ensemble(data, val, cfg, tc, strategy="sequential", resume_dir=folder, **kw)
        monkeypatch.setattr(dt, "save_resume_state", real_save)
        assert sorted(p.name for p in folder.iterdir()) == ["member_seed5.state", "member_seed6.state"]
    else:  # the workers write the states too: trained once, asked again
        train_ensemble(data, val, cfg, tc, strategy="processes", workers=2, resume_dir=folder, **kw)
        assert len(list(folder.iterdir())) == 3
    fitted = train_ensemble(data, val, cfg, tc, strategy="sequential", resume_dir=folder, **kw)
    went_on = [h["resumed_from_epoch"] for h in fitted.histories]
    assert went_on == ([3, 3, 0] if strategy == "sequential" else [3, 3, 3])
    for a, b in zip(ref, fitted.models):
        for k, v in a.state_dict().items():
            assert torch.equal(v, b.state_dict()[k]), k
