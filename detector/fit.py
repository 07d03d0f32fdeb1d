"""Fit one network and evaluate it on a test store: the fully trained reference.

`frustal train` and an active run's full reference (``RUN/full/``) both train with `fit_and_evaluate`
and write the checkpoint with `save_fitted`, so the two carry the same metadata (`fitted_meta`): the
classes, Background index and box normalisers of the training store (what `detect` needs), its setting
and frustum configuration, where it came from, the seed, the training configuration and the headline
test metrics. `profile_sections` reads a profile's ``net`` / ``train`` sections for `frustal train`, and
`check_compatible` refuses stores that do not go together.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from detector.model import FrustumNet, NetConfig
    from detector.train import NetTrainConfig
    from frustum.store import SampleStore


def profile_sections(profile: str | None, overrides: Sequence[str]) -> dict[str, dict[str, Any]]:
    """The ``net`` and ``train`` sections of a profile (a shipped profile's name or a YAML path,
    `core.config.profile_path`) as {"net": {...}, "train": {...}}, with ``--set net.KEY=V`` /
    ``--set train.KEY=V`` overrides applied. Missing sections contribute nothing (the dataclass defaults
    apply)."""
    from core.config import apply_overrides, load_yaml, profile_path

    data: dict[str, Any] = {"net": {}, "train": {}}
    if profile:
        p = profile_path(profile)
        y = load_yaml(p)
        # The profiles hold top-level `net:` and `train:` sections (a `detector:` section wrapping
        # them is accepted too).
        sec = y.get("detector", y) or {}
        if not isinstance(sec, dict):
            raise ValueError(f"{p}: 'detector' must be a mapping")
        for key in ("net", "train"):
            if not isinstance(sec.get(key) or {}, dict):
                raise ValueError(f"{p}: '{key}' must be a mapping")
        data = {"net": dict(sec.get("net") or {}), "train": dict(sec.get("train") or {})}
    data = apply_overrides(data, list(overrides))
    unknown = sorted(set(data) - {"net", "train"})
    if unknown:
        raise ValueError(f"--set: unknown section(s) {unknown}; use net.KEY=V or train.KEY=V")
    return data


def check_compatible(stores: dict[str, SampleStore]) -> None:
    """ValueError naming the first store whose classes or map size differ from the first one's."""
    ref_name, ref = next(iter(stores.items()))
    for name, s in stores.items():
        if s.class_names != ref.class_names:
            raise ValueError(
                f"{name} store {s.path}: classes {list(s.class_names)} differ from the {ref_name} store's "
                f"{list(ref.class_names)}"
            )
        if s.size != ref.size:
            raise ValueError(f"{name} store {s.path}: map size {s.size}, the {ref_name} store has {ref.size}")


TEST_METRIC_KEYS = ("accuracy", "mse", "median_rel_d")
"""The test metrics copied into the checkpoint's meta (the full set goes to the caller's metrics file)."""


@dataclass(frozen=True)
class FitResult:
    """model: the trained `FrustumNet` (CPU, eval mode); history: `detector.train.train_network`'s;
    metrics: `detector.metrics.evaluate` of the deterministic pass on the test store (with the distance
    breakdown by range)."""

    model: FrustumNet
    history: dict[str, Any]
    metrics: dict[str, Any]


def fit_and_evaluate(
    train: SampleStore,
    val: SampleStore | None,
    test: SampleStore,
    net_cfg: NetConfig,
    train_cfg: NetTrainConfig,
    seed: int,
    progress: bool = False,
    resume_path: str | os.PathLike | None = None,
    resume_every_s: float = 60.0,
) -> FitResult:
    """Train on `train` (early stopping on `val`) and evaluate on `test` (sample stores).

    The test pass runs with the training's thread count (``train_cfg.num_threads`` when > 0, restored
    after). resume_path: the kill-safe training state (`detector.train.train_network`); the caller
    discards it (`detector.train_state.discard_resume_state`) once it has written its result.
    """
    import numpy as np
    import torch

    from detector.infer import predict
    from detector.metrics import evaluate
    from detector.train import train_network

    model, hist = train_network(
        train,
        val,
        net_cfg,
        train_cfg,
        seed=seed,
        progress=progress,
        resume_path=resume_path,
        resume_every_s=resume_every_s,
    )
    threads = torch.get_num_threads()
    if train_cfg.num_threads > 0:
        torch.set_num_threads(train_cfg.num_threads)
    try:
        out = predict(model, np.asarray(test.maps))
    finally:
        torch.set_num_threads(threads)
    metrics = evaluate(
        out["probs"],
        out["boxes"],
        test.labels,
        test.targets,
        test.background,
        list(test.class_names),
        d_max=test.box_scale.d_max,
    )
    return FitResult(model, hist, metrics)


def fitted_meta(
    train: SampleStore, result: FitResult, train_store: str | Path | list[str], seed: int
) -> dict[str, Any]:
    """The checkpoint meta of a fitted network. train: its training store; train_store: what to record
    as its source (a path, or the list of them)."""
    return {
        "class_names": list(train.class_names),
        "background": train.background,
        "normalisers": dict(train.normalisers),
        "setting": train.meta.get("setting"),
        "frustum": (train.meta.get("config") or {}).get("frustum")
        or {
            "size": train.size,
            "context": train.meta.get("context", 5),
            "depth_max": train.normalisers.get("depth_max", 80.0),
        },
        "train_store": train_store,
        "n_train": len(train),
        "seed": seed,
        "train_config": result.history["config"],
        "test_metrics": {k: result.metrics[k] for k in TEST_METRIC_KEYS},
    }


def save_fitted(
    path: str | Path,
    result: FitResult,
    net_cfg: NetConfig,
    train: SampleStore,
    train_store: str | Path | list[str],
    seed: int,
) -> None:
    """Write the fitted network's checkpoint (atomically) with `fitted_meta`."""
    from detector.checkpoint import save_checkpoint

    save_checkpoint(path, result.model, net_cfg, fitted_meta(train, result, train_store, seed))
