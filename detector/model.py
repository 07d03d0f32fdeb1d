"""The LiDAR ConvNet of Feng et al. (2019), Sec. III-B / Fig. 2.

Input: the frustum sample maps, (B, 2, S, S) float32, channel 0 the depth map (depth / depth_max, 0 = no
point), channel 1 the intensity map (reflectance in [0, 1]). Output: class logits (B, C) (softmax gives
the paper's scores s) and the normalised box t = (w/w_max, l/l_max, h/h_max, d/d_max), (B, 4), where d is
the Euclidean distance from the velodyne origin to the 3D box centroid (metres before normalising).

Layers, as the paper lists them: four convolutional layers (32 kernels of 3x3 each, "same" padding, ReLU),
a pooling layer, three fully connected layers of 256 hidden units (ReLU) and three dropout layers (rate
0.5), then two linear outputs (class logits and t).

How "a pooling layer" is read. The paper names one pooling layer and no stride. We read it as *one*
pooling stage placed after conv layer `pool_after` (default 4, i.e. after all four convolutions) that
reduces the feature map to a fixed `pool_out` x `pool_out` grid (default 8, adaptive max pooling). Why:

- The first FC layer's size is 32 * G * G * 256: a plain 2x2 pooling at S=100 would leave a 50x50x32
  map and 20.5 M weights in FC1 alone (82 MB, above the 20 MB checkpoint budget, and slow on 2 CPU
  cores); a fixed 8x8 grid gives 2048 * 256 = 0.52 M weights at every S, so one architecture serves the
  quick (small S) and paper (S=100) profiles and the checkpoint stays ~2.7 MB.
- Max pooling keeps the sparse LiDAR returns (most pixels are empty, i.e. 0), where averaging would
  dilute them with empty pixels.
- `pool_after < 4` (e.g. 1: conv-pool-conv-conv-conv) is offered as a speed option: the later
  convolutions then run on the G x G grid instead of S x S. The default follows Fig. 2's order.

Where the dropout layers sit, and why: the three dropout layers precede FC2, FC3 and the outputs, so
everything up to FC1 + ReLU is deterministic. ``trunk`` = convs + pool + FC1 + ReLU, ``head`` = [dropout,
FC2, ReLU, dropout, FC3, ReLU, dropout, outputs]. MC-dropout then computes the trunk once per sample and
samples only the (cheap) head T times: the convolutions are > 99% of the FLOPs.

The box output and dropout (``box_dropout``, default False). The class scores always pass the three
dropout layers. With ``box_dropout=False`` the box output reads the *same* FC2/FC3 layers along a
dropout-free path (the "mean network", which is exactly what eval mode computes for both outputs), so
dropout regularises and samples the class scores, the quantity the paper's uncertainty is built on, while
the regression of t is not trained through 0.5-rate noise on every layer. Measured on a hand-made set
where d is readable from the depth map (600 samples, 10 epochs, S=16): d MSE 0.025 with box dropout vs
0.0084 without; the paper's reading (``box_dropout=True``) stays available. In eval mode the two are
identical computations.

The heading (``heading``, default "none": the paper's network has no orientation output). Beyond the
paper, an optional output predicts the observation angle alpha (KITTI's, radians: the object's yaw seen
from the ray through its centre, which is what a frustum's maps show) from the trunk's features, through
its own two layers (FC 256 + ReLU, then the output), deterministic like the box path:

- ``"bins"``: `heading_bins` angle bins of width 2 pi / B centred on -pi + (k + 1/2) 2 pi / B, with one
  residual per bin in units of the half-width (class logits + B residuals, as frustum detectors do it);
- ``"sincos"``: (sin alpha, cos alpha), the angle being atan2 of the two.

`decode_heading(raw, cfg)` turns the output into alpha in [-pi, pi); `heading_loss(raw, alpha, cfg)` is
cross-entropy on the bin plus a smooth-L1 residual of the true bin, or the squared error of (sin, cos).
rotation_y follows from alpha and the location (`detector.pipeline`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

POOL_KINDS = ("max", "avg")
INITS = ("torch", "kaiming")
HEADINGS = ("none", "bins", "sincos")


@dataclass(frozen=True)
class NetConfig:
    """Architecture of `FrustumNet`.

    size: input map side S (pixels). in_channels: 2 (depth, intensity). num_classes: C (5, or 6 with
    Background). channels: kernels per conv layer. n_conv: conv layers (3x3, same padding, ReLU).
    pool: "max" or "avg" (adaptive pooling to a `pool_out` x `pool_out` grid). pool_after: the conv layer
    (1..n_conv) the pooling follows. fc: hidden units per FC layer. n_fc: FC layers (>= 1; the first is
    in the trunk). dropout: rate of the n_fc dropout layers of the head. box_outputs: 4 = (w, l, h, d).
    box_dropout: whether the box output also passes the dropout layers (see the module docstring).
    init: "torch" (torch's default layer initialisation) or "kaiming" (He-normal for the ReLU layers,
    zero biases, N(0, 0.01) for the two outputs; see `FrustumNet._kaiming_init`).
    heading: "none", "bins" or "sincos", the optional alpha output (module docstring); heading_bins: B.
    """

    size: int = 100
    in_channels: int = 2
    num_classes: int = 5
    channels: int = 32
    n_conv: int = 4
    pool: str = "max"
    pool_out: int = 8
    pool_after: int = 4
    fc: int = 256
    n_fc: int = 3
    dropout: float = 0.5
    box_outputs: int = 4
    box_dropout: bool = False
    init: str = "torch"
    heading: str = "none"
    heading_bins: int = 12

    def __post_init__(self) -> None:
        if self.pool not in POOL_KINDS:
            raise ValueError(f"NetConfig.pool: {self.pool!r} not in {POOL_KINDS}")
        if not 1 <= self.pool_after <= self.n_conv:
            raise ValueError(f"NetConfig.pool_after: {self.pool_after} not in 1..{self.n_conv}")
        if self.size < self.pool_out:
            raise ValueError(f"NetConfig.size {self.size} is smaller than pool_out {self.pool_out}")
        if self.n_fc < 1 or self.num_classes < 1 or self.n_conv < 1:
            raise ValueError(f"NetConfig: n_fc, num_classes and n_conv must be >= 1 ({self})")
        if self.init not in INITS:
            raise ValueError(f"NetConfig.init: {self.init!r} not in {INITS}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"NetConfig.dropout: {self.dropout} not in [0, 1)")
        if self.heading not in HEADINGS:
            raise ValueError(f"NetConfig.heading: {self.heading!r} not in {HEADINGS}")
        if self.heading_bins < 2:
            raise ValueError(f"NetConfig.heading_bins: {self.heading_bins} < 2")

    @property
    def heading_outputs(self) -> int:
        """Width of the heading output: 2 B (bin logits, residuals), 2 (sin, cos) or 0 (none)."""
        return {"none": 0, "bins": 2 * self.heading_bins, "sincos": 2}[self.heading]

    @property
    def feature_dim(self) -> int:
        """F: width of the trunk's output (FC1 units)."""
        return self.fc


