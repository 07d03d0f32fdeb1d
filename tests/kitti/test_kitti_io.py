"""The KITTI data layer on the real sample frames and on files written here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import kitti
from kitti import (
    Calibration,
    KittiDataset,
    KittiFormatError,
    Labels,
    read_calib,
    read_labels,
    read_velodyne,
    write_calib,
    write_labels,
    write_velodyne,
)
from kitti.image import read_image, write_image


def test_real_frame_sizes_are_read_from_the_image(kitti_sample: Path) -> None:
    ds = KittiDataset(kitti_sample)
    assert ds.all_ids == ["000000", "000001", "000002", "000003"]
    assert ds.image_size("000000") == (1224, 370)
    assert ds.frame("000000").image.shape == (370, 1224, 3)
    assert ds.image_size("000001") == (1242, 375)


def test_real_labels_classes_and_difficulty(kitti_sample: Path) -> None:
    ds = KittiDataset(kitti_sample)
    l1 = ds.labels("000001")
    assert list(l1.type) == ["Truck", "Car", "Cyclist"]
    assert list(l1.paper_classes) == ["Truck", "Small Vehicle", "Human"]
    assert len(l1.dontcare) == 4
    # Truck: 32.9 px high, occ 0 -> Moderate; the Car is 21.6 px high -> ignored; Cyclist occ 3 -> ignored
    assert list(l1.difficulty) == [1, -1, -1]
    assert list(ds.labels("000000").difficulty) == [0]


def test_real_boxes_project_onto_their_2d_boxes(kitti_sample: Path) -> None:
    ds = KittiDataset(kitti_sample)
    for fid in ds.all_ids:
        f = ds.frame(fid)
        corners = f.labels.corners_rect()
        w, h = f.image_size
        for i in range(len(f.labels)):
            uv, depth = f.calib.rect_to_image(corners[i])
            assert (depth > 0).all()
            proj = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
            proj = np.clip(proj, [0, 0, 0, 0], [w - 1, h - 1, w - 1, h - 1])
            # Pedestrians' 2D boxes are drawn tighter than their 3D box's projection (arms, stride).
            tol = 12.0 if f.labels.type[i] == "Pedestrian" else 4.0
            assert np.abs(proj - f.labels.box2d[i]).max() < tol, (fid, f.labels.type[i], proj)


def test_every_real_3d_box_holds_lidar_points(kitti_sample: Path) -> None:
    ds = KittiDataset(kitti_sample)
    for fid in ds.all_ids:
        f = ds.frame(fid)
        rect = f.calib.velo_to_rect(f.points)
        L = f.labels
        for i in range(len(L)):
            # into the object frame: translate to the bottom centre, rotate by -rotation_y
            p = rect - L.location[i]
            c, s = np.cos(L.rotation_y[i]), np.sin(L.rotation_y[i])
            x = c * p[:, 0] - s * p[:, 2]
            z = s * p[:, 0] + c * p[:, 2]
            h, w, l = L.hwl[i]
            inside = (np.abs(x) <= l / 2) & (np.abs(z) <= w / 2) & (p[:, 1] <= 0) & (p[:, 1] >= -h)
            assert inside.sum() >= 5, (fid, L.type[i], inside.sum())


def test_projection_round_trip(kitti_sample: Path) -> None:
    calib = read_calib(kitti_sample / "training" / "calib" / "000001.txt")
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(5, 60, 50), rng.uniform(-10, 10, 50), rng.uniform(-2, 1, 50)]
    uv, depth = calib.project_velo(pts)
    back = calib.image_to_velo(uv, depth)
    np.testing.assert_allclose(back, pts, atol=1e-9)
    np.testing.assert_allclose(calib.rect_to_velo(calib.velo_to_rect(pts)), pts, atol=1e-9)
    # A point on the optical axis at depth z projects to the principal point, up to P2's baseline term.
    uv0, _ = calib.rect_to_image(np.array([[0.0, 0.0, 1e6]]))
    np.testing.assert_allclose(uv0[0], calib.P2[:2, 2], atol=1e-3)


def test_calib_write_read_round_trip(kitti_sample: Path, tmp_path: Path) -> None:
    calib = read_calib(kitti_sample / "training" / "calib" / "000000.txt")
    write_calib(tmp_path / "c.txt", calib)
    again = read_calib(tmp_path / "c.txt")
    for key in ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"):
        np.testing.assert_array_equal(getattr(again, key), getattr(calib, key))


def test_label_write_read_round_trip(kitti_sample: Path, tmp_path: Path) -> None:
    src = kitti_sample / "training" / "label_2" / "000001.txt"
    labels = read_labels(src)
    write_labels(tmp_path / "l.txt", labels)
    again = read_labels(tmp_path / "l.txt")
    assert list(again.type) == list(labels.type)
    for name in ("truncation", "occlusion", "alpha", "box2d", "hwl", "location", "rotation_y", "dontcare"):
        np.testing.assert_array_equal(getattr(again, name), getattr(labels, name))
    # KITTI's own text survives byte for byte (2-decimal fields), DontCare lines included
    assert (tmp_path / "l.txt").read_text().split() == src.read_text().split()


def test_result_file_with_scores_round_trip(tmp_path: Path) -> None:
    labels = Labels(
        type=np.array(["Car", "Pedestrian"], dtype=object),
        truncation=[-1, -1],
        occlusion=[-1, -1],
        alpha=[0.5, -1.2],
        box2d=[[10, 20, 110, 90], [300.5, 100.25, 340, 200]],
        hwl=[[1.5, 1.6, 3.9], [1.7, 0.6, 0.8]],
        location=[[1, 1.6, 20], [-3, 1.7, 12]],
        rotation_y=[-10, -10],
        score=[0.9, 0.5],
    )
    write_labels(tmp_path / "r.txt", labels)
    lines = (tmp_path / "r.txt").read_text().splitlines()
    assert all(len(line.split()) == 16 for line in lines)
    again = read_labels(tmp_path / "r.txt")
    np.testing.assert_allclose(again.score, [0.9, 0.5])
    np.testing.assert_allclose(again.box2d, np.round(labels.box2d, 2))


def test_velodyne_round_trip(kitti_sample: Path, tmp_path: Path) -> None:
    pts = read_velodyne(kitti_sample / "training" / "velodyne" / "000002.bin")
    assert pts.dtype == np.float32 and pts.shape == (126891, 4)
    assert 0.0 <= pts[:, 3].min() and pts[:, 3].max() <= 1.0
    write_velodyne(tmp_path / "v.bin", pts)
    np.testing.assert_array_equal(read_velodyne(tmp_path / "v.bin"), pts)


def test_image_round_trip(tmp_path: Path) -> None:
    img = np.random.default_rng(1).integers(0, 256, (37, 51, 3), dtype=np.uint8)
    write_image(tmp_path / "i.png", img)
    np.testing.assert_array_equal(read_image(tmp_path / "i.png"), img)
    ds_img = tmp_path / "x.png"
    write_image(ds_img, img)
    from kitti.image import image_size

    assert image_size(ds_img) == (51, 37)


def test_png_encoding_decodes_to_the_same_pixels(monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins
    import io

    from PIL import Image

    from kitti.image import encode_png

    pytest.importorskip("isal", reason="isal (ISA-L's deflate) not installed: OpenCV's encoder alone")
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (29, 45, 3), dtype=np.uint8)
    img[:, :20] = img[:, :1]  # runs, as the sky and walls of a synthetic frame have
    fast = encode_png(img)
    assert fast.startswith(b"\x89PNG\r\n\x1a\n")
    # an independent decoder (Pillow) checks the chunks' CRCs and the zlib stream
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(fast)).convert("RGB")), img)
    real_import = builtins.__import__

    def no_isal(name, *args, **kw):
        if name.startswith("isal"):
            raise ImportError(name)
        return real_import(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_isal)
    slow = encode_png(img)  # OpenCV's encoder where isal is not installed
    assert slow != fast
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(slow)).convert("RGB")), img)


def test_box3d_corners_known_box() -> None:
    c = kitti.box3d_corners([[2.0, 1.0, 4.0]], [[1.0, 1.5, 10.0]], [np.pi / 2])[0]
    # rotated by 90 deg: length runs along -z, width along x
    assert c.shape == (8, 3)
    np.testing.assert_allclose(c[:, 1].max(), 1.5)
    np.testing.assert_allclose(c[:, 1].min(), -0.5)
    np.testing.assert_allclose([c[:, 0].min(), c[:, 0].max()], [0.5, 1.5], atol=1e-12)
    np.testing.assert_allclose([c[:, 2].min(), c[:, 2].max()], [8.0, 12.0], atol=1e-12)


def test_difficulty_edges() -> None:
    boxes = np.array([[0, 0, 10, 40], [0, 0, 10, 39.9], [0, 0, 10, 25], [0, 0, 10, 24.9], [0, 0, 10, 60]])
    occ = np.array([0, 0, 2, 0, 3])
    trunc = np.array([0.15, 0.0, 0.5, 0.0, 0.0])
    assert list(kitti.difficulty(boxes, occ, trunc)) == [0, 1, 2, -1, -1]


def test_paper_class_mapping() -> None:
    assert kitti.paper_class("Van") == "Small Vehicle"
    assert kitti.paper_class("Person_sitting") == "Human"
    assert kitti.paper_class_id("Misc") == 4
    with pytest.raises(ValueError, match="DontCare"):
        kitti.paper_class("DontCare")


# ---- bad input: each a clear error naming the file (and the line or key) ---------------------------


def test_corrupt_velodyne_names_the_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.bin"
    p.write_bytes(b"\0" * 17)
    with pytest.raises(KittiFormatError, match=r"bad\.bin.*not a multiple of 16"):
        read_velodyne(p)


@pytest.mark.parametrize("key", ["P2", "R0_rect", "Tr_velo_to_cam"])
def test_calib_missing_key(kitti_sample: Path, tmp_path: Path, key: str) -> None:
    text = (kitti_sample / "training" / "calib" / "000001.txt").read_text()
    kept = [line for line in text.splitlines() if not line.startswith(key + ":")]
    p = tmp_path / "calib.txt"
    p.write_text("\n".join(kept))
    with pytest.raises(KittiFormatError, match=rf"calib\.txt.*missing key '{key}'"):
        read_calib(p)


def test_calib_extra_keys_and_trailing_whitespace(kitti_sample: Path, tmp_path: Path) -> None:
    text = (kitti_sample / "training" / "calib" / "000001.txt").read_text()
    p = tmp_path / "calib.txt"
    p.write_text("\n".join(line + "   " for line in text.splitlines()) + "\nR_rect_01: 1 0 0 0 1 0 0 0 1\n\n")
    calib = read_calib(p)
    assert "R_rect_01" in calib.extra
    assert isinstance(calib, Calibration)


def test_calib_non_number_and_wrong_count(tmp_path: Path) -> None:
    p = tmp_path / "c.txt"
    p.write_text("P2: 1 2 x 4 5 6 7 8 9 10 11 12\n")
    with pytest.raises(KittiFormatError, match=r"c\.txt:1.*'P2'.*not a number"):
        read_calib(p)
    p.write_text("P2: 1 2 3\n")
    with pytest.raises(KittiFormatError, match=r"c\.txt:1.*'P2' needs 12 values, got 3"):
        read_calib(p)


def test_label_wrong_field_count_names_the_line(tmp_path: Path) -> None:
    p = tmp_path / "000007.txt"
    p.write_text(
        "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57\n"
        "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39\n"
    )
    with pytest.raises(KittiFormatError, match=r"000007\.txt:2.*13 fields"):
        read_labels(p)


def test_label_non_number_names_the_field(tmp_path: Path) -> None:
    p = tmp_path / "l.txt"
    p.write_text("Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 wide 3.69 -16.53 2.39 58.49 1.57\n")
    with pytest.raises(KittiFormatError, match=r"l\.txt:1.*'w' is not a number"):
        read_labels(p)


def test_label_unknown_type(tmp_path: Path) -> None:
    p = tmp_path / "l.txt"
    p.write_text("Bus 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.8 3.69 -16.53 2.39 58.49 1.57\n")
    with pytest.raises(KittiFormatError, match="unknown object type 'Bus'"):
        read_labels(p)


def test_label_trailing_whitespace_and_blank_lines(tmp_path: Path) -> None:
    p = tmp_path / "l.txt"
    p.write_text(
        "\nCar 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57  \t\n\n"
    )
    assert len(read_labels(p)) == 1


def test_undecodable_image(tmp_path: Path) -> None:
    p = tmp_path / "000001.png"
    p.write_bytes(b"not a png at all")
    with pytest.raises(KittiFormatError, match=r"000001\.png.*cannot be decoded"):
        read_image(p)


def test_frame_absent_from_split(kitti_sample: Path, tmp_path: Path) -> None:
    split = tmp_path / "val.txt"
    split.write_text("000001\n000042\n")
    ds = KittiDataset(kitti_sample)
    with pytest.raises(KittiFormatError, match=r"val\.txt:2.*'000042'"):
        ds.ids(str(split))
    with pytest.raises(FileNotFoundError, match="no file"):
        ds.ids("nosuchsplit")
    assert ds.ids("all") == ds.all_ids
