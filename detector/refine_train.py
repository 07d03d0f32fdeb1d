"""Training the box refinement (`detector.refine`) on the objects of frustum sample stores.

The objects are those the box stage trains on (`detector.box_train.BoxData`: each one's frustum points and
labelled box in its frustum frame). Each epoch mirrors half of them left-right and draws, for every object,
a first box around its labelled one (`RefineJitter`: the centre moved most along the ray, where the stages
before err most, the yaw turned a little, sometimes by pi or at random, the size scaled), reads the points
around that first box and learns the correction back to the label. Validation uses one fixed draw of first
boxes, so its figures compare across epochs and runs.

`train_refiner` keeps the epoch with the lowest validation loss and, with `resume_path`, saves its state
after every epoch, so a killed training goes on from its last finished epoch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from detector.box_train import BoxData, fit_epochs
from detector.boxnet import box_corners
from detector.refine import RefineConfig, RefineNet, apply_outputs, refine_targets, region_inputs
from kitti.boxes3d import Boxes3D, wrap_angle


@dataclass(frozen=True)
class RefineJitter:
    """How first boxes are drawn around a labelled one (frustum frame): the centre moves by normal errors
    of sd `lateral` (x), `vertical` (y) and `along` (z, the ray) metres, `wide` of the boxes by `wide_scale`
    times as much; the yaw by a normal error of sd `yaw_deg`, turned by pi with probability `flip` and
    drawn uniformly with `random_yaw`; the size scaled by exp(normal(0, `size_log`)) per side."""

    lateral: float = 0.15
    vertical: float = 0.08
    along: float = 0.3
    wide: float = 0.25
    wide_scale: float = 2.5
    yaw_deg: float = 5.0
    flip: float = 0.1
    random_yaw: float = 0.1
    size_log: float = 0.08

    def draw(
        self, centre: np.ndarray, hwl: np.ndarray, heading: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First boxes (centre (K, 3), hwl (K, 3), yaw (K,)) around the labelled ones."""
        k = len(centre)
        sd = np.array([self.lateral, self.vertical, self.along])
        scale = np.where(rng.random(k) < self.wide, self.wide_scale, 1.0)[:, None]
        c0 = centre + rng.normal(size=(k, 3)) * sd * scale
        yaw = heading + np.radians(self.yaw_deg) * rng.normal(size=k)
        yaw = yaw + np.pi * (rng.random(k) < self.flip)
        rand = rng.random(k) < self.random_yaw
        yaw[rand] = rng.uniform(-np.pi, np.pi, int(rand.sum()))
        h0 = hwl * np.exp(self.size_log * rng.normal(size=(k, 3)))
        return c0, h0, wrap_angle(yaw)


@dataclass(frozen=True)
class RefineTrainConfig:
    """epochs; batch_size; lr (Adam, cosine decay to 0); weight_decay; seed (weights, draws, mirroring);
    val_max: validation objects scored each epoch; threads: torch threads (0 = as set); mirror: mirror
    half of each batch left-right (not with a scene context, whose traffic would change sides); jitter:
    the first boxes' draw; loss weights of the centre, size and yaw residuals, the flip, the corners and
    the quality (the refined box's 3D IoU with the label, as a soft label)."""

    epochs: int = 12
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-5
    seed: int = 0
    val_max: int = 3000
    threads: int = 0
    mirror: bool = True
    jitter: RefineJitter = field(default_factory=RefineJitter)
    w_centre: float = 10.0
    w_size: float = 10.0
    w_yaw: float = 5.0
    w_flip: float = 0.5
    w_corners: float = 5.0
    w_quality: float = 1.0


