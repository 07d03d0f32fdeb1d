"""The loop end to end on tiny stores (seconds): steps, labels, arrays, resume, warm start."""

from __future__ import annotations

import json

import numpy as np
import pytest

from active.annotators import Answers, SimulatedAnnotator
from active.config import ActiveConfig, LoopConfig, consistent
from active.ledger import Ledger
from active.loop import ActiveRun, balanced_initial_set, ledger_path
from detector.model import NetConfig
from detector.train import NetTrainConfig
from frustum.config import ExtractConfig, FrustumConfig


def tiny_config(**loop) -> ActiveConfig:
    base = dict(initial_per_class=8, query_size=16, steps=3, mc_samples=4, ensemble_members=2)
    base.update(loop)
    cfg = ActiveConfig(
        extract=ExtractConfig(frustum=FrustumConfig(size=12, context=1)),
        net=NetConfig(size=12, num_classes=3, channels=4, pool_out=4, fc=16, n_fc=3, dropout=0.5),
        train=NetTrainConfig(epochs=3, batch_size=16, patience=0),
        loop=LoopConfig(**base),
    )
    return consistent(cfg, num_classes=3)


def test_balanced_initial_set():
    labels = np.array([0] * 50 + [1] * 30 + [2] * 5)
    s = balanced_initial_set(labels, 10, seed=0)
    assert np.bincount(labels[s]).tolist() == [10, 10, 5]
    assert len(np.unique(s)) == len(s)
    np.testing.assert_array_equal(s, balanced_initial_set(labels, 10, seed=0))
    assert not np.array_equal(s, balanced_initial_set(labels, 10, seed=1))


@pytest.mark.parametrize("strategy", ["random", "mc-mi", "ensemble-entropy"])
def test_loop_end_to_end(tmp_path, opened, strategy):
    cfg = tiny_config()
    run = ActiveRun(tmp_path, strategy, 0, cfg, opened["pool"], opened["val"], opened["test"])
    assert run.run() == 3
    run.close()
    with Ledger(ledger_path(tmp_path, strategy, 0)) as led:
        steps = led.steps()
        assert [r["step"] for r in steps] == [0, 1, 2, 3]
        n0 = steps[0]["n_labelled"]
        assert [r["n_labelled"] for r in steps] == [n0, n0 + 16, n0 + 32, n0 + 48]
        samples, labels, lstep = led.labelled()
        assert np.bincount(lstep).tolist() == [n0, 16, 16, 16]
        np.testing.assert_array_equal(labels, opened["pool"].labels[samples])
        for r in steps:
            assert 0 <= r["accuracy"] <= 1 and r["mse"] >= 0 and r["checkpoint_sha"]
            pca = json.loads(r["per_class_accuracy"])
            assert set(pca) == {"Small Vehicle", "Human", "Truck"}
        n_test, n_pool = len(opened["test"]), len(opened["pool"])
        s = 2 if strategy == "ensemble-entropy" else 4 if strategy == "mc-mi" else 1
        assert led.array(3, "test_probs").shape == (n_test, 3)
        assert led.array(3, "test_probs_samples").shape == (n_test, 3, s)
        assert led.array(3, "test_probs_samples").dtype == np.float16
        assert led.array(3, "test_boxes").shape == (n_test, 4)
        assert led.array(-1, "test_labels").shape == (n_test,)
        sc = led.array(2, "pool_scores")
        assert sc.shape == (n_pool,)
        # scores exist exactly for the samples unlabelled before step 2; the queried ones score highest
        before = lstep < 2
        assert np.isnan(sc[samples[before]]).all()
        assert np.isfinite(sc).sum() == n_pool - before.sum()
        q = samples[lstep == 2]
        rest = np.setdiff1d(np.flatnonzero(np.isfinite(sc)), q)
        assert sc[q].min() >= sc[rest].max()
        if strategy == "random":
            assert steps[-1]["ensemble_accuracy"] is None
        else:  # the ensemble average, or the MC-dropout mean
            assert 0 <= steps[-1]["ensemble_accuracy"] <= 1
        assert (steps[-1]["ensemble_mse"] is not None) == (strategy == "ensemble-entropy")
    # only the newest step's networks stay on disk
    ck = sorted(p.name for p in (tmp_path / "checkpoints" / f"{strategy}__r0").iterdir())
    assert ck == ["step_003"]


