"""``frustal report`` end to end on fake run folders, and the ledger reader's edge cases."""

from __future__ import annotations

import csv
import io
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from eval_fakerun import create_ledger, make_fake_run, npy, write_step

from core.names import display_name
from eval.ledger_io import Ledger, load_run
from eval.report import ReportOptions, build_report
from frustal.cli import main

FAST = ReportOptions(dpi=40)  # small PNGs: the tests check content, not looks

FIGURES = [
    "fig3_learning_curves.png",
    "fig4_calibration.png",
    "fig4_ece.png",
    "fig5_class_distribution.png",
    "fig6_sparsification.png",
    "fig_per_class_accuracy.png",
]
TABLES = [
    "table1.csv",
    "table1.md",
    "table1_per_repeat.md",
    "table2_recall.csv",
    "table2_recall.md",
    "calibration.csv",
    "sparsification.csv",
    "class_distribution.csv",
    "fig3_learning_curves.csv",
]


def _linked_pngs(page: Path) -> list[Path]:
    """The files the page's <img> tags point at, resolved against the page's folder."""
    from urllib.parse import unquote

    srcs = re.findall(r"<img [^>]*src='([^']+)'", page.read_text())
    assert srcs and all(not s.startswith(("data:", "http", "/", "file:")) for s in srcs), srcs
    return [page.parent / unquote(s) for s in srcs]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_fake_run(
        tmp_path_factory.mktemp("rep") / "RUN", repeats=2, n_steps=8, n_test=120, n_pool=2500
    )


def test_report_end_to_end(full_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = full_run / "myreport"
    assert main(["report", str(full_run), "--out", str(out)]) == 0
    page = Path(capsys.readouterr().out.strip())
    assert page == out / "report.html" and page.is_file()
    for f in FIGURES + TABLES + ["report.md", "status.csv"]:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    pngs = _linked_pngs(page)
    assert sorted(p.resolve() for p in pngs) == sorted((out / f).resolve() for f in FIGURES)
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in pngs)
    html = page.read_text()
    for name in [
        "Baseline",
        "Softmax + Entropy",
        "MC-dropout + Entropy",
        "MC-dropout + MI",
        "Ensemble + Entropy",
        "Ensemble + MI",
        "Table I",
        "Table II",
        "Fig. 4",
        "Fig. 5",
        "Fig. 6",
        "0.917",
        '"setting"',
    ]:
        assert name in html, name
    assert "base64" not in html and page.stat().st_size < 200_000  # the figures are linked, not embedded
    md = (out / "table1.md").read_text()
    assert md.count("\n") == 2 + 6


def test_report_default_out_and_single_repeat(tmp_path: Path) -> None:
    root = make_fake_run(
        tmp_path / "RUN",
        strategies=["random", "softmax-entropy", "ensemble-entropy"],
        repeats=1,
        n_steps=4,
        n_test=60,
        n_pool=1500,
        recall=False,
    )
    page = build_report(root, options=FAST)
    assert page == root / "report" / "report.html"
    html = page.read_text()
    assert "MC-dropout + Entropy" in html and "Missing strategies" in html  # Fig. 4/6 note
    assert "no recall.json" in html
    assert (root / "report" / "fig4_calibration.png").is_file()
    rows = (root / "report" / "table1.csv").read_text().splitlines()
    assert rows[0].split(",").count("n_repeat_0") == 1 and "n_repeat_1" not in rows[0]
    assert rows[1].endswith(",stay,False")
    # the options reach the tables
    args = [
        "report",
        str(root),
        "--out",
        str(tmp_path / "o2"),
        "--rule",
        "first",
        "--two-sided",
        "--bins",
        "5",
        "--calibration-mode",
        "top",
        "--dpi",
        "40",
        "--calibration-steps",
        "1",
        "3",
        "9",
        "--sparsification-step",
        "2",
    ]
    assert main(args) == 0
    rows = (tmp_path / "o2" / "table1.csv").read_text().splitlines()
    assert rows[1].endswith(",first,True")
    html = (tmp_path / "o2" / "report.html").read_text()
    assert "[9] are not finished" in html
    assert "top-label confidence" in html


