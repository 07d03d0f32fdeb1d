"""The resumable state of a training and its file.

`TrainState` is everything that goes from one epoch to the next (weights, optimiser, the data-order and
augmentation generators, torch's RNG for dropout, history, best epoch). `detector.hooks.PeriodicStateSave`
writes it (atomically) and goes on from it; a state is used only when its `resume_fingerprint` (data,
configs, seed) matches, so a later call with the same data, configs and seed ends with the network an
uninterrupted run gives (same thread count). The caller deletes the file once it has saved its result
(`discard_resume_state`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar, Protocol

import torch

from core.io import write_atomic

RESUME_FORMAT = 1

HISTORY_KEYS = ("train_loss", "val_loss", "val_accuracy", "val_mse", "lr")
"""The per-epoch lists of a training's history."""


class DataclassConfig(Protocol):
    """A dataclass instance (a frozen config)."""

    __dataclass_fields__: ClassVar[dict[str, Any]]


@dataclass
class TrainState:
    """Everything a training carries from one epoch to the next: what `detector.hooks.PeriodicStateSave`
    saves.

    model / opt: the network (on the training device) and its optimiser; gen / aug_gen: the data-order and
    augmentation generators (CPU); hist: the per-epoch history (lists, `HISTORY_KEYS` by default); best /
    best_state / best_epoch / bad: the early stopping's best validation loss, its weights and epoch, and
    the epochs since; epoch / step: the last finished epoch and optimiser step; finished: the training
    ended (a resume only returns it); elapsed_before: seconds spent before this process went on with it.
    """

    model: torch.nn.Module
    opt: torch.optim.Optimizer
    gen: torch.Generator
    aug_gen: torch.Generator
    hist: dict[str, Any] = field(default_factory=lambda: {k: [] for k in HISTORY_KEYS})
    best: float = math.inf
    best_state: dict[str, torch.Tensor] | None = None
    best_epoch: int = -1
    bad: int = 0
    epoch: int = 0
    step: int = 0
    finished: bool = False
    elapsed_before: float = 0.0

    def to_dict(self, fingerprint: str | None, elapsed: float, dev: torch.device) -> dict[str, Any]:
        """The saved form (with torch's RNG, and the GPU's on a GPU: the dropout draws go on from it)."""
        return {
            "fingerprint": fingerprint,
            "epoch": self.epoch,
            "step": self.step,
            "finished": self.finished,
            "elapsed": elapsed,
            "model": self.model.state_dict(),
            "opt": self.opt.state_dict(),
            "gen": self.gen.get_state(),
            "aug_gen": self.aug_gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state(dev) if dev.type == "cuda" else None,
            "hist": self.hist,
            "best": self.best,
            "best_state": self.best_state,
            "best_epoch": self.best_epoch,
            "bad": self.bad,
        }

    def load_dict(self, st: dict[str, Any], dev: torch.device) -> None:
        """Go on from a saved form (`to_dict`), torch's RNG included."""
        self.model.load_state_dict(st["model"])
        self.opt.load_state_dict(st["opt"])
        self.gen.set_state(st["gen"])
        self.aug_gen.set_state(st["aug_gen"])
        torch.set_rng_state(st["torch_rng"])
        if dev.type == "cuda" and st.get("cuda_rng") is not None:
            torch.cuda.set_rng_state(st["cuda_rng"], dev)
        self.hist, self.best, self.best_state = st["hist"], st["best"], st["best_state"]
        self.best_epoch, self.bad = st["best_epoch"], st["bad"]
        self.epoch, self.step, self.finished = st["epoch"], st["step"], st["finished"]
        self.elapsed_before = st["elapsed"]


def resume_fingerprint(
    data: Sequence[Sequence[torch.Tensor] | None],
    configs: Sequence[DataclassConfig],
    seed: int,
    init: bool,
) -> str:
    """What a saved training state must have been made from: the configs (without ``num_threads``, which
    does not change the result), the seed, whether it started from given weights (`init`), and per data set
    (train, val; None: absent) its size and a hash of its identifying tensors, the first of which has one
    row per sample (e.g. labels, targets and every 97th sample's maps)."""
    h = hashlib.sha256()
    cfgs = [{k: v for k, v in asdict(c).items() if k != "num_threads"} for c in configs]
    h.update(json.dumps([RESUME_FORMAT, *cfgs, seed, init], sort_keys=True, default=str).encode())
    for d in data:
        if d is None:
            h.update(b"none")
            continue
        h.update(str(int(d[0].shape[0])).encode())
        for t in d:
            h.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()


def load_resume_state(path: str | os.PathLike[str] | None, fingerprint: str) -> dict[str, Any] | None:
    """The saved state at `path` when it matches `fingerprint`; None when there is none, it was made from
    other data or settings (a warning says so; it is replaced), or it cannot be read."""
    if path is None or not os.path.isfile(path):
        return None
    try:
        # on the CPU: the generators' states must be CPU tensors; weights and optimiser state move to
        # the network's device when loaded into it
        st = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a torn or foreign file: start again rather than fail
        warnings.warn(
            f"{path}: unreadable training state ({type(e).__name__}: {e}); training from the start",
            stacklevel=3,
        )
        return None
    if not isinstance(st, dict) or st.get("fingerprint") != fingerprint:
        warnings.warn(
            f"{path}: a training state of other data or settings; training from the start", stacklevel=3
        )
        return None
    return st


def save_resume_state(path: str | os.PathLike[str], state: dict[str, Any]) -> None:
    """Write a saved form (`TrainState.to_dict`) to `path` atomically."""
    write_atomic(os.fspath(path), lambda tmp: torch.save(state, tmp))


def discard_resume_state(path: str | os.PathLike[str] | None) -> None:
    """Delete a finished training's saved state (after its result is safely written)."""
    if path is not None:
        try:
            os.remove(path)
        except FileNotFoundError:
            pass