def test_resume_is_a_no_op_when_done_and_continues_when_extended(tmp_path, opened):
    cfg = tiny_config(steps=1)
    run = ActiveRun(tmp_path, "softmax-entropy", 1, cfg, opened["pool"], opened["val"], opened["test"])
    run.run()
    rows = run.ledger.steps()
    run.close()
    again = ActiveRun(tmp_path, "softmax-entropy", 1, cfg, opened["pool"], opened["val"], opened["test"])
    assert again.run() == 1
    assert again.ledger.steps() == rows  # nothing redone
    again.close()
    # more steps on a finished run: the finished steps stay as they are, the loop goes on, the ledger records
    # the new length, and the result is the one a run made with that length from the start has
    more = ActiveRun(
        tmp_path, "softmax-entropy", 1, tiny_config(steps=2), opened["pool"], opened["val"], opened["test"]
    )
    assert more.run() == 2
    longer = more.ledger.steps()
    assert longer[:2] == rows and [r["step"] for r in longer] == [0, 1, 2]
    assert json.loads(more.ledger.config()["config"])["loop"]["steps"] == 2
    labelled = more.ledger.labelled()
    more.close()
    fresh = ActiveRun(
        tmp_path / "fresh",
        "softmax-entropy",
        1,
        tiny_config(steps=2),
        opened["pool"],
        opened["val"],
        opened["test"],
    )
    fresh.run()
    for a, b in zip(fresh.ledger.labelled(), labelled):
        np.testing.assert_array_equal(a, b)
    assert [r["accuracy"] for r in fresh.ledger.steps()] == [r["accuracy"] for r in longer]
    fresh.close()
    # another config for the same ledger is refused, naming the difference
    with pytest.raises(ValueError, match="another run"):
        ActiveRun(
            tmp_path,
            "softmax-entropy",
            1,
            tiny_config(steps=2, query_size=5),
            opened["pool"],
            opened["val"],
            opened["test"],
        )


def test_lost_checkpoint_is_rebuilt_identically(tmp_path, opened):
    cfg = tiny_config(steps=2)
    a = ActiveRun(tmp_path / "a", "mc-entropy", 0, cfg, opened["pool"], opened["val"], opened["test"])
    a.run()
    b = ActiveRun(
        tmp_path / "b", "mc-entropy", 0, tiny_config(steps=1), opened["pool"], opened["val"], opened["test"]
    )
    b.run()
    b.close()
    import shutil

    shutil.rmtree(tmp_path / "b" / "checkpoints")
    # same seeds, same labels: the rebuilt step-1 networks query exactly what run a queried at step 2
    b2 = ActiveRun(
        tmp_path / "b", "mc-entropy", 0, tiny_config(steps=1), opened["pool"], opened["val"], opened["test"]
    )
    batch, scores, _ = b2.select(2)
    sa, _, la = a.ledger.labelled()
    np.testing.assert_array_equal(batch, sa[la == 2])
    np.testing.assert_array_equal(scores, a.ledger.array(2, "pool_scores"))


def test_target_stops_early(tmp_path, opened):
    cfg = tiny_config(steps=5, target_accuracy=0.05)
    run = ActiveRun(tmp_path, "ensemble-mi", 0, cfg, opened["pool"], opened["val"], opened["test"])
    assert run.run() == 0  # the target is reached at step 0: stop
    run.close()


