"""The epoch loop and its hooks on a one-weight model: order, early stopping, best epoch, the state file,
progress lines."""

from __future__ import annotations

import dataclasses

import pytest
import torch

import detector.train_state as ts
from detector.hooks import KeepBestEpoch, PeriodicStateSave, ProgressReport
from detector.train_loop import EpochLoop, Hook
from detector.train_state import TrainState, resume_fingerprint

CPU = torch.device("cpu")


def _state() -> TrainState:
    model = torch.nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        model.weight.zero_()
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    return TrainState(model, opt, torch.Generator().manual_seed(0), torch.Generator().manual_seed(1))


def _epoch(state: TrainState) -> None:
    """An epoch that sets the weight to the epoch's number, so the kept weights say which epoch they are."""
    with torch.no_grad():
        state.model.weight.fill_(float(state.epoch))
    state.hist["train_loss"].append(1.0 / state.epoch)


def _scripted(losses: list[float]):
    """A validation whose loss at epoch e is losses[e - 1] (read from the weight `_epoch` set)."""
    return lambda m: {"loss": losses[int(m.weight.item()) - 1], "accuracy": 0.5, "mse": 0.1}


class _Log(Hook):
    def __init__(self, name: str, seen: list[str]) -> None:
        self.name, self.seen = name, seen

    def before_train(self, loop: EpochLoop) -> None:
        self.seen.append(f"{self.name}:before")

    def after_epoch(self, loop: EpochLoop) -> None:
        self.seen.append(f"{self.name}:{loop.state.epoch}")

    def after_train(self, loop: EpochLoop) -> None:
        self.seen.append(f"{self.name}:after")


def test_the_loop_runs_its_epochs_with_the_hooks_in_order() -> None:
    seen: list[str] = []
    loop = EpochLoop(_state(), 2, _epoch, [_Log("a", seen), _Log("b", seen)])
    loop.run()
    assert seen == ["a:before", "b:before", "a:1", "b:1", "a:2", "b:2", "a:after", "b:after"]
    assert loop.state.epoch == 2 and loop.resumed_from == 0 and loop.last_epoch


def test_a_finished_state_runs_no_epoch() -> None:
    seen: list[str] = []
    state = dataclasses.replace(_state(), epoch=3, finished=True)
    loop = EpochLoop(state, 5, _epoch, [_Log("a", seen)])
    loop.run()
    assert seen == ["a:before", "a:after"] and loop.resumed_from == 3 and state.epoch == 3


def test_keep_best_epoch_stops_after_patience_and_restores_the_best_weights() -> None:
    state = _state()
    loop = EpochLoop(state, 10, _epoch, [KeepBestEpoch(_scripted([3.0, 2.0, 2.5, 2.6, 1.0]), patience=2)])
    loop.run()
    assert state.epoch == 4 and state.best_epoch == 2 and state.bad == 2
    assert state.hist["val_loss"] == [3.0, 2.0, 2.5, 2.6]
    assert state.hist["val_accuracy"] == [0.5] * 4 and state.hist["val_mse"] == [0.1] * 4
    assert state.model.weight.item() == 2.0  # epoch 2's weights, not the last epoch's


def test_keep_best_epoch_waits_for_min_epochs_and_patience_zero_never_stops() -> None:
    losses = [1.0, 2.0, 3.0, 4.0, 5.0]
    state = _state()
    EpochLoop(state, 5, _epoch, [KeepBestEpoch(_scripted(losses), patience=1, min_epochs=3)]).run()
    assert state.epoch == 3
    state = _state()
    EpochLoop(state, 5, _epoch, [KeepBestEpoch(_scripted(losses), patience=0)]).run()
    assert state.epoch == 5 and state.best_epoch == 1 and state.model.weight.item() == 1.0