def test_report_missing_step_in_progress_and_no_full(tmp_path: Path) -> None:
    root = make_fake_run(
        tmp_path / "my run #1?",  # a folder name that needs URI escaping
        strategies=["random", "ensemble-entropy"],
        repeats=2,
        n_steps=5,
        n_test=60,
        n_pool=1500,
        skip_steps={("ensemble-entropy", 1): [2, 4]},
    )
    # a step in progress: arrays written but no steps row -> not finished, never read
    con = create_ledger(root / "ledgers" / "mc-entropy__r0.sqlite", "mc-entropy", 0)
    write_step(con, 0, 1000, 0.7, 0.02)
    with con:
        con.execute(
            "INSERT INTO arrays VALUES (1, 'test_probs_unc', ?)", (npy(np.zeros((3, 5), np.float32)),)
        )
    con.close()
    # a ledger that was just created (schema, no rows) and one that is an empty file
    create_ledger(root / "ledgers" / "mc-mi__r0.sqlite", "mc-mi", 0).close()
    (root / "ledgers" / "softmax-entropy__r0.sqlite").touch()
    led = Ledger(root / "ledgers" / "mc-entropy__r0.sqlite")
    assert led.finished_steps() == [0] and led.array(1, "test_probs_unc") is None
    (root / "full" / "metrics.json").unlink()
    page = build_report(root, tmp_path / "out", options=FAST)
    html = page.read_text()
    assert "full/metrics.json" in html and "Skipped" in html
    status = (tmp_path / "out" / "status.csv").read_text()
    assert "2, 4" in status  # the missing step is reported
    assert (tmp_path / "out" / "fig3_learning_curves.png").is_file()
    assert (tmp_path / "out" / "fig5_class_distribution.png").is_file()
    # the repeats set aside as unfinished are in the progress table, marked, not dropped
    rows = list(csv.DictReader(io.StringIO(status)))
    assert {(r["strategy"], r["repeat"], r["state"]) for r in rows if r["state"] != "used"} == {
        ("MC-dropout + MI", "0", "unfinished, left out"),
        ("Softmax + Entropy", "0", "unfinished, left out"),
    }
    # the page links its figures relatively: moved as a folder, it still shows every one
    moved = (tmp_path / "out").rename(tmp_path / "moved #1?")
    linked = _linked_pngs(moved / "report.html")
    assert linked and all(p.is_file() and p.parent == moved for p in linked)


def test_report_pretrained_setting_has_fig7(tmp_path: Path) -> None:
    classes = ["Small Vehicle", "Human", "Background"]
    root = make_fake_run(
        tmp_path / "P",
        strategies=["random", "ensemble-entropy"],
        repeats=2,
        n_steps=4,
        n_test=60,
        n_pool=1500,
        setting="pretrained",
        classes=classes,
    )
    page = build_report(root, options=FAST)
    out = root / "report"
    assert (out / "fig7_pretrained.png").is_file() and not (out / "fig3_learning_curves.png").exists()
    assert "Fig. 7" in page.read_text() and "Background" in (out / "class_distribution.csv").read_text()
    # a perfect run can carry the second setting along
    perf = make_fake_run(
        tmp_path / "Q",
        strategies=["random", "ensemble-entropy"],
        repeats=1,
        n_steps=3,
        n_test=40,
        n_pool=1000,
        recall=False,
        with_arrays=False,
    )
    assert main(["report", str(perf), "--pretrained-run", str(root), "--dpi", "40"]) == 0
    html = (perf / "report" / "report.html").read_text()
    assert (perf / "report" / "fig7_pretrained.png").is_file() and "0.862" in html
    assert "no stored test predictions" in html


def test_report_errors_are_clear(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path / "nope")]) == 1
    assert "run folder not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 1
    assert "no ledgers" in capsys.readouterr().err
    bad = tmp_path / "bad"
    (bad / "ledgers").mkdir(parents=True)
    (bad / "ledgers" / "random__r0.sqlite").write_text("not sqlite")
    assert main(["report", str(bad)]) == 1
    assert "random__r0.sqlite" in capsys.readouterr().err


def test_ledger_is_read_only_and_names(full_run: Path, tmp_path: Path) -> None:
    src = full_run / "ledgers" / "mc-mi__r1.sqlite"
    copy = tmp_path / "mc-mi__r1.sqlite"
    shutil.copy(src, copy)
    before = copy.read_bytes()
    led = Ledger(copy)
    assert (led.strategy, led.repeat) == ("mc-mi", 1)
    assert led.test_labels is not None and led.test_labels.shape == (120,)
    assert led.array(3, "test_probs_samples").shape == (120, 5, 5)
    assert led.array(99, "test_probs_unc") is None
    _, labels, ls = led.pool()
    assert (ls == 0).sum() > 0 and np.isnan(ls).sum() > 0 and labels.min() >= 0
    assert copy.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [copy.name]
    run = load_run(full_run)
    assert run.class_names[0] == "Small Vehicle" and run.strategies[0] == "random"
    assert [display_name(s) for s in run.strategies] == [
        "Baseline",
        "Softmax + Entropy",
        "MC-dropout + MI",
        "MC-dropout + Entropy",
        "Ensemble + MI",
        "Ensemble + Entropy",
    ]
    assert (
        display_name("mc-varratio") == "MC-dropout + Variation ratio" and display_name("my-own") == "my-own"
    )
    assert json.loads((full_run / "run.json").read_text())["repeats"] == 2


