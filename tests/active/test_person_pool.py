"""A person's run on frames without labels: a synthetic set whose pool frames have their label_2 moved
aside, ``frustal active --annotator person --pool-split``, and the file flow answering with KITTI label
lines written from the moved-aside labels (one Background at least). The run trains on exactly those."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from active.ledger import Ledger
from active.loop import ledger_path
from frustal.cli import main
from frustum.store import UNKNOWN_LABEL, open_store
from kitti import KittiDataset, paper_class, read_labels, write_split
from kitti.labels import format_label_line
from proposals.matching import pairwise_iou

TINY = ["--set", "loop.initial_per_class=2", "--set", "loop.query_size=3", "--set", "loop.steps=3",
        "--set", "train.epochs=2", "--set", "loop.min_updates=0"]  # fmt: skip


@pytest.fixture(scope="module")
def unlabelled_set(tmp_path_factory) -> tuple[Path, Path]:
    """(dataset root, the moved-aside label_2 of its pool frames): 10 synthetic frames, train 000000-2
    (labelled, validation), val 000003-5 (labelled, test), pool 000006-9 (no label_2)."""
    root = tmp_path_factory.mktemp("person") / "ds"
    assert main(["synth", str(root), "--frames", "10", "--seed", "5", "--workers", "1", "--quiet"]) == 0
    ids = [f"{i:06d}" for i in range(10)]
    write_split(root / "ImageSets" / "train.txt", ids[:3])
    write_split(root / "ImageSets" / "val.txt", ids[3:6])
    write_split(root / "ImageSets" / "pool.txt", ids[6:])
    aside = root.parent / "aside"
    aside.mkdir()
    for fid in ids[6:]:
        shutil.move(root / "training" / "label_2" / f"{fid}.txt", aside / f"{fid}.txt")
    return root, aside


def _answer_from_truth(batch_dir: Path, pool, aside: Path) -> dict[int, str]:
    """Fill the export's label_2/<sample>.txt as a careful person would: the moved-aside object the
    proposal box covers (IoU >= 0.5), else Background. Returns sample -> the line written."""
    manifest = json.loads((batch_dir / "manifest.json").read_text())
    written = {}
    for r in manifest["samples"]:
        s = int(r["sample"])
        assert (batch_dir / r["points"]).stat().st_size == 16 * len(pool.frustum_points(s))
        assert r["frame_id"] == str(pool.table[s]["frame_id"]) and r["template"]
        labels = read_labels(aside / f"{r['frame_id']}.txt")
        box = np.array([[r["x1"], r["y1"], r["x2"], r["y2"]]])
        iou = pairwise_iou(box, labels.box2d)[0] if len(labels) else np.zeros(0)
        line = "Background"
        if len(iou) and iou.max() >= 0.5:
            line = format_label_line(labels, int(iou.argmax()))
        written[s] = line
        (batch_dir / "label_2" / f"{s}.txt").write_text(line + "\n")
    return written


def _expected_label(line: str, class_names: list[str]) -> int:
    kind = line.split()[0]
    cls = "Background" if kind == "Background" else paper_class(kind)
    return class_names.index(cls if cls in class_names else "Background")


def test_a_person_labels_an_unlabelled_pool_through_the_file_flow(tmp_path: Path, unlabelled_set) -> None:
    root, aside = unlabelled_set
    run = tmp_path / "run"
    argv = ["active", str(run), "--data", str(root), "--setting", "pretrained", "--profile", "smoke",
            "--strategies", "softmax-entropy", "--repeats", "1", "--workers", "1", "--quiet",
            "--annotator", "person", "--pool-split", "pool", *TINY]  # fmt: skip
    assert main(argv) == 0
    info = json.loads((run / "run.json").read_text())
    assert info["annotator"] == "person" and info["pool_split"] == "pool"
    pool, val = open_store(info["stores"]["pool"]), open_store(info["stores"]["val"])
    pool_frames = {f"{i:06d}" for i in range(6, 10)}
    assert set(pool.table["frame_id"]) <= pool_frames and len(pool) > 10
    assert (pool.labels == UNKNOWN_LABEL).all() and pool.has_points and pool.meta["unlabelled"]
    assert set(val.table["frame_id"]) <= {"000000", "000001", "000002"} and (val.labels >= 0).all()
    assert val.normalisers == pool.normalisers
    names = list(pool.class_names)
    given: dict[int, str] = {}
    for step in (0, 1, 2):
        bdir = tmp_path / f"batch{step}"
        assert main(["active", "query", str(run), "--export", str(bdir)]) == 0
        n = len(json.loads((bdir / "manifest.json").read_text())["samples"])
        assert n == (6 if step == 0 else 3)  # 2 a class x 3 classes at random, then the query size
        if step == 0:  # an unedited template is not an answer
            assert main(["active", "label", str(run), "--import", str(bdir / "label_2")]) == 1
        written = _answer_from_truth(bdir, pool, aside)
        if step == 1:  # the person says one proposal is no object
            written[min(written)] = "Background"
            (bdir / "label_2" / f"{min(written)}.txt").write_text("Background\n")
        given.update(written)
        assert main(["active", "label", str(run), "--import", str(bdir / "label_2")]) == 0
    with Ledger(ledger_path(run, "softmax-entropy", 0)) as led:
        assert led.finished_steps() == [0, 1, 2] and led.pending() is None
        samples, labels, steps = led.labelled()
        assert sorted(samples.tolist()) == sorted(given)
        assert dict(zip(samples.tolist(), labels.tolist())) == {
            s: _expected_label(line, names) for s, line in given.items()
        }
        assert "Background" in given.values()
        answers = led.answers()
        for s, line in given.items():
            if _expected_label(line, names) != names.index("Background"):
                h, w, l_ = map(float, line.split()[8:11])
                assert answers[s][1:4] == pytest.approx((w, l_, h))
        rows = led.steps()
        assert [r["n_labelled"] for r in rows] == [6, 9, 12]
        assert all(r["train_seconds"] > 0 and r["checkpoint_sha"] for r in rows)
        scores = led.array(2, "pool_scores")  # step 2 scored the pool with the earlier labels known
        assert np.isnan(scores[samples[steps < 2]]).all() and np.isfinite(scores[samples[steps == 2]]).all()
    # step 3 as the labelling page answers: the same check per answer, the time spent on each kept
    from active.annotators import answer_from_kitti, concat_answers
    from active.grid import load_run
    from active.loop import ActiveRun

    rinfo, cfg = load_run(run)
    stores = {k: open_store(v) for k, v in rinfo["stores"].items()}
    ar = ActiveRun(run, "softmax-entropy", 0, cfg, stores["pool"], stores["val"], stores["test"], "person")
    try:
        batch, scores, secs = ar.select(3)
        ds = KittiDataset(root)
        from kitti.boxes3d import box_centres_uv, ray_points_at_distance

        lines = {}
        for k, s in enumerate(batch.tolist()):
            # a car on the ray through the sample's proposal box, so that the answer is in its frustum
            r = pool.table[s]
            calib = ds.calib(str(r["frame_id"]))
            uv = box_centres_uv(np.array([[r["x1"], r["y1"], r["x2"], r["y2"]]]))
            c = ray_points_at_distance(calib, uv, np.array([12.0 + k]))[0] + np.array([0.0, 0.75, 0.0])
            lines[s] = f"Car 0 0 0 0 0 1 1 1.5 1.6 {3.5 + 0.1 * k} {c[0]:.2f} {c[1]:.2f} {c[2]:.2f} 0"
        lines[int(batch[0])] = "Background"
        parts = [
            answer_from_kitti(
                lines[s], s, pool, names, pool.background, ds.calib(str(pool.table[s]["frame_id"]))
            )
            for s in batch.tolist()
        ]
        with pytest.raises(ValueError, match="label_seconds has 2 values for 3 answers"):
            ar.complete(3, concat_answers(parts), scores, secs, person=True, label_seconds=[1.0, 2.0])
        ar.complete(3, concat_answers(parts), scores, secs, person=True, label_seconds=[12.5, 30.0, np.nan])
        given.update(lines)
        assert ar.ledger.label_times() == {int(batch[0]): 12.5, int(batch[1]): 30.0, int(batch[2]): None}
    finally:
        ar.close()
    # frustal report counts the labelling cost from the files
    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 0
    import csv

    (row,) = list(csv.DictReader(open(tmp_path / "report" / "labelling.csv")))
    n_bg = sum(_expected_label(line, names) == names.index("Background") for line in given.values())
    frames = {str(pool.table[s]["frame_id"]) for s in given}
    assert int(row["samples"]) == len(given) == 15 and int(row["boxes"]) == 15 - n_bg
    assert int(row["frames touched"]) == len(frames) and int(row["timed"]) == 2
    assert float(row["minutes"]) == pytest.approx(42.5 / 60, abs=0.01)
    assert float(row["seconds per sample"]) == pytest.approx(21.2, abs=0.1)
    assert "Labelling cost" in (tmp_path / "report" / "report.html").read_text()


def test_pool_split_needs_a_person_and_the_second_setting(tmp_path: Path, unlabelled_set, capsys) -> None:
    root, _ = unlabelled_set
    base = ["active", str(tmp_path / "r"), "--data", str(root), "--profile", "smoke", "--quiet",
            "--pool-split", "pool"]  # fmt: skip
    assert main([*base, "--setting", "pretrained"]) == 1
    assert "a person labels them: --annotator person" in capsys.readouterr().err
    assert main([*base, "--setting", "perfect", "--annotator", "file"]) == 1
    assert "--pool-split needs --setting pretrained" in capsys.readouterr().err
    base[-1] = "val"
    assert main([*base, "--setting", "pretrained", "--annotator", "person"]) == 1
    err = capsys.readouterr().err
    assert "--pool-split val: 3 of its frames are also in the test split 'val' (e.g. 000003)" in err
