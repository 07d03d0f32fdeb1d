"""`frustal train` and `detect` end to end (tiny stores, the real KITTI sample frames)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from detector.checkpoint import load_checkpoint
from detector.cli import main as detect_main
from frustal.cli import main


def test_train_writes_checkpoint_and_metrics(tiny_checkpoint, capsys):
    model, meta = load_checkpoint(tiny_checkpoint)
    assert meta["class_names"] == ["Small Vehicle", "Human", "Truck", "Tram", "Misc"]
    assert meta["normalisers"]["d_max"] == 80.0
    assert meta["frustum"]["size"] == 16
    assert model.cfg.size == 16
    m = json.loads(tiny_checkpoint.with_name("tiny.metrics.json").read_text())
    for key in ("accuracy", "per_class_accuracy", "confusion", "mse", "mse_w", "mse_l", "mse_h", "mse_d"):
        assert key in m["metrics"]
    assert m["metrics"]["n"] == 20
    assert len(m["history"]["train_loss"]) == m["history"]["epochs_run"] <= 3


def test_train_killed_then_run_again_goes_on(tiny_stores, tmp_path, capsys):
    """kill -9 `frustal train` after a saved epoch; the same command ends with the network and test
    metrics of an uninterrupted run, and leaves no training state behind."""
    import subprocess
    import sys
    import time

    import torch

    def argv(out):
        return ["train", str(tiny_stores["train"]), "--val", str(tiny_stores["val"]), "--test",
                str(tiny_stores["test"]), "--out", str(out), "--epochs", "30", "--patience", "0",
                "--batch-size", "16", "--threads", "1", "--save-every", "0", "--quiet"]  # fmt: skip

    killed = tmp_path / "killed.pt"
    state = tmp_path / "killed.pt.resume"
    proc = subprocess.Popen([sys.executable, "-m", "frustal", *argv(killed)], stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while not state.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.kill()
    proc.wait()
    assert state.exists() and not killed.exists(), "killed too late (or never saved) to test anything"
    done = torch.load(state, weights_only=True)["epoch"]
    assert 0 < done < 30
    before = torch.get_num_threads()
    try:
        assert main(argv(killed)) == 0
        assert f"going on from epoch {done}" in capsys.readouterr().out
        assert main(argv(tmp_path / "whole.pt")) == 0
    finally:
        torch.set_num_threads(before)
    assert not state.exists() and not (tmp_path / "whole.pt.resume").exists()
    a, _ = load_checkpoint(killed)
    b, _ = load_checkpoint(tmp_path / "whole.pt")
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k]), k
    ma = json.loads((tmp_path / "killed.metrics.json").read_text())["metrics"]
    mb = json.loads((tmp_path / "whole.metrics.json").read_text())["metrics"]
    assert ma["accuracy"] == mb["accuracy"] and ma["mse"] == mb["mse"]


def test_train_rejects_bad_override(tiny_stores, tmp_path, capsys):
    s = tiny_stores
    rc = main(
        [
            "train",
            str(s["train"]),
            "--val",
            str(s["val"]),
            "--test",
            str(s["test"]),
            "--out",
            str(tmp_path / "x.pt"),
            "--set",
            "train.nonsense=1",
            "--quiet",
        ]
    )
    assert rc == 1
    assert "nonsense" in capsys.readouterr().err


def _read_all(out_dir):
    from kitti import read_labels

    files = sorted(out_dir.glob("*.txt"))
    return files, [read_labels(f) for f in files]


def test_detect_gt_on_real_frames(kitti_sample, tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "pred"
    rc = main(
        [
            "detect",
            str(kitti_sample),
            "--proposals",
            "gt",
            "--checkpoint",
            str(tiny_checkpoint),
            "--out",
            str(out),
            "--mc-samples",
            "4",
            "--box-stage",
            "none",
            "--no-fit-to-points",
        ]
    )
    assert rc == 0
    files, labels = _read_all(out)
    assert [f.stem for f in files] == ["000000", "000001", "000002", "000003"]
    n_lines = 0
    for f, lab in zip(files, labels):
        for line in f.read_text().splitlines():
            fields = line.split()
            assert len(fields) == 16
            assert fields[0] in ("Car", "Pedestrian", "Truck", "Tram", "Misc")
            assert fields[1] == "-1.00" and fields[2] == "-1" and fields[14] == "-10.00"
            n_lines += 1
        assert lab.score is not None and ((lab.score >= 0) & (lab.score <= 1)).all()
        assert (lab.hwl >= 0).all()
        # the bbox is the labelled box (gt proposals, clipped to the image)
        gt = json.loads((out / f"{f.stem}.json").read_text())
        assert len(gt["detections"]) == len(lab)
        for det in gt["detections"]:
            assert det["entropy"] >= 0 and det["mutual_information"] >= 0
            assert len(det["mc_mean_probs"]) == 5
    assert n_lines == 7  # 7 labelled objects, no Background class in this checkpoint
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 4 and summary["proposals"] == 7
    assert summary["matched_objects"]["n"] == 7
    objs = json.loads((out / "objects.json").read_text())
    assert {o["kitti_type"] for o in objs} == {"Pedestrian", "Truck", "Car", "Cyclist", "Misc"}
    assert "matched objects 7" in capsys.readouterr().out


def test_detect_location_on_ray(kitti_sample, tiny_checkpoint, tmp_path):
    from kitti import KittiDataset

    out = tmp_path / "pred"
    assert (
        detect_main(
            [
                str(kitti_sample),
                "--proposals",
                "gt",
                "--checkpoint",
                str(tiny_checkpoint),
                "--out",
                str(out),
                "--quiet",
                "--box-stage",
                "none",  # the paper's reading: the centre on the ray at the network's distance
                "--no-fit-to-points",
            ]
        )
        == 0
    )
    ds = KittiDataset(kitti_sample)
    _, labels = _read_all(out)
    objs = json.loads((out / "objects.json").read_text())
    for fid, lab in zip(ds.ids(), labels):
        calib = ds.calib(fid)
        centre = lab.centers_rect  # bottom centre lifted by h/2
        uv, z = calib.rect_to_image(centre)
        box_c = (lab.box2d[:, :2] + lab.box2d[:, 2:]) / 2
        assert np.allclose(uv, box_c, atol=1.0)  # the file rounds to 1 cm: ~1 px at 8 m
        d = np.linalg.norm(calib.rect_to_velo(centre), axis=1)
        d_pred = [o["d_pred"] for o in objs if o["frame"] == fid]
        assert np.allclose(d, np.maximum(d_pred, 0.0), atol=0.05)


def test_detect_gt_needs_labels(kitti_sample, tiny_checkpoint, tmp_path, capsys):
    # a copy of the sample without label_2 (symlinks; the frames stay in ../shared)
    root = tmp_path / "nolabels" / "training"
    root.mkdir(parents=True)
    for kind in ("calib", "image_2", "velodyne"):
        os.symlink(kitti_sample / "training" / kind, root / kind)
    rc = main(
        [
            "detect",
            str(root.parent),
            "--proposals",
            "gt",
            "--checkpoint",
            str(tiny_checkpoint),
            "--out",
            str(tmp_path / "p"),
        ]
    )
    assert rc == 1
    err = capsys.readouterr().err
    assert "needs labels" in err and "000000" in err


def test_detect_corrupt_checkpoint_is_one_line_error(kitti_sample, tmp_path, capsys):
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"\x00" * 100)
    rc = detect_main(
        [str(kitti_sample), "--proposals", "gt", "--checkpoint", str(bad), "--out", str(tmp_path / "p")]
    )
    assert rc == 1
    assert "broken.pt" in capsys.readouterr().err


@pytest.mark.parametrize("t", ["-1"])
def test_detect_bad_mc_samples(kitti_sample, tiny_checkpoint, tmp_path, capsys, t):
    rc = detect_main(
        [
            str(kitti_sample),
            "--proposals",
            "gt",
            "--checkpoint",
            str(tiny_checkpoint),
            "--out",
            str(tmp_path / "p"),
            "--mc-samples",
            t,
        ]
    )
    assert rc == 1


def test_detect_pretrained_drops_empty_frustums(kitti_sample, tiny_checkpoint, tmp_path):
    from proposals.dnn import DEFAULT_CARD as card

    if not card.is_file():
        pytest.skip("frustal's pretrained proposal model is not installed")
    out, out_all = tmp_path / "p", tmp_path / "p_all"
    args = [str(kitti_sample), "--proposals", "pretrained", "--checkpoint", str(tiny_checkpoint), "--quiet"]
    args += ["--nms-iou", "0"]  # every proposal's reading, duplicates included
    assert detect_main([*args, "--out", str(out)]) == 0
    assert detect_main([*args, "--out", str(out_all), "--keep-empty"]) == 0
    files, labels = _read_all(out)
    assert len(files) == 4
    for f in files:
        assert all(len(line.split()) == 16 for line in f.read_text().splitlines())
    s, s_all = (json.loads((d / "summary.json").read_text()) for d in (out, out_all))
    assert s["proposals"] == s_all["proposals"] == s_all["detections"]  # no Background class: all written
    assert s["detections"] <= s_all["detections"]


@pytest.mark.parametrize(
    "spec, names",
    [
        (
            "gt",
            ["default.pt", "default_seed1.pt", "default_seed2.pt", "default_seed3.pt", "default_seed4.pt"],
        ),
        (
            "gt:jitter=0.1",
            ["default.pt", "default_seed1.pt", "default_seed2.pt", "default_seed3.pt", "default_seed4.pt"],
        ),
        ("pretrained", ["default_pretrained.pt"]),
        ("pretrained:other.yaml", ["default_pretrained.pt"]),
        ("file:/some/dets", ["default_pretrained.pt"]),
    ],
)
def test_default_checkpoint_follows_the_setting(spec, names):
    from detector.pipeline import default_checkpoint

    assert [p.name for p in default_checkpoint(spec)] == names


def test_shipped_ensemble_members_agree_and_differ():
    """The first setting's shipped ensemble: members that read the same maps and predict the same
    classes (`load_members` accepts them), with different weights (different seeds)."""
    import torch

    from detector.pipeline import DEFAULT_ENSEMBLE, load_members

    models, meta = load_members(DEFAULT_ENSEMBLE)
    assert len(models) == 5 and meta.get("background") is None
    w = [next(m.parameters()).detach() for m in models]
    assert all(not torch.equal(w[i], w[j]) for i in range(5) for j in range(i + 1, 5))


def test_a_shipped_network_by_name(kitti_sample, tmp_path, capsys):
    """`--checkpoint kitti` names the shipped KITTI-type network (the installed package's file); a path
    that exists is taken as given, and an unknown name lists the shipped ones."""
    from detector.checkpoint import load_checkpoint
    from detector.pipeline import shipped_checkpoint
    from eval.kitti_metric import read_results
    from kitti.classes import KITTI_TYPES

    kitti = shipped_checkpoint("kitti")
    _, meta = load_checkpoint(kitti)
    assert tuple(meta["class_names"]) == KITTI_TYPES
    here = tmp_path / "kitti"
    here.write_bytes(b"")
    assert shipped_checkpoint(here) == here
    with pytest.raises(FileNotFoundError, match="default_pretrained, default_seed1.*kitti"):
        shipped_checkpoint("nosuchnet")
    out = tmp_path / "pred"
    assert (
        detect_main([str(kitti_sample), "--proposals", "gt", "--checkpoint", "kitti", "--out", str(out)]) == 0
    )
    types = {t for f in out.glob("*.txt") for t in read_results(f).type}
    assert types and types <= set(meta["class_names"]) and "Car" in types
    rc = detect_main([str(kitti_sample), "--proposals", "gt", "--checkpoint", "nosuchnet", "--out", str(out)])
    assert rc == 1 and "nosuchnet" in capsys.readouterr().err


@pytest.fixture(scope="module")
def second_checkpoint(tiny_stores, tmp_path_factory):
    """Another tiny network (seed 7): an ensemble mate for `tiny_checkpoint`."""
    out = tmp_path_factory.mktemp("mate") / "other.pt"
    s = tiny_stores
    argv = ["train", str(s["train"]), "--val", str(s["val"]), "--test", str(s["test"]), "--out", str(out),
            "--epochs", "1", "--batch-size", "16", "--seed", "7", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    return out


def test_ensemble_prediction_is_the_members_mean(tiny_stores, tiny_checkpoint, second_checkpoint, tmp_path):
    """`predict_members`: the mean of the members' softmax and boxes; with T dropout passes each, E*T
    samples. Members that disagree on classes or normalisers are refused by name."""
    import json as _json

    from detector.infer import predict, predict_members
    from detector.pipeline import load_members
    from frustum.store import open_store

    s, other = tiny_stores, second_checkpoint
    models, _ = load_members([tiny_checkpoint, other])
    maps = open_store(s["test"]).maps[:8]
    a, b = predict(models[0], maps), predict(models[1], maps)
    assert not np.allclose(a["probs"], b["probs"])
    got = predict_members(models, maps, mc_samples=3)
    np.testing.assert_allclose(got["probs"], (a["probs"] + b["probs"]) / 2, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(got["boxes"], (a["boxes"] + b["boxes"]) / 2, rtol=1e-6, atol=1e-7)
    assert got["mc_probs"].shape == (8, a["probs"].shape[1], 6) and got["mc_boxes"].shape == (8, 4, 6)
    # a member trained on another store's normalisers cannot join
    odd_store = tmp_path / "odd"
    from tests.detector.conftest import write_tiny_store

    write_tiny_store(odd_store, 30, seed=3)
    mj = odd_store / "meta.json"
    doc = _json.loads(mj.read_text())
    doc["normalisers"]["d_max"] = 70.0
    mj.write_text(_json.dumps(doc))
    odd = tmp_path / "odd.pt"
    argv = ["train", str(odd_store), "--val", str(odd_store), "--test", str(odd_store), "--out", str(odd),
            "--epochs", "1", "--batch-size", "16", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    with pytest.raises(ValueError, match=r"odd\.pt: normalisers"):
        load_members([tiny_checkpoint, odd])


def test_detect_with_an_ensemble(kitti_sample, tiny_checkpoint, second_checkpoint, tmp_path):
    """`detect --checkpoint A --checkpoint B`: one result file per frame, the summary names both
    members, and each written score is the ensemble's (between the members' for a 2-member mean)."""
    other = second_checkpoint
    base = [str(kitti_sample), "--proposals", "gt", "--quiet"]
    assert detect_main([*base, "--checkpoint", str(tiny_checkpoint), "--checkpoint", str(other),
                        "--out", str(tmp_path / "ens"), "--mc-samples", "2"]) == 0  # fmt: skip
    summ = json.loads((tmp_path / "ens" / "summary.json").read_text())
    assert summ["checkpoint"] == [str(tiny_checkpoint), str(other)]
    rows = json.loads((tmp_path / "ens" / "000000.json").read_text())["detections"]
    assert rows and all(len(r["mc_mean_probs"]) == 5 for r in rows)
    files, _ = _read_all(tmp_path / "ens")
    assert len(files) == 4


def test_shipped_checkpoints_match_their_settings():
    """default.pt: the first setting's 5 classes, no Background; default_pretrained.pt: the second
    setting's Small Vehicle / Human / Background (what `detect --proposals pretrained` relies on)."""
    from detector.pipeline import DEFAULT_CHECKPOINT, DEFAULT_PRETRAINED_CHECKPOINT

    _, first = load_checkpoint(DEFAULT_CHECKPOINT)
    assert list(first["class_names"]) == ["Small Vehicle", "Human", "Truck", "Tram", "Misc"]
    assert first.get("background") is None
    _, second = load_checkpoint(DEFAULT_PRETRAINED_CHECKPOINT)
    names = list(second["class_names"])
    assert second["background"] is not None and names[second["background"]] == "Background"
    assert set(names) == {"Small Vehicle", "Human", "Background"}


