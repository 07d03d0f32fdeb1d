"""The box refinement (beyond the paper): a first 3D box corrected from the points around it, in the box's
own frame.

The box stage (`detector.boxnet`) reads a whole frustum, so it must find the object and its box at once;
its size is little more than the class's mean. Two-stage LiDAR detectors refine a first box in its
*canonical* frame instead: the points near the box, turned so that the box's length is +x and its width +z,
show the object's faces where the box expects them, and a small point network reads the correction off
them. `RefineNet` does that for one box:

- **input**: up to `RefineConfig.points` frustum points within `margin` metres of the first box (bird's-eye
  view) and `margin_y` metres above and below it, in the first box's frame (x along its length, y down, z
  along its width, metres; the centroid at 0), each with the same coordinates divided by the box's half
  sizes and its reflectance; the class as one-hot, the first box's log size, and where the camera lies in
  the box's frame (the faces the sensor sees: its direction in the ground plane and its distance / 40 m);
- **output**: the centroid's offset (metres, box frame), the log ratio of the size to the first box's, a
  yaw residual (radians, within +-pi/2), a flip logit (the box faces the other way: the yaw turned by pi)
  and the refined box's expected 3D IoU with the object (its *quality*: `detect` multiplies a detection's
  score by it, so that boxes likely to be off rank below those likely to be right, as IoU-aware detectors
  score their boxes).

`refine_boxes` applies it to boxes in the rectified camera frame (`kitti.boxes3d.Boxes3D`); a box with no
point in its region is left as it is. Training (`detector.refine_train`) draws the first boxes around the
labelled ones (the errors of the stages before, `RefineJitter`), so the refinement does not depend on which
stage made the first box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from kitti.boxes3d import Boxes3D, rotate_y, wrap_angle

POINT_FEATURES = 7
"""x, y, z in the box frame (metres), the same over the box's half sizes, reflectance."""
CONTEXT_FEATURES = 6
"""log h, w, l of the first box; the camera's direction in the box frame's ground plane (x, z); its
distance / 40 m."""
SCENE_FEATURES = 4
"""With `RefineConfig.scene`: where the box stands in the rectified camera frame (x / 40 m, z / 40 m) and
its yaw there (cos, sin): which way traffic faces at that place is a prior on a box's front and back."""


@dataclass(frozen=True)
class RefineConfig:
    """Layout of `RefineNet`. num_classes: C of the one-hot class input; points: P, points read a box;
    margin / margin_y: metres around the first box (bird's-eye view / vertically) whose points are read;
    width: the point network's width multiplier (1 = 64-128-256); dropout: the head's rate; scene: the
    context also says where the box stands in the camera frame (`SCENE_FEATURES`); rounds: how many times
    `detect` and the labelling page apply it to a box (each round from the last one's box)."""

    num_classes: int = 5
    points: int = 128
    margin: float = 0.8
    margin_y: float = 0.4
    width: int = 1
    dropout: float = 0.1
    scene: bool = False
    rounds: int = 2

    @property
    def context_features(self) -> int:
        return CONTEXT_FEATURES + (SCENE_FEATURES if self.scene else 0)

    def __post_init__(self) -> None:
        if self.num_classes < 1 or self.points < 8 or self.width < 1 or self.rounds < 1:
            raise ValueError(f"RefineConfig: bad layout {self}")
        if not (self.margin >= 0 and self.margin_y >= 0) or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"RefineConfig: bad margins or dropout {self}")


