"""Query functions (acquisition functions): informativeness scores from predictive samples.

Every function takes ``probs`` of shape (N, C, S) -- N samples, C classes, S stochastic samples (MC-dropout
passes or ensemble members; S = 1 for a single softmax), each ``probs[n, :, s]`` a distribution -- and a
``numpy.random.Generator``, and returns scores (N,) float64, **higher = more informative = queried first**.
The loop has no special case for any of them: `random` is a query function that ignores ``probs``.
Entropies are in nats (natural log), so a uniform prediction over C classes scores log C.

Strategies (the paper's names, ``docs/contracts.md``) pair an estimator with a query: ``random``,
``softmax-entropy``, ``mc-entropy``, ``mc-mi``, ``ensemble-entropy``, ``ensemble-mi``, plus the extras
``<estimator>-margin`` and ``<estimator>-varratio``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from active.registry import Registry

QueryFn = Callable[[np.ndarray, np.random.Generator], np.ndarray]

_EPS = 1e-12


@dataclass(frozen=True)
class QuerySpec:
    """A registered query function; ``needs_samples`` = meaningless with S = 1 (a single softmax)."""

    name: str
    fn: QueryFn
    needs_samples: bool = False
    uses_probs: bool = True


QUERIES: Registry[QuerySpec] = Registry("query function", entry_point_group="frustal.queries")


def register_query(name: str, needs_samples: bool = False, uses_probs: bool = True):
    """Decorator: register ``fn(probs (N,C,S), rng) -> scores (N,)`` under ``name``."""

    def deco(fn: QueryFn) -> QueryFn:
        QUERIES.register(name, QuerySpec(name, fn, needs_samples, uses_probs))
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


def _entropy(p: np.ndarray, axis: int) -> np.ndarray:
    return -np.sum(p * np.log(np.clip(p, _EPS, None)), axis=axis)


def mean_prediction(probs: np.ndarray) -> np.ndarray:
    """(N, C, S) -> (N, C): the predictive distribution (Eq. 1 / Eq. 2 of the paper)."""
    return check_probs(probs).mean(axis=2)


@register_query("entropy")
def entropy(probs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """Shannon entropy H[y|x] of the mean prediction (nats), in [0, log C]."""
    return _entropy(mean_prediction(probs), axis=1)


@register_query("mi", needs_samples=True)
def mutual_information(probs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """Mutual information I[y; W] = H[mean_s p_s] - mean_s H[p_s] (BALD), in [0, H]."""
    p = check_probs(probs)
    h_mean = _entropy(p.mean(axis=2), axis=1)
    mean_h = _entropy(p, axis=1).mean(axis=1)
    # Jensen guarantees h_mean >= mean_h; clip the float round-off below zero.
    return np.clip(h_mean - mean_h, 0.0, None)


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
    return rng.random(np.asarray(probs).shape[0])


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

_DISPLAY_EST = {"softmax": "Softmax", "mc": "MC-dropout", "ensemble": "Ensemble"}
_DISPLAY_QUERY = {"entropy": "Entropy", "mi": "MI", "margin": "Margin", "varratio": "Variation ratio"}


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
        q = _DISPLAY_QUERY.get(self.query, self.query)
        return f"{_DISPLAY_EST.get(self.estimator, self.estimator)} + {q}"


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
