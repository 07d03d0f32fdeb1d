"""The synthetic KITTI generator, checked with the same geometric tests as the real KITTI sample."""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest

import kitti
from frustal.cli import main
from kitti.classes import paper_class
from kitti.synth.labels import points_in_box, wrap_angle

PAPER_MIX = {"Small Vehicle": 0.78, "Human": 0.156, "Truck": 0.027, "Tram": 0.013, "Misc": 0.024}
HUMANS = ("Pedestrian", "Person_sitting", "Cyclist")


def projection_errors(
    labels: kitti.Labels, calib: kitti.Calibration, size: tuple[int, int], vehicle_rel: float = 0.06
):
    """Per label: (max |3D-box projection (clipped) - 2D box| in px, allowed px), for boxes fully in
    front of the camera. People's KITTI boxes are looser than their bodies (and their 2D boxes tight),
    so they get ~12 px, or the image size of 0.6 m at their depth when nearer; vehicles a few pixels
    (or `vehicle_rel` of the box height for big, near ones: a lorry's cab is lower than its box)."""
    W, H = size
    out = []
    for i, c in enumerate(labels.corners_rect()):
        uv, z = calib.rect_to_image(c)
        if (z <= 0.1).any():
            continue
        b = np.clip(
            [uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()], 0, [W - 1, H - 1, W - 1, H - 1]
        )
        err = float(np.abs(b - labels.box2d[i]).max())
        h = labels.box2d[i, 3] - labels.box2d[i, 1]
        if labels.type[i] in HUMANS:  # up to ~0.6 m of slack around the body, at the object's depth
            allowed = max(12.0, 0.6 * calib.P2[0, 0] / labels.location[i, 2])
        else:
            allowed = max(4.0, vehicle_rel * h)
        out.append((labels.type[i], err, allowed))
    return out


def points_per_box(frame: kitti.Frame) -> list[int]:
    pts = frame.calib.velo_to_rect(frame.points)
    L = frame.labels
    return [int(points_in_box(pts, L.hwl[i], L.location[i], L.rotation_y[i]).sum()) for i in range(len(L))]


# --- the real sample: the properties our data must share ---------------------------------------
def test_real_sample_2d_boxes_are_3d_box_projections(kitti_sample: Path) -> None:
    ds = kitti.KittiDataset(kitti_sample)
    checked = 0
    for fid in ds.ids():
        f = ds.frame(fid)
        for kitti_type, err, allowed in projection_errors(f.labels, f.calib, f.image_size):
            assert err <= allowed, f"{fid} {kitti_type}: 3D box projects {err:.1f} px off its 2D box"
            checked += 1
    assert checked == 7


def test_real_sample_3d_boxes_hold_points(kitti_sample: Path) -> None:
    ds = kitti.KittiDataset(kitti_sample)
    for fid in ds.ids():
        counts = points_per_box(ds.frame(fid))
        assert all(n > 0 for n in counts), (fid, counts)


def test_real_frame_0_size(kitti_sample: Path) -> None:
    ds = kitti.KittiDataset(kitti_sample)
    assert ds.image_size("000000") == (1224, 370)
    assert ds.frame("000000").image.shape == (370, 1224, 3)


# --- synthetic frames -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "ds"
    assert main(["synth", str(root), "--frames", "3", "--seed", "11", "--workers", "1", "--quiet"]) == 0
    return root


def test_layout_on_disk(synth_root: Path) -> None:
    ds = kitti.KittiDataset(synth_root)
    assert ds.all_ids == ["000000", "000001", "000002"]
    train, val = ds.ids("train"), ds.ids("val")
    assert sorted(train + val) == ds.all_ids and not set(train) & set(val)
    assert abs(len(train) - len(val)) <= 1
    for fid in ds.all_ids:
        assert ds.image_size(fid) == (1242, 375)
        calib = ds.calib(fid)
        np.testing.assert_allclose(calib.P2[0], [721.5377, 0.0, 609.5593, 44.85728])