def _batch(
    data: BoxData, idx: np.ndarray, cfg: RefineConfig, jitter: RefineJitter, rng: np.random.Generator,
    train: bool, mirror: bool = True,
) -> dict[str, Any]:  # fmt: skip
    """One batch: inputs, targets and the first boxes of the objects `idx` (frustum frame)."""
    centre = data.centre[idx].copy()
    heading = data.heading[idx].copy()
    hwl = data.hwl[idx].copy()
    clouds = [data.points[data.offsets[i] : data.offsets[i + 1]] for i in idx]
    if train and mirror and not cfg.scene:
        flip = rng.random(len(idx)) < 0.5
        for j in np.flatnonzero(flip):
            c = clouds[j].copy()
            c[:, 0] *= -1
            clouds[j] = c
        centre[flip, 0] *= -1
        heading[flip] = wrap_angle(math.pi - heading[flip])
    c0, h0, y0 = jitter.draw(centre, hwl, heading, rng)
    feats, valid, ctx = region_inputs(clouds, c0, h0, y0, cfg, rng if train else None, data.angle[idx])
    tgt = refine_targets(c0, h0, y0, centre, hwl, heading)
    onehot = np.zeros((len(idx), cfg.num_classes), dtype=np.float32)
    onehot[np.arange(len(idx)), data.labels[idx]] = 1
    t = {k: torch.from_numpy(np.asarray(v, dtype=np.float32)) for k, v in tgt.items()}
    return {
        "feats": torch.from_numpy(feats),
        "valid": torch.from_numpy(valid),
        "onehot": torch.from_numpy(onehot),
        "context": torch.from_numpy(ctx),
        "target": t,
        "gt_yaw": torch.from_numpy(wrap_angle(heading - y0).astype(np.float32)),
        "hwl": torch.from_numpy(hwl.astype(np.float32)),
        "hwl0": torch.from_numpy(h0.astype(np.float32)),
        "first": (c0, h0, y0),
        "label": (centre, hwl, heading),
    }


def refine_loss(
    out: dict[str, torch.Tensor], b: dict[str, Any], cfg: RefineTrainConfig
) -> dict[str, torch.Tensor]:
    """The loss terms of one batch and ``total``. The corners compare the refined box with the labelled one
    in the first box's frame, the nearer of the label and the label turned by pi (a flip costs only its
    flip term)."""
    t = b["target"]
    terms = {
        "centre": F.huber_loss(out["centre"], t["centre"], delta=1.0, reduction="none").sum(1).mean(),
        "size": F.huber_loss(out["size"], t["size"], delta=1.0, reduction="none").sum(1).mean(),
        "yaw": F.huber_loss(out["yaw"], t["yaw"], delta=1.0),
        "flip": F.binary_cross_entropy_with_logits(out["flip"], t["flip"]),
    }
    hwl_pred = b["hwl0"] * torch.exp(out["size"])
    pred = box_corners(out["centre"], hwl_pred, out["yaw"])
    gt = box_corners(t["centre"], b["hwl"], b["gt_yaw"])
    gt_flip = box_corners(t["centre"], b["hwl"], b["gt_yaw"] + math.pi)
    dist = torch.minimum((pred - gt).norm(dim=2).mean(1), (pred - gt_flip).norm(dim=2).mean(1))
    terms["corners"] = F.huber_loss(dist, torch.zeros_like(dist), delta=1.0)
    refined = apply_outputs(out, *b["first"])
    iou = torch.from_numpy(_box_figures(*refined, b["label"])["iou3d"].astype(np.float32))
    terms["quality"] = F.binary_cross_entropy_with_logits(out["quality"], iou)
    terms["total"] = (
        cfg.w_centre * terms["centre"]
        + cfg.w_size * terms["size"]
        + cfg.w_yaw * terms["yaw"]
        + cfg.w_flip * terms["flip"]
        + cfg.w_corners * terms["corners"]
        + cfg.w_quality * terms["quality"]
    )
    return terms


