"""Uncertainty estimators: trained networks -> predictive samples ``probs`` (N, C, S).

One contract for all (as in baal): `Estimator.predict_samples(maps) -> probs (N, C, S)` float32, with
``probs[n, :, s]`` a softmax distribution over the C classes and S the stochastic samples; an estimator
that implements `Estimator.predict_sample_boxes` also gives each sample's box (N, 4, S), which the
location queries (`active.queries`) read:

- ``softmax``: one network, one deterministic pass, S = 1.
- ``mc``: MC-dropout (Gal & Ghahramani 2016), one network, S = T passes with dropout active at the training
  rate. The dropout layers sit after the convolutional trunk (``FrustumNet.trunk``: convs + pool + FC1), so
  the trunk runs once per sample and only the head is sampled T times (`detector.infer.mc_dropout_probs`).
- ``ensemble``: a deep ensemble (Lakshminarayanan et al. 2017), S = E networks of the same architecture with
  different random initialisation (and data order), trained by `detector.ensemble.train_ensemble`.

`Estimator.predict_fair(maps)` is the paper's fair evaluation protocol (Sec. IV-A): MC-dropout nets are
evaluated with one pass without dropout, ensembles with one member (member 0), a softmax net as it is.
``maps`` is (N, 2, S_map, S_map), float16 or float32, numpy (memmap fine) or torch. Networks train and
predict on `detector.device`'s device (``$FRUSTAL_DEVICE``; a GPU when torch sees one), and are held on
the CPU.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from core.registry import Registry
from detector.infer import deterministic_pass, mc_dropout_samples

if TYPE_CHECKING:
    from detector.model import FrustumNet, NetConfig
    from detector.train import NetTrainConfig
    from detector.train_data import SampleData
    from frustum.maps import MapRows


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass
class Prediction:
    """An estimator's view of a sample set.

    fair_probs (N, C), fair_boxes (N, 4): the fair evaluation; samples (N, C, S): the estimator's samples;
    mean_probs (N, C): their mean; extra_probs/extra_boxes: the ensemble's averaged prediction (None else).
    """

    fair_probs: np.ndarray
    fair_boxes: np.ndarray
    samples: np.ndarray
    extra_probs: np.ndarray | None = None
    extra_boxes: np.ndarray | None = None

    @property
    def mean_probs(self) -> np.ndarray:
        return self.samples.mean(axis=2).astype(np.float32)


@dataclass
class Estimator:
    """Base: holds the trained network(s). Subclasses set ``kind`` and implement `fit`/`predict_samples`.

    net_cfg: `detector.model.NetConfig`; train_cfg: `detector.train.NetTrainConfig`.
    """

    net_cfg: NetConfig
    train_cfg: NetTrainConfig
    models: list[FrustumNet] = field(default_factory=list)
    kind: str = "base"

    @property
    def n_networks(self) -> int:
        return 1

    def member_seeds(self, seed: int) -> list[int]:
        return [int(seed) + 7 * e for e in range(self.n_networks)]

    def fit(
        self,
        train: SampleData,
        val: SampleData | None,
        seed: int,
        init_states: Sequence[dict] | None = None,
        resume_dir: str | Path | None = None,
    ) -> dict[str, Any]:
        """Train from scratch (or from ``init_states``, one per network: warm start). Returns timings.
        resume_dir: the networks keep their training states there (`detector.train.train_network`), so a
        killed fit goes on where it was; the caller deletes it after saving the networks."""
        from detector.train import train_network

        self.models = []
        hists = []
        if resume_dir is not None:
            Path(resume_dir).mkdir(parents=True, exist_ok=True)
        for e, s in enumerate(self.member_seeds(seed)):
            init = None if init_states is None else init_states[e]
            rp = None if resume_dir is None else Path(resume_dir) / f"member_seed{s}.state"
            m, h = train_network(
                train, val, self.net_cfg, self.train_cfg, seed=s, init_state=init, resume_path=rp
            )
            self.models.append(m)
            hists.append(h)
        return {"histories": hists}

    def predict_sample_boxes(self, maps: MapRows, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The S stochastic samples with their boxes: (probs (N, C, S), boxes (N, 4, S) normalised t =
        (w, l, h, d) / the store's `frustum.targets.BoxScale`), float32."""
        raise NotImplementedError(
            f"the {self.kind!r} estimator gives no box samples (implement predict_sample_boxes)"
        )

    def predict_samples(self, maps: MapRows, seed: int = 0) -> np.ndarray:
        """probs (N, C, S) of `predict_sample_boxes` (the same passes, the same seed)."""
        return self.predict_sample_boxes(maps, seed=seed)[0]

    def predict_fair(self, maps: MapRows) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        return deterministic_pass(self.models[0], maps)

    def predict(self, maps: MapRows, seed: int = 0) -> Prediction:
        fp, fb = self.predict_fair(maps)
        return Prediction(fp, fb, self.predict_samples(maps, seed=seed))

    def _check_fitted(self) -> None:
        if len(self.models) != self.n_networks:
            raise RuntimeError(
                f"{self.kind} estimator: {len(self.models)} networks, expected {self.n_networks}"
            )

    def states(self) -> list[dict[str, torch.Tensor]]:
        return [{k: v.detach().clone() for k, v in m.state_dict().items()} for m in self.models]

    def save(self, folder: str | Path, meta: dict[str, Any]) -> str:
        """Write one checkpoint a network (``member_<e>.pt``); returns the checkpoint hash for the ledger
        (the sha256 of the file for one network, ``sha0,sha1,...`` for an ensemble)."""
        from detector.checkpoint import save_checkpoint

        self._check_fitted()
        folder = Path(folder)
        shas = []
        for e, m in enumerate(self.models):
            p = folder / f"member_{e}.pt"
            save_checkpoint(p, m, self.net_cfg, meta)
            shas.append(file_sha256(p))
        return ",".join(shas)

    def load(self, folder: str | Path, expect_sha: str | None = None) -> None:
        """Load the networks written by `save`; ValueError if a file's hash differs from ``expect_sha``."""
        from detector.checkpoint import load_checkpoint

        folder = Path(folder)
        paths = [folder / f"member_{e}.pt" for e in range(self.n_networks)]
        shas = [file_sha256(p) if p.is_file() else "" for p in paths]
        if expect_sha is not None and ",".join(shas) != expect_sha:
            raise ValueError(f"{folder}: checkpoint hashes differ from the ledger's")
        self.models = [load_checkpoint(p)[0] for p in paths]


