"""The box stage (beyond the paper): the 3D box of a proposal from its frustum's own LiDAR points.

The paper's ConvNet regresses (w, l, h, d) from the depth and intensity maps; its box centre then sits on
the ray through the 2D box's centre, and a 3 % distance error at 40 m is already 1.2 m, far from the
~0.3 m an IoU of 0.7 allows. The box stage estimates the box from the points, in three steps, as frustum
detectors do (Qi et al. 2018's v1 design, written here from its description):

1. **segmentation**: a point network labels each frustum point object or clutter;
2. **centre**: the object points' centroid, plus a residual regressed from those points (the "T-Net");
3. **box**: from the object points in that centre's frame, a second centre residual, the heading as
   `heading_bins` angle bins with a residual inside the bin, and the size as the class's mean size
   (``templates``, measured on the training objects) scaled by a regressed factor.

Frames and units (`kitti.boxes3d`): everything happens in the proposal's **frustum frame**, the rectified
camera frame rotated about y so that the ray through the 2D box's centre is +z (metres). Inputs are
(B, P, 4) points (x, y, z in the frustum frame, reflectance) and the class as one-hot (B, C): the
labelled class in training, the ConvNet's prediction at inference, so each class has its own prior.
Outputs: centre (B, 3) in the frustum frame, heading (B,) radians (the yaw in the frustum frame, i.e.
rotation_y - theta), hwl (B, 3) metres; `to_rect` turns them into a `kitti.boxes3d.Boxes3D`.

The two dropout layers of the box head make MC-dropout samples of the box (``mc=True``); the point
networks before them are deterministic (batch-normalised, eval statistics at inference).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from detector.model import angle_bins, bin_centres
from kitti.boxes3d import Boxes3D, rotate_y, wrap_angle


@dataclass(frozen=True)
class BoxNetConfig:
    """Layout of `BoxNet`. num_classes: C of the one-hot class input (the ConvNet's classes). points: P,
    points drawn from each frustum. heading_bins: NH angle bins over [-pi, pi). width: the point networks'
    width multiplier (1 = 32-64-128 for segmentation and the centre, 64-128-256 for the box). dropout: the
    box head's rate (MC-dropout samples the box through it)."""

    num_classes: int = 5
    points: int = 256
    heading_bins: int = 12
    width: int = 1
    dropout: float = 0.3

    def __post_init__(self) -> None:
        if self.num_classes < 1 or self.points < 8 or self.heading_bins < 2 or self.width < 1:
            raise ValueError(f"BoxNetConfig: bad layout {self}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"BoxNetConfig.dropout: {self.dropout} not in [0, 1)")

    @property
    def box_outputs(self) -> int:
        """3 centre residual + NH bin logits + NH bin residuals + 3 size factors."""
        return 3 + 2 * self.heading_bins + 3


class _PointMLP(nn.Module):
    """Shared per-point layers (Linear + BatchNorm + ReLU) on (B, P, c_in) -> (B, P, c_out)."""

    def __init__(self, dims: list[int]) -> None:
        super().__init__()
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.norms = nn.ModuleList(nn.BatchNorm1d(b) for b in dims[1:])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, p, _ = x.shape
        h = x.reshape(b * p, -1)
        for lin, bn in zip(self.linears, self.norms):
            folded = None if self.training else _folded(cast(nn.Linear, lin), cast(nn.BatchNorm1d, bn))
            if folded is None:
                h = F.relu(bn(lin(h)))
            else:  # eval: the normalisation folded into the layer, one pass over the B x P rows, not two
                h = F.relu(F.linear(h, *folded))
        return h.reshape(b, p, -1)


def _folded(lin: nn.Linear, bn: nn.BatchNorm1d) -> tuple[torch.Tensor, torch.Tensor] | None:
    """(weight, bias) of ``bn(lin(x))`` in eval mode as one linear layer; None without running statistics,
    an affine part or a bias."""
    mean, var, gamma, beta = bn.running_mean, bn.running_var, bn.weight, bn.bias
    if mean is None or var is None or gamma is None or beta is None or lin.bias is None:
        return None
    scale = gamma / torch.sqrt(var + bn.eps)
    return lin.weight * scale[:, None], (lin.bias - mean) * scale + beta


def _masked_max(feat: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, P, F) features, (B, P) bool mask -> (B, F) max over the masked points (rows with no masked
    point are given every point by the callers)."""
    return feat.masked_fill(~mask[:, :, None], float("-inf")).amax(dim=1)


def _fc(dims: list[int]) -> nn.ModuleList:
    return nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))


class BoxNet(nn.Module):
    """Segmentation, centre and box networks (module doc). ``templates`` (C, 3): each class's mean
    h, w, l in metres (a buffer, saved with the weights)."""

    templates: torch.Tensor  # the buffer registered in __init__

    def __init__(self, cfg: BoxNetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w, c = cfg.width, cfg.num_classes
        self.seg_local = _PointMLP([4, 32 * w, 64 * w])
        self.seg_global = _PointMLP([64 * w, 128 * w])
        self.seg_head = _PointMLP([64 * w + 128 * w + c, 64 * w])
        self.seg_out = nn.Linear(64 * w, 2)
        self.centre_points = _PointMLP([3, 32 * w, 64 * w, 128 * w])
        self.centre_fc = _fc([128 * w + c, 64 * w, 3])
        self.box_points = _PointMLP([3, 64 * w, 128 * w, 256 * w])
        self.box_fc = _fc([256 * w + c, 128 * w, 64 * w])
        self.box_out = nn.Linear(64 * w, cfg.box_outputs)
        self.register_buffer("templates", torch.ones(c, 3))

    def set_templates(self, templates: np.ndarray) -> None:
        """(C, 3) mean h, w, l per class (metres; a class without objects keeps 1 m)."""
        t = torch.as_tensor(np.asarray(templates, dtype=np.float32))
        if t.shape != self.templates.shape or not torch.isfinite(t).all() or (t <= 0).any():
            raise ValueError(f"BoxNet templates: expected {tuple(self.templates.shape)} positive, got {t}")
        self.templates.copy_(t)

    def segment(self, points: torch.Tensor, onehot: torch.Tensor) -> torch.Tensor:
        """(B, P, 4) frustum points, (B, C) one-hot -> (B, P, 2) object / clutter logits."""
        local = self.seg_local(points)
        g = self.seg_global(local).amax(dim=1)
        p = points.shape[1]
        joined = torch.cat([local, g[:, None, :].expand(-1, p, -1), onehot[:, None, :].expand(-1, p, -1)], 2)
        return self.seg_out(self.seg_head(joined))

    def forward(
        self, points: torch.Tensor, onehot: torch.Tensor, mc: bool = False
    ) -> dict[str, torch.Tensor]:
        """(B, P, 4) points and (B, C) one-hot -> ``seg`` (B, P, 2) logits, ``mask`` (B, P) bool (the
        points taken as the object's), ``centre1`` (B, 3) the first centre, ``centre`` (B, 3), ``bins``
        (B, NH) logits, ``res`` (B, NH) residuals in half-bin widths, ``size`` (B, 3) factors (hwl =
        template x exp(size)), all in the frustum frame (metres). Dropout: training or `mc`."""
        seg = self.segment(points, onehot)
        mask = seg[:, :, 1] > seg[:, :, 0]
        none = ~mask.any(dim=1)
        mask = mask | none[:, None]  # nothing segmented: every point
        xyz = points[:, :, :3]
        m = mask.float()[:, :, None]
        # the centroid does not pass gradients to the segmentation (its labels train it)
        centroid = ((xyz * m).sum(1) / m.sum(1).clamp(min=1.0)).detach()
        f = _masked_max(self.centre_points(xyz - centroid[:, None, :]), mask)
        h = torch.cat([f, onehot], 1)
        for i, fc in enumerate(self.centre_fc):
            h = fc(h) if i == len(self.centre_fc) - 1 else F.relu(fc(h))
        centre1 = centroid + h
        f = _masked_max(self.box_points(xyz - centre1[:, None, :]), mask)
        active = (self.training or mc) and self.cfg.dropout > 0
        h = torch.cat([f, onehot], 1)
        for fc in self.box_fc:
            h = F.dropout(F.relu(fc(h)), self.cfg.dropout, training=active)
        out = self.box_out(h)
        nh = self.cfg.heading_bins
        return {
            "seg": seg,
            "mask": mask,
            "centre1": centre1,
            "centre": centre1 + out[:, :3],
            "bins": out[:, 3 : 3 + nh],
            "res": out[:, 3 + nh : 3 + 2 * nh],
            "size": out[:, 3 + 2 * nh :],
        }

    def hwl(self, size: torch.Tensor, onehot: torch.Tensor) -> torch.Tensor:
        """(B, 3) size factors and (B, C) one-hot -> (B, 3) h, w, l metres."""
        return (onehot @ self.templates) * torch.exp(size.clamp(-3.0, 3.0))


# ------------------------------------------------------------------------------------- heading bins


def box_corners(centre: torch.Tensor, hwl: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """(B, 8, 3) corners of boxes given by their centroid (B, 3), h, w, l (B, 3) and yaw (B,) about y (the
    rectified / frustum frames' convention, `kitti.labels.box3d_corners`, corners about the centroid)."""
    h, w, l = hwl[:, 0:1], hwl[:, 1:2], hwl[:, 2:3]
    sx = torch.tensor([1, 1, -1, -1, 1, 1, -1, -1], dtype=centre.dtype, device=centre.device)
    sy = torch.tensor([1, 1, 1, 1, -1, -1, -1, -1], dtype=centre.dtype, device=centre.device)
    sz = torch.tensor([1, -1, -1, 1, 1, -1, -1, 1], dtype=centre.dtype, device=centre.device)
    x, y, z = sx * l / 2, sy * h / 2, sz * w / 2
    c, s = torch.cos(heading)[:, None], torch.sin(heading)[:, None]
    return torch.stack([c * x + s * z, y, -s * x + c * z], 2) + centre[:, None, :]


# --------------------------------------------------------------------------------------------- loss


@dataclass(frozen=True)
class BoxLossWeights:
    """Weights of the box stage's loss terms (frustum detectors' usual balance: the normalised residuals
    x 20, the corners x 10)."""

    seg: float = 1.0
    centre: float = 1.0
    centre1: float = 1.0
    heading_bin: float = 1.0
    heading_res: float = 20.0
    size: float = 20.0
    corners: float = 10.0


def box_loss(
    out: dict[str, torch.Tensor],
    net: BoxNet,
    onehot: torch.Tensor,
    seg_target: torch.Tensor,
    centre: torch.Tensor,
    hwl: torch.Tensor,
    heading: torch.Tensor,
    weights: BoxLossWeights = BoxLossWeights(),
) -> dict[str, torch.Tensor]:
    """The loss of one batch of objects: targets seg_target (B, P) int64 (1 = inside the labelled box),
    centre (B, 3) and heading (B,) in the frustum frame, hwl (B, 3) metres. Returns every term and
    ``total``. The corner loss takes the smaller of the box's and its 180-degree-turned box's distance, so
    a heading flipped by pi costs only its bin term."""
    nh = net.cfg.heading_bins
    terms = {"seg": F.cross_entropy(out["seg"].reshape(-1, 2), seg_target.reshape(-1))}
    terms["centre"] = F.huber_loss(out["centre"], centre, delta=2.0, reduction="none").sum(1).mean()
    terms["centre1"] = F.huber_loss(out["centre1"], centre, delta=1.0, reduction="none").sum(1).mean()
    k, res = angle_bins(heading, nh)
    terms["heading_bin"] = F.cross_entropy(out["bins"], k)
    pred_res = out["res"].gather(1, k[:, None])[:, 0]
    terms["heading_res"] = F.huber_loss(pred_res, res, delta=1.0)
    template = onehot @ net.templates
    size_target = torch.log(hwl / template)
    terms["size"] = F.huber_loss(out["size"], size_target, delta=1.0, reduction="none").sum(1).mean()
    pred_heading = bin_centres(nh).to(k.device)[k] + pred_res * (math.pi / nh)
    pred = box_corners(out["centre"], net.hwl(out["size"], onehot), pred_heading)
    gt = box_corners(centre, hwl, heading)
    gt_flip = box_corners(centre, hwl, heading + math.pi)
    dist = torch.minimum((pred - gt).norm(dim=2).sum(1), (pred - gt_flip).norm(dim=2).sum(1))
    terms["corners"] = F.huber_loss(dist, torch.zeros_like(dist), delta=1.0)
    terms["total"] = sum(getattr(weights, name) * value for name, value in terms.items())  # type: ignore[assignment]
    return terms


# ------------------------------------------------------------------------------------------- inputs


def frustum_inputs(
    points_velo: list[np.ndarray],
    rect_from_velo: np.ndarray,
    angle: np.ndarray,
    n_points: int,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Frustum points -> the box stage's input.

    points_velo: K arrays (n_k, 4) velodyne x y z (metres) + reflectance; rect_from_velo (K, 3, 4);
    angle (K,) the frustums' yaws theta (radians). Each frustum gives `n_points` points: all of them
    drawn without replacement when it has more (at random with `rng`, else evenly spaced in cloud order, so
    inference is deterministic), its points repeated in turn when it has fewer; an empty frustum gives
    zeros. Returns ((K, n_points, 4) float32 frustum-frame x y z + reflectance, (K, n_points) int64 rows
    of each drawn point in its frustum's array, -1 for an empty one)."""
    k = len(points_velo)
    out = np.zeros((k, n_points, 4), dtype=np.float32)
    rows = np.full((k, n_points), -1, dtype=np.int64)
    for i, p in enumerate(points_velo):
        n = len(p)
        if n == 0:
            continue
        if n >= n_points:
            if rng is not None:
                idx = rng.choice(n, n_points, replace=False)
            else:
                idx = np.linspace(0, n - 1, n_points).round().astype(np.int64)
        else:
            idx = np.arange(n_points) % n
            if rng is not None:
                idx = rng.permutation(n)[idx]
        rows[i] = idx
        q = np.asarray(p, dtype=np.float64)[idx]
        T = rect_from_velo[i]
        rect = q[:, :3] @ T[:, :3].T + T[:, 3]
        out[i, :, :3] = rotate_y(rect, -angle[i])
        out[i, :, 3] = q[:, 3]
    return out, rows


def frustum_targets(
    points_frustum: np.ndarray, center: np.ndarray, hwl: np.ndarray, rotation_y: np.ndarray, angle: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Targets in the frustum frame: points (K, P, 4+) frustum-frame points, the labelled boxes' centroids
    center (K, 3), hwl (K, 3) and rotation_y (K,) in the rectified frame, angle (K,) the frustums' yaws.
    Returns (seg (K, P) int64: 1 where a point lies in its box, centre (K, 3) and heading (K,) in the
    frustum frame)."""
    centre_f = rotate_y(np.asarray(center, dtype=np.float64), -np.asarray(angle, dtype=np.float64))
    heading_f = wrap_angle(np.asarray(rotation_y) - np.asarray(angle))
    p = np.asarray(points_frustum, dtype=np.float64)[:, :, :3]
    local = rotate_y(p - centre_f[:, None, :], -heading_f[:, None])
    half = np.asarray(hwl, dtype=np.float64)[:, [2, 0, 1]] / 2.0
    seg = (np.abs(local) <= half[:, None, :]).all(axis=2).astype(np.int64)
    return seg, centre_f, heading_f


def to_rect(centre: np.ndarray, hwl: np.ndarray, heading: np.ndarray, angle: np.ndarray) -> Boxes3D:
    """Frustum-frame boxes (centroid (K,3), hwl (K,3), heading (K,)) of frustums of yaw angle (K,) ->
    `Boxes3D` in the rectified camera frame (rotation_y = heading + theta, wrapped)."""
    a = np.asarray(angle, dtype=np.float64)
    c = rotate_y(np.asarray(centre, dtype=np.float64).reshape(-1, 3), a)
    return Boxes3D.from_centers(c, hwl, wrap_angle(np.asarray(heading, dtype=np.float64) + a))


def class_templates(hwl: np.ndarray, labels: np.ndarray, num_classes: int) -> np.ndarray:
    """(C, 3) mean h, w, l (metres) of the objects of each class; 1 m where a class has no object."""
    out = np.ones((num_classes, 3), dtype=np.float64)
    for c in range(num_classes):
        sel = (labels == c) & np.isfinite(hwl).all(axis=1)
        if sel.any():
            out[c] = hwl[sel].mean(axis=0)
    return out


__all__ = [
    "BoxLossWeights",
    "BoxNet",
    "BoxNetConfig",
    "box_corners",
    "box_loss",
    "class_templates",
    "frustum_inputs",
    "frustum_targets",
    "to_rect",
]
