"""The active-learning profile: frozen dataclasses loaded from a profile (`core.config.profile_path`).

Unknown keys are errors (`core.config.from_dict`); ``--set section.key=value`` overrides
(`core.config.apply_overrides`). The resolved config is written to ``RUN/run.json`` and every ledger.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from core.config import from_dict, load_profile, profile_path
from detector.model import NetConfig
from detector.train import NetTrainConfig
from frustum.config import ExtractConfig


@dataclass(frozen=True)
class DataConfig:
    """Which samples form the pool, the validation and the test store.

    perfect_split: relative sizes (pool, val, test) of the random split of the ground-truth objects in
    the first setting (normalised to sum 1; the paper's 31500 / 3000 / 6000). pool_max, val_max,
    test_max: caps (random subsets, 0 = all) to scale a profile down. max_frames: use at most this many
    frames of the dataset (0 = all). split_seed: the seed of the random split and the caps.
    pretrained_source: proposal source spec of the second setting. pretrained_min_score: its operating
    point, when above the source's own threshold: proposals scored below it are left out of every store of
    the second setting (0 = all the source puts out). For a cv2.dnn source this gives exactly the
    proposals of its card at that threshold (NMS keeps a box or not by the higher-scored boxes only), so
    the stores that one detector pass built (``RUN/stores/_train``, ``_test``) serve every operating point.
    train_split / test_split: frame splits (ImageSets) of the second setting (pool from train, test from
    val, as in the paper); pretrained_val_fraction: share of the train-split samples held out (by frame)
    for early stopping in the second setting.
    """

    perfect_split: tuple[float, ...] = (31500.0, 3000.0, 6000.0)
    pool_max: int = 0
    val_max: int = 0
    test_max: int = 0
    max_frames: int = 0
    split_seed: int = 0
    pretrained_source: str = "pretrained"
    pretrained_min_score: float = 0.0
    train_split: str = "train"
    test_split: str = "val"
    pretrained_val_fraction: float = 0.1

    def __post_init__(self) -> None:
        if len(self.perfect_split) != 3 or any(f < 0 for f in self.perfect_split):
            raise ValueError(f"data.perfect_split must be 3 non-negative fractions, got {self.perfect_split}")
        if sum(self.perfect_split) <= 0:
            raise ValueError(f"data.perfect_split must not be all zero, got {self.perfect_split}")
        if not 0.0 <= self.pretrained_min_score < 1.0:
            raise ValueError(f"data.pretrained_min_score must be in [0, 1), got {self.pretrained_min_score}")


@dataclass(frozen=True)
class LoopConfig:
    """Alg. 1. initial_per_class: class-balanced random initial set (per class; fewer if a class has fewer).
    query_size: k samples queried per step. steps: K query steps after step 0. target_accuracy: stop early
    once the fair test accuracy reaches it (0 = off). mc_samples: T. ensemble_members: E.
    ensemble_strategy: how `detector.ensemble.train_ensemble` trains members ("sequential" in a grid worker,
    "auto"/"processes" to use the cores for one run). warm_start: fine-tune the previous step's networks
    instead of retraining from scratch (the paper's future work). seed: base seed; repeat r uses
    seed + 1000 r. keep_checkpoints: "last" (only the newest step's networks stay on disk) or "all".
    full_reference: train the fully trained reference on the whole pool (RUN/full/metrics.json).
    min_updates: at least this many optimiser steps per training (epochs are raised for small labelled
    sets, which otherwise see only a handful of batches; 0 = off). max_epochs: the cap of that raise.
    """

    initial_per_class: int = 200
    query_size: int = 200
    steps: int = 60
    target_accuracy: float = 0.0
    mc_samples: int = 20
    ensemble_members: int = 5
    ensemble_strategy: str = "sequential"
    warm_start: bool = False
    seed: int = 0
    keep_checkpoints: str = "last"
    full_reference: bool = True
    min_updates: int = 0
    max_epochs: int = 200

    def __post_init__(self) -> None:
        if self.initial_per_class < 1 or self.query_size < 1 or self.steps < 0:
            raise ValueError(f"loop: initial_per_class, query_size >= 1 and steps >= 0 ({self})")
        if self.keep_checkpoints not in ("last", "all"):
            raise ValueError(f"loop.keep_checkpoints: {self.keep_checkpoints!r} not in last, all")


@dataclass(frozen=True)
class ActiveConfig:
    """A profile. ``net.size`` follows ``extract.frustum.size`` and ``net.num_classes`` the pool store.

    workers: parallel cells of the embedded process pool. num_cpus, num_gpus: what one cell (a Ray task,
    ``--executor ray``) asks of its node; num_cpus is also its torch thread count unless ``--threads``.
    These say how a grid is executed, not what it computes (`core.ledger_schema.EXECUTION_KEYS`)."""

    data: DataConfig = field(default_factory=DataConfig)
    extract: ExtractConfig = field(default_factory=ExtractConfig)
    net: NetConfig = field(default_factory=NetConfig)
    train: NetTrainConfig = field(default_factory=NetTrainConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    workers: int = 1
    num_cpus: float = 1.0
    num_gpus: float = 0.0

    def __post_init__(self) -> None:
        if self.num_cpus <= 0 or self.num_gpus < 0:
            raise ValueError(f"num_cpus must be > 0 and num_gpus >= 0, got {self.num_cpus}, {self.num_gpus}")


def load_config(profile: str, overrides: list[str] | None = None) -> ActiveConfig:
    """Profile name (or YAML path) + ``key=value`` overrides -> `ActiveConfig` (errors name the key)."""
    data = load_profile(profile, overrides or [])
    cfg = from_dict(ActiveConfig, data, where=str(profile_path(profile)))
    return consistent(cfg)


def consistent(cfg: ActiveConfig, num_classes: int | None = None, setting: str | None = None) -> ActiveConfig:
    """Tie the network to the maps (size) and the store (classes), and the extraction to the setting.

    In the first setting ``data.pretrained_min_score`` (the second setting's operating point) is set to 0:
    it selects nothing there, and a profile's value for it must not make a first-setting run differ from
    one recorded before the profile had it (resume, `eval.ledger_io.extend_run`)."""
    net = dataclasses.replace(
        cfg.net,
        size=cfg.extract.frustum.size,
        num_classes=cfg.net.num_classes if num_classes is None else int(num_classes),
    )
    extract = cfg.extract if setting is None else dataclasses.replace(cfg.extract, setting=setting)
    data = cfg.data
    if setting == "perfect" and data.pretrained_min_score != 0.0:
        data = dataclasses.replace(data, pretrained_min_score=0.0)
    return dataclasses.replace(cfg, net=net, extract=extract, data=data)


def to_dict(cfg: ActiveConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)