def test_synthetic_2d_boxes_are_3d_box_projections(synth_root: Path) -> None:
    ds = kitti.KittiDataset(synth_root)
    n = 0
    for fid in ds.all_ids:
        f = ds.frame(fid)
        for kitti_type, err, allowed in projection_errors(f.labels, f.calib, f.image_size, 0.08):
            assert err <= allowed, f"{fid} {kitti_type}: 3D box projects {err:.1f} px off its 2D box"
            n += 1
    assert n >= 5


def test_synthetic_3d_boxes_hold_points(synth_root: Path) -> None:
    ds = kitti.KittiDataset(synth_root)
    total = 0
    for fid in ds.all_ids:
        counts = points_per_box(ds.frame(fid))
        assert all(c > 0 for c in counts), (fid, counts)
        total += len(counts)
    assert total >= 5


def test_synthetic_label_fields_consistent(synth_root: Path) -> None:
    ds = kitti.KittiDataset(synth_root)
    for fid in ds.all_ids:
        L = ds.labels(fid)
        W, H = ds.image_size(fid)
        alpha = wrap_angle(L.rotation_y - np.arctan2(L.location[:, 0], L.location[:, 2]))
        d = np.abs(wrap_angle(alpha - L.alpha))
        assert (d < 0.02).all(), (fid, d)
        assert ((L.truncation >= 0) & (L.truncation <= 1)).all()
        assert set(L.occlusion.tolist()) <= {0, 1, 2}
        assert (L.box2d[:, 0] >= 0).all() and (L.box2d[:, 2] <= W - 1).all()
        assert (L.box2d[:, 1] >= 0).all() and (L.box2d[:, 3] <= H - 1).all()
        assert (L.box2d[:, 2] > L.box2d[:, 0]).all() and (L.box2d[:, 3] > L.box2d[:, 1]).all()
        # standing on the road (or a kerb): the bottom centre is ~1.65 m below the camera
        assert (np.abs(L.location[:, 1] - 1.65) < 0.25).all(), L.location[:, 1]
        assert (L.location[:, 2] > 0).all() and (L.location[:, 2] <= 70.5).all()


def test_synthetic_scan_is_hdl64_like(synth_root: Path) -> None:
    ds = kitti.KittiDataset(synth_root)
    for fid in ds.all_ids:
        p = ds.points(fid)
        assert p.dtype == np.float32 and p.shape[1] == 4
        assert 90_000 <= len(p) <= 140_000, len(p)
        assert p[:, 3].min() >= 0 and p[:, 3].max() <= 1
        r = np.linalg.norm(p[:, :3], axis=1)
        assert r.max() <= 120.5
        el = np.degrees(np.arcsin(p[:, 2] / r))
        assert -25.5 < el.min() < -24.0 and 1.0 < el.max() < 2.6
        # returns all around, not only in the camera's view
        az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
        assert np.histogram(az, bins=8, range=(-180, 180))[0].min() > 2000


def _intensity_stats(root: Path) -> tuple[list[float], float]:
    """Median intensity of the points ahead (x > 0) at 0-10, 10-20, 20-40 m, and the share of zero
    readings among the points in the labelled Car / Van boxes (boxes with >= 20 points)."""
    ds = kitti.KittiDataset(root)
    rs, its, car = [], [], []
    for fid in ds.all_ids:
        p = ds.points(fid)
        ahead = p[:, 0] > 0
        rs.append(np.linalg.norm(p[ahead, :3], axis=1))
        its.append(p[ahead, 3])
        lab = ds.labels(fid)
        pr = ds.calib(fid).velo_to_rect(p[:, :3])
        for k in range(len(lab.type)):
            if lab.type[k] in ("Car", "Van"):
                m = points_in_box(pr, lab.hwl[k], lab.location[k], lab.rotation_y[k])
                if m.sum() >= 20:
                    car.append(p[m, 3])
    r, it = np.concatenate(rs), np.concatenate(its)
    med = [float(np.median(it[(r >= a) & (r < b)])) for a, b in ((0, 10), (10, 20), (20, 40))]
    return med, float(np.mean(np.concatenate(car) == 0))


