"""`detector.device`: choosing the CPU or a CUDA GPU, and the ConvNet's training and inference there.

The GPU tests run only where torch sees a CUDA GPU (a GPU machine: ``pytest tests/detector/test_device.py``);
on a CPU machine they are skipped and the CPU-side checks run.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from detector.device import ENV, model_on, resolve_device, set_default_device
from detector.ensemble import train_ensemble
from detector.infer import deterministic_pass, mc_dropout_probs, predict
from detector.model import NetConfig
from detector.train import NetTrainConfig, TensorData, train_network

HAS_CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not HAS_CUDA, reason="no CUDA GPU")


def _data(n: int = 96, size: int = 16, classes: int = 3, seed: int = 0) -> TensorData:
    g = torch.Generator().manual_seed(seed)
    maps = torch.rand(n, 2, size, size, generator=g) * (torch.rand(n, 1, size, size, generator=g) < 0.2)
    labels = torch.randint(0, classes, (n,), generator=g)
    return TensorData(maps, labels, torch.rand(n, 4, generator=g) * 0.5, None)


def _net(size: int = 16, classes: int = 3) -> NetConfig:
    return NetConfig(size=size, num_classes=classes, channels=8, pool_out=4, fc=32)


def test_cpu_and_auto(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV, raising=False)
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if HAS_CUDA else "cpu")
    assert resolve_device(None).type == ("cuda" if HAS_CUDA else "cpu")  # unset = auto
    monkeypatch.setenv(ENV, "CPU ")
    assert resolve_device(None) == torch.device("cpu")


def test_bad_specs_are_named(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="unknown device 'tpu'"):
        resolve_device("tpu")
    monkeypatch.setenv(ENV, "gpu")
    with pytest.raises(ValueError, match=r"'gpu' \(from \$FRUSTAL_DEVICE\)"):
        resolve_device(None)
    with pytest.raises(ValueError, match="must be a number"):
        resolve_device("cuda:x")
    n = torch.cuda.device_count() if HAS_CUDA else 0
    with pytest.raises(ValueError, match="sees no CUDA GPU" if not HAS_CUDA else "cuda:0..cuda"):
        resolve_device(f"cuda:{n + 3}")


@pytest.mark.skipif(HAS_CUDA, reason="checks the message of a machine without a GPU")
def test_cuda_without_a_gpu_is_a_clear_command_error(
    capsys: pytest.CaptureFixture[str], kitti_sample
) -> None:
    from frustal.cli import main

    rc = main(
        ["detect", str(kitti_sample), "--proposals", "gt", "--out", "/nonexistent/x", "--device", "cuda"]
    )
    assert rc == 1
    assert "sees no CUDA GPU" in capsys.readouterr().err


def test_set_default_device_reaches_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ENV, "auto")  # restored after the test, whatever set_default_device writes
    assert set_default_device("cpu") == torch.device("cpu")
    import os

    assert os.environ[ENV] == "cpu"
    with pytest.raises(ValueError):
        set_default_device("nowhere")
    assert os.environ[ENV] == "cpu"  # a refused spec leaves the choice as it was


def test_model_on_the_cpu_is_the_same_module() -> None:
    m = torch.nn.Linear(2, 2)
    with model_on(m, torch.device("cpu")) as inside:
        assert inside is m
    assert next(m.parameters()).device.type == "cpu"


@pytest.mark.skipif(HAS_CUDA, reason="checks a machine without a GPU")
def test_every_entry_point_consults_its_device(monkeypatch: pytest.MonkeyPatch) -> None:
    # Asked for a GPU that is not there, each function must refuse: none of them ignores `device`, and
    # None means $FRUSTAL_DEVICE.
    tc = NetTrainConfig(epochs=1, batch_size=32, patience=0, num_threads=1)
    model, _ = train_network(_data(), None, _net(), tc, seed=0, device="cpu")
    maps = _data(8).maps.numpy()
    calls = {
        "train_network": lambda d: train_network(_data(), None, _net(), tc, device=d),
        "train_ensemble": lambda d: train_ensemble(_data(), None, _net(), tc, members=2, device=d),
        "predict": lambda d: predict(model, maps, device=d),
        "deterministic_pass": lambda d: deterministic_pass(model, maps, device=d),
        "mc_dropout_probs": lambda d: mc_dropout_probs(model, maps, T=2, device=d),
    }
    for name, call in calls.items():
        with pytest.raises(ValueError, match="sees no CUDA GPU"):
            call("cuda")
        monkeypatch.setenv(ENV, "cuda")
        with pytest.raises(ValueError, match="sees no CUDA GPU"):
            call(None)
            pytest.fail(f"{name} ignored $FRUSTAL_DEVICE")
        monkeypatch.setenv(ENV, "cpu")
        call(None)  # and runs on the CPU when told so
    np.testing.assert_array_equal(predict(model, maps, device="cpu")["probs"], predict(model, maps)["probs"])


@needs_cuda
def test_training_on_the_gpu_returns_a_cpu_network_that_predicts_alike() -> None:
    tc = NetTrainConfig(epochs=3, batch_size=32, patience=2)
    model, hist = train_network(_data(), _data(48, seed=1), _net(), tc, seed=0, device="cuda")
    assert all(p.device.type == "cpu" for p in model.parameters())
    assert hist["epochs_run"] >= 1
    maps = _data(64, seed=2).maps.numpy()
    on_cpu = predict(model, maps, device="cpu")
    on_gpu = predict(model, maps, device="cuda")
    assert all(p.device.type == "cpu" for p in model.parameters())  # moved back after the call
    np.testing.assert_allclose(on_gpu["probs"], on_cpu["probs"], atol=1e-4)
    np.testing.assert_allclose(on_gpu["boxes"], on_cpu["boxes"], atol=1e-4)
    p_gpu, b_gpu = deterministic_pass(model, maps, device="cuda")
    np.testing.assert_allclose(p_gpu, on_cpu["probs"], atol=1e-4)


@needs_cuda
def test_mc_dropout_trunk_cache_equals_naive_passes_on_the_gpu() -> None:
    cfg = NetTrainConfig(epochs=1, patience=0)
    model, _ = train_network(_data(), None, _net(), cfg, seed=0, device="cuda")
    maps = _data(40, seed=4).maps.numpy()
    cpu_state = torch.get_rng_state()
    cached = mc_dropout_probs(model, maps, T=5, seed=9, batch_size=16, device="cuda")
    naive = mc_dropout_probs(model, maps, T=5, seed=9, batch_size=16, cache_trunk=False, device="cuda")
    np.testing.assert_allclose(cached, naive, atol=1e-5)
    assert torch.equal(torch.get_rng_state(), cpu_state)
    assert cached.shape == (40, 3, 5)
    assert np.std(cached, axis=2).max() > 0  # the dropout masks do differ between passes


@needs_cuda
def test_an_ensemble_on_the_gpu_trains_its_members_in_turn() -> None:
    tc = NetTrainConfig(epochs=1, patience=0)
    models = train_ensemble(_data(), None, _net(), tc, members=2, strategy="auto", device="cuda").models
    assert len(models) == 2
    assert not torch.equal(models[0].box_out.weight, models[1].box_out.weight)


@needs_cuda
def test_a_killed_gpu_training_resumes_to_the_uninterrupted_network(tmp_path, monkeypatch) -> None:
    """The resume state on a GPU: the CUDA generator (dropout) is saved and restored with the rest."""
    import detector.train_state as dt

    monkeypatch.setattr(torch.backends.cudnn, "deterministic", True)
    monkeypatch.setattr(torch.backends.cudnn, "benchmark", False)
    tc = NetTrainConfig(epochs=5, batch_size=32, patience=0, lr_schedule="cosine")
    ref, ref_hist = train_network(_data(), _data(48, seed=1), _net(), tc, seed=0, device="cuda")
    state = tmp_path / "state.pt"
    real_save = dt.save_resume_state

    class Killed(Exception):
        pass

    def save_then_die(path, st):
        real_save(path, st)
        if st["epoch"] == 2:
            raise Killed

    monkeypatch.setattr(dt, "save_resume_state", save_then_die)
    with pytest.raises(Killed):
        train_network(_data(), _data(48, seed=1), _net(), tc, seed=0, device="cuda", resume_path=state,
                      resume_every_s=0)  # fmt: skip
    monkeypatch.setattr(dt, "save_resume_state", real_save)
    model, hist = train_network(
        _data(), _data(48, seed=1), _net(), tc, seed=0, device="cuda", resume_path=state
    )
    assert hist["resumed_from_epoch"] == 2
    for k, v in ref.state_dict().items():
        torch.testing.assert_close(model.state_dict()[k], v, atol=1e-6, rtol=1e-5, msg=k)
    assert hist["train_loss"] == pytest.approx(ref_hist["train_loss"], rel=1e-5)


def test_cpu_inference_batches_shrink_only_for_large_maps() -> None:
    from detector.device import CPU_ACTIVATION_BUDGET, inference_batch

    cpu, gpu = torch.device("cpu"), torch.device("cuda")
    quick = NetConfig(size=32, channels=16, pool_after=1)
    paper = NetConfig(size=100, channels=32, pool_after=4)
    assert inference_batch(quick, None, cpu) == 512  # the quick profile's batches (and MC masks) unchanged
    assert inference_batch(NetConfig(size=32, channels=32), None, cpu) == 512  # the shipped networks'
    assert inference_batch(paper, None, cpu) == CPU_ACTIVATION_BUDGET // (4 * 32 * 100 * 100) == 52
    assert inference_batch(paper, None, gpu) == 512
    assert inference_batch(paper, 300, cpu) == 300  # an explicit batch is kept
    model = train_network(_data(40, size=100), None, NetConfig(size=100, num_classes=3, channels=32, fc=32),
                          NetTrainConfig(epochs=1, patience=0, num_threads=1), device="cpu")[0]  # fmt: skip
    maps = _data(120, size=100, seed=5).maps.numpy()
    auto, big = predict(model, maps), predict(model, maps, batch_size=512)
    np.testing.assert_allclose(auto["probs"], big["probs"], atol=1e-6)
    np.testing.assert_allclose(auto["boxes"], big["boxes"], atol=1e-6)
