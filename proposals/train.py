"""frustal's own 2D detector: a small anchor-free (CenterNet / TTFNet-style) net, trained with torch,
exported to ONNX and run through cv2.dnn (decoder ``frustal`` in `proposals.dnn`).

The network sees the image letterboxed to ``input_size`` (default 640 x 192: a full KITTI frame 1242 x
375 becomes 636 x 192, scale 0.512) and predicts on a stride-4 grid (160 x 48):

- C class heatmaps (sigmoid): 1 at the cell holding a box centre, an elliptical Gaussian around it with
  sigma = 0.54 * (w, h) / 6 (TTFNet), trained with CenterNet's penalty-reduced focal loss; cells inside
  DontCare regions are not negatives.
- 4 distances l, t, r, b (input pixels, ``stride * exp(raw)``) from the cell centre to the box sides,
  trained with the GIoU loss on the cells of each object's Gaussian, each object weighing the same in
  total (so that small pedestrians count as much as near cars).

Architecture: a plain strided ConvNet (stride 2 .. 32, BN + ReLU) with a top-down feature pyramid back
to stride 4 -- a stride-4 output keeps pedestrians of 25 px (13 input px) three cells high.

Training data: a KITTI-layout dataset's split (e.g. ``frustal synth``'s train split), decoded and
letterboxed once into a uint8 cache ``OUT/cache/<split>_<w>x<h>.npy``, augmented on the fly (random
scale 0.7-1.4 and translation, horizontal flip, brightness / contrast / colour jitter, noise). Training
stops after ``--minutes`` or ``--epochs``, whichever comes first; the best checkpoint is the last one.

Output folder: ``model.pt`` (torch state + config), ``frustal_det.onnx`` and its model card
``frustal_det.yaml`` (with the command, the dataset and the seeds in ``provenance``), ``history.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from kitti import PAPER_CLASSES, KittiDataset

STRIDE = 4
PAD_VALUE = 114
TTF_ALPHA = 0.54


@dataclass(frozen=True)
class DetConfig:
    """The network. input_size (w, h) must be multiples of 32; classes are paper-class names."""

    input_size: tuple[int, int] = (640, 192)
    classes: tuple[str, ...] = ("Small Vehicle", "Human")
    widths: tuple[int, ...] = (16, 32, 48, 64, 96)  # channels at strides 2, 4, 8, 16, 32
    neck: int = 32


@dataclass(frozen=True)
class TrainConfig:
    minutes: float = 30.0
    epochs: int = 1000
    batch_size: int = 16
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_iters: int = 100
    seed: int = 0
    threads: int = 2
    scale_range: tuple[float, float] = (0.7, 1.4)
    flip: bool = True
    colour: bool = True
    min_box_px: float = 2.0  # boxes smaller than this (input px) after augmentation are dropped
    crop_width: int | None = 320  # train on random windows this wide (multiple of 32); None: full
    box_weight: float = 5.0  # GIoU loss weight (TTFNet: 5)
    checkpoint_minutes: float = 5.0  # snapshot model_last.pt this often
    extra: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------------
# The network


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


# ----------------------------------------------------------------------------------------------------
# Data: cache, augmentation, targets


@dataclass
class CachedSplit:
    """images: (N, h, w, 3) uint8 letterboxed RGB; boxes[i]: (K, 5) x1 y1 x2 y2 (input px), class index
    into the model classes; dontcare[i]: (D, 4) input px."""

    ids: list[str]
    images: np.ndarray
    boxes: list[np.ndarray]
    dontcare: list[np.ndarray]


def split_ids(ds: KittiDataset, split: str, settle_s: float = 30.0) -> list[str]:
    """Frame ids of a split; ``available`` means every frame whose image, label, calib and velodyne
    files exist and have not changed for ``settle_s`` seconds (a dataset still being generated)."""
    if split != "available":
        return ds.ids(split)
    now = time.time()
    out = []
    for fid in ds.all_ids:
        paths = [ds.path(k, fid) for k in ("image_2", "label_2", "calib", "velodyne")]
        if all(p.is_file() and now - p.stat().st_mtime > settle_s for p in paths):
            out.append(fid)
    return out


def merge_caches(parts: list[CachedSplit]) -> CachedSplit:
    """One in-memory split of several (uint8 images: ~0.37 MB a frame at 640x192)."""
    if len(parts) == 1:
        return parts[0]
    return CachedSplit(
        [i for p in parts for i in p.ids],
        np.concatenate([np.asarray(p.images) for p in parts]),
        [b for p in parts for b in p.boxes],
        [d for p in parts for d in p.dontcare],
    )


def build_cache(data: Path, split: str, cfg: DetConfig, cache_dir: Path) -> CachedSplit:
    """Decode and letterbox a split's images once (uint8 npy, memory-mapped afterwards) with their boxes.
    Objects of paper classes the model does not learn are treated like DontCare (not negatives)."""
    from tqdm import tqdm

    from proposals.dnn import prepare_input

    ds = KittiDataset(data)
    ids = split_ids(ds, split)
    w, h = cfg.input_size
    cache_dir.mkdir(parents=True, exist_ok=True)
    stem = cache_dir / f"{ds.root.name}_{Path(split).stem}_{w}x{h}"
    img_path, meta_path = stem.with_suffix(".npy"), stem.with_suffix(".json")
    if img_path.is_file() and meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        if meta["ids"] == ids and meta["classes"] == list(cfg.classes) and meta["root"] == str(ds.root):
            return CachedSplit(
                ids,
                np.load(img_path, mmap_mode="r"),
                [np.array(b, dtype=np.float64).reshape(-1, 5) for b in meta["boxes"]],
                [np.array(b, dtype=np.float64).reshape(-1, 4) for b in meta["dontcare"]],
            )
    images = np.lib.format.open_memmap(
        img_path.with_suffix(".tmp.npy"), mode="w+", dtype=np.uint8, shape=(len(ids), h, w, 3)
    )
    boxes, dontcare = [], []
    cls_index = {c: i for i, c in enumerate(cfg.classes)}
    for i, fid in enumerate(tqdm(ids, desc=f"cache {split}", disable=not sys.stderr.isatty())):
        img, t = prepare_input(ds.image(fid), cfg.input_size, "letterbox", PAD_VALUE)
        images[i] = img
        labels = ds.labels(fid)
        if labels is None:
            raise ValueError(f"frame {fid}: training the detector needs labels ({ds.path('label_2', fid)})")
        names = labels.paper_classes
        known = np.array([n in cls_index for n in names], dtype=bool)
        b = t.to_input(labels.box2d[known]) if known.any() else np.zeros((0, 4))
        c = np.array([cls_index[n] for n in names[known]], dtype=np.float64)
        boxes.append(np.concatenate([b, c[:, None]], axis=1))
        dc = np.concatenate([labels.dontcare, labels.box2d[~known]])
        dontcare.append(t.to_input(dc) if len(dc) else np.zeros((0, 4)))
    images.flush()
    del images
    img_path.with_suffix(".tmp.npy").replace(img_path)
    meta_path.write_text(
        json.dumps(
            {
                "ids": ids,
                "classes": list(cfg.classes),
                "root": str(ds.root),
                "boxes": [b.tolist() for b in boxes],
                "dontcare": [d.tolist() for d in dontcare],
            }
        )
    )
    return CachedSplit(ids, np.load(img_path, mmap_mode="r"), boxes, dontcare)


def augment(
    image: np.ndarray, boxes: np.ndarray, dontcare: np.ndarray, tc: TrainConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random scale + translation (an affine warp of the letterboxed image), flip, colour jitter.
    image (h,w,3) uint8 -> float32 (h,w,3) in [0,1]; boxes (K,5), dontcare (D,4) in input px."""
    import cv2

    h, w = image.shape[:2]
    s = math.exp(rng.uniform(math.log(tc.scale_range[0]), math.log(tc.scale_range[1])))
    # keep the scaled image overlapping the frame: translation within the slack of either side
    tx = rng.uniform(min(0.0, w - s * w), max(0.0, w - s * w))
    ty = rng.uniform(min(0.0, h - s * h), max(0.0, h - s * h))
    flip = tc.flip and rng.random() < 0.5
    a = np.array([[s, 0, tx], [0, s, ty]], dtype=np.float64)
    if flip:
        a = np.array([[-1, 0, w], [0, 1, 0]], dtype=np.float64) @ np.vstack([a, [0, 0, 1]])
    # a random window of crop_width columns (the net is fully convolutional: cheaper steps, same scale)
    ow = min(w, tc.crop_width or w)
    a[0, 2] -= rng.uniform(0, w - ow)
    out = cv2.warpAffine(
        np.ascontiguousarray(image),
        a,
        (ow, h),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(PAD_VALUE,) * 3,
    )

    def tf(b: np.ndarray) -> np.ndarray:
        xs = b[:, [0, 2]] * a[0, 0] + a[0, 2]
        ys = b[:, [1, 3]] * a[1, 1] + a[1, 2]
        return np.stack([xs.min(1), ys.min(1), xs.max(1), ys.max(1)], axis=1)

    nb = tf(boxes[:, :4]) if len(boxes) else np.zeros((0, 4))
    clipped = nb.copy()
    clipped[:, [0, 2]] = clipped[:, [0, 2]].clip(0, ow)
    clipped[:, [1, 3]] = clipped[:, [1, 3]].clip(0, h)
    area = lambda b: (b[:, 2] - b[:, 0]).clip(0) * (b[:, 3] - b[:, 1]).clip(0)  # noqa: E731
    keep = (
        (area(clipped) >= 0.4 * np.maximum(area(nb), 1e-9))
        & ((clipped[:, 3] - clipped[:, 1]) >= tc.min_box_px)
        & ((clipped[:, 2] - clipped[:, 0]) >= 1.0)
    )
    # objects mostly cut off the frame become "don't care" rather than negatives
    lost = ~keep & (area(clipped) > 0)
    new_boxes = np.concatenate([clipped[keep], boxes[keep, 4:5]], axis=1)
    new_dc = np.concatenate([tf(dontcare) if len(dontcare) else np.zeros((0, 4)), clipped[lost]])
    img = out.astype(np.float32) / 255.0
    if tc.colour:
        img = img * rng.uniform(0.65, 1.35) + rng.uniform(-0.1, 0.1)  # brightness / offset
        img = img * rng.uniform(0.85, 1.15, size=3).astype(np.float32)  # colour balance
        mean = img.mean()
        img = (img - mean) * rng.uniform(0.7, 1.3) + mean  # contrast
        if rng.random() < 0.3:
            img = img + rng.normal(0, rng.uniform(0.005, 0.03), size=img.shape).astype(np.float32)
        img = np.clip(img, 0.0, 1.0)
    return img.astype(np.float32), new_boxes, new_dc