class RefineNet(nn.Module):
    """Point network on (B, P, 7) box-frame points with a (B, P) validity mask, and a head on the pooled
    features with (B, C) one-hot and (B, context) context (module doc) -> ``centre`` (B, 3) metres, ``size``
    (B, 3) log ratios, ``yaw`` (B,) radians, ``flip`` (B,) logits, ``quality`` (B,) logits of the refined
    box's 3D IoU with the object."""

    def __init__(self, cfg: RefineConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        dims = [POINT_FEATURES, 64 * w, 128 * w, 256 * w]
        self.point_layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.point_norms = nn.ModuleList(nn.BatchNorm1d(b) for b in dims[1:])
        head = [256 * w + cfg.num_classes + cfg.context_features, 256, 128]
        self.head = nn.ModuleList(nn.Linear(a, b) for a, b in zip(head[:-1], head[1:]))
        self.out = nn.Linear(128, 9)

    def forward(
        self, points: torch.Tensor, valid: torch.Tensor, onehot: torch.Tensor, context: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        b, p, _ = points.shape
        h = points.reshape(b * p, -1)
        for lin, bn in zip(self.point_layers, self.point_norms):
            h = F.relu(bn(lin(h)))
        feat = h.reshape(b, p, -1).masked_fill(~valid[:, :, None], float("-inf")).amax(1)
        any_point = valid.any(1)
        feat = torch.where(any_point[:, None], feat, torch.zeros_like(feat))
        x = torch.cat([feat, onehot, context], 1)
        for lin in self.head:
            x = F.dropout(F.relu(lin(x)), self.cfg.dropout, training=self.training)
        o = self.out(x) * any_point[:, None].float()  # no point: no correction
        return {
            "centre": o[:, :3],
            "size": o[:, 3:6].clamp(-1.0, 1.0),
            "yaw": (math.pi / 2) * torch.tanh(o[:, 6]),
            "flip": o[:, 7],
            "quality": o[:, 8],
        }


def region_inputs(
    points: list[np.ndarray],
    centre: np.ndarray,
    hwl: np.ndarray,
    yaw: np.ndarray,
    cfg: RefineConfig,
    rng: np.random.Generator | None = None,
    angle: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The network's inputs for K first boxes.

    points: K arrays (n_k, 4+) x, y, z (metres) + reflectance, in the frame the boxes are given in (the
    rectified camera frame or a frustum frame: the camera at the origin, y down); centre (K, 3) centroids,
    hwl (K, 3) h, w, l metres, yaw (K,) radians in that frame. Each box reads the points of its region
    (module doc): `cfg.points` of them, at random with replacement with `rng`, else evenly spaced (repeated
    when fewer); angle (K,): the yaw of each box's frame about the rectified one (a frustum's theta; None:
    the rectified frame itself), for the scene context. Returns (feats (K, P, 7) float32, valid (K, P)
    bool, context (K, `cfg.context_features`) float32)."""
    k, n_p = len(points), cfg.points
    feats = np.zeros((k, n_p, POINT_FEATURES), dtype=np.float32)
    valid = np.zeros((k, n_p), dtype=bool)
    centre = np.asarray(centre, dtype=np.float64).reshape(-1, 3)
    hwl = np.asarray(hwl, dtype=np.float64).reshape(-1, 3)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    half = hwl[:, [2, 0, 1]] / 2.0  # (l, h, w) halves along the box frame's x, y, z
    reach = half + np.array([cfg.margin, cfg.margin_y, cfg.margin])
    for i, p in enumerate(points):
        if not len(p):
            continue
        local = rotate_y(np.asarray(p[:, :3], dtype=np.float64) - centre[i], -yaw[i])
        keep = np.flatnonzero((np.abs(local) <= reach[i]).all(1))
        n = len(keep)
        if n == 0:
            continue
        if rng is not None:
            pick = keep[rng.integers(0, n, n_p)]
        else:
            pick = keep[
                np.linspace(0, n - 1, n_p).round().astype(np.int64) if n >= n_p else np.arange(n_p) % n
            ]
        q = local[pick]
        feats[i, :, :3] = q
        feats[i, :, 3:6] = q / half[i]
        feats[i, :, 6] = np.asarray(p[pick, 3]) if p.shape[1] > 3 else 0.0
        valid[i] = True
    cam = rotate_y(-centre, -yaw)  # the camera (the origin) in each box's frame
    ground = np.hypot(cam[:, 0], cam[:, 2])
    context = np.zeros((k, cfg.context_features), dtype=np.float32)
    context[:, :3] = np.log(np.clip(hwl, 1e-3, None))
    context[:, 3] = cam[:, 0] / np.maximum(ground, 1e-6)
    context[:, 4] = cam[:, 2] / np.maximum(ground, 1e-6)
    context[:, 5] = np.linalg.norm(cam, axis=1) / 40.0
    if cfg.scene:
        a = np.zeros(k) if angle is None else np.asarray(angle, dtype=np.float64).reshape(-1)
        rect = rotate_y(centre, a)
        context[:, 6] = rect[:, 0] / 40.0
        context[:, 7] = rect[:, 2] / 40.0
        context[:, 8] = np.cos(yaw + a)
        context[:, 9] = np.sin(yaw + a)
    return feats, valid, context


def apply_outputs(
    out: dict[str, torch.Tensor], centre: np.ndarray, hwl: np.ndarray, yaw: np.ndarray, flip: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The refined boxes (centre (K, 3), hwl (K, 3), yaw (K,), in the first boxes' frame) from the network's
    outputs and the first boxes; `flip`: turn the yaw by pi where the flip logit is positive."""
    dc = out["centre"].detach().cpu().numpy().astype(np.float64)
    ds = out["size"].detach().cpu().numpy().astype(np.float64)
    dy = out["yaw"].detach().cpu().numpy().astype(np.float64)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    new_centre = np.asarray(centre, dtype=np.float64).reshape(-1, 3) + rotate_y(dc, yaw)
    new_hwl = np.asarray(hwl, dtype=np.float64).reshape(-1, 3) * np.exp(ds)
    turn = np.pi * (out["flip"].detach().cpu().numpy() > 0) if flip else 0.0
    return new_centre, new_hwl, wrap_angle(yaw + dy + turn)


def refine_targets(
    centre0: np.ndarray,
    hwl0: np.ndarray,
    yaw0: np.ndarray,
    centre: np.ndarray,
    hwl: np.ndarray,
    yaw: np.ndarray,
) -> dict[str, np.ndarray]:
    """Targets of first boxes (centre0, hwl0, yaw0) against labelled ones (centre, hwl, yaw), one frame:
    ``centre`` (K, 3) the offset in the first box's frame (metres), ``size`` (K, 3) log(hwl / hwl0),
    ``yaw`` (K,) the yaw difference folded into [-pi/2, pi/2), ``flip`` (K,) 1.0 where it needed a turn by
    pi."""
    d = wrap_angle(np.asarray(yaw) - np.asarray(yaw0))
    flip = np.abs(d) > np.pi / 2
    folded = wrap_angle(d - np.pi * flip)
    return {
        "centre": rotate_y(np.asarray(centre) - np.asarray(centre0), -np.asarray(yaw0)),
        "size": np.log(np.asarray(hwl) / np.asarray(hwl0)),
        "yaw": folded,
        "flip": flip.astype(np.float64),
    }


@torch.inference_mode()
def refine_boxes(
    net: RefineNet,
    points_rect: list[np.ndarray],
    boxes: Boxes3D,
    class_ids: np.ndarray,
    rounds: int = 1,
    flip: bool = True,
    batch_size: int = 256,
) -> tuple[Boxes3D, np.ndarray]:
    """K first boxes (rectified camera frame) refined from their frustums' points (K arrays (n_k, 4+),
    rectified x, y, z metres + reflectance), `rounds` times; class_ids (K,) the one-hot input's class, -1:
    the box is left as it is. `flip`: take the network's turns by pi (the first round only). Returns (the
    boxes, quality (K,): the last round's expected 3D IoU in [0, 1], NaN for a box left as it is or with
    no point in its region)."""
    k = len(boxes)
    quality = np.full(k, np.nan)
    centre, hwl, yaw = boxes.centers.copy(), boxes.hwl.copy(), boxes.rotation_y.copy()
    cls = np.asarray(class_ids, dtype=np.int64).reshape(-1)
    live = np.flatnonzero(cls >= 0)
    if k == 0 or not len(live):
        return boxes, quality
    was = net.training
    net.eval()
    try:
        for r in range(rounds):
            for a in range(0, len(live), batch_size):
                idx = live[a : a + batch_size]
                feats, valid, ctx = region_inputs(
                    [points_rect[i] for i in idx], centre[idx], hwl[idx], yaw[idx], net.cfg
                )
                onehot = torch.zeros(len(idx), net.cfg.num_classes)
                onehot[torch.arange(len(idx)), torch.from_numpy(cls[idx])] = 1
                out = net(torch.from_numpy(feats), torch.from_numpy(valid), onehot, torch.from_numpy(ctx))
                centre[idx], hwl[idx], yaw[idx] = apply_outputs(
                    out, centre[idx], hwl[idx], yaw[idx], flip=flip and r == 0
                )
                q = torch.sigmoid(out["quality"]).numpy().astype(np.float64)
                quality[idx] = np.where(valid.any(1), q, np.nan)
    finally:
        net.train(was)
    return Boxes3D.from_centers(centre, hwl, yaw), quality


__all__ = [
    "CONTEXT_FEATURES",
    "POINT_FEATURES",
    "SCENE_FEATURES",
    "RefineConfig",
    "RefineNet",
    "apply_outputs",
    "refine_boxes",
    "refine_targets",
    "region_inputs",
]
