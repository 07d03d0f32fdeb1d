"""Query functions: known values, bounds, the random baseline's uniformity, strategies, the registry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from active.queries import (
    PAPER_STRATEGIES,
    QUERIES,
    BoxSamples,
    entropy,
    entropy_location,
    location,
    margin,
    mutual_information,
    parse_strategy,
    percentile_ranks,
    score,
    select_top_k,
    variation_ratio,
)
from core.registry import Registry


def _dirichlet(n, c, s, seed=0, alpha=0.5):
    rng = np.random.default_rng(seed)
    return rng.dirichlet(np.full(c, alpha), size=(n, s)).transpose(0, 2, 1)  # (N, C, S)


@pytest.mark.parametrize("c", [2, 5, 6])
def test_entropy_of_uniform_is_log_c(c):
    p = np.full((3, c, 4), 1.0 / c)
    np.testing.assert_allclose(entropy(p), math.log(c), rtol=1e-12)
    np.testing.assert_allclose(mutual_information(p), 0.0, atol=1e-12)


def test_entropy_of_one_hot_is_zero():
    p = np.zeros((2, 5, 1))
    p[:, 3, 0] = 1.0
    np.testing.assert_allclose(entropy(p), 0.0, atol=1e-9)


def test_mi_between_zero_and_entropy():
    p = _dirichlet(2000, 5, 20, seed=1)
    h, mi = entropy(p), mutual_information(p)
    assert np.all(mi >= 0) and np.all(mi <= h + 1e-12)
    assert mi.max() > 0.1  # disagreeing samples do give information


def test_mi_of_confident_disagreement_is_entropy():
    # two samples, each one-hot on a different class: mean entropy 0, so MI = H = log 2
    p = np.zeros((1, 3, 2))
    p[0, 0, 0] = p[0, 1, 1] = 1.0
    np.testing.assert_allclose(mutual_information(p), math.log(2), rtol=1e-6)
    np.testing.assert_allclose(variation_ratio(p), 0.5)


def test_identical_samples_have_zero_mi():
    p = np.repeat(_dirichlet(50, 4, 1, seed=2), 7, axis=2)
    np.testing.assert_allclose(mutual_information(p), 0.0, atol=1e-12)


def test_margin_and_varratio():
    p = np.array([[[0.5], [0.5], [0.0]], [[0.9], [0.05], [0.05]]])
    np.testing.assert_allclose(margin(p), [1.0, 1 - 0.85])
    q = np.zeros((1, 3, 4))
    q[0, 0, :3] = 1
    q[0, 2, 3] = 1
    np.testing.assert_allclose(variation_ratio(q), 0.25)


def test_entropy_ranks_uncertain_first():
    p = np.array([[[0.98], [0.01], [0.01]], [[0.4], [0.35], [0.25]], [[0.7], [0.2], [0.1]]])
    s = score("entropy", p, np.random.default_rng(0))
    assert list(select_top_k(s, 3, np.random.default_rng(0))) == [1, 2, 0]


def test_bad_probs_shape_is_an_error():
    with pytest.raises(ValueError, match=r"\(N, C, S\)"):
        score("entropy", np.zeros((4, 3)), np.random.default_rng(0))


def test_random_query_is_uniform_over_the_pool():
    # 60 pool samples, k = 12 a query, 3000 queries: each sample is expected 600 times; chi-square test
    n, k, trials = 60, 12, 3000
    rng = np.random.default_rng(12345)
    probs = _dirichlet(n, 5, 1, seed=3, alpha=0.2)  # very unequal entropies: random must ignore them
    counts = np.zeros(n)
    for _ in range(trials):
        chosen = select_top_k(score("random", probs, rng), k, rng)
        assert len(np.unique(chosen)) == k
        counts[chosen] += 1
    expected = trials * k / n
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # df = 59: mean 59, sd ~10.9; 120 is beyond the 99.999th percentile, a biased sampler blows past it
    assert chi2 < 120, chi2
    # and the entropy ranking is very non-uniform on the same pool (the test can fail)
    ent = np.zeros(n)
    for _ in range(50):
        ent[select_top_k(score("entropy", probs, rng), k, rng)] += 1
    assert (ent > 0).sum() == k


def test_top_k_ties_are_random_and_nan_never_chosen():
    s = np.array([np.nan, 1.0, 1.0, 1.0, 1.0, np.nan])
    seen = set()
    for seed in range(30):
        c = select_top_k(s, 2, np.random.default_rng(seed))
        assert not set(c) & {0, 5}
        seen.add(tuple(sorted(c)))
    assert len(seen) > 3
    assert len(select_top_k(s, 10, np.random.default_rng(0))) == 4


def test_strategies_and_display_names():
    names = {s: parse_strategy(s).display for s in PAPER_STRATEGIES}
    assert names == {
        "random": "Baseline",
        "softmax-entropy": "Softmax + Entropy",
        "mc-entropy": "MC-dropout + Entropy",
        "mc-mi": "MC-dropout + MI",
        "ensemble-entropy": "Ensemble + Entropy",
        "ensemble-mi": "Ensemble + MI",
    }
    assert parse_strategy("ensemble-varratio").query == "varratio"
    assert parse_strategy("mc-margin").estimator == "mc"
    with pytest.raises(ValueError, match="needs several samples"):
        parse_strategy("softmax-mi")
    with pytest.raises(ValueError, match="unknown strategy"):
        parse_strategy("bald")
    known = "known: badge, entropy, entropy-location, location, margin, mi, random, varratio"
    with pytest.raises(ValueError, match=known):
        parse_strategy("mc-foo")


def test_registry_rejects_duplicates_and_lists_names():
    reg: Registry[int] = Registry("widget")
    reg.register("a", 1)
    reg.register("a", 1)  # the same object again is fine (re-import)
    with pytest.raises(ValueError, match="already registered"):
        reg.register("a", 2)
    with pytest.raises(ValueError, match="unknown widget 'b'; known: a"):
        reg.get("b")
    assert set(QUERIES.names()) >= {"entropy", "mi", "random", "margin", "varratio"}


def _duplicate_block_pool(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A pool of 60 near-identical, very uncertain samples (one kind of hard sample, as in a block of frames
    of one scene) and 240 varied, moderately uncertain ones; (N, C=5, S=5) probabilities, block mask."""
    n_dup, n_var, c, s = 60, 240, 5, 5
    # one uncertain prediction whose members disagree (means 0.3 .. 0.1), repeated with tiny noise
    one = np.array(
        [
            [0.5, 0.1, 0.3, 0.2, 0.4],
            [0.2, 0.4, 0.3, 0.3, 0.05],
            [0.1, 0.3, 0.2, 0.2, 0.2],
            [0.1, 0.1, 0.1, 0.2, 0.2],
            [0.1, 0.1, 0.1, 0.1, 0.15],
        ]
    )
    dup = one[None] + rng.normal(0, 1e-3, (n_dup, c, s))
    logits = rng.normal(0, 1.0, (n_var, c, 1)) * 2.0 + rng.normal(0, 0.5, (n_var, c, s))
    var = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    probs = np.concatenate([np.abs(dup) / np.abs(dup).sum(axis=1, keepdims=True), var])
    return probs, np.r_[np.ones(n_dup, bool), np.zeros(n_var, bool)]