def make_targets(boxes: np.ndarray, dontcare: np.ndarray, n_classes: int, grid_hw: tuple[int, int]):
    """Targets of one image on the stride-4 grid.

    boxes (K,5) input px + class; returns heat (C,H,W) in [0,1] (1 at centres), neg_mask (H,W) (0 inside
    DontCare, where no negative is learnt), box_target (4,H,W) x1 y1 x2 y2 input px, box_weight (H,W)
    (each object's cells sum to 1; smaller objects win where objects overlap).
    """
    gh, gw = grid_hw
    heat = np.zeros((n_classes, gh, gw), np.float32)
    neg_mask = np.ones((gh, gw), np.float32)
    box_t = np.zeros((4, gh, gw), np.float32)
    box_w = np.zeros((gh, gw), np.float32)
    for x1, y1, x2, y2 in dontcare:
        i0, i1 = int(max(0, math.floor(y1 / STRIDE))), int(min(gh, math.ceil(y2 / STRIDE)))
        j0, j1 = int(max(0, math.floor(x1 / STRIDE))), int(min(gw, math.ceil(x2 / STRIDE)))
        neg_mask[i0:i1, j0:j1] = 0
    ys, xs = np.arange(gh, dtype=np.float32)[:, None], np.arange(gw, dtype=np.float32)[None, :]
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]) if len(boxes) else np.zeros(0)
    for k in np.argsort(-areas):  # large first: smaller objects overwrite the box targets they share
        x1, y1, x2, y2, c = boxes[k]
        bw, bh = (x2 - x1) / STRIDE, (y2 - y1) / STRIDE
        cx, cy = (x1 + x2) / 2 / STRIDE, (y1 + y2) / 2 / STRIDE
        ix, iy = min(gw - 1, max(0, int(cx))), min(gh - 1, max(0, int(cy)))
        sx, sy = max(TTF_ALPHA * bw / 6, 0.35), max(TTF_ALPHA * bh / 6, 0.35)
        g = np.exp(-((xs - ix) ** 2 / (2 * sx * sx) + (ys - iy) ** 2 / (2 * sy * sy)))
        heat[int(c)] = np.maximum(heat[int(c)], g)
        heat[int(c), iy, ix] = 1.0
        # regression cells: the Gaussian's core inside the box
        core = (
            g
            * ((xs + 0.5) * STRIDE >= x1)
            * ((xs + 0.5) * STRIDE <= x2)
            * ((ys + 0.5) * STRIDE >= y1)
            * ((ys + 0.5) * STRIDE <= y2)
        )
        core[iy, ix] = 1.0
        core = np.where(core > 0.05, core, 0)
        core /= core.sum()
        m = core > 0
        box_w[m] = core[m]
        box_t[:, m] = np.array([x1, y1, x2, y2], np.float32)[:, None]
    return heat, neg_mask, box_t, box_w


