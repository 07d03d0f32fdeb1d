"""Deep ensembles: networks that differ only in their seed (init weights, dropout, data order), trained one
after the other or in worker processes (`train_ensemble`)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import torch

from core.workers import process_pool, usable_cores
from detector.device import resolve_device
from detector.model import FrustumNet, NetConfig
from detector.train import NetTrainConfig, train_network
from detector.train_data import SampleData, TensorData, to_tensors

ENSEMBLE_STRATEGIES = ("auto", "sequential", "processes")
AUTO_PROCESS_MIN_SAMPLE_EPOCHS = 50_000


@dataclass(frozen=True)
class TrainedEnsemble:
    """An ensemble's members (CPU, eval mode, in the order of their seeds) and each one's training
    history (`detector.train.train_network`'s)."""

    models: list[FrustumNet]
    histories: list[dict[str, Any]]


def _member_worker(
    tr: TensorData,
    va: TensorData | None,
    net_cfg: NetConfig,
    train_cfg: NetTrainConfig,
    seed: int,
    device: str,
    resume_path: str | None = None,
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    # Runs in a spawned process; one intra-op thread so that W workers use W cores without contention.
    torch.set_num_threads(1)
    cfg = NetTrainConfig(**{**asdict(train_cfg), "num_threads": 1})
    model, hist = train_network(tr, va, net_cfg, cfg, seed=seed, device=device, resume_path=resume_path)
    return {k: v.clone() for k, v in model.state_dict().items()}, hist


def train_ensemble(
    train: SampleData,
    val: SampleData | None,
    net_cfg: NetConfig,
    train_cfg: NetTrainConfig,
    members: int = 5,
    seeds: Sequence[int] | None = None,
    strategy: str = "auto",
    workers: int = 0,
    device: str | torch.device | None = None,
    resume_dir: str | os.PathLike[str] | None = None,
) -> TrainedEnsemble:
    """Train `members` networks that differ only in their seed (init weights, dropout, data order).

    resume_dir: each member keeps its training state there (`member_seed<S>.state`, see `train_network`),
    so a killed ensemble training keeps its finished members and goes on with the others where they
    were; the caller deletes the folder once it has saved the members.

    strategy: "sequential" (one after the other, torch's threads as set in `train_cfg`), "processes"
    (`workers` spawned single-thread worker processes, each training whole members; the data are shared
    through torch's shared memory, not copied), or "auto" (processes when >= 2 members, >= 2 CPU cores and
    a member trains >= 50k sample-epochs, else sequential; see `benchmarks/bench_detector.py`).
    seeds default to 0..members-1. device: as in `train_network`; on a GPU "auto" trains the members one
    after the other (they share the one device).
    """
    if strategy not in ENSEMBLE_STRATEGIES:
        raise ValueError(f"train_ensemble: strategy {strategy!r} not in {ENSEMBLE_STRATEGIES}")
    seeds = list(range(members)) if seeds is None else list(seeds)
    if len(seeds) != members:
        raise ValueError(f"train_ensemble: {members} members but {len(seeds)} seeds")
    ncpu = usable_cores()
    tr = to_tensors(train)
    dev = device if isinstance(device, torch.device) else resolve_device(device)
    if strategy == "auto" and dev.type != "cpu":
        strategy = "sequential"
    if strategy == "auto":
        # Spawning a worker costs seconds (a fresh interpreter importing torch): measured in
        # benchmarks/bench_detector.py, processes lose badly on small trainings, so they are used only
        # when every member has real work (>= AUTO_PROCESS_MIN_SAMPLE_EPOCHS sample-epochs).
        big = len(tr) * train_cfg.epochs >= AUTO_PROCESS_MIN_SAMPLE_EPOCHS
        strategy = "processes" if members >= 2 and ncpu >= 2 and big else "sequential"
    va = to_tensors(val, limit=train_cfg.val_max) if val is not None and len(val.labels) else None
    models: list[FrustumNet] = []
    hists: list[dict[str, Any]] = []
    paths: list[str | None] = [None] * members
    if resume_dir is not None:
        os.makedirs(resume_dir, exist_ok=True)
        paths = [os.path.join(resume_dir, f"member_seed{s}.state") for s in seeds]
    if strategy == "sequential":
        for s, rp in zip(seeds, paths):
            m, h = train_network(tr, va, net_cfg, train_cfg, seed=s, device=dev, resume_path=rp)
            models.append(m)
            hists.append(h)
    else:
        import torch.multiprocessing as tmp

        nw = workers if workers > 0 else min(members, ncpu)
        tr.maps.share_memory_()
        if va is not None:
            va.maps.share_memory_()
        with process_pool(nw, tmp.get_context("spawn")) as ex:
            futs = [
                ex.submit(_member_worker, tr, va, net_cfg, train_cfg, s, str(dev), rp)
                for s, rp in zip(seeds, paths)
            ]
            for f in futs:
                state, h = f.result()
                m = FrustumNet(net_cfg)
                m.load_state_dict(state)
                m.eval()
                models.append(m)
                hists.append(h)
    return TrainedEnsemble(models, hists)