def test_synthetic_intensity_reads_like_the_real_sample(synth_root: Path, kitti_sample: Path) -> None:
    """The LiDAR's intensity readings have the real sample's level and fall-off with range, and car
    paint reads 0 for most of its returns (real: 64-75 % per car), while the scenery mostly does not."""
    real_med, real_car0 = _intensity_stats(kitti_sample)
    syn_med, syn_car0 = _intensity_stats(synth_root)
    assert np.allclose(syn_med, real_med, atol=0.07), (syn_med, real_med)
    assert 0.5 <= real_car0 <= 0.85 and 0.5 <= syn_car0 <= 0.85, (real_car0, syn_car0)


def test_intensity_reading_model() -> None:
    from kitti.synth.lidar import LidarConfig, intensity_reading
    from kitti.synth.meshes import Mat

    cfg = LidarConfig()
    n = 4
    refl = np.full(n, 0.3, np.float32)
    zero = np.zeros(n, np.float32)
    facade = np.full(n, Mat.FACADE)
    # range law: the reading halves at intensity_range
    near = intensity_reading(facade, refl, np.ones(n), np.full(n, 1e-3), zero, cfg)
    half = intensity_reading(facade, refl, np.ones(n), np.full(n, cfg.intensity_range), zero, cfg)
    assert np.allclose(half, np.round(near / 2, 2), atol=0.011)
    # readings under the floor are 0, never negative
    far = intensity_reading(facade, refl, np.ones(n), np.full(n, 200.0), zero - 0.05, cfg)
    assert (far == 0).all()
    # paint: bright at normal incidence, 0 at 40 deg, and a tilted panel turns the highlight off
    paint = np.full(n, Mat.PAINT)
    cos = np.array([1.0, np.cos(np.radians(40)), 1.0, 1.0])
    tilt = np.array([0.0, 0.0, 0.0, 0.7])
    got = intensity_reading(paint, refl, cos, np.full(n, 10.0), zero, cfg, tilt=tilt)
    assert got[0] > 0.5 and got[2] > 0.5 and got[1] == 0 and got[3] == 0, got


def test_synthetic_image_has_content(synth_root: Path) -> None:
    ds = kitti.KittiDataset(synth_root)
    img = ds.image("000000").astype(np.float64)
    assert img.std() > 20
    # sky above, road below: the top rows are brighter than the bottom rows on average
    assert img[:40].mean() > img[-40:].mean()


def test_round_trips(synth_root: Path) -> None:
    from kitti.synth import generate_frame

    frame = generate_frame(11, 1)
    ds = kitti.KittiDataset(synth_root)
    np.testing.assert_array_equal(ds.points("000001"), frame.points)
    L = ds.labels("000001")
    assert list(L.type) == list(frame.labels.type)
    np.testing.assert_allclose(L.box2d, frame.labels.box2d, atol=0.006)
    np.testing.assert_allclose(L.location, frame.labels.location, atol=0.006)
    np.testing.assert_allclose(L.hwl, frame.labels.hwl, atol=0.006)
    np.testing.assert_allclose(L.rotation_y, frame.labels.rotation_y, atol=0.006)
    np.testing.assert_allclose(L.dontcare, frame.labels.dontcare, atol=0.006)
    np.testing.assert_array_equal(ds.image("000001"), frame.image)