def test_warm_start_fine_tunes_the_previous_networks(tmp_path, opened, monkeypatch):
    import active.estimators as est_mod

    seen = []
    real = est_mod.Estimator.fit

    def spy(self, train, val, seed, init_states=None, resume_dir=None):
        seen.append(init_states is not None)
        return real(self, train, val, seed, init_states, resume_dir)

    monkeypatch.setattr(est_mod.Estimator, "fit", spy)
    monkeypatch.setattr(est_mod.EnsembleEstimator, "fit", lambda self, *a, **k: spy(self, *a, **k))
    run = ActiveRun(
        tmp_path,
        "ensemble-mi",
        0,
        tiny_config(steps=2, warm_start=True),
        opened["pool"],
        opened["val"],
        opened["test"],
    )
    assert run.run() == 2
    assert seen == [False, True, True]


def test_a_killed_ensemble_step_keeps_its_finished_members(tmp_path, opened, monkeypatch):
    """Killed after the first member of step 1 finished: the resumed step keeps that member (its saved
    state sits in step_001.training/), ends as an uninterrupted run does, and removes the folder."""
    import os

    import detector.train_state as dt
    from active.loop import training_dir

    cfg = tiny_config(steps=1)
    real_save = dt.save_resume_state
    seen = []

    class Killed(Exception):
        pass

    def save_then_die(path, st):
        real_save(path, st)
        if st["finished"] and "step_001.training" in str(path):
            seen.append(path)
            raise Killed

    monkeypatch.setattr(dt, "save_resume_state", save_then_die)
    run = ActiveRun(
        tmp_path / "run", "ensemble-entropy", 0, cfg, opened["pool"], opened["val"], opened["test"]
    )
    with pytest.raises(Killed):
        run.run()
    run.close()
    folder = training_dir(tmp_path / "run", "ensemble-entropy", 0, 1)
    assert [p.name for p in folder.iterdir()] == [os.path.basename(seen[0])]
    assert not training_dir(tmp_path / "run", "ensemble-entropy", 0, 0).exists()  # step 0: committed
    monkeypatch.setattr(dt, "save_resume_state", real_save)
    again = ActiveRun(
        tmp_path / "run", "ensemble-entropy", 0, cfg, opened["pool"], opened["val"], opened["test"]
    )
    assert again.run() == 1
    again.close()
    assert not folder.exists()
    ref = ActiveRun(
        tmp_path / "ref", "ensemble-entropy", 0, cfg, opened["pool"], opened["val"], opened["test"]
    )
    ref.run()
    ref.close()
    with (
        Ledger(ledger_path(tmp_path / "run", "ensemble-entropy", 0)) as a,
        Ledger(ledger_path(tmp_path / "ref", "ensemble-entropy", 0)) as b,
    ):
        for x, y in zip(a.labelled(), b.labelled()):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a.array(1, "test_probs"), b.array(1, "test_probs"))
        # every member's test predictions: the kept member and the retrained one
        np.testing.assert_array_equal(a.array(1, "test_probs_samples"), b.array(1, "test_probs_samples"))


def test_loop_with_a_batch_aware_query(tmp_path, opened):
    """ensemble-badge: the batch comes from `select_batch` (k-means++), every step queries the full size
    from the unlabelled pool, and the pool scores are the entropies of the step's networks."""
    cfg = tiny_config(steps=2)
    run = ActiveRun(tmp_path, "ensemble-badge", 0, cfg, opened["pool"], opened["val"], opened["test"])
    assert run.run() == 2
    run.close()
    with Ledger(ledger_path(tmp_path, "ensemble-badge", 0)) as led:
        samples, _labels, lstep = led.labelled()
        n0 = int((lstep == 0).sum())
        assert np.bincount(lstep).tolist() == [n0, 16, 16]
        sc = led.array(2, "pool_scores")
        q = samples[lstep == 2]
        assert np.isfinite(sc[q]).all()
        n_cls = 3
        assert 0 <= np.nanmin(sc) and np.nanmax(sc) <= np.log(n_cls) + 1e-6


