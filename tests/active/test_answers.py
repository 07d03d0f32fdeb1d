"""The one answer check (`answer_from_kitti`) that the labelling page and the file flow share."""

from __future__ import annotations

import numpy as np
import pytest

from active.annotators import BACKGROUND_ANSWER, answer_from_kitti, read_answers
from frustum.build import PRETRAINED_CLASSES
from frustum.store import SampleStore, empty_table
from kitti import Calibration
from kitti.classes import MEAN_LWH, size_range

NORM = {"w_max": 3.0, "l_max": 20.0, "h_max": 4.0, "d_max": 80.0, "depth_max": 80.0}


def _pool(n: int = 4, classes=PRETRAINED_CLASSES) -> SampleStore:
    table = empty_table(n)
    table["frame_id"] = "000007"
    meta = {"class_names": list(classes), "normalisers": NORM, "size": 4}
    return SampleStore(np.zeros((n, 2, 4, 4)), np.zeros((n, 4)), np.full(n, -1), table, meta)


def _calib() -> Calibration:
    # camera x = -velo y, camera y = -velo z, camera z = velo x, no offset
    P2 = np.array([[100.0, 0, 200, 0], [0, 100, 150, 0], [0, 0, 1, 0]])
    Tr = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]])
    return Calibration(P2=P2, R0_rect=np.eye(3), Tr_velo_to_cam=Tr)


def line(kind: str = "Car", h=1.5, w=1.6, l=3.9, x=0.0, y=1.5, z=20.0) -> str:  # noqa: E741
    return f"{kind} 0.00 0 -1.57 100.0 50.0 190.0 140.0 {h} {w} {l} {x} {y} {z} 0.0"


def test_an_object_line_gives_class_and_target() -> None:
    pool, calib = _pool(), _calib()
    a = answer_from_kitti(line(), 2, pool, PRETRAINED_CLASSES, "Background", calib)
    d = np.hypot(20.0, 0.75)  # the centre is h/2 above the bottom centre: velodyne (20, 0, -0.75)
    assert a.samples.tolist() == [2] and a.labels.tolist() == [0]  # Car -> Small Vehicle
    np.testing.assert_allclose(a.sizes_m, [[1.6, 3.9, 1.5, d]])
    np.testing.assert_allclose(a.targets, [[1.6 / 3, 3.9 / 20, 1.5 / 4, d / 80]], rtol=1e-6)
    assert a.targets.dtype == np.float32
    ped = answer_from_kitti(line("Cyclist", 1.7, 0.6, 1.8) + " 0.93", 0, pool, PRETRAINED_CLASSES, 2, calib)
    assert ped.labels.tolist() == [1]  # Human; a 16th field (score) is allowed
    # the second setting's other classes count as Background, as in its stores
    tr = answer_from_kitti(line("Truck", 3.2, 2.5, 10.0), 1, pool, PRETRAINED_CLASSES, 2, calib)
    assert tr.labels.tolist() == [2] and not tr.targets.any()


DONTCARE = "DontCare -1 -1 -10 1 2 3 4 -1 -1 -1 -1000 -1000 -1000 -10"


