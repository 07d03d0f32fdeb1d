"""The cv2.dnn source: model cards, the decoders, exact mapping through letterbox / stretch.

Each test model is a tiny ONNX graph exported by torch whose output is a constant tensor in one
decoder's layout, encoding boxes we know in original-image pixels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from kitti import PAPER_CLASSES
from proposals.dnn import DnnSource, input_transform, load_card, prepare_input

CLASSES = ["person", "bicycle", "car", "dog"]
CLASS_MAP = {"person": "Human", "bicycle": "Human", "car": "Small Vehicle"}  # dog: unmapped -> dropped

# boxes in original-image pixels (image 1242 x 375): class, score, x1 y1 x2 y2
KNOWN = [
    (2, 0.90, 100.0, 150.0, 300.0, 260.0),  # car
    (0, 0.80, 700.5, 120.25, 760.75, 300.0),  # person
    (1, 0.60, 900.0, 170.0, 950.0, 230.0),  # bicycle -> Human as well
]
EXTRA = [
    (2, 0.70, 104.0, 152.0, 302.0, 262.0),  # duplicate car: removed by NMS
    (3, 0.95, 400.0, 100.0, 500.0, 200.0),  # dog: unmapped, dropped
    (2, 0.10, 500.0, 200.0, 600.0, 300.0),  # below score threshold
]


class Const(torch.nn.Module):
    def __init__(self, value: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("value", torch.as_tensor(value, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # depends on the input so that the graph has one; adds exactly 0
        return self.value + 0.0 * x.mean()


def _export(tmp_path: Path, value: np.ndarray, input_wh: tuple[int, int], name: str = "m") -> Path:
    path = tmp_path / f"{name}.onnx"
    torch.onnx.export(
        Const(value),
        torch.zeros(1, 3, input_wh[1], input_wh[0]),
        str(path),
        dynamo=False,
        input_names=["images"],
        output_names=["out"],
        opset_version=17,
    )
    return path


def _card(tmp_path: Path, model: Path, decoder: str, input_wh, resize: str, **extra) -> Path:
    d = {
        "model": model.name,
        "decoder": decoder,
        "input_size": list(input_wh),
        "resize": resize,
        "scale": 1 / 255,
        "mean": [0, 0, 0],
        "swap_rb": True,
        "classes": CLASSES,
        "class_map": CLASS_MAP,
        "score_threshold": 0.25,
        "nms_threshold": 0.45,
        **extra,
    }
    p = tmp_path / f"{model.stem}.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def _in_input(rows, image_wh, input_wh, resize) -> np.ndarray:
    t = input_transform(image_wh, input_wh, resize)
    return t.to_input(np.array([r[2:] for r in rows]))


def _layout(decoder: str, rows, image_wh, input_wh, resize) -> np.ndarray:
    """Encode rows (class, score, xyxy image px) as the decoder's raw output."""
    xyxy = _in_input(rows, image_wh, input_wh, resize)
    c = len(CLASSES)
    cxcywh = np.concatenate([(xyxy[:, :2] + xyxy[:, 2:]) / 2, xyxy[:, 2:] - xyxy[:, :2]], axis=1)
    if decoder == "yolov8":
        out = np.zeros((1, 4 + c, len(rows) + 3))  # + 3 empty anchors (scores 0)
        for i, r in enumerate(rows):
            out[0, :4, i] = cxcywh[i]
            out[0, 4 + r[0], i] = r[1]
        return out
    if decoder == "yolov5":
        out = np.zeros((1, len(rows) + 3, 5 + c))
        for i, r in enumerate(rows):
            out[0, i, :4] = cxcywh[i]
            out[0, i, 4] = 0.95  # objectness
            out[0, i, 5 + r[0]] = r[1] / 0.95  # obj * cls = the intended score
        return out
    if decoder == "ssd":
        out = np.zeros((1, 1, len(rows) + 2, 7))
        out[0, 0, len(rows) :, 1] = -1  # padding rows
        w, h = input_wh
        for i, r in enumerate(rows):
            out[0, 0, i] = [0, r[0], r[1], *(xyxy[i] / [w, h, w, h])]
        return out
    raise AssertionError(decoder)


def _check(boxes, rows) -> None:
    order = np.argsort(-boxes.scores)
    exp = sorted(rows, key=lambda r: -r[1])
    assert len(boxes) == len(exp), boxes
    np.testing.assert_allclose(boxes.xyxy[order], [r[2:] for r in exp], atol=2e-3)
    np.testing.assert_allclose(boxes.scores[order], [r[1] for r in exp], atol=1e-5)
    names = [PAPER_CLASSES[c] for c in boxes.classes[order]]
    assert names == [CLASS_MAP[CLASSES[r[0]]] for r in exp]