def test_detect_pretrained_uses_the_second_setting_network(kitti_sample, tmp_path):
    """Without --checkpoint, detector proposals go to the shipped second-setting network, which rejects
    most of them as Background (the first-setting one writes every non-empty proposal); an object of a
    class that network does not learn (a Truck) is expected to come out as Background."""
    from proposals.dnn import DEFAULT_CARD as card

    if not card.is_file():
        pytest.skip("frustal's pretrained proposal model is not installed")
    out = tmp_path / "pre"
    assert detect_main([str(kitti_sample), "--proposals", "pretrained", "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["checkpoint"].endswith("default_pretrained.pt")
    assert s["detections"] < s["proposals"]
    for f in out.glob("*.txt"):
        for line in f.read_text().splitlines():
            assert len(line.split()) == 16 and line.split()[0] in ("Car", "Pedestrian")
    objects = json.loads((out / "objects.json").read_text()) if (out / "objects.json").is_file() else []
    for o in objects:
        want = o["gt_class"] if o["gt_class"] in ("Small Vehicle", "Human") else "Background"
        assert o["expected_class"] == want
        assert o["correct"] == (o["pred_class"] == want)


def test_train_on_several_stores(tiny_stores, tmp_path):
    """Several training stores are trained on together (e.g. tight and jittered boxes); the metrics name
    them all; a store with other normalisers is refused by name."""
    import json as _json

    from frustum.store import concat_stores, open_store
    from tests.detector.conftest import write_tiny_store

    s = tiny_stores
    more = write_tiny_store(tmp_path / "more", 30, seed=5)
    both = concat_stores([open_store(s["train"]), open_store(more)])
    assert len(both) == 90 and both.meta["concatenated"] == [str(s["train"]), str(more)]
    np.testing.assert_array_equal(both.labels[60:], open_store(more).labels)
    out = tmp_path / "two.pt"
    argv = ["train", str(s["train"]), str(more), "--val", str(s["val"]), "--test", str(s["test"]),
            "--out", str(out), "--epochs", "1", "--batch-size", "16", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    m = _json.loads(out.with_name("two.metrics.json").read_text())
    assert m["stores"]["train"] == [str(s["train"]), str(more)]
    _, meta = load_checkpoint(out)
    assert meta["n_train"] == 90
    odd = tmp_path / "odd"
    write_tiny_store(odd, 10, seed=6)
    mj = odd / "meta.json"
    doc = _json.loads(mj.read_text())
    doc["normalisers"]["d_max"] = 70.0
    mj.write_text(_json.dumps(doc))
    with pytest.raises(ValueError, match=r"odd: normalisers"):
        concat_stores([open_store(s["train"]), open_store(odd)])


def test_detect_with_a_box_stage_writes_its_boxes(kitti_sample, tiny_checkpoint, tmp_path):
    """With a box stage, each box takes the stage's centre, size and yaw, the fit to points (on by
    default) moves the vehicles' boxes (the shipped network calls the sample's cars Small Vehicles), and
    the MC records carry the box spread; the summary names the stage."""
    import torch

    from detector.box_stage import BoxStage, save_box_stage
    from detector.boxnet import BoxNet, BoxNetConfig

    torch.manual_seed(0)
    stage = tmp_path / "box.pt"
    classes = ("Small Vehicle", "Human", "Truck", "Tram", "Misc")
    save_box_stage(stage, BoxStage(BoxNet(BoxNetConfig(num_classes=5, points=32)).eval(), classes))
    outs = {}
    runs = (
        ("stage", ["--no-fit-to-points"]),
        ("fit", []),
        ("none", ["--box-stage", "none", "--no-fit-to-points"]),
    )
    for name, extra in runs:
        out = tmp_path / name
        box = [] if name == "none" else ["--box-stage", str(stage)]
        rc = main(
            ["detect", str(kitti_sample), "--proposals", "gt", "--checkpoint", "default",
             "--out", str(out), "--mc-samples", "3", "--quiet", *box, *extra]
        )  # fmt: skip
        assert rc == 0
        outs[name] = _read_all(out)[1]
    for lab in outs["stage"]:
        assert (lab.rotation_y != -10).all() and (lab.hwl > 0).all()
    moved = [not np.allclose(a.location, b.location) for a, b in zip(outs["stage"], outs["fit"]) if len(a)]
    assert any(moved)
    summary = json.loads((tmp_path / "stage" / "summary.json").read_text())
    assert summary["box_stage"].endswith("box.pt")
    rec = json.loads((tmp_path / "stage" / "000003.json").read_text())["detections"]
    assert all(r["centre_std_m"] >= 0 for r in rec)


def test_train_refine_then_detect_refines_by_default(kitti_sample, tiny_checkpoint, tmp_path, capsys):
    """`frustal train-refine` adds a refinement to a box stage file (the stage's weights kept) and records
    its command; `detect` with that stage refines each box and leaves the fit out by default (the summary
    says both), and `--no-refine` gives the stage's boxes fitted as before."""
    import torch
    from box_support import objects  # on sys.path through conftest.py

    from detector.box_stage import BoxStage, load_box_stage, save_box_stage
    from detector.boxnet import BoxNet, BoxNetConfig
    from frustum.store import write_store

    torch.manual_seed(0)
    classes = ("Small Vehicle", "Human", "Truck", "Tram", "Misc")
    stage = tmp_path / "box.pt"
    save_box_stage(stage, BoxStage(BoxNet(BoxNetConfig(num_classes=5, points=32)).eval(), classes))
    st, _ = objects(np.random.default_rng(0), 40)
    meta = {**st.meta, "class_names": list(classes)}
    write_store(
        tmp_path / "store", np.asarray(st.maps), np.asarray(st.targets), np.asarray(st.labels),
        np.asarray(st.table), meta, points=np.asarray(st.points), point_offsets=np.asarray(st.point_offsets),
        geometry=np.asarray(st.geometry),
    )  # fmt: skip
    out_stage = tmp_path / "refined.pt"
    rc = main(
        ["train-refine", str(stage), str(tmp_path / "store"), "--out", str(out_stage), "--epochs", "1",
         "--points", "32", "--quiet"]
    )  # fmt: skip
    assert rc == 0 and "box refinement trained on 40 objects" in capsys.readouterr().out
    refined = load_box_stage(out_stage)
    assert refined.refiner is not None and refined.meta["refine"]["command"].startswith(
        "frustal train-refine"
    )
    for k, v in load_box_stage(stage).net.state_dict().items():
        assert torch.equal(v, refined.net.state_dict()[k])
    outs = {}
    for name, extra in (("refined", []), ("fitted", ["--no-refine"])):
        rc = main(
            ["detect", str(kitti_sample), "--proposals", "gt", "--checkpoint", "default", "--quiet",
             "--box-stage", str(out_stage), "--out", str(tmp_path / name), *extra]
        )  # fmt: skip
        assert rc == 0
        outs[name] = _read_all(tmp_path / name)[1]
    s = json.loads((tmp_path / "refined" / "summary.json").read_text())
    assert s["refine"] is True and s["fit_to_points"] is False
    s = json.loads((tmp_path / "fitted" / "summary.json").read_text())
    assert s["refine"] is False and s["fit_to_points"] is True
    moved = [
        not np.allclose(a.location, b.location) for a, b in zip(outs["refined"], outs["fitted"]) if len(a)
    ]
    assert any(moved)