def test_badge_spreads_a_batch_that_top_k_fills_with_duplicates() -> None:
    from active.queries import select_batch

    probs, block = _duplicate_block_pool(np.random.default_rng(0))
    k = 40
    ent = score("entropy", probs, np.random.default_rng(1))
    top = select_batch("entropy", probs, ent, k, np.random.default_rng(1))
    assert block[top].all()  # the top 40 by entropy are all from the duplicate block
    for seed in range(5):
        rng = np.random.default_rng(seed)
        b = select_batch("badge", probs, score("badge", probs, rng), k, rng)
        assert len(b) == k and len(np.unique(b)) == k
        # one or two of the block, the rest spread over the varied samples
        assert block[b].sum() <= 2, block[b].sum()
        # and still uncertain: the mean entropy is above that of the varied samples it is drawn from
        assert ent[b].mean() > ent[~block].mean()


def test_badge_never_picks_labelled_and_handles_small_pools() -> None:
    from active.queries import select_batch

    probs, _ = _duplicate_block_pool(np.random.default_rng(3))
    s = score("badge", probs, np.random.default_rng(0))
    s[::2] = np.nan  # labelled samples have no score
    b = select_batch("badge", probs, s, 50, np.random.default_rng(0))
    assert np.isfinite(s[b]).all() and len(np.unique(b)) == 50
    # fewer candidates than k: all of them
    s2 = np.full(len(s), np.nan)
    s2[:7] = 1.0
    assert sorted(select_batch("badge", probs, s2, 50, np.random.default_rng(0))) == list(range(7))
    # all candidates identical: the k best scores after the first pick, no division by zero
    same = np.full((10, 3, 2), 1 / 3)
    got = select_batch("badge", same, np.arange(10.0), 4, np.random.default_rng(0))
    assert len(np.unique(got)) == 4