@pytest.mark.parametrize("decoder", ["yolov8", "yolov5", "ssd"])
@pytest.mark.parametrize(
    ("resize", "input_wh"), [("letterbox", (640, 192)), ("letterbox", (320, 320)), ("stretch", (416, 160))]
)
def test_decoders_map_boxes_back_exactly(tmp_path, decoder, resize, input_wh) -> None:
    image_wh = (1242, 375)
    model = _export(tmp_path, _layout(decoder, KNOWN + EXTRA, image_wh, input_wh, resize), input_wh)
    src = DnnSource(_card(tmp_path, model, decoder, input_wh, resize))
    boxes = src.detect(np.zeros((image_wh[1], image_wh[0], 3), np.uint8))
    _check(boxes, KNOWN)


def test_letterbox_geometry() -> None:
    t = input_transform((1242, 375), (640, 192), "letterbox")
    assert (t.new_w, t.new_h, t.pad_x, t.pad_y) == (636, 192, 2, 0)
    t = input_transform((400, 400), (640, 192), "letterbox")
    assert (t.new_w, t.new_h, t.pad_x, t.pad_y) == (192, 192, 224, 0)
    b = np.array([[1.5, 2.5, 300.25, 399.0]])
    np.testing.assert_allclose(t.to_image(t.to_input(b)), b)
    img = np.full((400, 400, 3), 7, np.uint8)
    out, t2 = prepare_input(img, (640, 192), "letterbox", pad_value=114)
    assert out.shape == (192, 640, 3) and t2 == t
    assert (out[:, :224] == 114).all() and (out[:, 224:416] == 7).all() and (out[:, 416:] == 114).all()


def test_frustal_decoder_peaks(tmp_path) -> None:
    """frustal layout: (1, C+4, H, W) heatmaps then l,t,r,b distances from the cell centre."""
    input_wh, image_wh = (640, 192), (1242, 375)
    c, gh, gw = len(CLASSES), 48, 160  # stride 4
    out = np.zeros((1, c + 4, gh, gw))
    t = input_transform(image_wh, input_wh, "letterbox")
    expected = []
    for (cls, score, *box), (iy, ix) in zip(KNOWN, [(20, 30), (25, 100), (30, 140)]):
        cx, cy = (ix + 0.5) * 4, (iy + 0.5) * 4
        b = t.to_input(np.array([box]))[0]
        out[0, cls, iy, ix] = score
        out[0, cls, iy, ix + 1] = score * 0.9  # a neighbour: not a peak
        out[0, c:, iy, ix] = [cx - b[0], cy - b[1], b[2] - cx, b[3] - cy]
        expected.append((cls, score, *box))
    out[0, 3, 5, 5] = 0.99  # dog: unmapped
    model = _export(tmp_path, out, input_wh)
    src = DnnSource(_card(tmp_path, model, "frustal", input_wh, "letterbox"))
    _check(src.detect(np.zeros((image_wh[1], image_wh[0], 3), np.uint8)), expected)


@pytest.mark.parametrize("decoder", ["frustal", "frustal_dense"])
def test_frustal_dense_decoder_keeps_off_peak_boxes(tmp_path, decoder) -> None:
    """A person's peak cell regresses a poor box; a weaker neighbour regresses a different one. The
    peak decoder keeps only the peak's box; the dense one keeps both (their IoU is under the NMS
    threshold) and drops a third cell whose box duplicates the peak's."""
    input_wh, image_wh = (640, 192), (1242, 375)
    c, gh, gw = len(CLASSES), 48, 160
    t = input_transform(image_wh, input_wh, "letterbox")
    iy, ix = 25, 100
    cells = [  # (dy, dx, score, box in image px)
        (0, 0, 0.8, (700.0, 150.0, 760.0, 230.0)),  # the peak: the visible upper body
        (1, 0, 0.6, (700.0, 150.0, 760.0, 300.0)),  # the whole (amodal) person: IoU 0.53 with the peak
        (0, 1, 0.5, (702.0, 151.0, 761.0, 231.0)),  # a duplicate of the peak's box: NMS removes it
    ]
    out = np.zeros((1, c + 4, gh, gw))
    for dy, dx, score, box in cells:
        y, x = iy + dy, ix + dx
        cx, cy = (x + 0.5) * 4, (y + 0.5) * 4
        b = t.to_input(np.array([box]))[0]
        out[0, 0, y, x] = score  # person
        out[0, c:, y, x] = [cx - b[0], cy - b[1], b[2] - cx, b[3] - cy]
    model = _export(tmp_path, out, input_wh)
    src = DnnSource(_card(tmp_path, model, decoder, input_wh, "letterbox", nms_threshold=0.6))
    got = src.detect(np.zeros((image_wh[1], image_wh[0], 3), np.uint8))
    expected = [(0, *cells[0][2:3], *cells[0][3])]
    if decoder == "frustal_dense":
        expected.append((0, *cells[1][2:3], *cells[1][3]))
    _check(got, expected)


