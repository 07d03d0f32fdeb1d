"""The network of frustal's 2D detector: a strided ConvNet with a top-down pyramid to stride 4, its
export wrapper (the ``frustal`` decoder's layout) and loading a trained ``model.pt``."""

from __future__ import annotations

from pathlib import Path

from proposals.training.config import STRIDE, DetConfig


def build_net(cfg: DetConfig):
    """A torch module: (B,3,h,w) float in [0,1] (RGB) -> (heat logits (B,C,h/4,w/4), ltrb raw (B,4,...))."""
    import torch
    from torch import nn

    def cbr(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
        return nn.Sequential(
            nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
        )

    class FrustalDet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            w = cfg.widths
            self.s2 = cbr(3, w[0], 2)
            self.s4 = nn.Sequential(cbr(w[0], w[1], 2), cbr(w[1], w[1]))
            self.s8 = nn.Sequential(cbr(w[1], w[2], 2), cbr(w[2], w[2]))
            self.s16 = nn.Sequential(cbr(w[2], w[3], 2), cbr(w[3], w[3]), cbr(w[3], w[3]))
            self.s32 = nn.Sequential(cbr(w[3], w[4], 2), cbr(w[4], w[4]), cbr(w[4], w[4]))
            n = cfg.neck
            self.lat = nn.ModuleList([nn.Conv2d(c, n, 1) for c in (w[1], w[2], w[3], w[4])])
            self.smooth = nn.ModuleList([cbr(n, n) for _ in range(3)])
            self.head = nn.Sequential(cbr(n, n), cbr(n, n))
            self.heat = nn.Conv2d(n, len(cfg.classes), 1)
            self.box = nn.Conv2d(n, 4, 1)
            assert self.heat.bias is not None and self.box.bias is not None  # Conv2d's default bias=True
            nn.init.constant_(self.heat.bias, -2.19)  # CenterNet: prior 0.1
            nn.init.constant_(self.box.bias, 1.0)  # distances ~ 4 * e px at the start
            nn.init.normal_(self.box.weight, std=0.01)

        def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            c4 = self.s4(self.s2(x))
            c8 = self.s8(c4)
            c16 = self.s16(c8)
            c32 = self.s32(c16)
            up = nn.functional.interpolate
            p = self.lat[3](c32)
            p = self.smooth[0](self.lat[2](c16) + up(p, scale_factor=2.0, mode="nearest"))
            p = self.smooth[1](self.lat[1](c8) + up(p, scale_factor=2.0, mode="nearest"))
            p = self.smooth[2](self.lat[0](c4) + up(p, scale_factor=2.0, mode="nearest"))
            f = self.head(p)
            return self.heat(f), self.box(f)

    return FrustalDet()


def export_module(net):
    """Wrap the net for export: the ``frustal`` decoder's layout (1, C+4, H, W): sigmoid heatmaps, then
    l, t, r, b in input pixels."""
    import torch

    class Exported(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            heat, box = self.net(x)
            return torch.cat([torch.sigmoid(heat), STRIDE * torch.exp(box)], dim=1)

    return Exported().eval()


def load_trained(path: Path):
    """(net in eval mode, DetConfig) from a model.pt."""
    import torch

    state = torch.load(path, map_location="cpu", weights_only=False)
    c = state["config"]
    cfg = DetConfig(
        input_size=tuple(c["input_size"]),
        classes=tuple(c["classes"]),
        widths=tuple(c["widths"]),
        neck=int(c["neck"]),
    )
    net = build_net(cfg)
    net.load_state_dict(state["state_dict"])
    return net.eval(), cfg
