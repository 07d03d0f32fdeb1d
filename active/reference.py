"""The fully trained reference: one network on the whole pool (the paper's Table I reference).

``RUN/full/metrics.json`` (its test metrics), ``RUN/full/model.pt``; ``RUN/full/train_state.pt`` while it
trains (a kill keeps its epochs).
"""

from __future__ import annotations

import time
from pathlib import Path

from active.config import ActiveConfig
from active.stores import STORE_NAMES
from core.io import write_json


def train_full_reference(
    run_dir: str | Path, cfg: ActiveConfig, stores: dict[str, str], threads: int = 0
) -> dict:
    """Train one network on the whole pool (the paper's fully trained network); write RUN/full/."""
    import torch

    from detector.fit import fit_and_evaluate, save_fitted
    from detector.train_state import discard_resume_state
    from frustum.store import open_store

    if threads > 0:
        torch.set_num_threads(threads)
    out = Path(run_dir) / "full"
    pool, val, test = (open_store(stores[n]) for n in STORE_NAMES)
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    resume = out / "train_state.pt"  # the longest single training of a grid: a kill keeps its epochs
    seed = int(cfg.loop.seed) + 424242
    fit = fit_and_evaluate(pool, val, test, cfg.net, cfg.train, seed=seed, resume_path=resume)
    save_fitted(out / "model.pt", fit, cfg.net, pool, stores["pool"], seed)
    m = dict(fit.metrics)
    m.update(
        n_train=len(pool),
        train_seconds=time.perf_counter() - t0,
        best_epoch=fit.history["best_epoch"],
        epochs_run=fit.history["epochs_run"],
    )
    write_json(out / "metrics.json", m)
    discard_resume_state(resume)
    return m