def test_reads_ledgers_written_by_the_active_writer(tmp_path: Path) -> None:
    """Contract check against the real writer (skipped without active/); eval itself never imports it."""
    ledger_mod = pytest.importorskip("active.ledger")
    rng = np.random.default_rng(0)
    pool_labels = rng.integers(0, 5, size=300)
    test_labels = rng.integers(0, 5, size=40)
    for s in ("random", "ensemble-entropy"):
        led = ledger_mod.Ledger(tmp_path / "RUN" / "ledgers" / f"{s}__r0.sqlite")
        led.initialise(
            strategy=s,
            repeat=0,
            seed=0,
            config={"a": 1},
            n_pool=300,
            pool_labels=pool_labels,
            test_labels=test_labels,
            test_targets=np.zeros((40, 4), np.float32),
        )
        order = rng.permutation(300)
        for k in range(3):
            batch = order[k * 50 : (k + 1) * 50]
            probs = rng.dirichlet(np.ones(5), size=40).astype(np.float32)
            led.commit_step(
                k,
                batch,
                pool_labels[batch],
                {
                    "n_labelled": 50 * (k + 1),
                    "accuracy": 0.5 + 0.1 * k,
                    "mse": 0.1 - 0.02 * k,
                    "per_class_accuracy": {"Small Vehicle": 0.5, "Human": float("nan")},
                },
                {
                    "test_probs": probs,
                    "test_probs_unc": probs,
                    "test_probs_samples": probs[:, :, None].astype(np.float16),
                    "pool_scores": np.zeros(300, np.float32),
                    "test_boxes": np.zeros((40, 4), np.float32),
                },
            )
        led.close()
    run = load_run(tmp_path / "RUN")
    led = run.ledgers["ensemble-entropy"][0]
    assert led.finished_steps() == [0, 1, 2] and led.config == {"a": 1}
    st = led.steps()
    assert st.columns["accuracy"].tolist() == pytest.approx([0.5, 0.6, 0.7])
    assert np.isnan(st.per_class_accuracy[0]["Human"])
    assert led.array(2, "test_probs_unc").shape == (40, 5)
    page = build_report(tmp_path / "RUN", options=FAST)
    assert (page.parent / "fig5_class_distribution.png").is_file()


def test_class_distribution_by_hand_with_unequal_repeats(tmp_path: Path) -> None:
    from eval.classdist import class_distribution

    root = tmp_path / "RUN"
    labels = [0, 0, 0, 0, 1, 1, 1, 1]  # pool; sample 0 and 4 are the initial set
    # (strategy, repeat): labelled_step per sample, finished steps
    spec = {
        ("random", 0): ([0, 1, 2, None, 0, None, None, None], [0, 1, 2]),
        ("ensemble-entropy", 0): ([0, None, None, None, 0, 1, 2, None], [0, 1, 2]),
        # a repeat one step behind; its step-2 label is marked but the step is not finished
        ("ensemble-entropy", 1): ([0, 1, None, None, 0, 2, None, None], [0, 1]),
    }
    for (s, r), (lsteps, finished) in spec.items():
        con = create_ledger(root / "ledgers" / f"{s}__r{r}.sqlite", s, r)
        with con:
            con.executemany("INSERT INTO pool VALUES (?, ?, ?)", list(zip(range(8), labels, lsteps)))
        for k in finished:
            write_step(con, k, 2 + k, 0.5, 0.1)
        con.close()
    (root / "run.json").write_text(json.dumps({"setting": "perfect", "config": {"class_names": ["A", "B"]}}))
    cd = class_distribution(load_run(root))
    assert cd.class_names == ["A", "B"] and cd.steps.tolist() == [1, 2]
    # unlabelled pool: 3 of A, 3 of B. Baseline: A 1/3, 2/3; B 0, 0.
    np.testing.assert_allclose(cd.baseline_fraction, [[1 / 3, 2 / 3], [0, 0]])
    # ensemble: step 1 mean of r0 (A 0, B 1/3) and r1 (A 1/3, B 0); step 2 only r0 (A 0, B 2/3)
    np.testing.assert_allclose(cd.strategy_fraction, [[1 / 6, 0], [1 / 6, 2 / 3]])
    np.testing.assert_allclose(cd.relative, [[1 / 6 - 1 / 3, -2 / 3], [1 / 6, 2 / 3]])
    np.testing.assert_allclose(cd.pool_share, [0.5, 0.5])


