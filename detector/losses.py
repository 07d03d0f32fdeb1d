"""The training loss of the LiDAR ConvNet.

Cross-entropy on the class + ``box_weight`` x MSE on the normalised box t = (w, l, h, d) / maxima, the MSE
averaged over the 4 components and over the *object* samples of the batch only (never Background: its
targets are zeros by convention and carry no geometry). MSE rather than smooth-L1 because the paper
reports (and the active loop tracks) the MSE of t, and t lies in [0, ~1] where the two barely differ.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def object_mask(labels: torch.Tensor, background: int | None) -> torch.Tensor:
    """(N,) bool: samples that carry a box target (every sample that is not Background)."""
    if background is None:
        return torch.ones_like(labels, dtype=torch.bool)
    return labels != background


def detection_loss(
    logits: torch.Tensor,
    box: torch.Tensor,
    labels: torch.Tensor,
    targets: torch.Tensor,
    background: int | None,
    box_weight: float,
    class_weight: torch.Tensor | None = None,
    distance_loss: str = "mse",
    distance_ref: float = 0.25,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(total, cross-entropy, box MSE) of one batch; the MSE over object samples only (0 if none).

    logits (B, C), box (B, 4) and targets (B, 4) normalised t, labels (B,). distance_loss "relative"
    weights each object's squared error on t_d (column 3) by (distance_ref / t_d)^2, "relative-near" by
    max(1, that) (`detector.train.NetTrainConfig.distance_loss`); the returned MSE is then the weighted
    one."""
    ce = F.cross_entropy(logits, labels, weight=class_weight)
    mask = object_mask(labels, background)
    n_obj = int(mask.sum())
    if n_obj:
        t_obj = targets[mask]
        se = (box[mask] - t_obj) ** 2
        if distance_loss != "mse":
            t_d = t_obj[:, 3].clamp(min=1.0 / 80.0)  # 1 m at d_max 80: no weight blows up on a 0 target
            w_d = (distance_ref / t_d[:, None]) ** 2
            if distance_loss == "relative-near":
                w_d = w_d.clamp(min=1.0)
            se = torch.cat([se[:, :3], se[:, 3:] * w_d], dim=1)
        mse = se.mean()
    else:
        mse = box.sum() * 0.0
    return ce + box_weight * mse, ce, mse


def class_weights(labels: torch.Tensor, num_classes: int, mode: str) -> torch.Tensor | None:
    """(C,) cross-entropy weights for `mode` "inverse" (inverse class frequency of `labels` (N,), 0 for an
    absent class); None for "none"."""
    if mode == "none":
        return None
    counts = torch.bincount(labels, minlength=num_classes).float()
    return torch.where(counts > 0, counts.sum() / (num_classes * counts.clamp(min=1)), torch.zeros(()))
