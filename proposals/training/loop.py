"""The training loop of frustal's 2D detector: time-budgeted AdamW on augmented cached frames, with
snapshots, a history and the provenance of every training stage."""

from __future__ import annotations

import hashlib
import json
import math
import shlex
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from kitti import PAPER_CLASSES
from proposals.training.cache import build_cache, merge_caches
from proposals.training.config import DetConfig, ProposerTrainConfig
from proposals.training.losses import focal_loss, giou_loss
from proposals.training.network import build_net
from proposals.training.targets import make_batch


def train(
    data: Path | list[Path],
    out: Path,
    cfg: DetConfig,
    tc: ProposerTrainConfig,
    split: str = "train",
    init: Path | None = None,
    log=print,
) -> dict:
    """Train on a split for a bounded time, save model.pt, export ONNX + card. Returns the history."""
    import torch

    torch.manual_seed(tc.seed)
    torch.set_num_threads(tc.threads)
    rng = np.random.default_rng(tc.seed)
    out.mkdir(parents=True, exist_ok=True)
    for c in cfg.classes:
        if c not in PAPER_CLASSES:
            raise ValueError(f"--classes: {c!r} is not a paper class ({', '.join(PAPER_CLASSES)})")
    if cfg.input_size[0] % 32 or cfg.input_size[1] % 32:
        raise ValueError(f"--input-size {cfg.input_size}: width and height must be multiples of 32")
    t0 = time.time()
    roots = [data] if isinstance(data, (str, Path)) else list(data)
    parts = [build_cache(Path(r), split, cfg, out / "cache") for r in roots]
    datasets = [
        {
            "root": str(Path(r).resolve()),
            "split": split,
            "frames": len(p.ids),
            "ids_sha1": hashlib.sha1(" ".join(p.ids).encode()).hexdigest()[:12],
            "first_last": [p.ids[0], p.ids[-1]] if p.ids else None,
            "synth": _synth_info(Path(r)),
        }
        for r, p in zip(roots, parts)
    ]
    cache = merge_caches(parts)
    n = len(cache.ids)
    if n == 0:
        raise ValueError(f"split {split!r} of {data} has no frames")
    n_obj = {c: int(sum((b[:, 4] == i).sum() for b in cache.boxes)) for i, c in enumerate(cfg.classes)}
    log(f"train-proposer: {n} frames, objects {n_obj}, cache {time.time() - t0:.0f} s")
    net = build_net(cfg)
    stages: list = []
    if init is not None:
        state = torch.load(init, map_location="cpu", weights_only=False)
        net.load_state_dict(state["state_dict"])
        stages = list(state.get("stages", []))
        log(f"train-proposer: initialised from {init} ({len(stages)} earlier stage(s))")
    opt = torch.optim.AdamW(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    budget = tc.minutes * 60.0
    iters_per_epoch = max(1, n // tc.batch_size)
    history: dict = {"iter": [], "loss": [], "heat": [], "box": [], "seconds": []}
    t_start, it, epoch, done = time.time(), 0, 0, False
    last_save = t_start
    ema = None
    while not done and epoch < tc.epochs:
        perm = rng.permutation(n)
        for k in range(iters_per_epoch):
            elapsed = time.time() - t_start
            if elapsed > budget:
                done = True
                break
            # schedule by time: warmup, then cosine to 5 % over the time budget (or the epochs)
            frac = max(elapsed / budget, (epoch * iters_per_epoch + k) / (tc.epochs * iters_per_epoch))
            lr = (
                tc.lr
                * min(1.0, (it + 1) / tc.warmup_iters)
                * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0))))
            )
            for g in opt.param_groups:
                g["lr"] = lr
            idx = perm[k * tc.batch_size : (k + 1) * tc.batch_size]
            x, heat_t, neg, bt, bw = make_batch(cache, idx, cfg, tc, rng)
            net.train()
            heat, box = net(x)
            lh_t = focal_loss(heat, heat_t, neg)
            lb_t = giou_loss(box, bt, bw)
            loss = lh_t + tc.box_weight * lb_t
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            opt.step()
            it += 1
            if time.time() - last_save > tc.checkpoint_minutes * 60:
                # a snapshot to evaluate while training goes on (model.pt is written at the end)
                torch.save(
                    {
                        "state_dict": net.state_dict(),
                        "config": asdict(cfg),
                        "stages": stages,
                        "iteration": it,
                    },
                    out / "model_last.pt",
                )
                last_save = time.time()
            lv, lh, lb = float(loss.detach()), float(lh_t.detach()), float(lb_t.detach())
            ema = lv if ema is None else 0.98 * ema + 0.02 * lv
            if it % 20 == 0 or it == 1:
                history["iter"].append(it)
                history["loss"].append(ema)
                history["heat"].append(float(lh))
                history["box"].append(float(lb))
                history["seconds"].append(time.time() - t_start)
                log(
                    f"iter {it} epoch {epoch} lr {lr:.2e} loss {ema:.3f} (heat {float(lh):.3f} "
                    f"box {float(lb):.3f}) {time.time() - t_start:.0f} s"
                )
        epoch += 1
    history.update(
        {
            "iterations": it,
            "epochs": epoch,
            "train_seconds": time.time() - t_start,
            "frames": n,
            "objects": n_obj,
            "datasets": datasets,
        }
    )
    stage = {
        "datasets": datasets,
        "train_config": asdict(tc),
        "iterations": it,
        "epochs": epoch,
        "train_seconds": round(time.time() - t_start, 1),
        "objects": n_obj,
        "final_loss": history["loss"][-1] if history["loss"] else None,
        "init": str(init) if init else None,
        "command": _command(),
    }
    stages.append(stage)
    history["stages"] = stages
    torch.save({"state_dict": net.state_dict(), "config": asdict(cfg), "stages": stages}, out / "model.pt")
    (out / "history.json").write_text(json.dumps(history, indent=1) + "\n")
    return history


def _command() -> str | None:
    if len(sys.argv) > 1 and sys.argv[1] == "train-proposer":
        return "frustal " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    return None


def _synth_info(root: Path) -> dict | None:
    """The synthetic dataset's own description (seed, frames), when `frustal synth` left one."""
    for name in ("synth.json", "meta.json", "info.json"):
        p = root / name
        if p.is_file():
            try:
                return json.loads(p.read_text())
            except ValueError:  # provenance only: a damaged description is left out, not a failure
                return None
    return None
