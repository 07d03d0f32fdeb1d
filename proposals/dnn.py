"""The ``pretrained`` source: any image detector OpenCV's DNN module reads, described by a model card.

Spec: ``pretrained`` (frustal's own detector, ``proposals/models/frustal_det.yaml``) or
``pretrained:CARD.yaml``. A model card is a small YAML file beside the weights:

.. code-block:: yaml

    model: yolov8n.onnx          # weights, relative to the card's folder (ONNX, Caffe, Darknet, TF ...)
    config: null                 # optional second file for cv2.dnn.readNet (prototxt, .cfg, .pbtxt)
    decoder: yolov8              # yolov8 | yolov5 | ssd | frustal | frustal_dense (`DECODERS`)
    input_size: [640, 640]       # network input [w, h] in pixels
    resize: letterbox            # letterbox (aspect kept, centred, padded) | stretch
    scale: 0.00392156862745098   # blob = scale * (pixel - mean)
    mean: [0, 0, 0]
    swap_rb: true                # OpenCV's convention: true if the model wants RGB input
    classes: [person, bicycle, car]       # the model's class names by output index
    class_map: {person: Human, car: Small Vehicle}   # model class -> paper class; others dropped
    score_threshold: 0.25
    nms_threshold: 0.45

Optional keys: ``pad_value`` (letterbox fill, default 114), ``max_detections`` (default 300),
``name`` (shown in tables) and ``provenance`` (free-form mapping: how the weights were made; ignored).
Unknown keys, an unknown decoder or resize mode, a ``class_map`` naming a class the model does not have or
a paper class that does not exist, and a missing or unreadable model file are ValueErrors naming the card.

Decoders (`DECODERS`, a registry: `register_decoder`) turn the network's outputs into boxes in *network
input pixels*; the source then maps them back to the original image through the letterbox/stretch
exactly (x = (x_in - pad_x) / sx), clips them to the image, drops unmapped classes and runs NMS per
paper class with ``cv2.dnn.NMSBoxes``.

- ``yolov8``: one output (1, 4+C, N): rows cx, cy, w, h (input pixels), then C class scores.
- ``yolov5``: one output (1, N, 5+C): cx, cy, w, h, objectness, C class scores (score = obj * cls).
- ``ssd``: one output (1, 1, N, 7): image id, class id (index into ``classes``), score, x1, y1, x2, y2
  as fractions of the input size.
- ``frustal``: frustal's own detector (see `proposals.training`): one output (1, C+4, H, W) on a grid of
  stride input_w/W x input_h/H: C class heatmaps (probabilities, after a sigmoid), then the distances
  l, t, r, b in input pixels from the cell centre to the box sides. Peaks are the cells that are the
  maximum of their 3x3 neighbourhood (CenterNet), so few boxes reach NMS.
- ``frustal_dense``: the same output, but every cell above the score threshold gives a box and NMS
  alone chooses among them. The network regresses a box at every cell near an object's centre (see
  `proposals.training`), and for a partly hidden person the best box is often not at the heatmap's peak:
  on frustal's development sets this finds more objects at a similar number of boxes a frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from core.registry import Registry
from core.resources import package_file
from kitti import PAPER_CLASSES, Boxes2D, Frame
from kitti.structures import clip_xyxy

# frustal's own detector: package data of `proposals` (the card names its ONNX file beside it)
DEFAULT_CARD = package_file("proposals", "models", "frustal_det.yaml")

_REQUIRED = ("model", "decoder", "input_size", "classes", "class_map")
_OPTIONAL = {
    "config": None,
    "resize": "letterbox",
    "scale": 1.0 / 255.0,
    "mean": [0.0, 0.0, 0.0],
    "swap_rb": True,
    "score_threshold": 0.25,
    "nms_threshold": 0.45,
    "pad_value": 114,
    "max_detections": 300,
    "name": None,
    "provenance": None,
}


@dataclass(frozen=True)
class ModelCard:
    """A parsed model card; paths are absolute. input_size is (w, h) pixels."""

    path: Path
    model: Path
    config: Path | None
    decoder: str
    input_size: tuple[int, int]
    resize: str
    scale: float
    mean: tuple[float, float, float]
    swap_rb: bool
    classes: tuple[str, ...]
    class_map: dict[str, str]
    score_threshold: float
    nms_threshold: float
    pad_value: float = 114
    max_detections: int = 300
    name: str | None = None
    provenance: Any = field(default=None, compare=False)

    @property
    def paper_ids(self) -> np.ndarray:
        """(C,) paper-class id of each model class, -1 where unmapped."""
        return np.array(
            [PAPER_CLASSES.index(self.class_map[c]) if c in self.class_map else -1 for c in self.classes],
            dtype=np.int64,
        )


def load_card(path: str | Path) -> ModelCard:
    """Read and check a model card (see the module docstring). Errors name the card and key."""
    path = Path(path).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"model card {path}: no such file")
    try:
        raw = yaml.safe_load(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ValueError(f"model card {path}: not UTF-8 text (byte {e.start})") from None
    except (yaml.YAMLError, RecursionError) as e:
        raise ValueError(f"model card {path}: not valid YAML ({e})") from None
    if not isinstance(raw, dict):
        raise ValueError(f"model card {path}: must be a mapping of keys, got {type(raw).__name__}")

    def bad(key: str, msg: str) -> ValueError:
        return ValueError(f"model card {path}: key {key!r}: {msg}")

    unknown = set(raw) - set(_REQUIRED) - set(_OPTIONAL)
    if unknown:
        known = ", ".join(list(_REQUIRED) + list(_OPTIONAL))
        names = ", ".join(sorted(repr(k) if not isinstance(k, str) else k for k in unknown))
        raise ValueError(f"model card {path}: unknown key(s) {names}; known: {known}")
    for key in _REQUIRED:
        if key not in raw:
            raise bad(key, "missing")
    d = {**_OPTIONAL, **raw}
    if d["decoder"] not in DECODERS:
        raise bad("decoder", f"unknown decoder {d['decoder']!r}; known: {', '.join(DECODERS.names())}")
    if d["resize"] not in ("letterbox", "stretch"):
        raise bad("resize", f"{d['resize']!r} is not 'letterbox' or 'stretch'")
    try:
        w, h = (int(v) for v in d["input_size"])
        assert w > 0 and h > 0
    except (TypeError, ValueError, AssertionError):
        raise bad("input_size", f"must be [w, h] positive integers, got {d['input_size']!r}") from None
    try:
        mean = tuple(float(v) for v in d["mean"])
        if len(mean) == 1:
            mean = mean * 3
        assert len(mean) == 3
        scale = float(d["scale"])
        score_thr, nms_thr = float(d["score_threshold"]), float(d["nms_threshold"])
        pad_value, max_det = float(d["pad_value"]), int(d["max_detections"])
    except (TypeError, ValueError, AssertionError) as e:
        raise ValueError(f"model card {path}: a numeric key has a bad value ({e})") from None
    if not isinstance(d["classes"], list) or not d["classes"]:
        raise bad("classes", "must be a non-empty list of the model's class names")
    classes = tuple(str(c) for c in d["classes"])
    if not isinstance(d["class_map"], dict):
        raise bad("class_map", "must map model class -> paper class")
    class_map = {str(k): str(v) for k, v in d["class_map"].items()}
    for k, v in class_map.items():
        if k not in classes:
            raise bad("class_map", f"model class {k!r} is not in 'classes'")
        if v not in PAPER_CLASSES:
            raise bad("class_map", f"{k!r} -> {v!r}: unknown paper class; known: {', '.join(PAPER_CLASSES)}")
    model = (path.parent / str(d["model"])).resolve()
    if not model.is_file():
        raise FileNotFoundError(f"model card {path}: model file {model} does not exist")
    config = None
    if d["config"]:
        config = (path.parent / str(d["config"])).resolve()
        if not config.is_file():
            raise FileNotFoundError(f"model card {path}: config file {config} does not exist")
    return ModelCard(
        path=path,
        model=model,
        config=config,
        decoder=str(d["decoder"]),
        input_size=(w, h),
        resize=str(d["resize"]),
        scale=scale,
        mean=mean,
        swap_rb=bool(d["swap_rb"]),
        classes=classes,
        class_map=class_map,
        score_threshold=score_thr,
        nms_threshold=nms_thr,
        pad_value=pad_value,
        max_detections=max_det,
        name=d["name"],
        provenance=d["provenance"],
    )


# ----------------------------------------------------------------------------------------------------
# Decoders: outputs -> (xyxy (N,4) input pixels, scores (N,), model class index (N,))

Decoded = tuple[np.ndarray, np.ndarray, np.ndarray]
Decoder = Callable[[list[np.ndarray], ModelCard], Decoded]
DECODERS: Registry[Decoder] = Registry("decoder", same_object_ok=False)


def register_decoder(name: str, fn: Decoder | None = None):
    """Add a decoder ``fn(outputs: list of arrays, card) -> (xyxy, scores, class index)`` (boxes in
    network-input pixels, before the score threshold is applied is fine). Duplicates are a ValueError."""
    return DECODERS.register(name, fn)


def _shape_error(card: ModelCard, what: str, got: tuple[int, ...]) -> ValueError:
    return ValueError(f"model card {card.path}: decoder {card.decoder!r} expects {what}, model gave {got}")


def _cxcywh_to_xyxy(b: np.ndarray) -> np.ndarray:
    return np.concatenate([b[:, :2] - b[:, 2:4] / 2, b[:, :2] + b[:, 2:4] / 2], axis=1)


@register_decoder("yolov8")
def decode_yolov8(outputs: list[np.ndarray], card: ModelCard) -> Decoded:
    out = outputs[0]
    c = len(card.classes)
    if out.ndim != 3 or out.shape[0] != 1 or out.shape[1] != 4 + c:
        raise _shape_error(card, f"(1, 4+{c}, N)", out.shape)
    rows = out[0].T  # (N, 4+C)
    cls = rows[:, 4:].argmax(axis=1)
    scores = rows[np.arange(len(rows)), 4 + cls]
    return _cxcywh_to_xyxy(rows[:, :4]), scores, cls


@register_decoder("yolov5")
def decode_yolov5(outputs: list[np.ndarray], card: ModelCard) -> Decoded:
    out = outputs[0]
    c = len(card.classes)
    if out.ndim != 3 or out.shape[0] != 1 or out.shape[2] != 5 + c:
        raise _shape_error(card, f"(1, N, 5+{c})", out.shape)
    rows = out[0]
    cls = rows[:, 5:].argmax(axis=1)
    scores = rows[:, 4] * rows[np.arange(len(rows)), 5 + cls]
    return _cxcywh_to_xyxy(rows[:, :4]), scores, cls


@register_decoder("ssd")
def decode_ssd(outputs: list[np.ndarray], card: ModelCard) -> Decoded:
    out = outputs[0]
    if out.ndim != 4 or out.shape[:2] != (1, 1) or out.shape[3] != 7:
        raise _shape_error(card, "(1, 1, N, 7)", out.shape)
    rows = out[0, 0]
    cls = rows[:, 1].astype(np.int64)
    ok = (cls >= 0) & (cls < len(card.classes))  # e.g. padding rows with class -1
    w, h = card.input_size
    xyxy = rows[ok, 3:7] * np.array([w, h, w, h], dtype=np.float64)
    return xyxy, rows[ok, 2].astype(np.float64), cls[ok]


def _frustal_boxes(outputs: list[np.ndarray], card: ModelCard, peaks_only: bool) -> Decoded:
    import cv2

    out = outputs[0]
    c = len(card.classes)
    if out.ndim != 4 or out.shape[0] != 1 or out.shape[1] != c + 4:
        raise _shape_error(card, f"(1, {c}+4, H, W)", out.shape)
    heat, ltrb = out[0, :c], out[0, c:]
    gh, gw = heat.shape[1:]
    sx, sy = card.input_size[0] / gw, card.input_size[1] / gh
    kernel = np.ones((3, 3), np.uint8)
    xyxy, scores, classes = [], [], []
    for k in range(c):
        hk = np.ascontiguousarray(heat[k], dtype=np.float32)
        keep = hk >= card.score_threshold
        if peaks_only:
            # a peak is its 3x3 neighbourhood's maximum (CenterNet's max-pool NMS)
            keep &= hk >= cv2.dilate(hk, kernel)
        iy, ix = np.nonzero(keep)
        cx, cy = (ix + 0.5) * sx, (iy + 0.5) * sy
        l, t, r, b = (ltrb[j, iy, ix] for j in range(4))
        xyxy.append(np.stack([cx - l, cy - t, cx + r, cy + b], axis=1))
        scores.append(hk[iy, ix])
        classes.append(np.full(len(iy), k, dtype=np.int64))
    return np.concatenate(xyxy), np.concatenate(scores).astype(np.float64), np.concatenate(classes)


@register_decoder("frustal")
def decode_frustal(outputs: list[np.ndarray], card: ModelCard) -> Decoded:
    """Heatmap peaks (3x3 maxima) above the score threshold, one box each."""
    return _frustal_boxes(outputs, card, peaks_only=True)


@register_decoder("frustal_dense")
def decode_frustal_dense(outputs: list[np.ndarray], card: ModelCard) -> Decoded:
    """Every cell above the score threshold, one box each (NMS chooses)."""
    return _frustal_boxes(outputs, card, peaks_only=False)


# ----------------------------------------------------------------------------------------------------
# Geometry of the input transform


@dataclass(frozen=True)
class InputTransform:
    """Original image pixels -> network input pixels: x_in = x * sx + pad_x, y_in = y * sy + pad_y.
    The resized image covers [pad_x, pad_x + new_w) x [pad_y, pad_y + new_h) of the input."""

    sx: float
    sy: float
    pad_x: int
    pad_y: int
    new_w: int
    new_h: int

    def to_image(self, xyxy_in: np.ndarray) -> np.ndarray:
        """(N,4) input pixels -> (N,4) original image pixels (exact inverse)."""
        xyxy = np.asarray(xyxy_in, dtype=np.float64).reshape(-1, 4).copy()
        xyxy[:, [0, 2]] = (xyxy[:, [0, 2]] - self.pad_x) / self.sx
        xyxy[:, [1, 3]] = (xyxy[:, [1, 3]] - self.pad_y) / self.sy
        return xyxy

    def to_input(self, xyxy: np.ndarray) -> np.ndarray:
        """(N,4) original image pixels -> (N,4) input pixels."""
        out = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4).copy()
        out[:, [0, 2]] = out[:, [0, 2]] * self.sx + self.pad_x
        out[:, [1, 3]] = out[:, [1, 3]] * self.sy + self.pad_y
        return out


def input_transform(image_wh: tuple[int, int], input_wh: tuple[int, int], mode: str) -> InputTransform:
    """The transform of `prepare_input`. letterbox: one scale r = min(W/w, H/h), resized size
    round(w r) x round(h r) (the scales used are the exact ratios new/old), centred with the padding split
    as (W - new_w) // 2 left; stretch: sx = W/w, sy = H/h, no padding."""
    w, h = image_wh
    iw, ih = input_wh
    if mode == "stretch":
        return InputTransform(iw / w, ih / h, 0, 0, iw, ih)
    if mode != "letterbox":
        raise ValueError(f"resize mode {mode!r} is not 'letterbox' or 'stretch'")
    r = min(iw / w, ih / h)
    nw, nh = min(iw, max(1, round(w * r))), min(ih, max(1, round(h * r)))
    return InputTransform(nw / w, nh / h, (iw - nw) // 2, (ih - nh) // 2, nw, nh)


def prepare_input(image: np.ndarray, input_wh: tuple[int, int], mode: str, pad_value: float = 114):
    """(H,W,3) uint8 image -> ((ih, iw, 3) uint8 network-input image, InputTransform). Channel order is
    kept (the caller decides RGB/BGR)."""
    import cv2

    t = input_transform((image.shape[1], image.shape[0]), input_wh, mode)
    resized = cv2.resize(image, (t.new_w, t.new_h), interpolation=cv2.INTER_LINEAR)
    iw, ih = input_wh
    if (t.new_w, t.new_h) == (iw, ih):
        return resized, t
    v = int(round(pad_value))
    out = cv2.copyMakeBorder(
        resized,
        t.pad_y,
        ih - t.new_h - t.pad_y,
        t.pad_x,
        iw - t.new_w - t.pad_x,
        cv2.BORDER_CONSTANT,
        value=(v, v, v),
    )
    return out, t


# ----------------------------------------------------------------------------------------------------
# The source


class DnnSource:
    """A cv2.dnn detector described by a model card. `propose(frame)` -> Boxes2D in image pixels.

    threads: cv2's thread count (None: leave OpenCV's setting alone).
    """

    def __init__(self, card: ModelCard | str | Path, threads: int | None = None) -> None:
        import cv2

        self.card = card if isinstance(card, ModelCard) else load_card(card)
        self.name = f"pretrained:{self.card.name or self.card.path.stem}"
        if threads is not None:
            cv2.setNumThreads(int(threads))
        try:
            self.net = cv2.dnn.readNet(str(self.card.model), str(self.card.config or ""))
        except cv2.error as e:
            msg = str(e).strip().splitlines()[-1] if str(e).strip() else "unknown error"
            raise ValueError(
                f"model card {self.card.path}: cv2.dnn cannot read model {self.card.model} ({msg})"
            ) from None
        if self.net.empty():
            raise ValueError(
                f"model card {self.card.path}: cv2.dnn read an empty network from {self.card.model}"
            )
        self._out_names = self.net.getUnconnectedOutLayersNames()
        self._paper_ids = self.card.paper_ids

    def blob(self, image_rgb: np.ndarray) -> tuple[np.ndarray, InputTransform]:
        """(H,W,3) uint8 RGB -> ((1,3,h,w) float32 blob, InputTransform)."""
        import cv2

        card = self.card
        img, t = prepare_input(image_rgb, card.input_size, card.resize, card.pad_value)
        # OpenCV's convention: blobFromImage expects BGR and swap_rb=True makes RGB. Our image is RGB,
        # so a model wanting RGB gets it as is, one wanting BGR gets the channels reversed.
        if not card.swap_rb:
            img = img[:, :, ::-1]
        # size None: the image's own (OpenCV's stubs allow only a sequence)
        blob = cv2.dnn.blobFromImage(img, card.scale, None, card.mean, swapRB=False, crop=False)  # type: ignore[call-overload]
        return blob, t

    def forward(self, blob: np.ndarray) -> list[np.ndarray]:
        self.net.setInput(blob)
        outs = self.net.forward(self._out_names)
        return [np.asarray(o) for o in outs]

    def propose(self, frame: Frame) -> Boxes2D:
        return self.detect(frame.image)

    def detect(self, image_rgb: np.ndarray) -> Boxes2D:
        """Boxes of one (H,W,3) uint8 RGB image, in its pixels, classes ids into PAPER_CLASSES."""
        blob, t = self.blob(image_rgb)
        xyxy_in, scores, cls = DECODERS.get(self.card.decoder)(self.forward(blob), self.card)
        return postprocess(xyxy_in, scores, cls, t, self.card, image_rgb.shape[1], image_rgb.shape[0])


def postprocess(
    xyxy_in: np.ndarray,
    scores: np.ndarray,
    cls: np.ndarray,
    t: InputTransform,
    card: ModelCard,
    width: int,
    height: int,
) -> Boxes2D:
    """Threshold, map to image pixels, clip, map classes, NMS per paper class (cv2.dnn.NMSBoxes)."""
    import cv2

    paper = card.paper_ids[cls] if len(cls) else np.zeros(0, np.int64)
    keep = (scores >= card.score_threshold) & (paper >= 0)
    xyxy = clip_xyxy(t.to_image(xyxy_in[keep]), width, height)
    scores, paper = scores[keep], paper[keep]
    ok = (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1])
    xyxy, scores, paper = xyxy[ok], scores[ok], paper[ok]
    chosen = []
    for p in np.unique(paper):
        idx = np.nonzero(paper == p)[0]
        xywh = np.concatenate([xyxy[idx, :2], xyxy[idx, 2:] - xyxy[idx, :2]], axis=1)
        kept = cv2.dnn.NMSBoxes(xywh.tolist(), scores[idx].tolist(), card.score_threshold, card.nms_threshold)
        chosen.append(idx[np.asarray(kept, dtype=np.int64).reshape(-1)])
    sel = np.concatenate(chosen) if chosen else np.zeros(0, np.int64)
    sel = sel[np.argsort(-scores[sel], kind="stable")][: card.max_detections]
    return Boxes2D(xyxy[sel], scores[sel], paper[sel])


def make_dnn_source(arg: str | None = None, **kw) -> DnnSource:
    """Factory of ``pretrained[:CARD.yaml]``; kw: ``threads``."""
    card = Path(arg) if arg else DEFAULT_CARD
    if not arg and not card.is_file():
        raise FileNotFoundError(
            f"frustal's default detector card {card} is missing; train it with `frustal train-proposer`"
        )
    unknown = set(kw) - {"threads"}
    if unknown:
        raise ValueError(f"pretrained: unknown option(s) {', '.join(sorted(unknown))}; known: threads")
    return DnnSource(card, **kw)