def test_blob_channels_scale_and_mean(tmp_path) -> None:
    model = _export(tmp_path, _layout("yolov8", KNOWN, (64, 32), (64, 32), "stretch"), (64, 32))
    img = np.zeros((32, 64, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = 10, 20, 30  # RGB
    rgb = DnnSource(_card(tmp_path, model, "yolov8", (64, 32), "stretch", mean=[1, 2, 3], scale=0.5))
    blob, _ = rgb.blob(img)
    assert blob.shape == (1, 3, 32, 64)
    np.testing.assert_allclose(blob[0, :, 0, 0], [4.5, 9, 13.5])
    bgr = DnnSource(_card(tmp_path, model, "yolov8", (64, 32), "stretch", swap_rb=False))
    np.testing.assert_allclose(bgr.blob(img)[0][0, :, 0, 0], np.array([30, 20, 10]) / 255, rtol=1e-6)


def test_card_errors(tmp_path) -> None:
    model = _export(tmp_path, _layout("yolov8", KNOWN, (64, 32), (64, 32), "stretch"), (64, 32))

    base = yaml.safe_load(_card(tmp_path, model, "yolov8", (64, 32), "stretch").read_text())

    def card(**kw) -> Path:
        p = tmp_path / "card.yaml"
        p.write_text(yaml.safe_dump({**base, **kw}))
        return p

    with pytest.raises(ValueError, match="unknown key.*colour"):
        load_card(card(colour=1))
    with pytest.raises(ValueError, match="decoder.*unknown decoder 'yolov99'"):
        load_card(card(decoder="yolov99"))
    with pytest.raises(ValueError, match="unknown paper class"):
        load_card(card(class_map={"car": "Vehicle"}))
    with pytest.raises(ValueError, match="'plane' is not in 'classes'"):
        load_card(card(class_map={"plane": "Misc"}))
    with pytest.raises(ValueError, match="resize"):
        load_card(card(resize="crop"))
    with pytest.raises(ValueError, match="input_size"):
        load_card(card(input_size=[64]))
    with pytest.raises(FileNotFoundError, match="missing.onnx does not exist"):
        load_card(card(model="missing.onnx"))
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(b"this is not a protobuf" * 10)
    with pytest.raises(ValueError, match="cannot read model|empty network"):
        DnnSource(card(model="corrupt.onnx"))
    p = tmp_path / "broken.yaml"
    p.write_text("model: [unclosed")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_card(p)
    p.write_text(yaml.safe_dump({"decoder": "yolov8"}))
    with pytest.raises(ValueError, match="'model': missing"):
        load_card(p)


def test_wrong_output_layout_is_a_clear_error(tmp_path) -> None:
    model = _export(tmp_path, np.zeros((1, 7, 5)), (64, 32))  # not 4 + 4 classes rows
    src = DnnSource(_card(tmp_path, model, "yolov8", (64, 32), "stretch"))
    with pytest.raises(ValueError, match=r"expects \(1, 4\+4, N\)"):
        src.detect(np.zeros((32, 64, 3), np.uint8))


def test_default_detector_card_and_model(kitti_sample) -> None:
    """The committed default (`pretrained`): card valid, ONNX <= 10 MB, runs on a real frame."""
    import kitti
    import proposals
    from proposals.dnn import DEFAULT_CARD

    card = load_card(DEFAULT_CARD)
    assert card.decoder == "frustal_dense" and {"Small Vehicle", "Human"} <= set(card.class_map.values())
    assert card.model.stat().st_size <= 10e6
    assert card.provenance["stages"], "the card records how the weights were made"
    ds = kitti.KittiDataset(kitti_sample)
    frame = ds.frame(ds.ids("all")[0])
    boxes = proposals.get_source("pretrained").propose(frame)
    w, h = frame.image_size
    assert len(boxes) <= card.max_detections
    assert (boxes.xyxy[:, [0, 2]] <= w).all() and (boxes.xyxy[:, [1, 3]] <= h).all()
    assert (boxes.scores >= card.score_threshold).all()
    assert set(boxes.classes.tolist()) <= {PAPER_CLASSES.index(c) for c in card.class_map.values()}


def test_a_card_whose_key_is_not_text_is_refused_naming_it(tmp_path):
    """YAML reads `?` as a mapping with one null key (found by the fuzz run): a refusal naming the card."""
    from proposals.dnn import load_card

    card = tmp_path / "card.yaml"
    card.write_text("?")
    with pytest.raises(ValueError, match=r"card\.yaml: unknown key\(s\) None"):
        load_card(card)
