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
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from core import uncertainty
from core.names import ESTIMATOR_NAMES, QUERY_NAMES
from core.registry import Registry

QueryFn = Callable[[np.ndarray, np.random.Generator], np.ndarray]
BatchFn = Callable[[np.ndarray, np.ndarray, int, np.random.Generator], np.ndarray]
"""``select(probs (N, C, S), scores (N,), k, rng) -> indices (<= k,)``: a batch-aware selection."""


@dataclass(frozen=True)
class QuerySpec:
    """A registered query function; ``needs_samples`` = meaningless with S = 1 (a single softmax);
    ``select`` = a batch-aware selection replacing the top k of the scores (None: the top k)."""

    name: str
    fn: QueryFn
    needs_samples: bool = False
    uses_probs: bool = True
    select: BatchFn | None = None


QUERIES: Registry[QuerySpec] = Registry("query function", entry_point_group="frustal.queries")


def register_query(
    name: str, needs_samples: bool = False, uses_probs: bool = True, select: BatchFn | None = None
):
    """Decorator: register ``fn(probs (N,C,S), rng) -> scores (N,)`` under ``name`` (and, for a batch-aware
    query, the ``select`` that picks the batch from probs and scores)."""

    def deco(fn: QueryFn) -> QueryFn:
        QUERIES.register(name, QuerySpec(name, fn, needs_samples, uses_probs, select))
        return fn

    return deco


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


def get_query(name: str) -> QuerySpec:
    return QUERIES.get(name)


def score(name: str, probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Scores (N,) float64 of query ``name`` on ``probs`` (N, C, S)."""
    spec = get_query(name)
    if spec.uses_probs:
        check_probs(probs)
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
