"""KITTI's object metric on cases whose AP is known by hand, and `frustal evaluate`'s input errors.

Most sets hold 80 cars (20 frames x 4): with 80 objects the devkit's 41 score thresholds fall at the
recall steps of 1/40 exactly (thresholds after 1, 2, 4, 6, .., 80 true positives), so the AP is the mean
precision at those steps and can be written down.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from eval.kitti_metric import MetricConfig, evaluate, parse_iou, score_thresholds
from frustal.cli import main as frustal_main
from kitti.box_iou import iou_matrices
from kitti.labels import Labels, write_labels

N_FRAMES, PER_FRAME = 20, 4
RY = 0.3
HWL = (1.5, 1.6, 4.0)


def _objects(
    n: int, types: str | list[str] = "Car", height_px: float = 50.0, score: np.ndarray | None = None
):
    """n boxes side by side 20 m ahead, rotated by RY, 2D boxes 100 px wide and height_px tall."""
    i = np.arange(n)
    left = 100.0 + 150.0 * i
    top = np.full(n, 150.0)
    box2d = np.stack([left, top, left + 100.0, top + height_px], axis=1)
    loc = np.stack([-8.0 + 5.0 * i, np.full(n, 1.6), np.full(n, 20.0)], axis=1)
    types = [types] * n if isinstance(types, str) else types
    return Labels(
        type=np.array(types, dtype=object),
        truncation=np.zeros(n),
        occlusion=np.zeros(n, dtype=np.int64),
        alpha=np.full(n, 0.5),
        box2d=box2d,
        hwl=np.tile(HWL, (n, 1)),
        location=loc,
        rotation_y=np.full(n, RY),
        score=score,
    )


def _with(labels: Labels, **changes) -> Labels:
    fields = {
        f: getattr(labels, f)
        for f in (
            "type",
            "truncation",
            "occlusion",
            "alpha",
            "box2d",
            "hwl",
            "location",
            "rotation_y",
            "score",
            "dontcare",
        )
    }
    fields.update(changes)
    return Labels(**fields)


def _concat(a: Labels, b: Labels) -> Labels:
    def cat(f):
        return np.concatenate([getattr(a, f), getattr(b, f)])

    return Labels(
        *(
            cat(f)
            for f in ("type", "truncation", "occlusion", "alpha", "box2d", "hwl", "location", "rotation_y")
        ),
        score=cat("score"),
        dontcare=a.dontcare,
    )


def _perfect_set() -> tuple[list[Labels], list[Labels]]:
    """20 frames of 4 cars, each detected exactly, scores all distinct (0.5 .. 0.9)."""
    scores = np.linspace(0.9, 0.5, N_FRAMES * PER_FRAME).reshape(N_FRAMES, PER_FRAME)
    gts = [_objects(PER_FRAME) for _ in range(N_FRAMES)]
    dets = [_objects(PER_FRAME, score=scores[f]) for f in range(N_FRAMES)]
    return gts, dets


def _extra_detection(frame_dets: Labels, **changes) -> Labels:
    """frame_dets plus one Car detection scored above every other (1.0), 2D box of 50 px, 3D box far away."""
    extra = _with(
        _objects(1, score=np.array([1.0])),
        box2d=np.array([[1000.0, 20.0, 1100.0, 70.0]]),
        location=np.array([[30.0, 1.6, 60.0]]),
    )
    return _concat(frame_dets, _with(extra, **changes))


def _fp_ap(metric: str) -> float:
    """AP of 80 true positives with one false positive above them all: after k true positives the
    precision is k / (k + 1), which grows with k, so every recall step takes the best precision at a
    higher recall, 80 / 81 (R40 and R11 alike)."""
    return 100.0 * 80 / 81


def _ap(doc, kind="3d", cls="Car", diff="moderate"):
    return doc["classes"][cls][kind][diff]


# --- rotated-box overlap ---------------------------------------------------------------------------


def test_bev_iou_of_a_square_and_its_45_degree_turn_is_one_over_root_two() -> None:
    hwl = np.array([[1.5, 2.0, 2.0]])
    loc = np.array([[3.0, 1.0, 10.0]])
    iou = iou_matrices((hwl, loc, [0.2]), (hwl, loc, [0.2 + math.pi / 4]))[0]
    assert iou[0, 0] == pytest.approx(1 / math.sqrt(2), abs=1e-9)  # octagon (2 sqrt2 - 2) a^2 over the union


@pytest.mark.parametrize("ry", [0.0, 0.3, -1.2, math.pi / 2])
def test_bev_and_3d_iou_of_rotated_boxes_shifted_along_their_length(ry: float) -> None:
    hwl = np.array([[1.5, 1.6, 4.0]])
    loc = np.array([[1.0, 1.6, 15.0]])
    shift = 0.8  # along the box's own length axis (x_rect = cos ry, z_rect = -sin ry)
    moved = loc + shift * np.array([[math.cos(ry), 0.0, -math.sin(ry)]])
    expect = (4.0 - shift) / (4.0 + shift)
    bev, iou3d = iou_matrices((hwl, loc, [ry]), (hwl, moved, [ry]))
    assert bev[0, 0] == pytest.approx(expect, abs=1e-9) and iou3d[0, 0] == pytest.approx(expect, abs=1e-9)
    lifted = loc - np.array([[0.0, 0.3, 0.0]])  # 0.3 m higher (y is down): vertical overlap 1.2 of 1.5 m
    bev, iou3d = iou_matrices((hwl, loc, [ry]), (hwl, lifted, [ry]))
    assert bev[0, 0] == pytest.approx(1.0) and iou3d[0, 0] == pytest.approx(1.2 / 1.8, abs=1e-9)


def test_iou_of_boxes_apart_is_zero_and_shapes_hold() -> None:
    hwl = np.tile([1.5, 1.6, 4.0], (3, 1))
    loc = np.array([[0.0, 1.6, 10.0], [10.0, 1.6, 10.0], [0.0, 5.0, 10.0]])
    iou = iou_matrices((hwl, loc, np.zeros(3)), (hwl[:2], loc[:2], np.zeros(2)))[1]
    assert iou.shape == (3, 2)
    np.testing.assert_allclose(iou, [[1, 0], [0, 1], [0, 0]], atol=1e-12)  # third: 3.4 m lower, no overlap
    assert iou_matrices((hwl, loc, np.zeros(3)), (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)))[
        0
    ].shape == (
        3,
        0,
    )


# --- AP on hand-known sets -------------------------------------------------------------------------


@pytest.mark.parametrize("metric", ["R40", "R11"])
def test_perfect_detections_give_100(metric: str) -> None:
    gts, dets = _perfect_set()
    doc = evaluate(gts, dets, MetricConfig(metric=metric))
    assert doc["metric"] == f"AP_{metric}"
    car = doc["classes"]["Car"]
    for kind in ("2d", "bev", "3d", "aos"):
        assert car[kind] == {
            "easy": pytest.approx(100.0),
            "moderate": pytest.approx(100.0),
            "hard": pytest.approx(100.0),
        }
    assert car["n_gt"] == {"easy": 80, "moderate": 80, "hard": 80}
    assert doc["classes"]["Pedestrian"]["3d"]["easy"] is None  # no pedestrian: undefined, not 0


def test_thresholds_fall_at_recall_steps_of_a_40th() -> None:
    th = score_thresholds(np.arange(80, 0, -1), 80)  # scores 80..1, one per true positive
    assert len(th) == 41
    np.testing.assert_array_equal(th, [80] + [80 - (2 * j - 1) for j in range(1, 41)])


@pytest.mark.parametrize("metric", ["R40", "R11"])
def test_one_false_positive_above_all_true_ones(metric: str) -> None:
    gts, dets = _perfect_set()
    dets[0] = _extra_detection(dets[0])
    doc = evaluate(gts, dets, MetricConfig(metric=metric))
    for kind in ("2d", "bev", "3d"):
        for diff in ("easy", "moderate", "hard"):
            assert _ap(doc, kind, diff=diff) == pytest.approx(_fp_ap(metric), abs=1e-9)


@pytest.mark.parametrize(("metric", "expect"), [("R40", 50.0), ("R11", 600 / 11)])
def test_half_the_objects_found_gives_the_recall_steps_reached(metric: str, expect: float) -> None:
    gts, dets = _perfect_set()
    # the 40 highest-scored detections only (frames 0-9): recall 1/2, precision 1; the thresholds after
    # 1, 2, 4, .., 40 true positives are recall steps 0..20 of 40 (R40: 20 of 40; R11: 0, .1, .., .5)
    dets = dets[:10] + [d[np.zeros(len(d), bool)] for d in dets[10:]]
    doc = evaluate(gts, dets, MetricConfig(metric=metric))
    assert _ap(doc, "3d") == pytest.approx(expect)


def test_one_object_found_gets_the_devkits_coarse_numbers() -> None:
    gts, dets = _perfect_set()
    assert _ap(evaluate(gts[:1], dets[:1]), "3d") == pytest.approx(100 * 3 / 40)  # 4 objects: 4 thresholds
    one = [gts[0][np.array([0])]], [dets[0][np.array([0])]]
    assert _ap(evaluate(*one), "3d") == 0.0
    assert _ap(evaluate(*one, MetricConfig(metric="R11")), "3d") == pytest.approx(100 / 11)


def test_a_second_detection_of_one_object_is_a_false_positive() -> None:
    gts, dets = _perfect_set()
    dup = _with(dets[0][np.array([0])], score=np.array([1.0]))
    dets[0] = _concat(dets[0], dup)  # the same box again, scored above all
    doc = evaluate(gts, dets)
    assert _ap(doc, "3d") == pytest.approx(_fp_ap("R40"), abs=1e-9)


@pytest.mark.parametrize(("iou", "found"), [(0.71, True), (0.69, False)])
def test_rotated_boxes_just_above_and_below_07_in_bev_and_3d(iou: float, found: bool) -> None:
    gts, dets = _perfect_set()
    shift = HWL[2] * (1 - iou) / (1 + iou)  # along the length: IoU (l - s) / (l + s)
    along = shift * np.array([math.cos(RY), 0.0, -math.sin(RY)])
    moved = [_with(d, location=d.location + along) for d in dets]
    doc = evaluate(gts, moved)
    assert _ap(doc, "2d") == pytest.approx(100.0)  # the image boxes are unchanged
    for kind in ("bev", "3d"):
        assert _ap(doc, kind) == pytest.approx(100.0 if found else 0.0)
    # the same overlap from the vertical extent alone: BEV stays perfect, 3D crosses 0.7
    lift = HWL[0] * (1 - iou) / (1 + iou)
    lifted = [_with(d, location=d.location - np.array([0.0, lift, 0.0])) for d in dets]
    doc = evaluate(gts, lifted)
    assert _ap(doc, "bev") == pytest.approx(100.0)
    assert _ap(doc, "3d") == pytest.approx(100.0 if found else 0.0)
    assert evaluate(gts, lifted, MetricConfig(iou={"Car": 0.5}))["classes"]["Car"]["3d"][
        "hard"
    ] == pytest.approx(100.0)


def test_45_degree_turn_is_a_true_positive_at_07() -> None:
    gts = [_with(_objects(PER_FRAME), hwl=np.tile([1.5, 2.0, 2.0], (PER_FRAME, 1))) for _ in range(N_FRAMES)]
    _, dets = _perfect_set()
    dets = [_with(d, hwl=g.hwl, rotation_y=g.rotation_y + math.pi / 4) for d, g in zip(dets, gts)]
    doc = evaluate(gts, dets)
    assert _ap(doc, "bev") == pytest.approx(100.0)  # IoU 0.7071 > 0.7
    assert evaluate(gts, dets, MetricConfig(iou={"Car": 0.71}))["classes"]["Car"]["bev"]["easy"] == 0.0


def test_a_car_detection_on_a_van_neither_counts_nor_is_penalised() -> None:
    gts, dets = _perfect_set()
    van = _with(
        _objects(1, "Van"),
        box2d=np.array([[1000.0, 20.0, 1100.0, 70.0]]),
        location=np.array([[30.0, 1.6, 60.0]]),
    )
    gts[0] = _concat(_with(gts[0], score=np.zeros(PER_FRAME)), _with(van, score=np.zeros(1)))
    dets[0] = _extra_detection(dets[0])  # a Car detection exactly on the Van, scored above all
    doc = evaluate(gts, dets)
    for kind in ("2d", "bev", "3d"):
        assert _ap(doc, kind) == pytest.approx(100.0)
    assert doc["classes"]["Car"]["n_gt"]["easy"] == 80  # the Van is not counted as a car
    # the same object labelled Truck: the detection is now a false positive
    gts[0] = _with(gts[0], type=np.array(["Car"] * PER_FRAME + ["Truck"], dtype=object))
    assert _ap(evaluate(gts, dets), "3d") == pytest.approx(_fp_ap("R40"), abs=1e-9)


def test_a_van_detection_is_not_a_car_detection() -> None:
    gts, dets = _perfect_set()
    dets[0] = _extra_detection(dets[0], type=np.array(["Van"], dtype=object))
    assert _ap(evaluate(gts, dets), "3d") == pytest.approx(100.0)


def test_dontcare_region_removes_the_false_positive_in_2d_only() -> None:
    gts, dets = _perfect_set()
    gts[0] = _with(gts[0], dontcare=np.array([[990.0, 10.0, 1110.0, 80.0]]))  # holds the extra detection
    dets[0] = _extra_detection(dets[0])
    doc = evaluate(gts, dets)
    assert _ap(doc, "2d") == pytest.approx(100.0)
    # DontCare regions have no 3D box: the devkit keeps the false positive in BEV and 3D
    assert _ap(doc, "bev") == pytest.approx(_fp_ap("R40"), abs=1e-9)
    assert _ap(doc, "3d") == pytest.approx(_fp_ap("R40"), abs=1e-9)


def test_detections_shorter_than_the_level_are_ignored() -> None:
    gts, dets = _perfect_set()
    dets[0] = _extra_detection(dets[0], box2d=np.array([[1000.0, 20.0, 1100.0, 40.0]]))  # 20 px: below 25
    doc = evaluate(gts, dets)
    assert [_ap(doc, diff=d) for d in ("easy", "moderate", "hard")] == pytest.approx([100.0] * 3)
    dets[0] = _extra_detection(dets[0][np.arange(PER_FRAME)], box2d=np.array([[1000.0, 20.0, 1100.0, 50.0]]))
    doc = evaluate(gts, dets)  # 30 px: ignored at Easy (40 px), a false positive at Moderate and Hard
    assert _ap(doc, diff="easy") == pytest.approx(100.0)
    assert _ap(doc, diff="moderate") == pytest.approx(_fp_ap("R40"), abs=1e-9)


def test_difficulty_levels_are_cumulative_and_ignore_harder_objects() -> None:
    gts, dets = _perfect_set()
    hard = _with(_objects(1, height_px=30.0), occlusion=np.array([2]), location=np.array([[30.0, 1.6, 60.0]]))
    gts = [_concat(_with(g, score=np.zeros(PER_FRAME)), _with(hard, score=np.zeros(1))) for g in gts]
    doc = evaluate(gts, dets)  # a missed Hard object (30 px, occlusion 2) in every frame
    assert doc["classes"]["Car"]["n_gt"] == {"easy": 80, "moderate": 80, "hard": 100}
    assert _ap(doc, diff="easy") == pytest.approx(100.0)
    assert _ap(doc, diff="moderate") == pytest.approx(100.0)
    assert _ap(doc, diff="hard") == pytest.approx(80.0)  # recall 0.8 at precision 1: 32 of 40 steps


def test_aos_weighs_true_positives_by_orientation() -> None:
    gts, dets = _perfect_set()
    quarter = [_with(d, alpha=d.alpha + math.pi / 2) for d in dets]
    doc = evaluate(gts, quarter)
    assert doc["classes"]["Car"]["aos"]["moderate"] == pytest.approx(50.0)  # (1 + cos 90 deg) / 2
    assert _ap(doc, "2d") == pytest.approx(100.0)
    none = [_with(d, alpha=np.full(len(d), -10.0)) for d in dets]
    assert evaluate(gts, none)["classes"]["Car"]["aos"] is None


# --- the heading error --------------------------------------------------------------------------------


def _heading(doc, cls="Car"):
    return doc["classes"][cls]["heading"]


def _one_frame(det_alpha, gt_alpha=0.5) -> tuple[list[Labels], list[Labels]]:
    """One frame of len(det_alpha) cars, each detected exactly (scores 0.9, 0.8, ..) at det_alpha."""
    n = len(det_alpha)
    gt = _with(_objects(n), alpha=np.full(n, gt_alpha, dtype=np.float64))
    det = _with(_objects(n, score=0.9 - 0.1 * np.arange(n)), alpha=np.asarray(det_alpha, dtype=np.float64))
    return [gt], [det]


def test_perfect_alphas_give_a_zero_heading_error() -> None:
    gts, dets = _perfect_set()
    doc = evaluate(gts, dets)
    assert _heading(doc) == {"median_deg": 0.0, "within_30": 1.0, "flipped": 0.0, "n": 80}
    assert _heading(doc, "Pedestrian") == {"median_deg": None, "within_30": None, "flipped": None, "n": 0}


def test_a_detection_turned_by_pi_is_180_degrees_and_flipped() -> None:
    errs = np.array([0.0, 10.0, 20.0, 40.0, 180.0])  # degrees; median 20, 3 of 5 within 30, 1 flipped
    doc = evaluate(*_one_frame(0.5 + np.radians(errs)))
    assert _heading(doc)["median_deg"] == pytest.approx(20.0)
    assert _heading(doc)["within_30"] == pytest.approx(0.6) and _heading(doc)["flipped"] == pytest.approx(0.2)
    assert _heading(doc)["n"] == 5
    doc = evaluate(*_one_frame([0.5 + math.pi]))
    assert _heading(doc) == {"median_deg": pytest.approx(180.0), "within_30": 0.0, "flipped": 1.0, "n": 1}


def test_the_heading_error_wraps_around_pi() -> None:
    doc = evaluate(*_one_frame([-3.1], gt_alpha=3.1))
    assert _heading(doc)["median_deg"] == pytest.approx(math.degrees(2 * math.pi - 6.2))  # 4.74, not 355
    assert _heading(doc)["within_30"] == 1.0


def test_unmatched_dontcare_and_neighbour_detections_add_no_heading_pair() -> None:
    gts, dets = _perfect_set()
    away = np.array([0.5 + math.pi])  # a flipped alpha: any of these counted would show as flipped
    dets[0] = _extra_detection(dets[0], alpha=away)  # on no object
    gts[1] = _with(gts[1], dontcare=np.array([[990.0, 10.0, 1110.0, 80.0]]))
    dets[1] = _extra_detection(dets[1], alpha=away)  # inside a DontCare region
    van = _with(_objects(1, "Van", score=np.zeros(1)), box2d=np.array([[1000.0, 20.0, 1100.0, 70.0]]))
    gts[2] = _concat(_with(gts[2], score=np.zeros(PER_FRAME)), van)
    dets[2] = _extra_detection(dets[2], alpha=away)  # exactly on the Van
    cut = _with(_objects(1, score=np.zeros(1)), box2d=van.box2d, truncation=np.array([0.8]))
    gts[3] = _concat(_with(gts[3], score=np.zeros(PER_FRAME)), cut)
    dets[3] = _extra_detection(dets[3], alpha=away)  # on a car truncated beyond Hard
    doc = evaluate(gts, dets)
    assert _heading(doc) == {"median_deg": 0.0, "within_30": 1.0, "flipped": 0.0, "n": 80}
    assert doc["classes"]["Car"]["2d"]["moderate"] < 100.0  # the detection on no object is a false positive


def test_heading_pairs_need_2d_iou_above_half_and_take_the_highest_score() -> None:
    gts, dets = _one_frame([0.5 + math.pi, 0.5 + math.pi])
    # 2D IoU (100 - s) / (100 + s): 25 px gives 0.6 (a pair for Car too, below Car's 0.7), 43 px 0.4 (none)
    dets[0] = _with(dets[0], box2d=dets[0].box2d + np.array([[25.0, 0, 25.0, 0], [43.0, 0, 43.0, 0]]))
    assert _heading(evaluate(gts, dets))["n"] == 1
    gts, dets = _one_frame([0.5 + math.pi / 2])  # scored 0.9, 90 degrees off
    dup = _with(dets[0], alpha=np.array([0.5]), score=np.array([0.5]))  # the same box, exact, scored lower
    doc = evaluate(gts, [_concat(dup, dets[0])])  # the lower-scored one first in the file
    assert _heading(doc) == {"median_deg": pytest.approx(90.0), "within_30": 0.0, "flipped": 0.0, "n": 1}


def test_no_orientation_gives_no_heading_entry() -> None:
    from eval.kitti_metric import format_table

    gts, dets = _perfect_set()
    none = [_with(d, alpha=np.full(len(d), -10.0)) for d in dets]
    doc = evaluate(gts, none)
    assert all(res["heading"] is None for res in doc["classes"].values())
    assert "heading error: not measured" in format_table(doc)
    assert "median deg" in format_table(evaluate(gts, dets))


def test_parse_iou_and_config_errors() -> None:
    assert parse_iou("Car=0.5, Cyclist=0.25") == {"Car": 0.5, "Cyclist": 0.25}
    with pytest.raises(ValueError, match="CLASS=VALUE"):
        parse_iou("Car")
    with pytest.raises(ValueError, match="not a number"):
        parse_iou("Car=half")
    with pytest.raises(ValueError, match="Truck"):
        MetricConfig(iou={"Truck": 0.5})
    with pytest.raises(ValueError, match="metric"):
        MetricConfig(metric="R20")


# --- the command line ------------------------------------------------------------------------------


def _write_dataset(root, gts, dets, pred):
    (root / "training" / "label_2").mkdir(parents=True)
    (root / "training" / "velodyne").mkdir(parents=True)
    (root / "training" / "calib").mkdir(parents=True)
    (root / "ImageSets").mkdir()
    pred.mkdir()
    ids = [f"{i:06d}" for i in range(len(gts))]
    for fid, g, d in zip(ids, gts, dets):
        write_labels(root / "training" / "label_2" / f"{fid}.txt", _with(g, score=None))
        (root / "training" / "velodyne" / f"{fid}.bin").write_bytes(b"")
        write_labels(pred / f"{fid}.txt", d)
    (root / "ImageSets" / "val.txt").write_text("".join(i + "\n" for i in ids))
    return ids


def test_cli_prints_the_table_and_writes_the_json(tmp_path, capsys) -> None:
    gts, dets = _perfect_set()
    dets[0] = _extra_detection(dets[0])
    _write_dataset(tmp_path / "data", gts, dets, tmp_path / "pred")
    out = tmp_path / "ap.json"
    base = ["evaluate", str(tmp_path / "pred"), "--data", str(tmp_path / "data"), "--split", "val"]
    rc = frustal_main([*base, "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "AP|R40" in text and "Car" in text and "Cyclist" in text
    doc = json.loads(out.read_text())
    assert doc["metric"] == "AP_R40" and doc["split"] == "val" and doc["n_frames"] == N_FRAMES
    assert set(doc["classes"]) == {"Car", "Pedestrian", "Cyclist"}
    assert set(doc["classes"]["Car"]) >= {"2d", "bev", "3d", "aos", "heading"}
    assert doc["classes"]["Car"]["heading"] == {"median_deg": 0.0, "within_30": 1.0, "flipped": 0.0, "n": 80}
    assert "heading error" in text and "median deg" in text
    # files hold 2 decimals: boxes stay exact, so the hand-known value holds through the files
    assert doc["classes"]["Car"]["3d"]["moderate"] == pytest.approx(_fp_ap("R40"), abs=1e-9)
    rc = frustal_main([*base, "--metric", "R11"])
    assert rc == 0 and f"{_fp_ap('R11'):.2f}" in capsys.readouterr().out


def test_cli_errors_name_file_and_line(tmp_path, capsys) -> None:
    gts, dets = _perfect_set()
    ids = _write_dataset(tmp_path / "data", gts[:3], dets[:3], tmp_path / "pred")
    args = ["evaluate", str(tmp_path / "pred"), "--data", str(tmp_path / "data"), "--split", "val"]
    (tmp_path / "pred" / f"{ids[1]}.txt").write_text("")  # empty: a valid "no detections"
    assert frustal_main(args) == 0
    capsys.readouterr()
    bad = tmp_path / "pred" / f"{ids[2]}.txt"
    lines = bad.read_text().splitlines()
    bad.write_text("\n".join([lines[0], " ".join(lines[1].split()[:-2])] + lines[2:]) + "\n")
    assert frustal_main(args) == 1
    assert f"{bad}:2:" in capsys.readouterr().err  # wrong field count
    bad.write_text(lines[0] + "\n" + lines[1].replace("0.00 0 ", "0.00 x ", 1) + "\n")
    assert frustal_main(args) == 1
    err = capsys.readouterr().err
    assert f"{bad}:2:" in err and "not a number" in err
    bad.write_text(" ".join(lines[0].split()[:-1]) + "\n")  # no score
    assert frustal_main(args) == 1
    assert f"{bad}:1:" in capsys.readouterr().err
    bad.unlink()
    assert frustal_main(args) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "no result file" in err and ids[2] in err
