"""The active-learning loop of Alg. 1 for one strategy and one repeat, kept in its SQLite ledger.

Steps: step 0 trains on a class-balanced random initial set; step k (k >= 1) scores the unlabelled pool
with the networks of step k-1 (estimator -> ``probs`` (N, C, S) -> query function), queries the top
``query_size``, has the annotator label them, retrains (from scratch; ``warm_start`` fine-tunes the step
k-1 networks), evaluates on the test store with the fair protocol and commits everything of the step in
one ledger transaction. The networks of the newest finished step stay on disk (checkpoint hashes in the
ledger), so a resumed run scores with exactly the networks it would have used; a missing or altered
checkpoint is rebuilt by retraining that step deterministically from the ledger's labels. While a step
trains, each network keeps its training state in ``step_NNN.training/`` beside the checkpoints, so a run
killed in the middle of an ensemble keeps its finished members and the others' saved epochs.

Seeds: repeat r has seed ``loop.seed + 1000 r``; the initial set depends on it only (the same for every
strategy of a repeat: a paired comparison), training and query randomness on (seed, step).

The run is given its annotator (`active.annotators.Annotator`): `run` drives one that answers at once (the
simulator, one's own); a person (`PersonAnnotator`) answers the run's pending batch later
(`ActiveRun.pending_batch`, `ActiveRun.answer_batch`: the labelling page and the file flow).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from active.annotators import (
    Annotator,
    Answers,
    PersonAnnotator,
    annotator_for,
    annotator_name,
    ground_truth,
)
from active.config import ActiveConfig, to_dict
from active.estimators import Estimator, Prediction, build_estimator
from active.ledger import Ledger
from active.queries import BoxSamples, Strategy, get_query, parse_strategy, score, select_batch

if TYPE_CHECKING:
    from detector.train import NetTrainConfig
    from frustum.store import SampleStore


def ledger_path(run_dir: str | Path, strategy: str, repeat: int) -> Path:
    return Path(run_dir) / "ledgers" / f"{strategy}__r{repeat}.sqlite"


def checkpoint_dir(run_dir: str | Path, strategy: str, repeat: int, step: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"{strategy}__r{repeat}" / f"step_{step:03d}"


def training_dir(run_dir: str | Path, strategy: str, repeat: int, step: int) -> Path:
    """Where a step's networks keep their training states while they train (a killed step goes on from
    them with the same labels: the queries are a deterministic function of the ledger); removed once the
    step is committed."""
    return checkpoint_dir(run_dir, strategy, repeat, step).with_name(f"step_{step:03d}.training")


def derive_seed(*parts: int) -> int:
    """A 31-bit seed from integers (independent streams for (seed, step, purpose))."""
    return int(np.random.SeedSequence([int(p) & 0xFFFFFFFF for p in parts]).generate_state(1)[0] & 0x7FFFFFFF)


@dataclass
class SampleSet:
    """What `detector.train.train_network` needs: maps (N,2,S,S), labels (N,), targets (N,4), background."""

    maps: np.ndarray
    labels: np.ndarray
    targets: np.ndarray
    background: int | None


class IndexedMaps:
    """A lazy row selection of a (memory-mapped) maps array: slicing reads only the rows asked for."""

    def __init__(self, maps: np.ndarray, index: np.ndarray) -> None:
        self.maps = maps
        self.index = np.asarray(index, dtype=np.int64)
        self.shape = (len(self.index), *maps.shape[1:])

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item: slice) -> np.ndarray:
        rows = self.index[item]
        return np.asarray(self.maps[rows]) if len(rows) else np.asarray(self.maps[:0])


def balanced_initial_set(labels: np.ndarray, per_class: int, seed: int) -> np.ndarray:
    """Sorted pool indices: ``per_class`` random samples of each class present (all of a smaller class)."""
    rng = np.random.default_rng(derive_seed(seed, 0, 11))
    out = []
    for c in np.unique(labels):
        idx = np.flatnonzero(labels == c)
        out.append(rng.choice(idx, size=min(per_class, len(idx)), replace=False))
    return np.sort(np.concatenate(out)) if out else np.zeros(0, np.int64)


def _kept_answers(answers: Answers, person: bool | None) -> dict[int, tuple[int, float, float, float, float]]:
    """The answers a step keeps in the ledger (`ActiveRun.complete`'s ``person``)."""
    rows = answers.as_rows() if person is not False else {}
    if person is None:
        given = np.isfinite(answers.sizes_m).all(axis=1)
        rows = {s: rows[s] for s in answers.samples[given].tolist()}
    return rows


def _nan_to_none(d: dict[str, float]) -> dict[str, float | None]:
    return {k: (None if v is None or (isinstance(v, float) and math.isnan(v)) else v) for k, v in d.items()}


@dataclass(frozen=True)
class PendingBatch:
    """The batch of ``step`` waiting for a person's answers: samples (K,) pool indices, pool_scores
    (N_pool,) float32 (NaN = labelled; None if not recorded), score_seconds spent scoring it (0 when an
    earlier process drew it)."""

    step: int
    samples: np.ndarray
    pool_scores: np.ndarray | None
    score_seconds: float = 0.0


class ActiveRun:
    """One strategy x repeat. ``pool``, ``val``, ``test``: `frustum.store.SampleStore`-like objects.

    annotator: who answers the queries (`active.annotators.Annotator`): an object with ``label(samples)
    -> Answers`` (`SimulatedAnnotator`, one's own), a `PersonAnnotator` (answers through `pending_batch`
    and `answer_batch`), or the name a run folder records (``simulated``, ``person``, ``file``:
    `active.annotators.annotator_for`). The ledger's config records its name. Without its
    ``ground_truth`` (a person's pool may be unlabelled: `frustum.store.UNKNOWN_LABEL`) nothing reads the
    pool store's labels.
    """

    def __init__(
        self,
        run_dir: str | Path,
        strategy: str,
        repeat: int,
        cfg: ActiveConfig,
        pool: SampleStore,
        val: SampleStore | None,
        test: SampleStore,
        annotator: Annotator | str = "simulated",
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.strategy: Strategy = parse_strategy(strategy)
        if get_query(self.strategy.query).uses_boxes and self.strategy.estimator == "mc":
            if not cfg.net.box_dropout:
                raise ValueError(
                    f"strategy {self.strategy.name!r}: MC-dropout gives the box a spread only when the box "
                    "output passes the dropout layers; set net.box_dropout: true (or use ensemble-...)"
                )
        self.repeat = int(repeat)
        self.cfg = cfg
        self.pool, self.val, self.test = pool, val, test
        self.annotator: Annotator = (
            annotator_for(annotator, pool) if isinstance(annotator, str) else annotator
        )
        self.annotator_name = annotator_name(self.annotator)
        truth = ground_truth(self.annotator)
        self.seed = int(cfg.loop.seed) + 1000 * self.repeat
        self.class_names = list(pool.class_names)
        self.background = pool.background
        self.log = log or (lambda s: None)
        for name, st in (("val", val), ("test", test)):
            if st is not None and list(st.class_names) != self.class_names:
                raise ValueError(f"{name} store classes {list(st.class_names)} differ from the pool's")
        self.ledger = Ledger(ledger_path(self.run_dir, self.strategy.name, self.repeat))
        self.ledger.initialise(
            strategy=self.strategy.name,
            repeat=self.repeat,
            seed=self.seed,
            config={**to_dict(cfg), "annotator": self.annotator_name},
            n_pool=len(pool),
            pool_labels=truth,
            test_labels=np.asarray(test.labels),
            test_targets=np.asarray(test.targets),
        )
        self._truth = truth
        self._score_seconds: dict[int, float] = {}  # step -> seconds, of the batches drawn here
        self._estimator: Estimator | None = None
        self._estimator_step: int | None = None
        self._test_maps: np.ndarray | None = None

    def close(self) -> None:
        self.ledger.close()

    # --- networks ------------------------------------------------------------------------------------------

    def new_estimator(self) -> Estimator:
        lc = self.cfg.loop
        return build_estimator(
            self.strategy.estimator,
            self.cfg.net,
            self.cfg.train,
            mc_samples=lc.mc_samples,
            ensemble_members=lc.ensemble_members,
            ensemble_strategy=lc.ensemble_strategy,
        )

    def _training_set(self, max_step: int, extra: Answers | None = None) -> SampleSet:
        """Labelled samples up to ``max_step`` (+ ``extra``): labels from the ledger, targets from a person's
        answers where given, else the pool store's."""
        samples, labels, steps = self.ledger.labelled()
        keep = steps <= max_step
        samples, labels = samples[keep], labels[keep]
        targets = np.asarray(self.pool.targets, dtype=np.float32)[samples].copy()
        answers = self.ledger.answers()
        if answers:
            den = self.pool.box_scale.scale
            for i, s in enumerate(samples.tolist()):
                if s in answers:
                    lab, *sz = answers[s]
                    is_bg = self.background is not None and lab == self.background
                    targets[i] = 0.0 if is_bg else np.asarray(sz) / den
        if extra is not None and len(extra.samples):
            samples = np.concatenate([samples, extra.samples])
            labels = np.concatenate([labels, extra.labels])
            targets = np.concatenate([targets, extra.targets.astype(np.float32)])
        order = np.argsort(samples, kind="stable")
        samples, labels, targets = samples[order], labels[order], targets[order]
        maps = np.asarray(self.pool.maps[samples]) if len(samples) else np.asarray(self.pool.maps[:0])
        return SampleSet(maps, labels.astype(np.int64), targets, self.background)

    def train_config_for(self, n: int) -> NetTrainConfig:
        """The training config for ``n`` labelled samples: epochs raised to reach ``loop.min_updates``."""
        tc, lc = self.cfg.train, self.cfg.loop
        if lc.min_updates <= 0 or n == 0:
            return tc
        per_epoch = math.ceil(n / tc.batch_size)
        epochs = min(max(tc.epochs, math.ceil(lc.min_updates / per_epoch)), max(lc.max_epochs, tc.epochs))
        return dataclasses.replace(tc, epochs=epochs)

    def _fit(self, step: int, train: SampleSet, previous: Estimator | None) -> tuple[Estimator, float]:
        est = self.new_estimator()
        est.train_cfg = self.train_config_for(len(train.labels))
        init = previous.states() if (self.cfg.loop.warm_start and previous is not None) else None
        t0 = time.perf_counter()
        resume = training_dir(self.run_dir, self.strategy.name, self.repeat, step)
        est.fit(train, self.val, seed=derive_seed(self.seed, step, 1), init_states=init, resume_dir=resume)
        return est, time.perf_counter() - t0

    def _drop_training_states(self, step: int) -> None:
        """Remove a step's training states once its networks are saved (`training_dir`)."""
        shutil.rmtree(training_dir(self.run_dir, self.strategy.name, self.repeat, step), ignore_errors=True)

    def _checkpoint_meta(self) -> dict[str, Any]:
        return {
            "class_names": self.class_names,
            "background": self.background,
            "normalisers": dict(self.pool.normalisers),
            "strategy": self.strategy.name,
            "repeat": self.repeat,
        }

    def estimator_for(self, step: int) -> Estimator:
        """The networks of finished step ``step``: in memory, from their checkpoint, or retrained."""
        if self._estimator is not None and self._estimator_step == step:
            return self._estimator
        row = self.ledger.step_row(step)
        if row is None:
            raise RuntimeError(f"step {step} is not finished")
        est = self.new_estimator()
        folder = checkpoint_dir(self.run_dir, self.strategy.name, self.repeat, step)
        try:
            est.load(folder, expect_sha=row["checkpoint_sha"])
        except (FileNotFoundError, ValueError) as e:
            # Deterministic rebuild: same labels, same seed (warm-start runs need the chain: rebuild it).
            self.log(f"{self.name}: step {step} networks unavailable ({e}); retraining them")
            prev = self.estimator_for(step - 1) if (self.cfg.loop.warm_start and step > 0) else None
            est, _ = self._fit(step, self._training_set(step), prev)
            est.save(folder, self._checkpoint_meta())
            self._drop_training_states(step)
        self._estimator, self._estimator_step = est, step
        return est

    @property
    def name(self) -> str:
        return f"{self.strategy.name}__r{self.repeat}"

    # --- the two halves of a step ------------------------------------------------------------------------

    def next_step(self) -> int:
        last = self.ledger.last_step()
        return 0 if last is None else last + 1

    def select(self, step: int) -> tuple[np.ndarray, np.ndarray, float]:
        """The batch of ``step``: (pool indices (k,), pool_scores (N_pool,) float32 NaN = labelled,
        seconds spent scoring)."""
        n_pool = len(self.pool)
        unl = self.ledger.unlabelled()
        scores_full = np.full(n_pool, np.nan, dtype=np.float32)
        if step == 0:
            return self.initial_batch(), scores_full, 0.0
        t0 = time.perf_counter()
        est = self.estimator_for(step - 1)
        maps = IndexedMaps(self.pool.maps, unl)
        boxes = None
        if get_query(self.strategy.query).uses_boxes:
            probs, t = est.predict_sample_boxes(maps, seed=derive_seed(self.seed, step, 2))
            boxes = BoxSamples.from_targets(t, self.pool.box_scale.scale, probs, self.background)
        else:
            probs = est.predict_samples(maps, seed=derive_seed(self.seed, step, 2))
        rng = np.random.default_rng(derive_seed(self.seed, step, 3))
        s = score(self.strategy.query, probs, rng, boxes)
        scores_full[unl] = s.astype(np.float32)
        chosen = select_batch(self.strategy.query, probs, s, self.cfg.loop.query_size, rng)
        return np.sort(unl[chosen]), scores_full, time.perf_counter() - t0

    def initial_batch(self) -> np.ndarray:
        """Step 0's batch, sorted int64 pool indices: class-balanced over the annotator's ground truth
        (`balanced_initial_set`, the paper's), else a uniform random draw of initial_per_class x classes
        unlabelled samples."""
        per_class = self.cfg.loop.initial_per_class
        if self._truth is not None:
            return balanced_initial_set(self._truth, per_class, self.seed).astype(np.int64)
        # Without labels (a person's pool) the draw is not spread over the image detector's classes: the
        # store does not keep them, and a random draw shows the person the pool's own mix, Background
        # proposals included, so step 0's network sees what it will score.
        unlabelled = self.ledger.unlabelled()
        rng = np.random.default_rng(derive_seed(self.seed, 0, 11))
        k = min(len(unlabelled), per_class * len(self.class_names))
        return np.sort(rng.choice(unlabelled, size=k, replace=False)).astype(np.int64)

    def _test_maps_cached(self) -> np.ndarray:
        if self._test_maps is None:
            self._test_maps = np.asarray(self.test.maps)  # float16 in memory, converted per batch
        return self._test_maps

    def complete(
        self,
        step: int,
        answers: Answers,
        pool_scores: np.ndarray,
        score_seconds: float,
        person: bool | None = None,
        label_seconds: np.ndarray | None = None,
    ) -> dict[str, Any]:
        """Train on the labelled set + ``answers``, evaluate, save the networks, commit the step. Returns
        the step's row. person: keep every answer's sizes (metres) in the ledger, which later steps train
        on (True), none (False), or those given (None: finite ``sizes_m``; the simulator gives none).
        label_seconds: (K,) seconds a person spent on each answer (in the order of ``answers.samples``;
        NaN = not measured), stored with the step (`Ledger.label_times`)."""
        if label_seconds is not None:
            label_seconds = np.asarray(label_seconds, dtype=np.float64).reshape(-1)
            if label_seconds.shape != answers.samples.shape:
                raise ValueError(
                    f"label_seconds has {label_seconds.size} values for {answers.samples.size} answers"
                )
            if np.any(label_seconds[np.isfinite(label_seconds)] < 0):
                raise ValueError("label_seconds must be >= 0 (NaN: not measured)")
        from detector.metrics import evaluate

        previous = self.estimator_for(step - 1) if (step > 0 and self.cfg.loop.warm_start) else None
        train = self._training_set(step - 1, extra=answers)
        est, train_seconds = self._fit(step, train, previous)
        pred: Prediction = est.predict(self._test_maps_cached(), seed=derive_seed(self.seed, step, 4))
        labels, targets = np.asarray(self.test.labels), np.asarray(self.test.targets)
        m = evaluate(pred.fair_probs, pred.fair_boxes, labels, targets, self.background, self.class_names)
        row: dict[str, Any] = {
            "accuracy": m["accuracy"],
            "mse": m["mse"],
            "mse_w": m["mse_w"],
            "mse_l": m["mse_l"],
            "mse_h": m["mse_h"],
            "mse_d": m["mse_d"],
            "per_class_accuracy": json.dumps(_nan_to_none(m["per_class_accuracy"])),
            "train_seconds": train_seconds,
            "score_seconds": score_seconds,
            "n_labelled": len(train.labels),
        }
        if pred.extra_probs is not None:
            e = evaluate(
                pred.extra_probs,
                pred.extra_boxes,  # type: ignore[arg-type]  # set with extra_probs (an ensemble's)
                labels,
                targets,
                self.background,
                self.class_names,
            )
            row["ensemble_accuracy"], row["ensemble_mse"] = e["accuracy"], e["mse"]
        elif (
            pred.samples.shape[2] > 1
        ):  # MC-dropout: the accuracy of the T-pass mean (its boxes: not sampled)
            row["ensemble_accuracy"] = (
                float((pred.mean_probs.argmax(axis=1) == labels).mean()) if len(labels) else None
            )
        folder = checkpoint_dir(self.run_dir, self.strategy.name, self.repeat, step)
        if folder.exists():  # left by a run killed before its commit: redo
            shutil.rmtree(folder)
        row["checkpoint_sha"] = est.save(folder, self._checkpoint_meta())
        arrays: dict[str, np.ndarray] = {
            "test_probs": pred.fair_probs.astype(np.float32),
            "test_probs_unc": pred.mean_probs.astype(np.float32),
            "test_probs_samples": pred.samples.astype(np.float16),
            "test_boxes": pred.fair_boxes.astype(np.float32),
            "pool_scores": np.asarray(pool_scores, dtype=np.float32),
        }
        times = None if label_seconds is None else dict(zip(answers.samples.tolist(), label_seconds.tolist()))
        self.ledger.commit_step(
            step,
            answers.samples,
            answers.labels,
            row,
            arrays,
            answers=_kept_answers(answers, person),
            label_seconds=times,
        )
        self._estimator, self._estimator_step = est, step
        self._drop_training_states(step)
        if self.cfg.loop.keep_checkpoints == "last" and step > 0:
            old = checkpoint_dir(self.run_dir, self.strategy.name, self.repeat, step - 1)
            shutil.rmtree(old, ignore_errors=True)
        return row

    # --- a person's pending batch --------------------------------------------------------------------------

    @property
    def waits_for_person(self) -> bool:
        """Whether a person answers this run, later, through its pending batch (`PersonAnnotator`)."""
        return isinstance(self.annotator, PersonAnnotator)

    def waiting_batch(self) -> PendingBatch | None:
        """The batch the ledger holds for a person's answers (drawn by `pending_batch`), or None."""
        pend = self.ledger.pending()
        if pend is None:
            return None
        step, samples, scores = pend
        return PendingBatch(step, samples, scores, self._score_seconds.get(step, 0.0))

    def pending_batch(self) -> PendingBatch | None:
        """The next step's batch for a person: the ledger's pending one, else drawn now (`select`) and
        recorded as pending (so every process shows the same). None when the run has all its steps or
        the pool is empty. A run whose annotator answers at once has none (ValueError)."""
        if not self.waits_for_person:
            raise ValueError(
                f"{self.name}: its annotator ({self.annotator_name}) answers every query itself; only a run "
                "a person labels (frustal active --annotator person) waits for answers"
            )
        step = self.next_step()
        pend = self.waiting_batch()
        if pend is not None and pend.step == step:
            return pend
        if self.done():
            return None
        batch, scores, secs = self.select(step)
        if len(batch) == 0:
            return None
        self.ledger.set_pending(step, batch, scores)
        self._score_seconds[step] = secs
        return self.waiting_batch()

    def answer_batch(
        self, batch: PendingBatch, answers: Answers, label_seconds: np.ndarray | None = None
    ) -> dict[str, Any]:
        """Commit a person's ``answers`` to the pending ``batch`` (`complete`, every answer's sizes kept;
        label_seconds (K,) as there). Returns the step's row."""
        scores = batch.pool_scores
        if scores is None:
            scores = np.full(len(self.pool), np.nan, np.float32)
        return self.complete(
            batch.step, answers, scores, batch.score_seconds, person=True, label_seconds=label_seconds
        )

    # --- the loop of an annotator that answers at once ------------------------------------------------------

    def done(self) -> bool:
        last = self.ledger.last_step()
        if last is None:
            return False
        if last >= self.cfg.loop.steps:
            return True
        target = self.cfg.loop.target_accuracy
        if target > 0:
            acc = self.ledger.step_row(last)["accuracy"]  # type: ignore[index]  # `last` is a committed step
            if acc is not None and acc >= target:
                return True
        return len(self.ledger.unlabelled()) == 0

    def run(self, on_step: Callable[[int, dict[str, Any]], None] | None = None) -> int:
        """Run (or resume) the loop with an annotator that answers at once until K steps, the target, or an
        empty pool. Returns the last finished step."""
        if self.waits_for_person:
            raise ValueError(
                f"{self.name}: a person labels this run: use `frustal label` or `frustal active query/label`"
            )
        while not self.done():
            step = self.next_step()
            batch, scores, secs = self.select(step)
            answers = self.annotator.label(batch)
            row = self.complete(step, answers, scores, secs)
            self.log(
                f"{self.name}: step {step} n={row.get('n_labelled', '?')} acc={row['accuracy']:.4f} "
                f"mse={row['mse']:.5f} train={row['train_seconds']:.1f}s"
            )
            if on_step is not None:
                on_step(step, row)
        last = self.ledger.last_step()
        return -1 if last is None else last
