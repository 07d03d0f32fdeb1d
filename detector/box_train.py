"""Training the box stage (`detector.boxnet`) on the objects of frustum sample stores.

A store built with points and geometry (``frustal extract --points``, `frustum.store`) holds, for each
sample, its frustum's velodyne points, the labelled object's 3D box and the frustum's frame. The training
set is every sample on an object (Background and samples without a box are left out): its points are
taken to the frustum frame once (`BoxData`), and each epoch draws `BoxNetConfig.points` of them per
frustum at random (with replacement) and mirrors half of the frustums left-right (x -> -x, heading -> pi -
heading), so the network sees a new sampling of every object each epoch.

`train_box_stage` keeps the epoch with the lowest validation loss and, with `resume_path`, saves its
state after every epoch (weights, optimiser, epoch, generator, best weights), so a killed training goes on
from its last finished epoch and ends with the same weights.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from detector.boxnet import (
    BoxLossWeights,
    BoxNet,
    BoxNetConfig,
    box_loss,
    class_templates,
)
from detector.model import decode_bins
from kitti.boxes3d import rotate_y, wrap_angle

if TYPE_CHECKING:
    from frustum.store import SampleStore


@dataclass(frozen=True)
class BoxTrainConfig:
    """epochs; batch_size; lr (Adam, cosine decay to 0 over the epochs); weight_decay; seed (weights,
    sampling, mirroring); val_max: validation objects scored each epoch (the first ones); threads: torch
    threads (0 = as set)."""

    epochs: int = 20
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-5
    seed: int = 0
    val_max: int = 2000
    threads: int = 0
    loss: BoxLossWeights = field(default_factory=BoxLossWeights)


@dataclass
class BoxData:
    """The objects of one or more stores, ready for the box stage. points: (M, 4) float32 every object's
    frustum points in its frustum frame (x y z metres, reflectance), offsets (K+1,) int64 into them;
    inside: (M,) bool, the point lies in its object's labelled box; labels (K,) class ids; centre (K, 3)
    and heading (K,) the box in the frustum frame; hwl (K, 3) metres; angle (K,) the frustums' yaws;
    rect_from_velo (K, 3, 4); source (K,) int64 the sample's row in the concatenated stores."""

    points: np.ndarray
    offsets: np.ndarray
    inside: np.ndarray
    labels: np.ndarray
    centre: np.ndarray
    hwl: np.ndarray
    heading: np.ndarray
    angle: np.ndarray
    source: np.ndarray

    def __len__(self) -> int:
        return len(self.labels)

    @staticmethod
    def from_stores(stores: list[SampleStore], limit: int | None = None) -> BoxData:
        """The object samples (a class other than Background, a labelled box, at least one point) of
        `stores`, in order, at most `limit`. A store without points or geometry is a ValueError naming it."""
        parts: list[dict[str, np.ndarray]] = []
        base = 0
        for st in stores:
            if not st.has_points or st.geometry is None:
                raise ValueError(
                    f"store {st.path}: the box stage needs its frustum points and geometry "
                    "(frustal extract --points, with this version)"
                )
            g = st.geometry
            lab = np.asarray(st.labels)
            ok = np.isfinite(g["center"]).all(1) & (lab >= 0) & (np.diff(st.point_offsets) > 0)
            if st.background is not None:
                ok &= lab != st.background
            idx = np.flatnonzero(ok)
            parts.append(_object_part(st, idx, base))
            base += len(st)
        data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        counts = np.concatenate([np.diff(p["offsets"]) for p in parts])
        offsets = np.zeros(len(counts) + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        data["offsets"] = offsets
        out = BoxData(**data)
        if limit is not None and len(out) > limit:
            out = out.take(np.arange(limit))
        return out

    def take(self, idx: np.ndarray) -> BoxData:
        """The objects at `idx` (a copy)."""
        idx = np.asarray(idx, dtype=np.int64)
        starts, ends = self.offsets[idx], self.offsets[idx + 1]
        counts = ends - starts
        offsets = np.zeros(len(idx) + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        rows = np.repeat(starts - offsets[:-1], counts) + np.arange(offsets[-1])
        return BoxData(
            self.points[rows], offsets, self.inside[rows], self.labels[idx], self.centre[idx],
            self.hwl[idx], self.heading[idx], self.angle[idx], self.source[idx],
        )  # fmt: skip

    def draw(self, idx: np.ndarray, n_points: int, rng: np.random.Generator | None) -> tuple[np.ndarray, ...]:
        """(points (B, P, 4) float32, seg (B, P) int64) of the objects `idx`: P points each, at random with
        replacement when `rng` is given, else evenly spaced (repeated when fewer)."""
        starts, counts = self.offsets[idx], np.diff(self.offsets)[idx]
        if rng is not None:
            pick = (rng.random((len(idx), n_points)) * counts[:, None]).astype(np.int64)
        else:
            pick = np.stack([_even(int(c), n_points) for c in counts])
        rows = starts[:, None] + pick
        return self.points[rows], self.inside[rows].astype(np.int64)


def _even(n: int, p: int) -> np.ndarray:
    return np.linspace(0, n - 1, p).round().astype(np.int64) if n >= p else np.arange(p) % n


def _object_part(st: SampleStore, idx: np.ndarray, base: int) -> dict[str, np.ndarray]:
    """BoxData columns of the samples `idx` of one store (frustum-frame points, in-box flags)."""
    g = st.geometry[idx]
    offsets = np.asarray(st.point_offsets)
    counts = offsets[idx + 1] - offsets[idx]
    pts_out, inside_out = [], []
    centre, heading = np.zeros((len(idx), 3)), np.zeros(len(idx))
    chunk = 2048
    for a in range(0, len(idx), chunk):
        sel = idx[a : a + chunk]
        gs = g[a : a + chunk]
        clouds = [np.asarray(st.points[offsets[i] : offsets[i + 1]]) for i in sel]
        n = np.array([len(c) for c in clouds])
        owner = np.repeat(np.arange(len(sel)), n)
        p = np.concatenate(clouds).astype(np.float64)
        T = gs["rect_from_velo"][owner]
        rect = np.einsum("kij,kj->ki", T[:, :, :3], p[:, :3]) + T[:, :, 3]
        ang = gs["frustum_angle"][owner]
        frus = rotate_y(rect, -ang)
        c_f = rotate_y(gs["center"], -gs["frustum_angle"])
        h_f = wrap_angle(gs["rotation_y"] - gs["frustum_angle"])
        local = rotate_y(frus - c_f[owner], -h_f[owner])
        half = gs["hwl"][:, [2, 0, 1]][owner] / 2.0
        inside_out.append((np.abs(local) <= half).all(axis=1))
        pts_out.append(np.concatenate([frus, p[:, 3:4]], axis=1).astype(np.float32))
        centre[a : a + chunk], heading[a : a + chunk] = c_f, h_f
    return {
        "points": np.concatenate(pts_out) if pts_out else np.zeros((0, 4), np.float32),
        "offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        "inside": np.concatenate(inside_out) if inside_out else np.zeros(0, bool),
        "labels": np.asarray(st.labels)[idx].astype(np.int64),
        "centre": centre,
        "hwl": g["hwl"].astype(np.float64),
        "heading": heading,
        "angle": g["frustum_angle"].astype(np.float64),
        "source": (idx + base).astype(np.int64),
    }


def _batch_tensors(
    data: BoxData, idx: np.ndarray, cfg: BoxNetConfig, rng: np.random.Generator | None, mirror: bool
) -> dict[str, torch.Tensor]:
    """One batch: points (B, P, 4), onehot (B, C), seg (B, P), centre (B, 3), hwl (B, 3), heading (B,);
    `mirror`: x -> -x and heading -> pi - heading for a random half (training only)."""
    pts, seg = data.draw(idx, cfg.points, rng)
    centre = data.centre[idx].copy()
    heading = data.heading[idx].copy()
    if mirror and rng is not None:
        flip = rng.random(len(idx)) < 0.5
        pts = pts.copy()
        pts[flip, :, 0] *= -1
        centre[flip, 0] *= -1
        heading[flip] = wrap_angle(math.pi - heading[flip])
    onehot = np.zeros((len(idx), cfg.num_classes), dtype=np.float32)
    onehot[np.arange(len(idx)), data.labels[idx]] = 1
    return {
        "points": torch.from_numpy(np.ascontiguousarray(pts, dtype=np.float32)),
        "onehot": torch.from_numpy(onehot),
        "seg": torch.from_numpy(seg),
        "centre": torch.from_numpy(centre.astype(np.float32)),
        "hwl": torch.from_numpy(data.hwl[idx].astype(np.float32)),
        "heading": torch.from_numpy(heading.astype(np.float32)),
    }


@torch.inference_mode()
def evaluate_box_stage(net: BoxNet, data: BoxData, batch_size: int = 256) -> dict[str, float]:
    """Validation figures of `net` on `data` (deterministic draws, eval mode): ``loss`` (the training
    loss), ``centre_median_m`` (median centre error, metres), ``centre_within_0.3m`` (share),
    ``heading_median_deg`` (median |heading error|, degrees, in [0, 180]), ``size_median_rel`` (median of
    max |hwl error| / hwl), ``seg_accuracy`` (share of points labelled right), ``objects``."""
    was = net.training
    net.eval()
    losses, cerr, herr, serr, segacc = [], [], [], [], []
    try:
        for a in range(0, len(data), batch_size):
            idx = np.arange(a, min(a + batch_size, len(data)))
            b = _batch_tensors(data, idx, net.cfg, None, mirror=False)
            out = net(b["points"], b["onehot"])
            terms = box_loss(out, net, b["onehot"], b["seg"], b["centre"], b["hwl"], b["heading"])
            losses.append(float(terms["total"]) * len(idx))
            cerr.append((out["centre"] - b["centre"]).norm(dim=1).numpy())
            h = decode_bins(out["bins"], out["res"])
            herr.append(np.abs(wrap_angle((h - b["heading"]).numpy())))
            hwl = net.hwl(out["size"], b["onehot"])
            serr.append(((hwl - b["hwl"]).abs() / b["hwl"]).amax(1).numpy())
            segacc.append(((out["seg"].argmax(2) == b["seg"]).float().mean(1)).numpy())
    finally:
        net.train(was)
    if not losses:
        return {"objects": 0}
    c = np.concatenate(cerr)
    return {
        "objects": len(data),
        "loss": float(np.sum(losses) / len(data)),
        "centre_median_m": float(np.median(c)),
        "centre_within_0.3m": float(np.mean(c <= 0.3)),
        "heading_median_deg": float(np.degrees(np.median(np.concatenate(herr)))),
        "size_median_rel": float(np.median(np.concatenate(serr))),
        "seg_accuracy": float(np.mean(np.concatenate(segacc))),
    }


def train_box_stage(
    train: BoxData,
    val: BoxData | None,
    net_cfg: BoxNetConfig,
    cfg: BoxTrainConfig,
    resume_path: str | Path | None = None,
    init: BoxNet | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> tuple[BoxNet, dict[str, Any]]:
    """Train a `BoxNet` on `train` (its class templates measured there) -> (the epoch with the lowest
    validation loss, or the last without `val`, in eval mode; history: one dict a epoch with the training
    loss, the validation figures (`evaluate_box_stage`) and seconds). Deterministic for a seed and a
    thread count; `resume_path` (module doc) makes it resumable; `init`: a trained stage of the same layout
    to start from (fine-tuning) instead of fresh weights."""
    if len(train) == 0:
        raise ValueError("box stage: no training object (stores without objects, points or geometry)")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    net = BoxNet(net_cfg)
    if init is not None:  # fine-tuning: its weights and class templates are the start
        net.load_state_dict(init.state_dict())
    else:
        net.set_templates(class_templates(train.hwl, train.labels, net_cfg.num_classes))
    val_part = val.take(np.arange(min(len(val), cfg.val_max))) if val is not None and len(val) else None

    def batch_loss(idx: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
        b = _batch_tensors(train, idx, net_cfg, rng, mirror=True)
        out = net(b["points"], b["onehot"])
        return box_loss(out, net, b["onehot"], b["seg"], b["centre"], b["hwl"], b["heading"], cfg.loss)[
            "total"
        ]

    history, best_epoch = fit_epochs(
        net, len(train), cfg.epochs, cfg.batch_size, cfg.lr, cfg.weight_decay, cfg.seed, batch_loss,
        None if val_part is None else (lambda: evaluate_box_stage(net, val_part)),
        _epoch_line, "box stage", resume_path, progress, log,
    )  # fmt: skip
    return net, {
        "epochs": history,
        "best_epoch": best_epoch,
        "config": asdict(cfg),
        "net": asdict(net_cfg),
    }


def fit_epochs(
    net: torch.nn.Module,
    n_train: int,
    epochs: int,
    batch_size: int,
    lr: float,
    weight_decay: float,
    seed: int,
    batch_loss: Callable[[np.ndarray, np.random.Generator], torch.Tensor],
    validate: Callable[[], dict[str, float]] | None,
    line: Callable[[dict[str, Any]], str],
    name: str,
    resume_path: str | Path | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> tuple[list[dict[str, Any]], int]:
    """The training loop of the point networks (the box stage, the box refinement): Adam with a cosine
    learning rate from `lr` to 0 over `epochs`, each epoch the `n_train` objects in a new order (a numpy
    generator of `seed`) in batches of `batch_size` (a batch of one is left out: batch norm), each batch's
    loss from ``batch_loss(rows, generator)``; after each epoch ``validate()`` (its ``loss`` picks the epoch
    kept; without it the last epoch is), a log line ``line(row)`` and, with `resume_path`, the state to go
    on from (`save_epoch_state`). Returns (one dict an epoch, the kept epoch); `net` ends with the kept
    epoch's weights, in eval mode."""
    from tqdm import tqdm

    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda e: 0.5 * (1 + math.cos(math.pi * min(e, epochs) / epochs))
    )
    rng = np.random.default_rng(seed)
    history: list[dict[str, Any]] = []
    best: dict[str, Any] = {"loss": math.inf, "epoch": -1, "state": None}
    start = 0
    if resume_path is not None and Path(resume_path).is_file():
        state = torch.load(resume_path, map_location="cpu", weights_only=False)
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        history, best, start = state["history"], state["best"], state["epoch"]
        log(f"{name}: resumed after epoch {start} from {resume_path}")
    for epoch in range(start, epochs):
        t0 = time.perf_counter()
        net.train()
        order = rng.permutation(n_train)
        total, seen = 0.0, 0
        bar = tqdm(
            range(0, len(order), batch_size),
            desc=f"{name} epoch {epoch + 1}/{epochs}",
            unit="batch",
            disable=not progress,
            leave=False,
        )
        for a in bar:
            idx = order[a : a + batch_size]
            if len(idx) < 2:  # batch norm needs two objects
                continue
            loss = batch_loss(idx, rng)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            seen += len(idx)
            if progress and seen // batch_size % 20 == 0:
                bar.set_postfix(loss=f"{total / seen:.3f}")
        sched.step()
        row: dict[str, Any] = {"epoch": epoch + 1, "train_loss": total / max(seen, 1)}
        if validate is not None:
            row.update({f"val_{k}": v for k, v in validate().items()})
        row["seconds"] = round(time.perf_counter() - t0, 2)
        history.append(row)
        score = row.get("val_loss", row["train_loss"])
        if score < best["loss"] or validate is None:
            best = {"loss": score, "epoch": epoch + 1, "state": copy.deepcopy(net.state_dict())}
        log(line(row))
        if resume_path is not None:
            save_epoch_state(resume_path, net, opt, sched, rng, history, best, epoch + 1)
    if best["state"] is not None:
        net.load_state_dict(best["state"])
    net.eval()
    return history, int(best["epoch"])


def _epoch_line(row: dict[str, Any]) -> str:
    parts = [f"box epoch {row['epoch']}: loss {row['train_loss']:.3f}"]
    if "val_loss" in row:
        parts.append(
            f"val loss {row['val_loss']:.3f}, centre median {row['val_centre_median_m']:.3f} m "
            f"({100 * row['val_centre_within_0.3m']:.1f} % within 0.3 m), heading median "
            f"{row['val_heading_median_deg']:.1f} deg, size {100 * row['val_size_median_rel']:.1f} %, "
            f"segmentation {100 * row['val_seg_accuracy']:.1f} %"
        )
    parts.append(f"{row['seconds']:.0f} s")
    return ", ".join(parts)


def save_epoch_state(path: str | Path, net, opt, sched, rng, history, best, epoch: int) -> None:
    """A training's state after `epoch` (weights, optimiser, schedule, generators, history, best epoch),
    written atomically: what a resumed training reads back."""
    from core.io import write_atomic

    state = {
        "net": net.state_dict(),
        "opt": opt.state_dict(),
        "sched": sched.state_dict(),
        "rng": rng.bit_generator.state,
        "torch_rng": torch.get_rng_state(),
        "history": history,
        "best": best,
        "epoch": epoch,
    }
    write_atomic(Path(path), lambda tmp: torch.save(state, tmp))


__all__ = [
    "BoxData",
    "BoxTrainConfig",
    "evaluate_box_stage",
    "fit_epochs",
    "save_epoch_state",
    "train_box_stage",
]