@pytest.mark.parametrize("strategy", ["ensemble-location", "ensemble-entropy-location", "mc-location"])
def test_loop_with_a_location_query(tmp_path, opened, strategy):
    """The location queries score the spread of the members' (or the dropout passes') boxes: metres for
    `location` (>= 0, not all equal), ranks in (0, 1] for the combination; the batch is the top k."""
    import dataclasses

    cfg = tiny_config(steps=2)
    if strategy.startswith("mc"):
        with pytest.raises(ValueError, match="box_dropout"):
            ActiveRun(tmp_path / "no", strategy, 0, cfg, opened["pool"], opened["val"], opened["test"])
        cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, box_dropout=True))
    run = ActiveRun(tmp_path, strategy, 0, cfg, opened["pool"], opened["val"], opened["test"])
    assert run.run() == 2
    run.close()
    with Ledger(ledger_path(tmp_path, strategy, 0)) as led:
        samples, _labels, lstep = led.labelled()
        sc = led.array(2, "pool_scores")
        q = samples[lstep == 2]
        rest = np.setdiff1d(np.flatnonzero(np.isfinite(sc)), q)
        assert len(q) == 16 and sc[q].min() >= sc[rest].max()
        finite = sc[np.isfinite(sc)]
        assert finite.min() >= 0 and np.ptp(finite) > 0
        if "entropy" in strategy:
            assert finite.max() <= 1.0


class Oracle:
    """An annotator of one's own: the pool's classes, its boxes in metres (from the store's targets)."""

    def __init__(self, pool) -> None:
        self.pool, self.asked = pool, []
        self.den = pool.box_scale.scale

    def label(self, samples: np.ndarray) -> Answers:
        samples = np.asarray(samples, dtype=np.int64)
        self.asked.append(samples.copy())
        targets = np.asarray(self.pool.targets, dtype=np.float32)[samples]
        return Answers(samples, np.asarray(self.pool.labels)[samples], targets, targets * self.den)


class Truthful(Oracle):
    """One's own annotator that knows the pool's labels beforehand, as the simulator does."""

    name = "simulated"

    @property
    def ground_truth(self) -> np.ndarray:
        return np.asarray(self.pool.labels)

    def label(self, samples: np.ndarray) -> Answers:
        self.asked.append(np.asarray(samples))
        return SimulatedAnnotator(self.pool).label(samples)


def test_an_annotator_of_ones_own_drives_the_run(tmp_path, opened):
    pool = opened["pool"]
    oracle = Oracle(pool)
    run = ActiveRun(
        tmp_path, "ensemble-entropy", 0, tiny_config(steps=2), pool, opened["val"], opened["test"], oracle
    )
    assert run.run() == 2
    led = run.ledger
    assert json.loads(led.config()["config"])["annotator"] == "Oracle"  # its class name: it has no name
    samples, labels, lstep = led.labelled()
    # every batch was asked of the oracle, and its answers are the ledger's labels and kept sizes
    assert [len(a) for a in oracle.asked] == [24, 16, 16]
    for k, asked in enumerate(oracle.asked):
        np.testing.assert_array_equal(asked, samples[lstep == k])
    np.testing.assert_array_equal(labels, pool.labels[samples])
    answers = led.answers()
    assert sorted(answers) == samples.tolist()
    s = int(samples[0])
    assert answers[s][1:] == pytest.approx((pool.targets[s] * oracle.den).tolist(), rel=1e-6)
    # without ground truth the pool's other labels stay unknown, and step 0 is a uniform random draw of
    # initial_per_class x classes samples (the class-balanced set would be 8 of each)
    unasked = np.setdiff1d(np.arange(len(pool)), samples)
    assert (led.pool_labels()[unasked] == -1).all()
    assert sorted(np.bincount(labels[lstep == 0], minlength=3).tolist()) != [8, 8, 8]
    run.close()