def test_same_frames_whatever_the_workers(synth_root: Path, tmp_path: Path) -> None:
    other = tmp_path / "w2"
    assert main(["synth", str(other), "--frames", "3", "--seed", "11", "--workers", "2", "--quiet"]) == 0
    for sub, ext in (("calib", "txt"), ("label_2", "txt"), ("velodyne", "bin"), ("image_2", "png")):
        for i in range(3):
            a = (synth_root / "training" / sub / f"{i:06d}.{ext}").read_bytes()
            b = (other / "training" / sub / f"{i:06d}.{ext}").read_bytes()
            assert a == b, f"{sub}/{i:06d} differs between 1 and 2 workers"
    for split in ("train", "val"):
        assert (synth_root / "ImageSets" / f"{split}.txt").read_text() == (
            other / "ImageSets" / f"{split}.txt"
        ).read_text()


def test_camera_step_2_renders_the_same_frame() -> None:
    """The fast camera (2x2 blocks, upsampled) changes the picture only: same LiDAR, same 2D/3D
    boxes, a full-size image close to the full-resolution render, and the same objects visible."""
    from kitti.synth.generate import SynthConfig, generate_frame

    a = generate_frame(5, 2)
    b = generate_frame(5, 2, SynthConfig(camera_step=2))
    assert b.image.shape == a.image.shape == (375, 1242, 3)
    assert b.instance.shape == a.instance.shape
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.labels.box2d, b.labels.box2d)
    np.testing.assert_array_equal(a.labels.type, b.labels.type)
    diff = np.abs(a.image.astype(np.int16) - b.image.astype(np.int16))
    assert diff.mean() < 6.0, diff.mean()
    # the instance masks agree away from edges (a block's centre ray sees what its pixels see)
    assert (a.instance == b.instance).mean() > 0.97
    ids = set(np.unique(a.instance)) - {0}
    assert ids and ids == set(np.unique(b.instance)) - {0}


def test_camera_step_must_be_1_or_2() -> None:
    from kitti.synth.generate import SynthConfig, generate_frame

    with pytest.raises(ValueError, match="step must be 1 or 2"):
        generate_frame(5, 2, SynthConfig(camera_step=3))


def test_different_seeds_differ() -> None:
    from kitti.synth import sample_layout
    from kitti.synth.generate import frame_rng

    a = sample_layout(frame_rng(0, 3))
    b = sample_layout(frame_rng(1, 3))
    assert [o.x for o in a.objects] != [o.x for o in b.objects]


def test_cli_errors(tmp_path: Path, synth_root: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["synth", str(tmp_path / "x"), "--frames", "0"]) == 1
    assert "--frames" in capsys.readouterr().err
    assert main(["synth", str(synth_root), "--frames", "1"]) == 1
    assert "already holds frames" in capsys.readouterr().err


def _mix(types: collections.Counter) -> dict[str, float]:
    pc: collections.Counter = collections.Counter()
    for t, n in types.items():
        pc[paper_class(t)] += n
    tot = sum(pc.values())
    return {k: pc[k] / tot for k in PAPER_MIX}


def test_scene_sampler_class_mix() -> None:
    """The sampler alone (no meshes, no ray casting) over many frames: the paper's mix +-30%."""
    from kitti.synth import sample_layout
    from kitti.synth.generate import frame_rng

    types: collections.Counter = collections.Counter()
    n = 600
    for i in range(n):
        types.update(o.kitti_type for o in sample_layout(frame_rng(5, i)).candidates)
    mix = _mix(types)
    for k, target in PAPER_MIX.items():
        assert abs(mix[k] / target - 1) <= 0.3, (k, mix[k], target)
    assert 5.5 <= sum(types.values()) / n <= 9.5


def test_objects_have_kitti_like_sizes() -> None:
    from kitti.synth.scene import MEAN_LWH, sample_size

    rng = np.random.default_rng(0)
    for t, mean in MEAN_LWH.items():
        s = np.array([sample_size(rng, t) for _ in range(300)])
        np.testing.assert_allclose(s.mean(axis=0), mean, rtol=0.08)