class FrustumNet(nn.Module):
    """The ConvNet; see the module docstring for the layer order and the trunk/head split.

    `trunk(x (B,2,S,S)) -> f (B,F)`; `head(f, mc=False) -> (logits (B,C), box (B,4))`;
    `forward(x) = head(trunk(x), mc=False)`. Dropout in the head is active when the module is in training
    mode or when ``mc=True`` (MC-dropout at test time); never in eval mode otherwise. With a heading,
    `heading(f (B,F)) -> (B, cfg.heading_outputs)` raw outputs (`decode_heading`).
    """

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        convs = []
        c_in = cfg.in_channels
        for _ in range(cfg.n_conv):
            convs.append(nn.Conv2d(c_in, cfg.channels, kernel_size=3, padding=1))
            c_in = cfg.channels
        self.convs = nn.ModuleList(convs)
        self.fc1 = nn.Linear(cfg.channels * cfg.pool_out * cfg.pool_out, cfg.fc)
        self.fcs = nn.ModuleList(nn.Linear(cfg.fc, cfg.fc) for _ in range(cfg.n_fc - 1))
        self.cls_out = nn.Linear(cfg.fc, cfg.num_classes)
        self.box_out = nn.Linear(cfg.fc, cfg.box_outputs)
        if cfg.heading != "none":
            self.heading_out = nn.Sequential(
                nn.Linear(cfg.fc, cfg.fc), nn.ReLU(), nn.Linear(cfg.fc, cfg.heading_outputs)
            )
        self.p = cfg.dropout
        if cfg.init == "kaiming":
            self._kaiming_init()

    def _kaiming_init(self) -> None:
        # torch's default (uniform, bound 1/sqrt(fan_in)) shrinks the activations' scale by ~sqrt(6) per
        # ReLU layer: after 4 convs + 3 FC the outputs and gradients are tiny and a small labelled set
        # sits for hundreds of updates on the uniform-prediction plateau. He init keeps the scale.
        hidden = [*self.convs, self.fc1, *self.fcs]
        for layer in hidden:
            nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
            nn.init.zeros_(layer.bias)
        # Small outputs: the first class scores are near uniform and the box near its bias (set to the mean
        # target by training), so neither loss starts with a large transient through the shared layers.
        for layer in (self.cls_out, self.box_out):
            nn.init.normal_(layer.weight, std=0.01)
            nn.init.zeros_(layer.bias)

    def _pool(self, x: torch.Tensor) -> torch.Tensor:
        g = self.cfg.pool_out
        if self.cfg.pool == "max":
            return F.adaptive_max_pool2d(x, g)
        return F.adaptive_avg_pool2d(x, g)

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_channels, S, S) maps -> (B, F) features (deterministic: no dropout before here)."""
        if x.dim() != 4 or x.shape[1] != self.cfg.in_channels:
            raise ValueError(
                f"FrustumNet: expected input (B, {self.cfg.in_channels}, S, S), got {tuple(x.shape)}"
            )
        for i, conv in enumerate(self.convs, start=1):
            x = F.relu(conv(x))
            if i == self.cfg.pool_after:
                x = self._pool(x)
        x = torch.flatten(x.contiguous(), 1)
        return F.relu(self.fc1(x))

    def head(self, f: torch.Tensor, mc: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, F) features -> (logits (B, C), t (B, 4)); dropout active if training or `mc`."""
        active = (self.training or mc) and self.p > 0
        g = f
        for fc in self.fcs:
            g = F.relu(fc(F.dropout(g, self.p, training=active)))
        g = F.dropout(g, self.p, training=active)
        logits = self.cls_out(g)
        if self.cfg.box_dropout or not active:
            return logits, self.box_out(g)
        # box_dropout=False: the box output reads the same FC layers without dropout (the "mean network"
        # that eval mode computes anyway), so dropout regularises and samples the class scores only.
        h = f
        for fc in self.fcs:
            h = F.relu(fc(h))
        return logits, self.box_out(h)

    def forward(self, x: torch.Tensor, mc: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head(self.trunk(x), mc=mc)

    def heading(self, f: torch.Tensor) -> torch.Tensor:
        """(B, F) trunk features -> (B, heading_outputs) raw heading outputs (no dropout)."""
        if self.cfg.heading == "none":
            raise ValueError("this network has no heading output (NetConfig.heading = 'none')")
        return self.heading_out(f)


def bin_centres(bins: int) -> torch.Tensor:
    """(NH,) centres (radians) of NH angle bins of width 2 pi / NH covering [-pi, pi)."""
    width = 2 * math.pi / bins
    return -math.pi + width * (torch.arange(bins, dtype=torch.float32) + 0.5)


def angle_bins(angle: torch.Tensor, bins: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(B,) radians -> (bin index (B,) int64, residual to the bin's centre (B,) in half-bin widths)."""
    width = 2 * math.pi / bins
    k = torch.clamp(((wrap_angle(angle) + math.pi) / width).long(), 0, bins - 1)
    res = wrap_angle(angle - bin_centres(bins).to(angle.device)[k]) / (math.pi / bins)
    return k, res


def decode_bins(logits: torch.Tensor, residuals: torch.Tensor) -> torch.Tensor:
    """(B, NH) bin logits and (B, NH) residuals (half-bin widths) -> (B,) the angle of the most likely bin,
    radians in [-pi, pi)."""
    b = logits.shape[1]
    k = logits.argmax(1)
    res = residuals.gather(1, k[:, None])[:, 0]
    return wrap_angle(bin_centres(b).to(logits.device)[k] + res * (math.pi / b))


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles (radians) wrapped to [-pi, pi)."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def decode_heading(raw: torch.Tensor, cfg: NetConfig) -> torch.Tensor:
    """(B, heading_outputs) raw outputs -> (B,) alpha, radians in [-pi, pi)."""
    if cfg.heading == "sincos":
        return wrap_angle(torch.atan2(raw[:, 0], raw[:, 1]))
    b = cfg.heading_bins
    return decode_bins(raw[:, :b], raw[:, b:])


def heading_loss(raw: torch.Tensor, alpha: torch.Tensor, cfg: NetConfig) -> torch.Tensor:
    """Mean heading loss of (B, heading_outputs) outputs against (B,) alpha (radians): for "bins" the
    cross-entropy of alpha's bin plus the smooth-L1 error of its residual (in half-bin widths), for
    "sincos" the squared error of (sin, cos)."""
    if cfg.heading == "sincos":
        target = torch.stack([torch.sin(alpha), torch.cos(alpha)], 1)
        return F.mse_loss(raw, target)
    b = cfg.heading_bins
    k, res = angle_bins(alpha, b)
    pred_res = raw[:, b:].gather(1, k[:, None])[:, 0]
    return F.cross_entropy(raw[:, :b], k) + F.smooth_l1_loss(pred_res, res)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