class SoftmaxEstimator(Estimator):
    """One network; S = 1 (its softmax)."""

    def __init__(self, net_cfg: NetConfig, train_cfg: NetTrainConfig, **_: Any) -> None:
        super().__init__(net_cfg, train_cfg, kind="softmax")

    def predict_sample_boxes(self, maps: MapRows, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        probs, boxes = deterministic_pass(self.models[0], maps)
        return probs[:, :, None], boxes[:, :, None]


class MCDropoutEstimator(Estimator):
    """One network; S = T dropout passes of the head on a cached trunk (rate = the network's dropout)."""

    def __init__(self, net_cfg: NetConfig, train_cfg: NetTrainConfig, mc_samples: int = 20, **_: Any) -> None:
        super().__init__(net_cfg, train_cfg, kind="mc")
        if mc_samples < 2:
            raise ValueError(f"MC-dropout needs mc_samples >= 2, got {mc_samples}")
        if not getattr(net_cfg, "dropout", 0.0) > 0:
            raise ValueError("MC-dropout needs a network with dropout > 0")
        self.T = int(mc_samples)

    def predict_sample_boxes(self, maps: MapRows, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        return mc_dropout_samples(self.models[0], maps, self.T, seed=seed)


class EnsembleEstimator(Estimator):
    """E networks from different seeds; S = E (each member one deterministic pass). Fair = member 0."""

    def __init__(
        self,
        net_cfg: NetConfig,
        train_cfg: NetTrainConfig,
        ensemble_members: int = 5,
        ensemble_strategy: str = "auto",
        **_: Any,
    ) -> None:
        super().__init__(net_cfg, train_cfg, kind="ensemble")
        if ensemble_members < 2:
            raise ValueError(f"an ensemble needs >= 2 members, got {ensemble_members}")
        self.E = int(ensemble_members)
        self.strategy = ensemble_strategy

    @property
    def n_networks(self) -> int:
        return self.E

    def fit(
        self,
        train: SampleData,
        val: SampleData | None,
        seed: int,
        init_states: Sequence[dict] | None = None,
        resume_dir: str | Path | None = None,
    ) -> dict[str, Any]:
        if init_states is not None:  # warm start: members fine-tune from their own previous weights
            return super().fit(train, val, seed, init_states, resume_dir)
        from detector.ensemble import train_ensemble

        fitted = train_ensemble(
            train,
            val,
            self.net_cfg,
            self.train_cfg,
            members=self.E,
            seeds=self.member_seeds(seed),
            strategy=self.strategy,
            resume_dir=resume_dir,
        )
        self.models = list(fitted.models)
        return {"histories": fitted.histories}

    def _members(self, maps: MapRows) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        outs = [deterministic_pass(m, maps) for m in self.models]
        return np.stack([o[0] for o in outs], axis=2), np.stack([o[1] for o in outs], axis=2)

    def predict_sample_boxes(self, maps: MapRows, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        return self._members(maps)

    def predict(self, maps: MapRows, seed: int = 0) -> Prediction:
        probs, boxes = self._members(maps)
        return Prediction(
            probs[:, :, 0],
            boxes[:, :, 0],
            probs,
            extra_probs=probs.mean(axis=2).astype(np.float32),
            extra_boxes=boxes.mean(axis=2).astype(np.float32),
        )


ESTIMATORS: Registry[type[Estimator]] = Registry(
    "uncertainty estimator", entry_point_group="frustal.estimators"
)
ESTIMATORS.register("softmax", SoftmaxEstimator)
ESTIMATORS.register("mc", MCDropoutEstimator)
ESTIMATORS.register("ensemble", EnsembleEstimator)


def build_estimator(name: str, net_cfg: NetConfig, train_cfg: NetTrainConfig, **options: Any) -> Estimator:
    """An untrained estimator ``name`` (registry) with ``options`` (mc_samples, ensemble_members, ...)."""
    return ESTIMATORS.get(name)(net_cfg, train_cfg, **options)