def _set_loop(run: Path, steps: int) -> None:
    """Give a fake run a config with a loop section (as the active runner writes it)."""
    info = json.loads((run / "run.json").read_text())
    info["config"] = {
        "class_names": info["config"]["class_names"],
        "loop": {"steps": steps, "query_size": 200},
    }
    (run / "run.json").write_text(json.dumps(info))


def test_extend_run_takes_the_longer_baseline(tmp_path: Path) -> None:
    from eval.ledger_io import extend_run
    from eval.tables import table_one

    grid = make_fake_run(
        tmp_path / "grid",
        strategies=["random", "ensemble-entropy"],
        n_steps=10,
        n_pool=8000,
        with_arrays=False,
    )
    longer = make_fake_run(
        tmp_path / "long", strategies=["random"], n_steps=22, n_pool=8000, with_arrays=False
    )
    _set_loop(grid, 10)
    _set_loop(longer, 22)
    run = load_run(grid)
    cell = {c.level: c for c in table_one(run).cells["random"] if c.task == "cls"}
    assert cell[0.05].n_mean is None  # the grid's Baseline never gets within 5 points of 0.9

    ext = extend_run(run, load_run(longer))
    assert [len(led.finished_steps()) for led in ext.ledgers["random"]] == [23, 23]
    assert [len(led.finished_steps()) for led in ext.ledgers["ensemble-entropy"]] == [11, 11]
    assert any("random repeat 0: 23 finished steps" in n and "at most 0.0000" in n for n in ext.notes)
    t1 = table_one(ext)
    base = {c.level: c for c in t1.cells["random"] if c.task == "cls"}
    ens = {c.level: c for c in t1.cells["ensemble-entropy"] if c.task == "cls"}
    # acc = 0.895 - 0.3 exp(-(n - 1000) / tau): within 0.05 from n - 1000 >= 3794 (tau 2000) / 1707 (900)
    assert base[0.05].n_mean == 1000 + 19 * 200
    assert ens[0.05].n_mean == 1000 + 9 * 200
    assert ens[0.05].saving == pytest.approx(100 * (1 - 2800 / 4800), abs=0.5)
    assert not ens[0.05].saving_is_bound

    # the CLI: same numbers in the written table
    out = tmp_path / "rep"
    assert main(["report", str(grid), "--extend", str(longer), "--out", str(out), "--dpi", "40"]) == 0
    assert "4800" in (out / "table1.md").read_text()


