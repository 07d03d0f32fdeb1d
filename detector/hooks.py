"""The hooks of `detector.train_loop.EpochLoop`: best-epoch keeping with early stopping, the kill-safe
state file, and progress on the terminal or in a log.

Their order in the loop matters: `KeepBestEpoch` first (it decides whether this epoch is the last),
`PeriodicStateSave` next (it goes on from the saved state before the others start, and marks the saved
state finished after the last epoch), `ProgressReport` last (it starts from the resumed epoch).
"""

from __future__ import annotations

import copy
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import torch

from detector import train_state
from detector.train_loop import EpochLoop, Hook

if TYPE_CHECKING:
    from tqdm import tqdm

Validate = Callable[[torch.nn.Module], dict[str, float]]
"""A validation pass: the network -> its validation metrics, ``"loss"`` (lower is better) among them."""


class KeepBestEpoch(Hook):
    """Validates after each epoch, keeps the weights of the epoch with the lowest validation loss, and ends
    the training when it has not improved (by more than `min_delta`) for `patience` epochs, never before
    `min_epochs` (patience 0: never early). After the last epoch the network holds the best epoch's
    weights.

    record: the metrics of `validate` appended to the history each epoch, metric ``m`` as ``val_<m>``.
    """

    def __init__(
        self,
        validate: Validate,
        patience: int,
        min_epochs: int = 1,
        record: Sequence[str] = ("loss", "accuracy", "mse"),
        min_delta: float = 1e-6,
    ) -> None:
        self.validate, self.patience, self.min_epochs = validate, patience, min_epochs
        self.record, self.min_delta = tuple(record), min_delta

    def after_epoch(self, loop: EpochLoop) -> None:
        s = loop.state
        v = self.validate(s.model)
        for k in self.record:
            s.hist.setdefault(f"val_{k}", []).append(v[k])
        if v["loss"] < s.best - self.min_delta:
            s.best, s.best_epoch, s.bad = v["loss"], s.epoch, 0
            s.best_state = copy.deepcopy(s.model.state_dict())
        else:
            s.bad += 1
        if self.patience > 0 and s.bad >= self.patience and s.epoch >= self.min_epochs:
            loop.stop = True

    def after_train(self, loop: EpochLoop) -> None:
        if loop.state.best_state is not None:
            loop.state.model.load_state_dict(loop.state.best_state)


class PeriodicStateSave(Hook):
    """Keeps the training's `TrainState` at `path` so that a killed training goes on where it was.

    Before the first epoch it goes on from the state saved there when that was made from the same data,
    configs and seed (`fingerprint`, `detector.train_state.resume_fingerprint`); after an epoch it saves
    the state when `every_s` seconds have passed since the last save (0: every epoch), and always after
    the last epoch (then marked finished). device: the training's (its RNG is saved on a GPU).
    """

    def __init__(
        self, path: str | os.PathLike[str], fingerprint: str, device: torch.device, every_s: float = 60.0
    ) -> None:
        self.path, self.fingerprint, self.device, self.every_s = path, fingerprint, device, every_s
        self._last_save = 0.0

    def before_train(self, loop: EpochLoop) -> None:
        st = train_state.load_resume_state(self.path, self.fingerprint)
        if st is not None:
            loop.state.load_dict(st, self.device)
        self._last_save = time.perf_counter()

    def after_epoch(self, loop: EpochLoop) -> None:
        if loop.last_epoch or time.perf_counter() - self._last_save >= self.every_s:
            s = loop.state
            s.finished = loop.last_epoch
            elapsed = s.elapsed_before + time.perf_counter() - loop.started
            # looked up on the module at each save, so a test can stand in for the writer
            train_state.save_resume_state(self.path, s.to_dict(self.fingerprint, elapsed, self.device))
            self._last_save = time.perf_counter()


class ProgressReport(Hook):
    """Progress on stderr: a tqdm bar on a terminal, one line per epoch otherwise (a log file).

    fields: (label, history key, format) of the values shown after each epoch, each the key's last
    entry (a key with no entries is left out); desc: the bar's name; source: where a resumed training's
    state came from, named in the line that says it goes on.
    """

    def __init__(
        self,
        fields: Sequence[tuple[str, str, str]] = (("loss", "train_loss", ".4f"),),
        desc: str = "train",
        source: str | os.PathLike[str] | None = None,
    ) -> None:
        self.fields, self.desc, self.source = tuple(fields), desc, source
        self._bar: tqdm | None = None
        self._lines = False

    def before_train(self, loop: EpochLoop) -> None:
        state = loop.state
        if state.epoch > 0:
            where = f" ({self.source})" if self.source is not None else ""
            print(f"{self.desc}: going on from epoch {state.epoch}{where}", file=sys.stderr, flush=True)
        self._lines = not sys.stderr.isatty()
        if not self._lines and not state.finished:
            from tqdm import tqdm

            self._bar = tqdm(total=loop.epochs, initial=state.epoch, desc=self.desc, unit="epoch")

    def after_epoch(self, loop: EpochLoop) -> None:
        hist = loop.state.hist
        post = {label: f"{hist[key][-1]:{fmt}}" for label, key, fmt in self.fields if hist.get(key)}
        if self._bar is not None:
            self._bar.set_postfix(post)
            self._bar.update(1)
        elif self._lines:
            el = time.perf_counter() - loop.started
            print(f"epoch {loop.state.epoch}/{loop.epochs} {post} {el:.0f} s", file=sys.stderr, flush=True)

    def after_train(self, loop: EpochLoop) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
