"""The oracle source ``gt``: the labelled boxes of a frame, optionally jittered.

Spec: ``gt`` or ``gt:OPTION=VALUE,...`` with options

- ``jitter``: frustum-pointnets-style box jitter. ``0``/``off`` (default) none; ``1``/``on``/``true`` the
  frustum-pointnets amount 0.1; a fraction ``f`` in (0, 1) the amount itself. With amount f each box's
  centre moves by U(-f, f) x its width / height and its width and height are scaled by U(1-f, 1+f)
  (f = 0.1: centre +-10 % of w/h, w and h x 0.9-1.1). Jittered boxes are clipped to the image.
- ``seed``: integer seed of the jitter (default 0). The draw of a frame depends only on the seed and
  the frame id, so results do not depend on the order frames are visited in.
- ``min_height``: drop objects whose *labelled* box is lower than this many pixels (default 0).

E.g. ``gt:jitter=1,seed=3,min_height=25``. Boxes: every labelled object (DontCare excluded), score 1,
class ids into `kitti.PAPER_CLASSES`, xyxy in image_2 pixels.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from kitti import Boxes2D, Frame
from kitti.structures import clip_xyxy
from proposals.base import parse_options

FRUSTUM_POINTNETS_JITTER = 0.1


@dataclass(frozen=True)
class GroundTruthSource:
    """Labelled boxes as proposals. jitter: amount f (0 = none); seed; min_height in pixels."""

    jitter: float = 0.0
    seed: int = 0
    min_height: float = 0.0
    name: str = "gt"

    def __post_init__(self) -> None:
        if not 0.0 <= self.jitter < 1.0:
            raise ValueError(f"gt: jitter must be in [0, 1), got {self.jitter}")
        if self.min_height < 0:
            raise ValueError(f"gt: min_height must be >= 0, got {self.min_height}")

    def propose(self, frame: Frame) -> Boxes2D:
        if frame.labels is None:
            raise ValueError(
                f"frame {frame.id}: the 'gt' proposal source needs labels (label_2), and this frame has none"
            )
        labels = frame.labels
        xyxy = labels.box2d.copy()
        keep = (xyxy[:, 3] - xyxy[:, 1]) >= self.min_height
        xyxy = xyxy[keep]
        classes = labels.paper_class_ids[keep]
        if self.jitter > 0 and len(xyxy):
            rng = np.random.default_rng([self.seed, zlib.crc32(frame.id.encode())])
            xyxy = jitter_boxes(xyxy, self.jitter, rng)
            xyxy = clip_xyxy(xyxy, *frame.image_size)
        return Boxes2D(xyxy, np.ones(len(xyxy)), classes)


def jitter_boxes(xyxy: np.ndarray, amount: float, rng: np.random.Generator) -> np.ndarray:
    """(N,4) xyxy -> (N,4) jittered: centre + U(-a, a) * (w, h), size * U(1-a, 1+a), per box and axis."""
    xyxy = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    wh = xyxy[:, 2:] - xyxy[:, :2]
    c = (xyxy[:, :2] + xyxy[:, 2:]) / 2 + rng.uniform(-amount, amount, size=wh.shape) * wh
    wh = wh * rng.uniform(1 - amount, 1 + amount, size=wh.shape)
    return np.concatenate([c - wh / 2, c + wh / 2], axis=1)


def _parse_jitter(value: str) -> float:
    v = value.strip().lower()
    if v in ("1", "on", "true", "yes"):
        return FRUSTUM_POINTNETS_JITTER
    if v in ("0", "off", "false", "no", ""):
        return 0.0
    try:
        f = float(v)
    except ValueError:
        raise ValueError(f"gt: jitter={value!r} is neither on/off nor a fraction in (0, 1)") from None
    if not 0.0 <= f < 1.0:
        raise ValueError(f"gt: jitter={value!r}: a fraction must be in [0, 1) (use 1/on for 0.1)")
    return f


def make_gt_source(arg: str | None = None, **kw) -> GroundTruthSource:
    """Factory of ``gt[:jitter=..,seed=..,min_height=..]``; kw (same names) override the spec."""
    opts: dict[str, str | float] = dict(parse_options(arg, f"gt:{arg}"))
    opts.update(kw)
    unknown = set(opts) - {"jitter", "seed", "min_height"}
    if unknown:
        names = ", ".join(sorted(unknown))
        raise ValueError(f"gt: unknown option(s) {names}; known: jitter, seed, min_height")
    try:
        jitter = opts.get("jitter", 0.0)
        jitter = _parse_jitter(jitter) if isinstance(jitter, str) else float(jitter)
        return GroundTruthSource(
            jitter=jitter, seed=int(opts.get("seed", 0)), min_height=float(opts.get("min_height", 0.0))
        )
    except (TypeError, ValueError) as e:
        if str(e).startswith("gt:"):
            raise
        raise ValueError(f"gt: bad option value ({e})") from None