@pytest.mark.parametrize("text", [BACKGROUND_ANSWER, DONTCARE])
def test_background_is_an_answer(text: str) -> None:
    a = answer_from_kitti(text, 3, _pool(), PRETRAINED_CLASSES, "Background", None)
    assert a.labels.tolist() == [2] and not a.targets.any() and a.samples.tolist() == [3]
    perfect = ("Small Vehicle", "Human", "Truck", "Tram", "Misc")
    with pytest.raises(ValueError, match="this run has no Background class"):
        answer_from_kitti(text, 3, _pool(classes=perfect), perfect, None, None)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (line("Spaceship"), "unknown type 'Spaceship'"),
        (line(h=0.0), "sizes must be positive"),
        (line(w=-1.0), "sizes must be positive"),
        (line(h=150.0), "height 150.00 m is not plausible for Car"),  # centimetres
        (line("Pedestrian", 1.7, 0.6, 4.0), "length 4.00 m is not plausible for Pedestrian"),
        (line(z=400.0), "outside (0, 120] m"),
        ("Car 0 0 1.5 2", "has 15 fields (16 with a score), this one 5"),
        (line().replace("1.6", "wide"), "not a number"),
        (line().replace("1.6", "nan"), "not a finite number"),
        ("", "empty"),
    ],
)
def test_bad_answers_are_refused_in_words(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        answer_from_kitti(text, 0, _pool(), PRETRAINED_CLASSES, "Background", _calib())


def test_sample_and_calibration_are_required() -> None:
    with pytest.raises(ValueError, match="sample 4 is not in the pool"):
        answer_from_kitti(line(), 4, _pool(), PRETRAINED_CLASSES, 2, _calib())
    with pytest.raises(ValueError, match="calibration"):
        answer_from_kitti(line(), 0, _pool(), PRETRAINED_CLASSES, 2, None)


def test_size_ranges_hold_the_means_and_union_the_paper_classes() -> None:
    for t, lwh in MEAN_LWH.items():
        r = size_range(t)
        assert (r[:, 0] < lwh).all() and (np.array(lwh) < r[:, 1]).all()
    sv = size_range("Small Vehicle")
    assert sv[0, 0] == pytest.approx(size_range("Car")[0, 0])
    assert sv[0, 1] == pytest.approx(size_range("Van")[0, 1])
    with pytest.raises(ValueError, match="no size range for 'Boat'"):
        size_range("Boat")


def test_the_file_flow_reads_a_folder_of_label_files_with_the_same_checks(tmp_path) -> None:
    from kitti import write_calib

    data = tmp_path / "data"
    (data / "training" / "calib").mkdir(parents=True)
    (data / "training" / "velodyne").mkdir()
    write_calib(data / "training" / "calib" / "000007.txt", _calib())
    pool = _pool()
    folder = tmp_path / "labels"
    folder.mkdir()
    (folder / "0.txt").write_text(line() + "\n")
    (folder / "2.txt").write_text(DONTCARE + "\n")
    a = read_answers(folder, np.array([0, 2]), pool, PRETRAINED_CLASSES, 2, data_root=data)
    assert a.samples.tolist() == [0, 2] and a.labels.tolist() == [0, 2]
    np.testing.assert_allclose(a.sizes_m[0], [1.6, 3.9, 1.5, np.hypot(20.0, 0.75)])
    (folder / "2.txt").write_text(line(l=39.0) + "\n")
    with pytest.raises(ValueError, match=r"2\.txt: line 1: Car box .* length 39\.00 m is not plausible"):
        read_answers(folder, np.array([0, 2]), pool, PRETRAINED_CLASSES, 2, data_root=data)
    (folder / "2.txt").write_text(line() + "\n" + line() + "\n")
    with pytest.raises(ValueError, match="holds one line, this one 2"):
        read_answers(folder, np.array([0, 2]), pool, PRETRAINED_CLASSES, 2, data_root=data)
    (folder / "2.txt").unlink()
    with pytest.raises(ValueError, match=r"1 sample\(s\) of the batch not answered: \[2\]"):
        read_answers(folder, np.array([0, 2]), pool, PRETRAINED_CLASSES, 2, data_root=data)


def test_a_template_line_sits_on_the_proposal_ray_and_passes_the_check() -> None:
    from active.annotators import label_template, location_on_ray

    calib = _calib()
    loc = location_on_ray(calib, 150.0, 95.0, 20.5, 1.5)
    centre = loc - [0.0, 0.75, 0.0]
    assert np.linalg.norm(calib.rect_to_velo(centre[None])[0][:3]) == pytest.approx(20.5)
    uv, _ = calib.rect_to_image(centre[None])
    np.testing.assert_allclose(uv[0], [150.0, 95.0], atol=1e-9)
    pool = _pool()
    # a box a little below the horizon (v 160, the principal point's row 150): on the ground at 20 m
    pool.table["x1"], pool.table["y1"], pool.table["x2"], pool.table["y2"] = 100.0, 140.0, 200.0, 180.0
    line = label_template(pool, 1, calib)  # no frustum points: 20 m on the ray through (150, 160)
    a = answer_from_kitti(line, 1, pool, PRETRAINED_CLASSES, 2, calib)
    assert line.startswith("Car ") and a.labels.tolist() == [0]
    assert a.sizes_m[0, 3] == pytest.approx(20.0, abs=0.02)  # 2-decimal rounding of the location
