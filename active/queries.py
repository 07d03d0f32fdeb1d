"""Query functions (acquisition functions): informativeness scores from predictive samples.

Every function takes ``probs`` of shape (N, C, S) -- N samples, C classes, S stochastic samples (MC-dropout
passes or ensemble members; S = 1 for a single softmax), each ``probs[n, :, s]`` a distribution -- and a
``numpy.random.Generator``, and returns scores (N,) float64, **higher = more informative = queried first**.
The loop has no special case for any of them: `random` is a query function that ignores ``probs``.
Entropies are in nats (natural log), so a uniform prediction over C classes scores log C.

Strategies (the paper's names, ``docs/contracts.md``) pair an estimator with a query: ``random``,
``softmax-entropy``, ``mc-entropy``, ``mc-mi``, ``ensemble-entropy``, ``ensemble-mi``, plus the extras
``<estimator>-margin``, ``<estimator>-varratio`` and the batch-aware ``<estimator>-badge`` (k-means++ over the
prediction-space gradient embedding: the batch is spread out, not the top k of the scores).

Location queries (the paper's future work, "location uncertainty") also read the samples' boxes, a
`BoxSamples`: ``<mc|ensemble>-location`` scores the spread of the box in metres, ``-entropy-location`` its
rank combined with the class entropy's (`entropy_location`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from core import uncertainty
from core.names import ESTIMATOR_NAMES, QUERY_NAMES
from core.registry import Registry

QueryFn = Callable[..., np.ndarray]
"""``fn(probs (N, C, S), rng) -> scores (N,)``; a query with ``uses_boxes`` is called
``fn(probs, rng, boxes)`` with a `BoxSamples`."""
BatchFn = Callable[[np.ndarray, np.ndarray, int, np.random.Generator], np.ndarray]
"""``select(probs (N, C, S), scores (N,), k, rng) -> indices (<= k,)``: a batch-aware selection."""


@dataclass(frozen=True)
class QuerySpec:
    """A registered query function; ``needs_samples`` = meaningless with S = 1 (a single softmax);
    ``select`` = a batch-aware selection replacing the top k of the scores (None: the top k);
    ``uses_boxes`` = the query also reads the samples' boxes (`BoxSamples`)."""

    name: str
    fn: QueryFn
    needs_samples: bool = False
    uses_probs: bool = True
    select: BatchFn | None = None
    uses_boxes: bool = False


QUERIES: Registry[QuerySpec] = Registry("query function", entry_point_group="frustal.queries")


def register_query(
    name: str,
    needs_samples: bool = False,
    uses_probs: bool = True,
    select: BatchFn | None = None,
    uses_boxes: bool = False,
):
    """Decorator: register ``fn(probs (N,C,S), rng) -> scores (N,)`` under ``name`` (and, for a batch-aware
    query, the ``select`` that picks the batch from probs and scores; with ``uses_boxes``, ``fn`` takes
    a third argument, the `BoxSamples`)."""

    def deco(fn: QueryFn) -> QueryFn:
        QUERIES.register(name, QuerySpec(name, fn, needs_samples, uses_probs, select, uses_boxes))
        return fn

    return deco


@dataclass(frozen=True)
class BoxSamples:
    """The boxes of the S stochastic samples of N pool samples, for the location queries.

    metres: (N, 4, S) float64 w, l, h, d in metres (d: the distance of the box centre from the camera,
    rectified camera frame; the centre lies on the proposal's ray at d, so its spread is d's);
    object_prob: (N,) the mean prediction's probability that the sample is an object (1 - P(Background);
    ones without a Background class): a Background sample's box is never trained, so its spread means
    nothing and is weighted down by it."""

    metres: np.ndarray
    object_prob: np.ndarray

    @classmethod
    def from_targets(
        cls, targets: np.ndarray, scale: np.ndarray, probs: np.ndarray, background: int | None
    ) -> BoxSamples:
        """From an estimator's boxes (N, 4, S) in normalised t, the store's `BoxScale.scale` (4,) and the
        samples' probs (N, C, S)."""
        t = np.asarray(targets, dtype=np.float64)
        p = check_probs(probs)
        if t.ndim != 3 or t.shape[1] != 4 or t.shape[0] != p.shape[0] or t.shape[2] != p.shape[2]:
            raise ValueError(
                f"box samples must have shape (N, 4, S) = {(p.shape[0], 4, p.shape[2])}, got {t.shape}"
            )
        obj = np.ones(p.shape[0]) if background is None else 1.0 - p[:, background, :].mean(axis=1)
        return cls(t * np.asarray(scale, dtype=np.float64)[None, :, None], obj)

    def spread(self) -> dict[str, np.ndarray]:
        """(N,) standard deviations over the S samples (population, metres): ``centre`` (of d), ``size``
        (the root of the summed variances of w, l, h) and ``box`` (of all four)."""
        var = self.metres.var(axis=2)
        return {
            "centre": np.sqrt(var[:, 3]),
            "size": np.sqrt(var[:, :3].sum(axis=1)),
            "box": np.sqrt(var.sum(axis=1)),
        }


