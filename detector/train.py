"""Training of one LiDAR ConvNet: its config, its epochs, and `train_network`.

Loss: `detector.losses` (cross-entropy + ``box_weight`` x the box MSE over object samples). Optimiser: Adam
with L2 weight decay 1e-4 (the paper's "l2 regularization"), dropout 0.5 in the head. Early stopping:
after each epoch the validation loss is computed; training stops when it has not improved for
``patience`` epochs and the best epoch's weights are returned (`detector.hooks.KeepBestEpoch`).

Determinism: ``seed`` seeds the initial weights and dropout (torch.manual_seed) and a separate generator
for the data order, so the same seed, data and thread count give the same network.

`train_network` runs a `Trainer`: it checks the data (`detector.train_data`), builds the
`detector.train_state.TrainState`, and runs the `detector.train_loop.EpochLoop` with its hooks
(`detector.hooks`: best epoch, the resume file, progress). Resuming: with ``resume_path`` the state is saved
there after an epoch (at most every ``resume_every_s`` seconds, and after the last one), atomically; a
later call with the same data, configs and seed goes on from the last saved epoch and ends with the network
an uninterrupted run gives (same thread count). The caller deletes the file once it has saved its result
(`detector.train_state.discard_resume_state`). Ensembles: `detector.ensemble`.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass
from typing import Any, cast

import torch
from torch.nn import functional as F

from detector.device import cpu_batch_cap, resolve_device
from detector.hooks import KeepBestEpoch, PeriodicStateSave, ProgressReport
from detector.losses import class_weights, detection_loss, object_mask
from detector.model import FrustumNet, NetConfig
from detector.train_data import SampleData, TensorData, augment_intensity, to_tensors
from detector.train_loop import EpochLoop, Hook
from detector.train_state import TrainState, resume_fingerprint

__all__ = [
    "NetTrainConfig",
    "SampleData",
    "TensorData",
    "TrainState",
    "Trainer",
    "augment_intensity",
    "detection_loss",
    "to_tensors",
    "train_network",
]

OPTIMIZERS = ("adam", "adamw")
LR_SCHEDULES = ("constant", "cosine")
DISTANCE_LOSSES = ("mse", "relative", "relative-near")


@dataclass(frozen=True)
class NetTrainConfig:
    """Hyper-parameters of one training run.

    epochs: maximum epochs. batch_size: samples per step. lr: Adam learning rate. weight_decay: L2.
    box_weight: weight of the box MSE against the cross-entropy. patience: epochs without validation
    improvement before stopping (0 = no early stopping). min_epochs: never stop before this many.
    num_threads: torch intra-op threads for this training (0 = leave torch's setting alone).
    channels_last: use the channels-last memory format for the convolutions (see the benchmark).
    eval_batch_size: batch size of the validation passes. val_max: at most this many validation samples
    (a fixed, seed-independent prefix of a deterministic permutation; 0 = all). class_weighting: "none"
    or "inverse" (cross-entropy weighted by inverse class frequency of the training set).
    optimizer: "adam" (L2 decay added to the gradient, as torch's Adam does) or "adamw" (decoupled decay).
    lr_schedule: "constant" or "cosine" (per optimiser step from `lr` down to 0 at the last epoch).
    box_bias_init: start the box output's bias at the training objects' mean t (fresh networks only).
    distance_loss: the loss on t_d. "mse" (the paper's, the default): plain squared error like w, l, h.
    "relative": each object's squared error on t_d weighted by (distance_ref / t_d)^2 (t_d clamped at
    1/80), i.e. a squared *relative* error, equal to the plain one at t_d = distance_ref (0.25 = 20 m when
    d_max is 80 m). "relative-near": weighted by max(1, (distance_ref / t_d)^2), so objects nearer than
    distance_ref weigh more and none weighs less than in "mse". Why: the plain MSE spends the same on a 1 m
    miss at 60 m as at 8 m, so near objects end with a ~1 m error that is 10-30 % of their distance (the
    synthetic test's near Misc and Human), while the task's measure is relative.
    intensity_gain, intensity_speckle: augmentation of the intensity channel (channel 1) on the pixels
    that hold a return, for sim-to-real: each training sample's intensities are multiplied by
    exp(U(-gain, gain)) and each pixel's by exp(N(0, speckle^2)), then clipped to [0, 1]. A simulated
    LiDAR's reflectance levels and its smoothness within a material are not a real sensor's, and a
    network that reads distance from them does not transfer. 0 = off (the default).
    """

    epochs: int = 30
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    box_weight: float = 10.0
    patience: int = 4
    min_epochs: int = 1
    num_threads: int = 0
    channels_last: bool = False
    eval_batch_size: int = 512
    val_max: int = 0
    class_weighting: str = "none"
    optimizer: str = "adam"
    lr_schedule: str = "constant"
    box_bias_init: bool = False
    intensity_gain: float = 0.0
    intensity_speckle: float = 0.0
    distance_loss: str = "mse"
    distance_ref: float = 0.25

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"NetTrainConfig: epochs and batch_size must be >= 1 ({self})")
        if self.class_weighting not in ("none", "inverse"):
            raise ValueError(f"NetTrainConfig.class_weighting: {self.class_weighting!r} not in none, inverse")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"NetTrainConfig.optimizer: {self.optimizer!r} not in {', '.join(OPTIMIZERS)}")
        if self.distance_loss not in DISTANCE_LOSSES:
            known = ", ".join(DISTANCE_LOSSES)
            raise ValueError(f"NetTrainConfig.distance_loss: {self.distance_loss!r} not in {known}")
        if self.distance_ref <= 0:
            raise ValueError(f"NetTrainConfig.distance_ref must be > 0 ({self.distance_ref})")
        if self.intensity_gain < 0 or self.intensity_speckle < 0:
            raise ValueError(f"NetTrainConfig: intensity_gain and intensity_speckle must be >= 0 ({self})")
        if self.lr_schedule not in LR_SCHEDULES:
            known = ", ".join(LR_SCHEDULES)
            raise ValueError(f"NetTrainConfig.lr_schedule: {self.lr_schedule!r} not in {known}")


PROGRESS_FIELDS = (
    ("loss", "train_loss", ".4f"),
    ("val_acc", "val_accuracy", ".3f"),
    ("val_mse", "val_mse", ".5f"),
)
"""What the progress bar or log line shows after each epoch (`detector.hooks.ProgressReport`)."""


@torch.inference_mode()
def _validate(
    model: torch.nn.Module, data: TensorData, net_cfg: NetConfig, cfg: NetTrainConfig, dev: torch.device
) -> dict[str, float]:
    """The validation pass: mean cross-entropy ``ce``, box MSE over the objects ``mse``, ``loss`` (ce +
    box_weight x mse) and ``accuracy`` of `model` on `data`."""
    model.eval()
    n = len(data)
    tot_ce = tot_se = 0.0
    n_obj = correct = 0
    bs = cpu_batch_cap(net_cfg, cfg.eval_batch_size, dev)  # large maps: smaller batches on the CPU
    for i in range(0, n, bs):
        x = data.maps[i : i + bs].to(dev)
        if cfg.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        y = data.labels[i : i + bs].to(dev)
        t = data.targets[i : i + bs].to(dev)
        logits, box = model(x)
        tot_ce += float(F.cross_entropy(logits, y, reduction="sum"))
        correct += int((logits.argmax(1) == y).sum())
        m = object_mask(y, data.background)
        n_obj += int(m.sum())
        tot_se += float(((box[m] - t[m]) ** 2).mean(1).sum())
    ce = tot_ce / max(n, 1)
    mse = tot_se / max(n_obj, 1)
    return {"ce": ce, "mse": mse, "loss": ce + cfg.box_weight * mse, "accuracy": correct / max(n, 1)}


class Trainer:
    """One network's training (`train_network`): data checks, a fresh `TrainState`, the epochs
    (`EpochLoop`) with their hooks (`hooks`), and the best network at the end.

    train / val: `SampleData` (copied once into float32 tensors; val None or empty: no early stopping);
    seed: initial weights and dropout (torch's RNG), data order (seed + 7919) and augmentation
    (seed + 104729); init_state: start from these weights (warm start); device, progress, resume_path,
    resume_every_s: as in `train_network`.
    """

    def __init__(
        self,
        train: SampleData,
        val: SampleData | None,
        net_cfg: NetConfig,
        train_cfg: NetTrainConfig,
        seed: int = 0,
        init_state: dict[str, torch.Tensor] | None = None,
        progress: bool = False,
        device: str | torch.device | None = None,
        resume_path: str | os.PathLike[str] | None = None,
        resume_every_s: float = 60.0,
    ) -> None:
        self.net_cfg, self.cfg, self.seed, self.init_state = net_cfg, train_cfg, seed, init_state
        self.progress, self.resume_path, self.resume_every_s = progress, resume_path, resume_every_s
        self.dev = device if isinstance(device, torch.device) else resolve_device(device)
        self.train_data, self.val_data = train, val

    def fit(self) -> tuple[FrustumNet, dict[str, Any]]:
        """Train (or go on from the saved state) -> (model on the CPU in eval mode, history)."""
        self.t0 = time.perf_counter()
        old_threads = torch.get_num_threads()
        if self.cfg.num_threads > 0:
            torch.set_num_threads(self.cfg.num_threads)
        try:
            self.tr, self.va = self._tensors()
            state = self._new_state()
            loop = EpochLoop(state, self.cfg.epochs, self._train_epoch, self.hooks(), started=self.t0)
            loop.run()
            return self._result(state, loop.resumed_from)
        finally:
            torch.set_num_threads(old_threads)

    def hooks(self) -> list[Hook]:
        """The loop's hooks, in their order (`detector.hooks`): best epoch and early stopping (with a
        validation set), the resume file (with ``resume_path``), progress (with ``progress``)."""
        hooks: list[Hook] = []
        va = self.va
        if va is not None:
            hooks.append(
                KeepBestEpoch(
                    lambda m: _validate(m, va, self.net_cfg, self.cfg, self.dev),
                    self.cfg.patience,
                    self.cfg.min_epochs,
                )
            )
        if self.resume_path is not None:
            fingerprint = resume_fingerprint(
                [None if d is None else (d.labels, d.targets, d.maps[::97]) for d in (self.tr, va)],
                [self.cfg, self.net_cfg],
                self.seed,
                self.init_state is not None,
            )
            hooks.append(PeriodicStateSave(self.resume_path, fingerprint, self.dev, self.resume_every_s))
        if self.progress:
            hooks.append(ProgressReport(PROGRESS_FIELDS, desc="train", source=self.resume_path))
        return hooks

    # --- set-up ---------------------------------------------------------------------------------------

    def _tensors(self) -> tuple[TensorData, TensorData | None]:
        net_cfg, val = self.net_cfg, self.val_data
        tr = to_tensors(self.train_data)
        va = to_tensors(val, limit=self.cfg.val_max) if val is not None and len(val.labels) else None
        if len(tr) == 0:
            raise ValueError("train_network: the training set is empty")
        if net_cfg.heading != "none":
            raise ValueError(
                "train_network: net.heading is fitted on the trained network's frozen trunk, not trained "
                "with it: train without it, then `frustal train-heading CKPT STORE... --out CKPT2`"
            )
        if tr.maps.shape[1:] != (net_cfg.in_channels, net_cfg.size, net_cfg.size):
            raise ValueError(
                f"train_network: maps are {tuple(tr.maps.shape[1:])}, the network expects "
                f"({net_cfg.in_channels}, {net_cfg.size}, {net_cfg.size})"
            )
        if int(tr.labels.max()) >= net_cfg.num_classes or int(tr.labels.min()) < 0:
            raise ValueError(
                f"train_network: labels span {int(tr.labels.min())}..{int(tr.labels.max())}, the network "
                f"has {net_cfg.num_classes} classes"
            )
        return tr, va

    def _new_state(self) -> TrainState:
        cfg, tr = self.cfg, self.tr
        torch.manual_seed(self.seed)
        model = FrustumNet(self.net_cfg)
        if self.init_state is not None:
            model.load_state_dict(self.init_state)
        elif cfg.box_bias_init:
            # Start the box output at the mean target of the objects: otherwise the first updates are spent
            # on the box MSE's large initial transient (t ~0.3-0.5 against outputs ~0), which drags the
            # shared layers away from the class scores on a small labelled set.
            obj = object_mask(tr.labels, tr.background)
            if bool(obj.any()):
                with torch.no_grad():
                    model.box_out.bias.copy_(tr.targets[obj].mean(0))
        model.to(self.dev)
        if cfg.channels_last:
            model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # not in torch's stubs
        opt_cls = torch.optim.AdamW if cfg.optimizer == "adamw" else torch.optim.Adam
        opt = opt_cls(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.class_weight = class_weights(tr.labels, self.net_cfg.num_classes, cfg.class_weighting)
        if self.class_weight is not None:
            self.class_weight = self.class_weight.to(self.dev)
        gen = torch.Generator().manual_seed(self.seed + 7919)  # data order, independent of the init draws
        aug_gen = torch.Generator().manual_seed(self.seed + 104729)  # augmentation draws, their own stream
        return TrainState(model, opt, gen, aug_gen)

    # --- the epochs -----------------------------------------------------------------------------------

    def _train_epoch(self, state: TrainState) -> None:
        """One pass over the training set in the epoch's order; its mean loss and last rate go to the
        history."""
        cfg, tr, dev = self.cfg, self.tr, self.dev
        model, opt = state.model, state.opt
        n, bs = len(tr), cfg.batch_size
        total_steps = cfg.epochs * math.ceil(n / bs)
        model.train()
        perm = torch.randperm(n, generator=state.gen)
        run = 0.0
        for i in range(0, n, bs):
            b = perm[i : i + bs]
            x = tr.maps[b]
            if cfg.intensity_gain > 0 or cfg.intensity_speckle > 0:
                x = augment_intensity(x, cfg.intensity_gain, cfg.intensity_speckle, state.aug_gen)
            x = x.to(dev, non_blocking=True)
            if cfg.channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            logits, box = model(x)
            loss, _, _ = detection_loss(
                logits,
                box,
                tr.labels[b].to(dev, non_blocking=True),
                tr.targets[b].to(dev, non_blocking=True),
                tr.background,
                cfg.box_weight,
                self.class_weight,
                cfg.distance_loss,
                cfg.distance_ref,
            )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.lr_schedule == "cosine":
                # Per step, so a short training (few epochs) still ends at a small rate.
                frac = min(state.step / max(total_steps, 1), 1.0)
                for group in opt.param_groups:
                    group["lr"] = 0.5 * cfg.lr * (1.0 + math.cos(math.pi * frac))
            state.step += 1
            opt.step()
            run += float(loss.detach()) * len(b)
        state.hist["train_loss"].append(run / n)
        state.hist["lr"].append(float(opt.param_groups[0]["lr"]))  # the rate of the epoch's last step

    def _result(self, state: TrainState, resumed_from: int) -> tuple[FrustumNet, dict[str, Any]]:
        # `KeepBestEpoch` has loaded the best epoch's weights; without validation they are the last epoch's
        best_epoch = state.best_epoch if state.best_state is not None else state.epoch
        model = cast(FrustumNet, state.model).to(memory_format=torch.contiguous_format)  # type: ignore[call-overload]
        model.to("cpu")
        model.eval()
        hist = state.hist
        hist.update(
            best_epoch=best_epoch,
            epochs_run=state.epoch,
            resumed_from_epoch=resumed_from,
            seconds=state.elapsed_before + time.perf_counter() - self.t0,
            n_train=len(self.tr),
            seed=self.seed,
            config=asdict(self.cfg),
        )
        return model, hist


def train_network(
    train: SampleData,
    val: SampleData | None,
    net_cfg: NetConfig,
    train_cfg: NetTrainConfig,
    seed: int = 0,
    init_state: dict[str, torch.Tensor] | None = None,
    progress: bool = False,
    device: str | torch.device | None = None,
    resume_path: str | os.PathLike[str] | None = None,
    resume_every_s: float = 60.0,
) -> tuple[FrustumNet, dict[str, Any]]:
    """Train one `FrustumNet` on `train`, early-stopping on `val` (if given).

    device: where the network trains (`detector.device.resolve_device`; None = ``$FRUSTAL_DEVICE``, else
    a CUDA GPU when there is one). The data stay on the CPU and go over one batch at a time.
    resume_path: where the training state is kept so that a killed training goes on from its last saved
    epoch (module doc); saved after an epoch when ``resume_every_s`` have passed since the last save (0:
    every epoch), and after the last epoch. ``hist["resumed_from_epoch"]`` says where it went on (0: new).

    Returns the model (on the CPU, eval mode, best validation epoch's weights; the last epoch's without
    `val`) and a history dict: ``train_loss``, ``val_loss``, ``val_accuracy``, ``val_mse``, ``lr`` (per
    epoch), ``best_epoch``, ``epochs_run``, ``seconds``, ``n_train``, ``seed``, ``config``.
    """
    return Trainer(
        train, val, net_cfg, train_cfg, seed, init_state, progress, device, resume_path, resume_every_s
    ).fit()