def test_the_simulator_as_an_object_or_ones_own_gives_the_same_ledger(tmp_path, opened):
    """The name, the simulator and an annotator with the same name, ground truth and answers: one ledger."""
    pool, val, test = opened["pool"], opened["val"], opened["test"]
    cfg = tiny_config(steps=1)
    truthful = Truthful(pool)
    for where, annotator in (("name", "simulated"), ("object", SimulatedAnnotator(pool)), ("own", truthful)):
        run = ActiveRun(tmp_path / where, "random", 0, cfg, pool, val, test, annotator=annotator)
        run.run()
        run.close()
    assert [len(a) for a in truthful.asked] == [24, 16]
    with (
        Ledger(ledger_path(tmp_path / "name", "random", 0)) as a,
        Ledger(ledger_path(tmp_path / "object", "random", 0)) as b,
        Ledger(ledger_path(tmp_path / "own", "random", 0)) as c,
    ):
        assert a.config() == b.config() == c.config()
        np.testing.assert_array_equal(a.pool_labels(), pool.labels)  # the ground truth, from the start
        _, la, sa = a.labelled()
        assert np.bincount(la[sa == 0]).tolist() == [8, 8, 8]  # class-balanced over it
        for other in (b, c):
            for x, y in zip(a.labelled(), other.labelled()):
                np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(a.pool_labels(), other.pool_labels())
            np.testing.assert_array_equal(a.array(1, "test_probs"), other.array(1, "test_probs"))
            assert [r["accuracy"] for r in a.steps()] == [r["accuracy"] for r in other.steps()]
            assert other.answers() == {}  # the simulator's answers give no sizes: the store's targets


def test_a_person_answers_through_the_pending_batch(tmp_path, opened):
    pool, val, test = opened["pool"], opened["val"], opened["test"]
    cfg = tiny_config(steps=1)
    run = ActiveRun(tmp_path, "softmax-entropy", 0, cfg, pool, val, test, annotator="person")
    assert run.waits_for_person and run.annotator_name == "person"
    with pytest.raises(ValueError, match="a person labels this run"):
        run.run()
    with pytest.raises(ValueError, match="answers this run's batches later"):
        run.annotator.label(np.arange(3))
    assert run.waiting_batch() is None
    first = run.pending_batch()
    assert first.step == 0 and len(first.samples) == 24 and first.score_seconds == 0.0
    assert (run.ledger.pool_labels() == -1).all()  # no ground truth in the ledger
    other = ActiveRun(tmp_path, "softmax-entropy", 0, cfg, pool, val, test, annotator="person")
    mirror = other.pending_batch()  # another process takes the same batch
    other.close()
    assert mirror.step == 0 and mirror.samples.tolist() == first.samples.tolist()
    oracle = Oracle(pool)
    row = run.answer_batch(first, oracle.label(first.samples), label_seconds=np.full(24, 2.0))
    assert row["n_labelled"] == 24 and run.ledger.finished_steps() == [0]
    second = run.pending_batch()
    assert second.step == 1 and len(second.samples) == 16 and second.score_seconds > 0
    assert run.waiting_batch().samples.tolist() == second.samples.tolist()
    assert np.isnan(second.pool_scores[first.samples]).all()
    assert np.isfinite(second.pool_scores[second.samples]).all()
    run.answer_batch(second, oracle.label(second.samples))
    assert run.pending_batch() is None  # the run has all its steps
    assert sorted(run.ledger.answers()) == sorted([*first.samples.tolist(), *second.samples.tolist()])
    assert set(run.ledger.label_times().values()) == {2.0}
    assert json.loads(run.ledger.config()["config"])["annotator"] == "person"
    run.close()
    # an older run's name for a person opens as a person, recorded as it was
    old = ActiveRun(tmp_path / "old", "random", 0, cfg, pool, val, test, annotator="file")
    assert old.waits_for_person and json.loads(old.ledger.config()["config"])["annotator"] == "file"
    old.close()
    # a run whose annotator answers at once has no pending batch; an unknown name is refused
    sim = ActiveRun(tmp_path / "sim", "random", 0, cfg, pool, val, test, annotator=SimulatedAnnotator(pool))
    with pytest.raises(ValueError, match=r"its annotator \(simulated\) answers every query itself"):
        sim.pending_batch()
    sim.close()
    with pytest.raises(ValueError, match="unknown annotator 'robot'; known: file, person, simulated"):
        ActiveRun(tmp_path / "robot", "random", 0, cfg, pool, val, test, annotator="robot")
