"""The file: source, `frustal propose` -> file: round trips, and `frustal recall`."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

import kitti
import proposals
from frustal.cli import main
from kitti import PAPER_CLASSES, Boxes2D, Frame
from proposals.filesource import read_rgb_detections
from proposals.recall import HEIGHT_BINS, evaluate_recall


def _frame(fid: str) -> Frame:
    return Frame(fid, np.zeros((375, 1242, 3), np.uint8), np.zeros((0, 4), np.float32), None, None)


RGB_LINES = """\
dataset/KITTI/object/training/image_2/000001.png 2 0.998467 389 181 424 202
dataset/KITTI/object/training/image_2/000001.png 1 0.5 712.4 143.0 810.73 307.92
dataset/KITTI/object/training/image_2/000003.png 3 0.25 1 2 3 4

"""


def test_rgb_detection_reader(tmp_path) -> None:
    p = tmp_path / "rgb_detection_val.txt"
    p.write_text(RGB_LINES)
    src = proposals.get_source(f"file:{p}")
    b = src.propose(_frame("000001"))
    np.testing.assert_allclose(b.xyxy, [[389, 181, 424, 202], [712.4, 143.0, 810.73, 307.92]])
    np.testing.assert_allclose(b.scores, [0.998467, 0.5])
    assert [PAPER_CLASSES[c] for c in b.classes] == ["Small Vehicle", "Human"]
    assert PAPER_CLASSES[src.propose(_frame("000003")).classes[0]] == "Human"  # Cyclist
    assert len(src.propose(_frame("000002"))) == 0  # no line: no detections


@pytest.mark.parametrize(
    ("line", "msg"),
    [
        ("a.png 2 0.9 1 2 3", "7"),
        ("a.png 7 0.9 1 2 3 4", "unknown type id 7"),
        ("a.png 2 x 1 2 3 4", "non-numeric"),
    ],
)
def test_rgb_detection_errors_name_the_line(tmp_path, line, msg) -> None:
    p = tmp_path / "d.txt"
    p.write_text("b.png 2 0.5 1 2 3 4\n" + line + "\n")
    with pytest.raises(kitti.KittiFormatError, match=rf"d.txt:2: .*{msg}"):
        read_rgb_detections(p)


def test_file_source_errors(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="no such file"):
        proposals.get_source(f"file:{tmp_path / 'nope'}")
    with pytest.raises(ValueError, match="needs a path"):
        proposals.get_source("file")
    with pytest.raises(FileNotFoundError, match="no result file"):
        proposals.get_source(f"file:{tmp_path}").propose(_frame("000009"))


def test_propose_gt_then_file_round_trip(kitti_sample, tmp_path) -> None:
    out = tmp_path / "props"
    spec = "gt:jitter=1,seed=3"
    assert main(["propose", str(kitti_sample), "--proposals", spec, "--split", "all", "--out", str(out)]) == 0
    ds = kitti.KittiDataset(kitti_sample)
    ids = ds.ids("all")
    assert sorted(p.stem for p in out.glob("*.txt")) == ids
    gt, back = proposals.get_source(spec), proposals.get_source(f"file:{out}")
    for fid in ids:
        frame = ds.frame(fid)
        a, b = gt.propose(frame), back.propose(frame)
        np.testing.assert_allclose(b.xyxy, a.xyxy, atol=0.005 + 1e-9)  # 2 decimals in the file
        np.testing.assert_array_equal(b.classes, a.classes)
        np.testing.assert_allclose(b.scores, a.scores)
        assert len(kitti.read_labels(out / f"{fid}.txt").score) == len(a)  # 16-field result lines


def test_recall_of_gt_is_one(kitti_sample, tmp_path) -> None:
    js = tmp_path / "recall.json"
    assert main(["recall", str(kitti_sample), "--proposals", "gt", "--split", "all", "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    assert r["iou"] == 0.5 and r["source"] == "gt" and r["n_frames"] == 4
    ds = kitti.KittiDataset(kitti_sample)
    n_objects = sum(len(ds.labels(i)) for i in ds.ids("all"))
    assert r["overall"]["n_gt"] == n_objects == r["overall"]["n_proposals"]
    assert {"Small Vehicle", "Human"} <= set(r["classes"])
    for name, c in r["classes"].items():
        assert c["recall"] == 1.0 and c["recall_same_class"] == 1.0, name
        assert c["precision"] == 1.0 and c["mean_best_iou"] == pytest.approx(1.0)
        assert c["n_gt"] == c["n_proposals"] > 0
        for d in c["by_difficulty"].values():
            assert d["recall"] in (None, 1.0)


def test_recall_counts_misses_and_false_positives(kitti_sample, capsys) -> None:
    ds = kitti.KittiDataset(kitti_sample)
    labels = ds.labels(ds.ids("all")[0])
    gt = labels.box2d
    shifted = gt.copy()
    shifted[0, [0, 2]] += (gt[0, 2] - gt[0, 0]) * 0.6  # IoU 0.25: no longer a match
    boxes = Boxes2D(
        np.vstack([shifted, [[0, 0, 3, 3]]]), np.ones(len(gt) + 1), np.append(labels.paper_class_ids, 0)
    )
    r = evaluate_recall([(labels, boxes)], iou=0.5)
    n = len(gt)
    assert r["overall"]["n_gt"] == n and r["overall"]["recall"] == pytest.approx((n - 1) / n)
    assert r["overall"]["precision"] == pytest.approx((n - 1) / (n + 1))
    empty = evaluate_recall([(labels, Boxes2D.empty())])
    assert empty["overall"]["recall"] == 0.0 and empty["overall"]["precision"] is None
    # the breakdown puts the miss where it is: its KITTI type, its height bin, its occlusion
    t0, h0, o0 = labels.type[0], gt[0, 3] - gt[0, 1], int(labels.occlusion[0])
    c0 = r["classes"][labels.paper_classes[0]]
    hbin = next(b for b, (lo, hi) in HEIGHT_BINS.items() if lo <= h0 < hi)
    same_type = sum(t == t0 for t in labels.type)
    assert r["types"][t0]["n_gt"] == same_type
    assert r["types"][t0]["recall"] == pytest.approx((same_type - 1) / same_type)
    assert c0["by_height"][hbin]["recall"] < 1.0 and c0["by_occlusion"][str(o0)]["recall"] < 1.0
    for c in r["classes"].values():
        assert sum(v["n_gt"] for v in c["by_height"].values()) == c["n_gt"]
        assert sum(v["n_gt"] for v in c["by_occlusion"].values()) <= c["n_gt"]  # occlusion -1 counts nowhere
    assert main(["recall", str(kitti_sample), "--proposals", "gt", "--breakdown"]) == 0
    out = capsys.readouterr().out
    assert "by 2D box height" in out and "Pedestrian" in out


def test_propose_pretrained_end_to_end(kitti_sample, tmp_path) -> None:
    """A constant yolov8-layout ONNX model through `frustal propose`, read back with file:."""
    import torch

    from proposals.dnn import input_transform

    ds = kitti.KittiDataset(kitti_sample)
    fid = ds.ids("all")[0]
    w, h = ds.image_size(fid)
    boxes = np.array([[100.0, 150.0, 300.0, 260.0], [700.0, 120.0, 760.0, 300.0]])
    xyxy = input_transform((w, h), (640, 192), "letterbox").to_input(boxes)
    out = np.zeros((1, 6, 5), np.float32)
    out[0, :2, :2] = ((xyxy[:, :2] + xyxy[:, 2:]) / 2).T
    out[0, 2:4, :2] = (xyxy[:, 2:] - xyxy[:, :2]).T
    out[0, 4, 0], out[0, 5, 1] = 0.9, 0.8

    class Const(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("value", torch.as_tensor(out))

        def forward(self, x):
            return self.value + 0.0 * x.mean()

    torch.onnx.export(Const(), torch.zeros(1, 3, 192, 640), str(tmp_path / "c.onnx"), dynamo=False)
    card = tmp_path / "c.yaml"
    card.write_text(
        yaml.safe_dump(
            {
                "model": "c.onnx",
                "decoder": "yolov8",
                "input_size": [640, 192],
                "resize": "letterbox",
                "scale": 1 / 255,
                "mean": [0, 0, 0],
                "swap_rb": True,
                "classes": ["car", "person"],
                "class_map": {"car": "Small Vehicle", "person": "Human"},
                "score_threshold": 0.3,
                "nms_threshold": 0.5,
            }
        )
    )
    split = tmp_path / "one.txt"
    split.write_text(fid + "\n")
    dest = tmp_path / "props"
    rc = main(
        [
            "propose",
            str(kitti_sample),
            "--proposals",
            f"pretrained:{card}",
            "--split",
            str(split),
            "--out",
            str(dest),
        ]
    )
    assert rc == 0
    b = proposals.get_source(f"file:{dest}").propose(ds.frame(fid))
    np.testing.assert_allclose(b.xyxy, boxes, atol=0.006)
    assert [PAPER_CLASSES[c] for c in b.classes] == ["Small Vehicle", "Human"]
    np.testing.assert_allclose(b.scores, [0.9, 0.8], atol=1e-6)


def test_cli_errors_are_one_line(kitti_sample, tmp_path, capsys) -> None:
    rc = main(["recall", str(kitti_sample), "--proposals", "nope", "--split", "all"])
    assert rc == 1 and "known: " in capsys.readouterr().err
    rc = main(
        [
            "propose",
            str(kitti_sample),
            "--proposals",
            f"pretrained:{tmp_path / 'x.yaml'}",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert rc == 1 and "x.yaml" in capsys.readouterr().err


def test_recall_score_sweep_matches_cards_at_those_thresholds(kitti_sample, tmp_path, capsys) -> None:
    """--sweep-scores: one pass at the lowest threshold gives, at each threshold, what a copy of the card
    set to that threshold gives; the main table stays the card's own."""
    from proposals.dnn import DEFAULT_CARD
    from proposals.recall import source_recall

    card = yaml.safe_load(DEFAULT_CARD.read_text())
    card["model"] = str(DEFAULT_CARD.parent / card["model"])  # the copies live elsewhere
    own = float(card["score_threshold"])
    plain = source_recall(kitti_sample, "pretrained", "all", progress=False)
    swept = source_recall(kitti_sample, "pretrained", "all", progress=False, scores=[0.3, own, 0.05])
    assert {k: v for k, v in swept.items() if k != "sweep"} == plain
    assert [e["score"] for e in swept["sweep"]] == [0.05, own, 0.3]
    for entry in swept["sweep"]:
        card["score_threshold"] = entry["score"]
        path = tmp_path / f"card_{entry['score']}.yaml"
        path.write_text(yaml.safe_dump(card))
        ref = source_recall(kitti_sample, f"pretrained:{path}", "all", progress=False)
        for name, c in entry["classes"].items():
            r = ref["classes"][name]
            assert (c["recall"], c["precision"], c["n_proposals"]) == (
                r["recall"],
                r["precision"],
                r["n_proposals"],
            )
        assert entry["boxes_per_frame"] == ref["overall"]["n_proposals"] / ref["n_frames"]
    n = [e["boxes_per_frame"] for e in swept["sweep"]]
    assert n[0] > n[1] > n[2]  # the sweep really spans thresholds
    assert main(["recall", str(kitti_sample), "--proposals", "pretrained", "--sweep-scores", "0.1,0.2"]) == 0
    assert "by score threshold" in capsys.readouterr().out
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        source_recall(kitti_sample, "gt", "all", progress=False, scores=[1.5])


def test_recall_min_score_is_the_card_at_that_threshold(kitti_sample, tmp_path, capsys) -> None:
    """--min-score T: the main table counts the proposals scored at least T, as a card copy at T does."""
    from proposals.dnn import DEFAULT_CARD
    from proposals.recall import source_recall

    card = yaml.safe_load(DEFAULT_CARD.read_text())
    card["model"] = str(DEFAULT_CARD.parent / card["model"])
    card["score_threshold"] = 0.3
    path = tmp_path / "card_0.3.yaml"
    path.write_text(yaml.safe_dump(card))
    ref = source_recall(kitti_sample, f"pretrained:{path}", "all", progress=False)
    got = source_recall(kitti_sample, "pretrained", "all", progress=False, min_score=0.3)
    plain = source_recall(kitti_sample, "pretrained", "all", progress=False)
    assert got["min_score"] == 0.3 and "min_score" not in plain
    assert got["classes"] == ref["classes"] and got["overall"] == ref["overall"]
    assert got["overall"]["n_proposals"] < plain["overall"]["n_proposals"]
    assert main(["recall", str(kitti_sample), "--proposals", "pretrained", "--min-score", "0.3"]) == 0
    assert "score >= 0.3" in capsys.readouterr().out