def _box_figures(
    centre: np.ndarray, hwl: np.ndarray, yaw: np.ndarray, label: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> dict[str, np.ndarray]:
    """Per-box figures of boxes (centroid, h w l, yaw) against the labelled ones: centre error (m), largest
    relative size error, |yaw error| (radians), 3D and BEV IoU."""
    from kitti.box_iou import pair_iou

    c, h, y = label
    a = Boxes3D.from_centers(centre, hwl, yaw)
    g = Boxes3D.from_centers(c, h, y)
    ii = np.arange(len(a))
    bev, iou3 = pair_iou((a.hwl, a.location, a.rotation_y), (g.hwl, g.location, g.rotation_y), ii, ii)
    dyaw = np.abs(wrap_angle(np.asarray(yaw) - y))
    return {
        "centre": np.linalg.norm(np.asarray(centre) - c, axis=1),
        "size": (np.abs(np.asarray(hwl) - h) / h).max(1),
        "yaw": dyaw,
        "iou3d": iou3,
        "bev": bev,
    }


@torch.inference_mode()
def evaluate_refiner(
    net: RefineNet, data: BoxData, jitter: RefineJitter, cfg: RefineTrainConfig, seed: int = 12345
) -> dict[str, float]:
    """Validation figures on one fixed draw of first boxes (`seed`): the loss, and before / after the
    refinement the median centre error (m), the median largest relative size error, the median yaw error
    (degrees) and the shares at 3D IoU >= 0.7 and BEV IoU >= 0.7; ``flip_accuracy``; ``quality_corr``:
    the correlation of the predicted quality with the refined boxes' 3D IoU."""
    was = net.training
    net.eval()
    rng = np.random.default_rng(seed)
    rows: dict[str, list[np.ndarray]] = {}
    loss, flips, qual = 0.0, [], []
    try:
        for a in range(0, len(data), 256):
            idx = np.arange(a, min(a + 256, len(data)))
            b = _batch(data, idx, net.cfg, jitter, rng, train=False)
            out = net(b["feats"], b["valid"], b["onehot"], b["context"])
            loss += float(refine_loss(out, b, cfg)["total"]) * len(idx)
            flips.append(((out["flip"] > 0).float() == b["target"]["flip"]).numpy())
            qual.append(torch.sigmoid(out["quality"]).numpy())
            first: tuple[np.ndarray, np.ndarray, np.ndarray] = b["first"]
            for tag, (c, h, y) in (("before", first), ("after", apply_outputs(out, *first))):
                for k, v in _box_figures(c, h, y, b["label"]).items():
                    rows.setdefault(f"{tag}_{k}", []).append(v)
    finally:
        net.train(was)
    r = {k: np.concatenate(v) for k, v in rows.items()}
    res: dict[str, float] = {"objects": len(data), "loss": loss / max(len(data), 1)}
    for tag in ("before", "after"):
        res[f"{tag}_centre_median_m"] = float(np.median(r[f"{tag}_centre"]))
        res[f"{tag}_size_median_rel"] = float(np.median(r[f"{tag}_size"]))
        res[f"{tag}_yaw_median_deg"] = float(np.degrees(np.median(r[f"{tag}_yaw"])))
        res[f"{tag}_iou3d_0.7"] = float(np.mean(r[f"{tag}_iou3d"] >= 0.7))
        res[f"{tag}_bev_0.7"] = float(np.mean(r[f"{tag}_bev"] >= 0.7))
    res["flip_accuracy"] = float(np.mean(np.concatenate(flips)))
    res["quality_corr"] = float(np.corrcoef(np.concatenate(qual), r["after_iou3d"])[0, 1])
    return res


def train_refiner(
    train: BoxData,
    val: BoxData | None,
    net_cfg: RefineConfig,
    cfg: RefineTrainConfig,
    resume_path: str | Path | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> tuple[RefineNet, dict[str, Any]]:
    """Train a `RefineNet` on `train` -> (the epoch with the lowest validation loss, or the last without
    `val`, in eval mode; history: a dict an epoch). Deterministic for a seed and a thread count."""
    if len(train) == 0:
        raise ValueError("box refinement: no training object")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    net = RefineNet(net_cfg)
    val_part = val.take(np.arange(min(len(val), cfg.val_max))) if val is not None and len(val) else None

    def batch_loss(idx: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
        b = _batch(train, idx, net_cfg, cfg.jitter, rng, train=True, mirror=cfg.mirror)
        out = net(b["feats"], b["valid"], b["onehot"], b["context"])
        return refine_loss(out, b, cfg)["total"]

    history, best_epoch = fit_epochs(
        net, len(train), cfg.epochs, cfg.batch_size, cfg.lr, cfg.weight_decay, cfg.seed, batch_loss,
        None if val_part is None else (lambda: evaluate_refiner(net, val_part, cfg.jitter, cfg)),
        _epoch_line, "box refinement", resume_path, progress, log,
    )  # fmt: skip
    return net, {
        "epochs": history,
        "best_epoch": best_epoch,
        "config": asdict(cfg),
        "net": asdict(net_cfg),
    }


def _epoch_line(row: dict[str, Any]) -> str:
    parts = [f"refine epoch {row['epoch']}: loss {row['train_loss']:.3f}"]
    if "val_loss" in row:
        parts.append(
            f"val loss {row['val_loss']:.3f}, centre {row['val_before_centre_median_m']:.3f} -> "
            f"{row['val_after_centre_median_m']:.3f} m, size {100 * row['val_before_size_median_rel']:.1f}"
            f" -> {100 * row['val_after_size_median_rel']:.1f} %, 3D IoU >= 0.7 "
            f"{100 * row['val_before_iou3d_0.7']:.1f} -> {100 * row['val_after_iou3d_0.7']:.1f} %, "
            f"flips right {100 * row['val_flip_accuracy']:.1f} %, quality r {row['val_quality_corr']:.2f}"
        )
    parts.append(f"{row['seconds']:.0f} s")
    return ", ".join(parts)


__all__ = ["RefineJitter", "RefineTrainConfig", "evaluate_refiner", "refine_loss", "train_refiner"]
