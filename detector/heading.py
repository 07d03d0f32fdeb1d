"""The heading output (beyond the paper), fitted on a trained network's frozen trunk.

A trained `FrustumNet` gains the heading layers of `NetConfig.heading` ("bins" or "sincos", see
`detector.model`) and only those are trained, on the trunk's features (convs + pool + FC1, computed once
per sample): its class scores, box and MC-dropout samples stay bit for bit those of the network it came
from, so a shipped network or an active-learning reference gains orientation without being retrained.

Targets: KITTI's observation angle alpha (radians) of the object each sample was cut around, read from the
store's data set (``table["frame_id"]`` and ``table["gt_index"]`` into that frame's label_2); samples on no
object (Background) have none.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from detector.model import FrustumNet, decode_heading, heading_loss
from kitti.labels import angle_error

if TYPE_CHECKING:
    from frustum.maps import MapRows
    from frustum.store import SampleStore


def heading_targets(store: SampleStore, data: str | Path | None = None) -> np.ndarray:
    """(N,) alpha (radians) of each sample's labelled object; NaN for samples on none (and for every
    Background sample). data: the
    KITTI-layout root the store was cut from (default: the store's ``meta["data"]``)."""
    from kitti import KittiDataset

    root = data if data is not None else store.meta.get("data")
    if root is None:
        raise ValueError("heading targets: the store does not record its data set; pass its root")
    ds = KittiDataset(root)
    table = store.table
    out = np.full(len(table), np.nan)
    gt = np.asarray(table["gt_index"], dtype=np.int64).copy()
    if store.background is not None:
        # a Background sample may still name the object it overlaps a little: it has no heading
        gt[np.asarray(store.labels) == store.background] = -1
    frames = np.asarray(table["frame_id"]).astype(str)
    for fid in np.unique(frames[gt >= 0]):
        labels = ds.labels(fid)
        if labels is None:
            raise FileNotFoundError(f"{ds.path('label_2', fid)}: the store's frame {fid} has no labels")
        rows = np.flatnonzero((frames == fid) & (gt >= 0))
        if gt[rows].max() >= len(labels):
            raise ValueError(
                f"{ds.path('label_2', fid)}: the store's object index {gt[rows].max()} is past its end"
            )
        out[rows] = labels.alpha[gt[rows]]
    return out


def with_heading(model: FrustumNet, kind: str, bins: int = 12, seed: int = 0) -> FrustumNet:
    """A copy of `model` with a fresh heading output of `kind` ("bins" or "sincos"); every other weight is
    the model's."""
    cfg = dataclasses.replace(model.cfg, heading=kind, heading_bins=bins)
    torch.manual_seed(seed)
    net = FrustumNet(cfg)
    own = {k: v for k, v in model.state_dict().items() if not k.startswith("heading_out.")}
    missing, unexpected = net.load_state_dict(own, strict=False)
    if unexpected or any(not k.startswith("heading_out.") for k in missing):
        raise ValueError(f"with_heading: weights do not carry over ({missing}, {unexpected})")
    net.eval()
    return net


@torch.no_grad()  # not inference_mode: the features feed a trained layer
def trunk_features(model: FrustumNet, maps: MapRows, batch_size: int = 512) -> torch.Tensor:
    """(N, F) float32 trunk features of `maps` (N, 2, S, S), eval mode."""
    model.eval()
    parts = []
    for i in range(0, len(maps), batch_size):
        x = torch.from_numpy(np.ascontiguousarray(np.asarray(maps[i : i + batch_size], dtype=np.float32)))
        parts.append(model.trunk(x))
    if not parts:
        return torch.zeros((0, model.cfg.fc))
    return torch.cat(parts)


@dataclasses.dataclass(frozen=True)
class HeadingFit:
    """epochs, lr, batch_size, seed of the fit; per-epoch mean training loss; the median heading error
    (degrees) on the validation samples after each epoch (empty without them); n_train, n_val."""

    epochs: int
    lr: float
    batch_size: int
    seed: int
    train_loss: list[float]
    val_median_deg: list[float]
    n_train: int
    n_val: int


def fit_heading(
    model: FrustumNet,
    maps: MapRows,
    alpha: np.ndarray,
    val_maps: MapRows | None = None,
    val_alpha: np.ndarray | None = None,
    epochs: int = 40,
    lr: float = 1e-3,
    batch_size: int = 128,
    seed: int = 0,
) -> HeadingFit:
    """Train `model.heading_out` alone (Adam) on the samples of `maps` with a finite `alpha` (radians);
    every other weight stays as it is. The epoch with the lowest validation median error is kept when
    validation samples are given, else the last."""
    if model.cfg.heading == "none":
        raise ValueError("fit_heading: the network has no heading output (see with_heading)")
    alpha = np.asarray(alpha, dtype=np.float64)
    ok = np.isfinite(alpha)
    if not ok.any():
        raise ValueError("fit_heading: no sample with a heading target (all Background?)")
    feats = trunk_features(model, maps)[torch.from_numpy(ok)]
    target = torch.from_numpy(alpha[ok].astype(np.float32))
    val_feats = val_target = None
    if val_maps is not None and val_alpha is not None:
        vok = np.isfinite(np.asarray(val_alpha, dtype=np.float64))
        val_feats = trunk_features(model, val_maps)[torch.from_numpy(vok)]
        val_target = np.asarray(val_alpha, dtype=np.float64)[vok]
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(model.heading_out.parameters(), lr=lr)
    losses: list[float] = []
    val_med: list[float] = []
    best, best_state = math.inf, None
    for _ in range(epochs):
        model.heading_out.train()
        order = torch.randperm(len(target), generator=gen)
        total = 0.0
        for i in range(0, len(order), batch_size):
            idx = order[i : i + batch_size]
            loss = heading_loss(model.heading_out(feats[idx]), target[idx], model.cfg)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / len(target))
        model.heading_out.eval()
        if val_feats is not None and val_target is not None and len(val_target):
            with torch.inference_mode():
                pred = decode_heading(model.heading_out(val_feats), model.cfg).numpy()
            med = float(np.degrees(np.median(angle_error(pred, val_target))))
            val_med.append(med)
            if med < best:
                best = med
                best_state = {k: v.clone() for k, v in model.heading_out.state_dict().items()}
    if best_state is not None:
        model.heading_out.load_state_dict(best_state)
    model.eval()
    n_val = 0 if val_target is None else len(val_target)
    return HeadingFit(epochs, lr, batch_size, seed, losses, val_med, int(ok.sum()), n_val)