def check_probs(probs: np.ndarray) -> np.ndarray:
    """Validate the (N, C, S) contract and return the array as float64."""
    p = np.asarray(probs)
    if p.ndim != 3:
        raise ValueError(f"probs must have shape (N, C, S), got {p.shape}")
    if p.shape[1] < 2 or p.shape[2] < 1:
        raise ValueError(f"probs needs C >= 2 classes and S >= 1 samples, got {p.shape}")
    return p.astype(np.float64, copy=False)


def mean_prediction(probs: np.ndarray) -> np.ndarray:
    """(N, C, S) -> (N, C): the predictive distribution (Eq. 1 / Eq. 2 of the paper)."""
    return check_probs(probs).mean(axis=2)


@register_query("entropy")
def entropy(probs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """Shannon entropy H[y|x] of the mean prediction (nats), in [0, log C]."""
    return uncertainty.entropy(mean_prediction(probs), axis=1)


@register_query("mi", needs_samples=True)
def mutual_information(probs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """Mutual information I[y; W] = H[mean_s p_s] - mean_s H[p_s] (BALD), in [0, H]."""
    return uncertainty.mutual_information(check_probs(probs))


@register_query("margin")
def margin(probs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """1 - (p_top1 - p_top2) of the mean prediction: 1 for a tie between the two best classes."""
    m = mean_prediction(probs)
    top2 = np.sort(m, axis=1)[:, -2:]
    return 1.0 - (top2[:, 1] - top2[:, 0])


@register_query("varratio", needs_samples=True)
def variation_ratio(probs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """Variation ratio 1 - f_mode / S, f_mode the count of the modal arg-max class over the S samples."""
    p = check_probs(probs)
    n, c, s = p.shape
    votes = np.zeros((n, c), dtype=np.int64)
    np.add.at(votes, (np.repeat(np.arange(n), s), p.argmax(axis=1).reshape(-1)), 1)
    return 1.0 - votes.max(axis=1) / s


@register_query("random", uses_probs=False)
def random_scores(probs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """The baseline: i.i.d. uniform scores, so the top k is a uniform sample without replacement."""
    if rng is None:
        raise ValueError("the random query needs a numpy Generator")
    return rng.random(int(np.asarray(probs).shape[0]))


def percentile_ranks(x: np.ndarray) -> np.ndarray:
    """(N,) -> (N,) in (0, 1]: each value's rank over N (ties share their mean rank), divided by N."""
    v = np.asarray(x, dtype=np.float64)
    _, inv, cnt = np.unique(v, return_inverse=True, return_counts=True)
    upper = np.cumsum(cnt)
    mean_rank = (upper - cnt + 1 + upper) / 2.0
    return mean_rank[inv.reshape(-1)] / max(v.size, 1)


@register_query("location", needs_samples=True, uses_boxes=True)
def location(probs: np.ndarray, rng: np.random.Generator | None, boxes: BoxSamples) -> np.ndarray:
    """The box's spread over the samples, in metres (`BoxSamples.spread`'s ``box``: centre and size
    together), times the probability that the sample is an object."""
    return boxes.spread()["box"] * boxes.object_prob


@register_query("entropy-location", needs_samples=True, uses_boxes=True)
def entropy_location(probs: np.ndarray, rng: np.random.Generator | None, boxes: BoxSamples) -> np.ndarray:
    """The mean of the class entropy's and the `location` score's percentile ranks over the pool, in
    (0, 1]. Ranks, not a weighted sum: the two are in different units (nats, metres) and their spread over
    the pool changes from step to step, so any fixed weight would let one of them decide; a sample high on
    both outranks one high on either."""
    return 0.5 * (percentile_ranks(entropy(probs)) + percentile_ranks(location(probs, rng, boxes)))


def get_query(name: str) -> QuerySpec:
    return QUERIES.get(name)


def score(
    name: str, probs: np.ndarray, rng: np.random.Generator, boxes: BoxSamples | None = None
) -> np.ndarray:
    """Scores (N,) float64 of query ``name`` on ``probs`` (N, C, S) (and ``boxes``, for a location
    query)."""
    spec = get_query(name)
    if spec.uses_probs:
        check_probs(probs)
    if spec.uses_boxes:
        if boxes is None:
            raise ValueError(f"query {name!r} reads the samples' boxes: pass boxes (a BoxSamples)")
        out = np.asarray(spec.fn(probs, rng, boxes), dtype=np.float64)
    else:
        out = np.asarray(spec.fn(probs, rng), dtype=np.float64)
    if out.shape != (np.asarray(probs).shape[0],):
        raise ValueError(
            f"query {name!r} returned shape {out.shape}, expected ({np.asarray(probs).shape[0]},)"
        )
    return out


def select_top_k(scores: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (k,) of the k highest finite scores, ties broken uniformly at random; NaN never chosen.

    Returns fewer than k indices when fewer finite scores exist.
    """
    s = np.asarray(scores, dtype=np.float64)
    finite = np.flatnonzero(np.isfinite(s))
    if k <= 0 or finite.size == 0:
        return np.zeros(0, dtype=np.int64)
    tie = rng.random(finite.size)
    order = np.lexsort((tie, -s[finite]))  # primary: score descending, secondary: random
    return finite[order[:k]].astype(np.int64)


def logit_gradients(probs: np.ndarray) -> np.ndarray:
    """(N, C, S) -> (N, C * S): per sample and member, the gradient of the cross-entropy w.r.t. the logits
    at the predicted class of the mean prediction, ``p_s - onehot(argmax_c mean_s p)``. This is the
    prediction-space factor of BADGE's gradient embedding (Ash et al. 2020); its norm grows with the
    uncertainty, and samples that the networks see alike get near-equal embeddings."""
    p = check_probs(probs)
    n, c, s = p.shape
    onehot = np.zeros((n, c, 1))
    onehot[np.arange(n), p.mean(axis=2).argmax(axis=1), 0] = 1.0
    return (p - onehot).reshape(n, c * s)


def kmeanspp_select(probs: np.ndarray, scores: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding on `logit_gradients`: the first pick is the highest score, each next one is drawn
    with probability proportional to its squared distance to the nearest pick so far. Uncertain samples
    are far from the origin and so likely, and a block of near-duplicates yields one pick, not k.
    Only finite scores are candidates; returns indices (min(k, candidates),)."""
    s = np.asarray(scores, dtype=np.float64)
    cand = np.flatnonzero(np.isfinite(s))
    k = min(int(k), cand.size)
    if k <= 0:
        return np.zeros(0, dtype=np.int64)
    g = logit_gradients(np.asarray(probs)[cand])
    first = int(select_top_k(s[cand], 1, rng)[0])
    picks = [first]
    d2 = np.sum((g - g[first]) ** 2, axis=1)
    for _ in range(k - 1):
        total = d2.sum()
        if total <= 0:  # every candidate left duplicates a pick: fall back to the best scores
            rest = np.setdiff1d(np.arange(cand.size), picks)
            picks += rest[select_top_k(s[cand][rest], k - len(picks), rng)].tolist()
            break
        j = int(rng.choice(cand.size, p=d2 / total))
        picks.append(j)
        d2 = np.minimum(d2, np.sum((g - g[j]) ** 2, axis=1))
    return cand[np.asarray(picks, dtype=np.int64)]


@register_query("badge", select=kmeanspp_select)
def badge(probs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """Batch-aware: scores are the entropy of the mean prediction (kept in the ledger as the pool's
    scores); the batch is drawn by `kmeanspp_select` (diverse and uncertain), not the top k."""
    return entropy(probs, rng)


def select_batch(
    name: str, probs: np.ndarray, scores: np.ndarray, k: int, rng: np.random.Generator
) -> np.ndarray:
    """The batch (<= k pool positions) of query ``name``: its ``select`` if it has one, else the top k."""
    spec = get_query(name)
    if spec.select is None:
        return select_top_k(scores, k, rng)
    return np.asarray(spec.select(probs, scores, k, rng), dtype=np.int64)


# --- strategies -------------------------------------------------------------------------------------------

ESTIMATOR_PREFIXES = {"softmax": "softmax", "mc": "mc-dropout", "ensemble": "ensemble"}

PAPER_STRATEGIES: tuple[str, ...] = (
    "random",
    "softmax-entropy",
    "mc-entropy",
    "mc-mi",
    "ensemble-entropy",
    "ensemble-mi",
)


@dataclass(frozen=True)
class Strategy:
    """A strategy = an uncertainty estimator (registry name) + a query function (registry name)."""

    name: str
    estimator: str
    query: str

    @property
    def display(self) -> str:
        if self.name == "random":
            return "Baseline"
        q = QUERY_NAMES.get(self.query, self.query)
        return f"{ESTIMATOR_NAMES.get(self.estimator, self.estimator)} + {q}"


def parse_strategy(name: str) -> Strategy:
    """``random`` -> (softmax, random): the baseline trains one plain network and queries uniformly;
    ``<softmax|mc|ensemble>-<query>`` otherwise. Rejects queries that need samples on a single softmax."""
    name = name.strip()
    if name == "random":
        return Strategy("random", "softmax", "random")
    est, sep, query = name.partition("-")
    if not sep or est not in ESTIMATOR_PREFIXES:
        raise ValueError(
            f"unknown strategy {name!r}: expected 'random' or '<{'|'.join(ESTIMATOR_PREFIXES)}>-<query>' "
            f"with query one of {', '.join(QUERIES.names())}"
        )
    spec = get_query(query)
    if spec.needs_samples and est == "softmax":
        raise ValueError(f"strategy {name!r}: query {query!r} needs several samples, a softmax gives one")
    return Strategy(name, est, query)