def test_extend_run_refuses_another_config_or_store(tmp_path: Path) -> None:
    from eval.ledger_io import extend_run

    a = make_fake_run(tmp_path / "a", strategies=["random"], n_steps=2, with_arrays=False)
    b = make_fake_run(tmp_path / "b", strategies=["random"], n_steps=4, with_arrays=False)
    _set_loop(a, 2)
    _set_loop(b, 4)
    info = json.loads((b / "run.json").read_text())
    info["config"]["loop"]["query_size"] = 100
    (b / "run.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"another config \(sections \['loop'\]\)"):
        extend_run(load_run(a), load_run(b))
    info["config"]["loop"]["query_size"] = 200
    info["stores"]["test"] = "elsewhere/test"
    (b / "run.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="test store"):
        extend_run(load_run(a), load_run(b))


def test_iou_breakdown_by_hand_and_in_the_report(tmp_path: Path) -> None:
    """The second setting's IoU breakdown: queried shares and per-group accuracy, computed by hand from
    the fake ledgers and stores; a run whose stores are elsewhere skips the section with the reason."""
    from eval.bands import IOU_GROUPS, group_index, iou_breakdown
    from frustum.store import empty_table, write_store

    classes = ["Small Vehicle", "Human", "Background"]
    n_pool, n_test = 1500, 60
    root = make_fake_run(
        tmp_path / "P",
        strategies=["random", "ensemble-entropy"],
        repeats=2,
        n_steps=3,
        n_test=n_test,
        n_pool=n_pool,
        setting="pretrained",
        classes=classes,
    )
    page = build_report(root, options=FAST)
    assert "Skipped: the pool store nowhere/pool" in page.read_text()

    rng = np.random.default_rng(3)
    ious = {}
    for key, n in (("pool", n_pool), ("test", n_test)):
        table = empty_table(n)
        table["iou"] = rng.choice([0.05, 0.15, 0.3, 0.6, 0.9], size=n)
        ious[key] = table["iou"].astype(float)
        write_store(
            root / "stores" / key,
            np.zeros((n, 2, 4, 4), np.float16),
            np.zeros((n, 4), np.float32),
            rng.integers(0, 3, n),
            table,
            {
                "class_names": classes,
                "background": 2,
                "normalisers": {"w": 3.0, "l": 8.0, "h": 3.0, "d": 80.0},
                "size": 4,
            },
        )
    info = json.loads((root / "run.json").read_text())
    info["stores"] = {"pool": "stores/pool", "val": "stores/test", "test": "stores/test"}
    (root / "run.json").write_text(json.dumps(info))

    run = load_run(root)
    b = iou_breakdown(run)
    assert b.groups == tuple(g[0] for g in IOU_GROUPS)
    pool_g, test_g = group_index(ious["pool"]), group_index(ious["test"])
    np.testing.assert_allclose(b.test_share, np.bincount(test_g, minlength=5) / n_test)
    last = min(max(led.finished_steps()) for s in run.strategies for led in run.ledgers[s])
    assert b.step == last
    for s in run.strategies:
        picked, accs = [], []
        for led in run.ledgers[s]:
            sample, _, lstep = led.pool()
            picked.append(sample[np.nan_to_num(lstep, nan=-1) >= 1])
            right = led.array(last, "test_probs").argmax(1) == led.test_labels
            accs.append([right[test_g == k].mean() if (test_g == k).any() else np.nan for k in range(5)])
        queried = np.bincount(pool_g[np.concatenate(picked)], minlength=5)
        np.testing.assert_allclose(b.queried_share[s], queried / queried.sum())
        np.testing.assert_allclose(b.test_accuracy[s], np.mean(accs, axis=0))
    # the pool holds no 0.2-0.5 proposal in a real run, but this fake one does: it is counted like any group
    assert b.pool_share[2] > 0
    page = build_report(root, options=FAST)
    assert (root / "report" / "fig_iou_breakdown.png").is_file()
    csv = (root / "report" / "iou_breakdown.csv").read_text()
    assert "0.2-0.5 band" in csv and "Ensemble + Entropy" in csv


def test_report_savings_intervals_per_set_and_pooled(tmp_path: Path) -> None:
    kw = dict(strategies=["random", "ensemble-entropy"], repeats=3, n_steps=24, n_pool=8000, noise=0.004)
    a = make_fake_run(tmp_path / "A", seed=1, with_arrays=False, **kw)
    b = make_fake_run(tmp_path / "B", seed=2, with_arrays=False, **kw)
    out = tmp_path / "rep"
    args = ["report", str(a), "--replicate", str(b), "--out", str(out), "--dpi", "40", "--bootstrap", "200"]
    assert main(args + ["--crossing", "interpolate"]) == 0
    rows = list(csv.DictReader((out / "savings.csv").open()))
    sets = {r["data sets"] for r in rows}
    set_level = "over the 2 data sets (sets, then repeats, drawn)"
    assert sets == {"data set 1 (A)", "data set 2 (B)", "pooled over the data sets", set_level}
    pooled = [r for r in rows if r["data sets"].startswith("pooled") and r["task"] == "cls"]
    assert {int(r["repeats"]) for r in pooled} == {6}
    two_stage = [r for r in rows if r["data sets"] == set_level and r["task"] == "cls"]
    assert {r["resample"] for r in two_stage} == {"sets"} and {r["resample"] for r in pooled} == {"repeats"}
    # the same point estimate (the pooled mean curves), only the interval's resampling differs
    assert [r["saving_percent"] for r in two_stage] == [r["saving_percent"] for r in pooled]
    for r in pooled + two_stage:
        if r["saving_percent"] != "" and r["lo"] != "":
            assert float(r["lo"]) <= float(r["saving_percent"]) <= float(r["hi"])
    page = (out / "report.html").read_text()
    assert "savings with 95% intervals" in page and "interpolated between the two steps" in page
    assert "Compute per run" in page


def test_the_report_names_the_network_the_loop_trained() -> None:
    from eval.report.overview import network_text

    net = {"size": 32, "n_conv": 4, "channels": 16, "pool": "max", "pool_out": 8, "pool_after": 1}
    text = network_text({"config": {"net": {**net, "fc": 256, "n_fc": 3, "dropout": 0.5}}})
    assert "maps of 32x32, 4 conv layers of 16 kernels, max pooling to 8x8 after layer 1" in text
    assert "3 FC layers of 256, dropout 0.5" in text and "heading" not in text
    assert "with a heading output" in network_text({"config": {"net": {**net, "heading": "bins"}}})
    assert network_text({"config": {}}) == "Network: not recorded in run.json."