def test_the_state_file_is_saved_per_epoch_or_at_the_end_and_resumed(tmp_path, monkeypatch) -> None:
    saved: list[tuple[int, bool]] = []
    real = ts.save_resume_state

    def spy(path, st):
        saved.append((st["epoch"], st["finished"]))
        real(path, st)

    monkeypatch.setattr(ts, "save_resume_state", spy)
    path = tmp_path / "state.pt"
    EpochLoop(_state(), 3, _epoch, [PeriodicStateSave(path, "fp", CPU, every_s=0)]).run()
    assert saved == [(1, False), (2, False), (3, True)]
    saved.clear()
    EpochLoop(_state(), 3, _epoch, [PeriodicStateSave(tmp_path / "b.pt", "fp", CPU, every_s=1e9)]).run()
    assert saved == [(3, True)]  # a long interval: only the last epoch's
    # the same fingerprint goes on from the saved (finished) state; another starts again
    loop = EpochLoop(_state(), 3, _epoch, [PeriodicStateSave(path, "fp", CPU)])
    loop.run()
    assert loop.resumed_from == 3 and loop.state.model.weight.item() == 3.0
    assert loop.state.hist["train_loss"] == [1.0, 0.5, 1.0 / 3]
    with pytest.warns(UserWarning, match="other data or settings"):
        loop = EpochLoop(_state(), 3, _epoch, [PeriodicStateSave(path, "other", CPU)])
        loop.run()
    assert loop.resumed_from == 0


def test_early_stopping_marks_the_saved_state_finished(tmp_path, monkeypatch) -> None:
    saved: list[tuple[int, bool]] = []
    monkeypatch.setattr(ts, "save_resume_state", lambda path, st: saved.append((st["epoch"], st["finished"])))
    hooks = [
        KeepBestEpoch(_scripted([1.0, 2.0, 3.0, 4.0]), patience=1),
        PeriodicStateSave(tmp_path / "s.pt", "fp", CPU, every_s=0),
    ]
    EpochLoop(_state(), 4, _epoch, hooks).run()
    assert saved == [(1, False), (2, True)]


def test_progress_writes_one_line_per_epoch_to_a_log(capsys) -> None:
    state = _state()
    fields = (("loss", "train_loss", ".4f"), ("val_acc", "val_accuracy", ".3f"))
    EpochLoop(state, 2, _epoch, [ProgressReport(fields, desc="train")]).run()
    lines = capsys.readouterr().err.splitlines()
    assert [ln.split(" {")[0] for ln in lines] == ["epoch 1/2", "epoch 2/2"]
    assert "{'loss': '1.0000'}" in lines[0] and "val_acc" not in lines[0]  # no validation: left out
    resumed = dataclasses.replace(_state(), epoch=1)
    EpochLoop(resumed, 2, _epoch, [ProgressReport(fields, desc="train", source="s.pt")]).run()
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "train: going on from epoch 1 (s.pt)" and lines[1].startswith("epoch 2/2")


def test_the_fingerprint_ignores_the_thread_count_only() -> None:
    from detector.model import NetConfig
    from detector.train import NetTrainConfig

    labels, targets = torch.arange(6), torch.rand(6, 4, generator=torch.Generator().manual_seed(0))
    data = [(labels, targets), None]
    net, tc = NetConfig(size=16), NetTrainConfig(epochs=2)
    ref = resume_fingerprint(data, [tc, net], seed=0, init=False)
    assert resume_fingerprint(data, [dataclasses.replace(tc, num_threads=3), net], 0, False) == ref
    assert resume_fingerprint(data, [dataclasses.replace(tc, lr=0.1), net], 0, False) != ref
    assert resume_fingerprint(data, [tc, net], 1, False) != ref
    assert resume_fingerprint(data, [tc, net], 0, True) != ref
    assert resume_fingerprint([(labels, targets + 1), None], [tc, net], 0, False) != ref
    assert resume_fingerprint([(labels, targets), (labels, targets)], [tc, net], 0, False) != ref