def test_badge_strategies_parse() -> None:
    assert parse_strategy("ensemble-badge").display == "Ensemble + BADGE"
    assert parse_strategy("softmax-badge").query == "badge"


def test_location_spread_of_two_members_that_disagree_on_the_centre() -> None:
    """Two members, sample 0: the same size, distances 20 m and 22 m (the centre on the ray 2 m apart):
    its centre spread is 1 m (the population standard deviation of two values 2 m apart), size 0; sample
    1: both members agree; sample 2: the sizes differ by 0.6 m in width and 0.8 m in length."""
    scale = np.array([3.0, 20.0, 4.0, 80.0])  # w_max, l_max, h_max, d_max (metres of t = 1)
    m = np.zeros((3, 4, 2))
    m[0] = [[1.8, 1.8], [4.2, 4.2], [1.5, 1.5], [20.0, 22.0]]
    m[1] = [[1.8, 1.8], [4.2, 4.2], [1.5, 1.5], [30.0, 30.0]]
    m[2] = [[1.5, 2.1], [4.0, 4.8], [1.5, 1.5], [30.0, 30.0]]
    probs = np.full((3, 3, 2), 1.0 / 3.0)
    boxes = BoxSamples.from_targets(m / scale[None, :, None], scale, probs, background=None)
    np.testing.assert_allclose(boxes.metres, m)
    sp = boxes.spread()
    np.testing.assert_allclose(sp["centre"], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(sp["size"], [0.0, 0.0, 0.5], atol=1e-12)  # sqrt(0.3^2 + 0.4^2)
    np.testing.assert_allclose(sp["box"], [1.0, 0.0, 0.5], atol=1e-12)
    rng = np.random.default_rng(0)
    np.testing.assert_allclose(score("location", probs, rng, boxes), [1.0, 0.0, 0.5], atol=1e-12)
    with pytest.raises(ValueError, match="reads the samples' boxes"):
        score("location", probs, rng)
    # with a Background class (index 2), the spread is weighted by P(object) of the mean prediction
    bg = np.zeros((3, 3, 2))
    bg[:, 0, :], bg[:, 2, :] = 0.25, 0.75
    wb = BoxSamples.from_targets(m / scale[None, :, None], scale, bg, background=2)
    np.testing.assert_allclose(location(bg, rng, wb), [0.25, 0.0, 0.125], atol=1e-12)
    with pytest.raises(ValueError, match=r"\(N, 4, S\)"):
        BoxSamples.from_targets(m[:, :3], scale, probs, None)


def test_percentile_ranks_share_ties() -> None:
    np.testing.assert_allclose(percentile_ranks(np.array([0.3, 0.1, 0.3, 0.9])), [0.625, 0.25, 0.625, 1.0])
    assert percentile_ranks(np.zeros(0)).shape == (0,)


def test_entropy_and_location_combine_by_rank() -> None:
    """Sample 0 is the most uncertain class-wise and box-wise, 1 only class-wise, 2 only box-wise: the
    combination ranks 0 first, then 1 and 2 level, 3 (certain in both) last."""
    sure, unsure = [0.98, 0.01, 0.01], [0.34, 0.33, 0.33]
    probs = np.array([unsure, unsure, sure, sure])[:, :, None].repeat(2, axis=2)
    probs[1, :, 1] = [0.4, 0.3, 0.3]  # a little less class-uncertain than sample 0
    m = np.zeros((4, 4, 2))
    m[:, :3] = 1.5
    m[:, 3] = [[20.0, 24.0], [20.0, 20.0], [20.0, 23.0], [20.0, 20.0]]
    boxes = BoxSamples(m, np.ones(4))
    s = entropy_location(probs, None, boxes)
    assert s[0] == s.max() == 1.0 and s[3] == s.min()
    assert s[1] == pytest.approx(s[2]) and s[0] > s[1] > s[3]
    assert parse_strategy("ensemble-entropy-location").query == "entropy-location"
    assert parse_strategy("mc-location").estimator == "mc"
    with pytest.raises(ValueError, match="needs several samples"):
        parse_strategy("softmax-location")
