"""The epoch loop of a training, and the hooks it calls.

The loop only runs epochs; everything around them (validation and early stopping, the progress bar or log
lines, the kill-safe state file) is a `Hook` (`detector.hooks`), so every trainer of the package shares
them: a trainer supplies its `TrainState` and a function that trains one epoch, and picks its hooks.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from detector.train_state import TrainState


class Hook:
    """One concern around the epochs; every method does nothing unless overridden.

    before_train: after the state is built, before the first epoch (a resume happens here);
    after_epoch: after each epoch, in the order the hooks were given (one may set ``loop.stop``, the
    later ones see it); after_train: once the epochs are over (not when a hook or an epoch raised).
    """

    def before_train(self, loop: EpochLoop) -> None:
        pass

    def after_epoch(self, loop: EpochLoop) -> None:
        pass

    def after_train(self, loop: EpochLoop) -> None:
        pass


class EpochLoop:
    """Epochs ``state.epoch + 1 .. epochs`` of `train_epoch(state)` (none when the state is finished),
    with `hooks` around them; ends early when a hook sets `stop`.

    started: `time.perf_counter()` when the training began (its set-up included), for elapsed times.
    resumed_from: ``state.epoch`` once the hooks' `before_train` ran (0: a new training).
    """

    def __init__(
        self,
        state: TrainState,
        epochs: int,
        train_epoch: Callable[[TrainState], object],
        hooks: Sequence[Hook] = (),
        started: float | None = None,
    ) -> None:
        self.state, self.epochs, self.train_epoch, self.hooks = state, epochs, train_epoch, list(hooks)
        self.started = time.perf_counter() if started is None else started
        self.stop = False
        self.resumed_from = 0

    @property
    def last_epoch(self) -> bool:
        """The epoch just run is the training's last (a hook asked to stop, or the epochs are done)."""
        return self.stop or self.state.epoch == self.epochs

    def run(self) -> None:
        for h in self.hooks:
            h.before_train(self)
        self.resumed_from = self.state.epoch
        if not self.state.finished:
            for epoch in range(self.state.epoch + 1, self.epochs + 1):
                self.state.epoch = epoch
                self.train_epoch(self.state)
                for h in self.hooks:
                    h.after_epoch(self)
                if self.stop:
                    break
        for h in self.hooks:
            h.after_train(self)