@pytest.mark.slow
def test_200_frame_set_class_mix(tmp_path: Path) -> None:
    root = tmp_path / "s200"
    assert main(["synth", str(root), "--frames", "200", "--seed", "3", "--workers", "2", "--quiet"]) == 0
    types: collections.Counter = collections.Counter()
    ds = kitti.KittiDataset(root)
    for fid in ds.all_ids:
        types.update(ds.labels(fid).type)
    mix = _mix(types)
    for k, target in PAPER_MIX.items():
        assert abs(mix[k] / target - 1) <= 0.3, (k, mix[k], target)
    assert 3.5 <= sum(types.values()) / 200 <= 7.5


# --- a killed run, resumed ----------------------------------------------------------------------
FILES = (("calib", "txt"), ("label_2", "txt"), ("velodyne", "bin"), ("image_2", "png"))


def _same_frames(a: Path, b: Path, n: int) -> None:
    for sub, ext in FILES:
        for i in range(n):
            name = f"{sub}/{i:06d}.{ext}"
            assert (a / "training" / name).read_bytes() == (b / "training" / name).read_bytes(), name


def test_synth_killed_then_resumed(synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """kill -9 after the first frame; the same command with --resume keeps that frame and makes the
    same set as an uninterrupted run."""
    import os
    import subprocess
    import sys
    import time

    out = tmp_path / "killed"
    argv = ["synth", str(out), "--frames", "3", "--seed", "11", "--workers", "1", "--quiet"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "frustal", *argv], env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    first = out / "training" / "velodyne" / "000000.bin"
    deadline = time.monotonic() + 600
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.kill()
    proc.wait()
    assert first.exists(), "the run finished no frame"
    kept_at = first.stat().st_mtime_ns
    assert len(list(first.parent.glob("*.bin"))) < 3, "killed too late to test anything"
    assert main(argv) == 1
    assert "--resume" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 0
    assert "already there and kept" in capsys.readouterr().out
    _same_frames(out, synth_root, 3)
    assert first.stat().st_mtime_ns == kept_at  # kept, not made again
    assert not (out / "training" / ".partial").exists()
    for split in ("train", "val", "trainval"):
        name = f"ImageSets/{split}.txt"
        assert (out / name).read_text() == (synth_root / name).read_text()


def test_synth_resume_remakes_unfinished_frames(synth_root: Path, tmp_path: Path) -> None:
    """A frame without its velodyne file (killed while writing it) and leftovers in .partial: remade."""
    import json
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(synth_root, out)
    (out / "training" / "velodyne" / "000001.bin").unlink()
    (out / "training" / "label_2" / "000001.txt").write_text("half a line")
    (out / "training" / ".partial").mkdir()
    (out / "training" / ".partial" / "velodyne_000001.bin").write_bytes(b"\0" * 7)
    assert (
        main(["synth", str(out), "--frames", "3", "--seed", "11", "--workers", "1", "--quiet", "--resume"])
        == 0
    )
    _same_frames(out, synth_root, 3)
    assert not (out / "training" / ".partial").exists()
    assert json.loads((out / "synth.json").read_text())["frames"] == 3


def test_synth_resume_errors(synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import shutil

    base = ["synth", str(synth_root), "--workers", "1", "--quiet", "--resume"]
    assert main([*base, "--frames", "3", "--seed", "12"]) == 1
    assert "seed: made with 11, now 12" in capsys.readouterr().err
    assert main([*base, "--frames", "3", "--seed", "11", "--no-shadows"]) == 1
    assert "shadows: made with True, now False" in capsys.readouterr().err
    assert main([*base, "--frames", "2", "--seed", "11"]) == 1
    assert "fewer than the 3" in capsys.readouterr().err
    assert main([*base, "--frames", "3", "--seed", "11", "--overwrite"]) == 1
    assert "give one" in capsys.readouterr().err
    old = tmp_path / "old"  # a set from before synth.json
    shutil.copytree(synth_root, old)
    (old / "synth.json").unlink()
    assert main(["synth", str(old), "--frames", "3", "--seed", "11", "--quiet", "--resume"]) == 1
    assert "needs synth.json" in capsys.readouterr().err