def focal_loss(logits, target, neg_mask):
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), summed and divided by the number of
    centres. logits, target (B,C,H,W); neg_mask (B,1,H,W)."""
    import torch

    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    pos_loss = torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = torch.log(1 - p) * p**2 * (1 - target) ** 4 * (1 - pos) * neg_mask
    return -(pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def giou_loss(box_raw, box_t, box_w):
    """Weighted GIoU loss of the predicted distances. box_raw (B,4,H,W) raw (distance = 4 exp(raw)),
    box_t (B,4,H,W) target xyxy input px, box_w (B,H,W)."""
    import torch

    b, _, gh, gw = box_raw.shape
    m = box_w > 0
    if not m.any():
        return box_raw.sum() * 0.0
    cx = (torch.arange(gw, dtype=torch.float32) + 0.5) * STRIDE
    cy = (torch.arange(gh, dtype=torch.float32) + 0.5) * STRIDE
    cx, cy = cx[None, None, :].expand(b, gh, gw)[m], cy[None, :, None].expand(b, gh, gw)[m]
    d = STRIDE * torch.exp(box_raw.clamp(max=6.0)).permute(0, 2, 3, 1)[m]  # (P, 4)
    px1, py1, px2, py2 = cx - d[:, 0], cy - d[:, 1], cx + d[:, 2], cy + d[:, 3]
    t = box_t.permute(0, 2, 3, 1)[m]
    tx1, ty1, tx2, ty2 = t.unbind(1)
    iw = (torch.min(px2, tx2) - torch.max(px1, tx1)).clamp(min=0)
    ih = (torch.min(py2, ty2) - torch.max(py1, ty1)).clamp(min=0)
    inter = iw * ih
    union = (px2 - px1) * (py2 - py1) + (tx2 - tx1) * (ty2 - ty1) - inter
    iou = inter / union.clamp(min=1e-6)
    enc = (torch.max(px2, tx2) - torch.min(px1, tx1)) * (torch.max(py2, ty2) - torch.min(py1, ty1))
    giou = iou - (enc - union) / enc.clamp(min=1e-6)
    w = box_w[m]
    return ((1 - giou) * w).sum() / w.sum().clamp(min=1e-6)  # w sums to 1 an object: a mean per object


def make_batch(
    cache: CachedSplit, idx: np.ndarray, cfg: DetConfig, tc: TrainConfig, rng: np.random.Generator
):
    import torch

    imgs, heats, negs, bts, bws = [], [], [], [], []
    for i in idx:
        img, boxes, dc = augment(cache.images[i], cache.boxes[i], cache.dontcare[i], tc, rng)
        grid = (img.shape[0] // STRIDE, img.shape[1] // STRIDE)
        heat, neg, bt, bw = make_targets(boxes, dc, len(cfg.classes), grid)
        imgs.append(img.transpose(2, 0, 1))
        heats.append(heat)
        negs.append(neg[None])
        bts.append(bt)
        bws.append(bw)
    as_t = lambda xs: torch.from_numpy(np.ascontiguousarray(np.stack(xs)))  # noqa: E731
    return as_t(imgs), as_t(heats), as_t(negs), as_t(bts), as_t(bws)


# ----------------------------------------------------------------------------------------------------
# Training, export, card


def train(
    data: Path | list[Path],
    out: Path,
    cfg: DetConfig,
    tc: TrainConfig,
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


def export_onnx(net, cfg: DetConfig, path: Path) -> None:
    """Export to ONNX (legacy TorchScript exporter: needs no onnxscript), fixed input (1,3,h,w)."""
    import torch

    w, h = cfg.input_size
    torch.onnx.export(
        export_module(net),
        torch.zeros(1, 3, h, w),
        str(path),
        dynamo=False,
        input_names=["images"],
        output_names=["output"],
        opset_version=17,
    )


def write_card(path: Path, model_file: str, cfg: DetConfig, score_threshold: float, provenance: dict) -> None:
    import yaml

    card = {
        "name": "frustal_det",
        "model": model_file,
        "decoder": "frustal_dense",
        "input_size": list(cfg.input_size),
        "resize": "letterbox",
        "pad_value": PAD_VALUE,
        "scale": 1.0 / 255.0,
        "mean": [0.0, 0.0, 0.0],
        "swap_rb": True,
        "classes": list(cfg.classes),
        "class_map": {c: c for c in cfg.classes},
        "score_threshold": float(score_threshold),
        "nms_threshold": 0.7,  # the dense decoder's boxes: see proposals/models/README.md
        "max_detections": 100,
        "provenance": provenance,
    }
    path.write_text(yaml.safe_dump(card, sort_keys=False, width=100))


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


# ----------------------------------------------------------------------------------------------------
# Command line


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WxH (e.g. 640x192)") from None
    return w, h


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "data", type=Path, nargs="+", help="KITTI-layout dataset(s) with labels (e.g. made by frustal synth)"
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder (model.pt, ONNX, card)")
    parser.add_argument(
        "--split",
        default="train",
        help="training split of every dataset (default train; 'available': every "
        "complete frame, for a dataset still being generated)",
    )
    parser.add_argument(
        "--classes",
        default="Small Vehicle,Human",
        help="comma-separated paper classes to learn (default 'Small Vehicle,Human')",
    )
    parser.add_argument(
        "--input-size", type=_size, default=(640, 192), help="letterbox WxH (default 640x192)"
    )
    parser.add_argument("--minutes", type=float, default=30.0, help="training time budget (default 30)")
    parser.add_argument("--epochs", type=int, default=1000, help="at most this many epochs (default 1000)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument(
        "--crop-width",
        type=int,
        default=320,
        help="train on random windows this wide, multiple of 32 (default 320; 0: full)",
    )
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--box-weight", type=float, default=5.0, help="GIoU loss weight (default 5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--score-threshold", type=float, default=0.3, help="written into the card")
    parser.add_argument("--init", type=Path, default=None, help="continue from this model.pt")
    parser.add_argument("--export-only", action="store_true", help="skip training: export --init")


def run_from_args(args: argparse.Namespace) -> int:
    import torch

    classes = tuple(c.strip() for c in args.classes.split(",") if c.strip())
    cfg = DetConfig(input_size=tuple(args.input_size), classes=classes)
    tc = TrainConfig(
        minutes=args.minutes,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        threads=args.threads,
        crop_width=args.crop_width or None,
        box_weight=args.box_weight,
    )
    if tc.crop_width is not None and tc.crop_width % 32:
        raise ValueError(f"--crop-width {tc.crop_width}: must be a multiple of 32")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.export_only:
        if args.init is None:
            raise ValueError("--export-only needs --init MODEL.pt")
        net, cfg = load_trained(args.init)
    else:
        train(args.data, args.out, cfg, tc, args.split, args.init)
        net, cfg = load_trained(args.out / "model.pt")
    onnx_path = args.out / "frustal_det.onnx"
    export_onnx(net, cfg, onnx_path)
    state = torch.load(
        args.init if args.export_only else args.out / "model.pt", map_location="cpu", weights_only=False
    )
    provenance = {
        "how": "frustal train-proposer, once per stage below (each stage continues from the previous "
        "model.pt with --init); the synthetic datasets come from `frustal synth ROOT --frames N --seed S`",
        "config": asdict(cfg),
        "stages": state.get("stages", []),
        "torch": str(torch.__version__),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    provenance = json.loads(json.dumps(provenance))  # plain lists / dicts for YAML
    write_card(args.out / "frustal_det.yaml", onnx_path.name, cfg, args.score_threshold, provenance)
    size_mb = onnx_path.stat().st_size / 1e6
    print(f"train-proposer: wrote {onnx_path} ({size_mb:.2f} MB) and {args.out / 'frustal_det.yaml'}")
    return 0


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
            except ValueError:
                return None
    return None
