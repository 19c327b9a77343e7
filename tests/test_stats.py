"""april.stats against scipy on known data: the interval, ddof = 1, the one-seed case, claims."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import bootstrap, mannwhitneyu

from april import stats

SEEDS = [3.53, 2.96, 3.14, 3.40, 3.02]


def test_summary_matches_scipy_on_seed_figures() -> None:
    s = stats.summarise(SEEDS)
    ref = bootstrap(
        (np.array(SEEDS),), np.mean, method="percentile", n_resamples=stats.N_RESAMPLES,
        random_state=np.random.default_rng(stats.BOOTSTRAP_SEED),
    ).confidence_interval  # fmt: skip
    assert s.mean == pytest.approx(np.mean(SEEDS))
    assert s.std == pytest.approx(np.std(SEEDS, ddof=1)) and s.std != pytest.approx(np.std(SEEDS))
    assert (s.ci_low, s.ci_high) == pytest.approx((ref.low, ref.high))
    assert s.ci_low < s.mean < s.ci_high and s.seeds == 5 and s.episodes is None
    # seeded: the same figures give the same interval
    assert stats.summarise(SEEDS) == s
    # a 95% interval: within the data's range, narrower than it
    assert min(SEEDS) < s.ci_low and s.ci_high < max(SEEDS)


def test_one_seed_has_no_spread_and_no_interval() -> None:
    s = stats.summarise([3.21])
    assert s.mean == 3.21 and s.std is None and s.ci_low is None and s.ci_high is None
    assert stats.summarise([3.21], [[3, 4, 2.63]]).ci_low is None
    assert stats.format_interval(3.21, None, None) == "3.21 [1 seed]"
    assert stats.format_interval(3.214, 2.9, 3.5) == "3.21 [2.90, 3.50]"
    assert math.isnan(stats.summarise([]).mean)


def test_episode_matrix_resamples_seeds_and_test_resets_crossed() -> None:
    rng = np.random.default_rng(3)
    seed_effect = np.array([0.0, 0.4, -0.3, 0.2, 0.1])[:, None]
    mat = np.clip(np.round(5 + seed_effect + rng.normal(0, 2, size=(5, 40))), 1, 50)
    s = stats.summarise(mat.mean(axis=1), mat)
    assert s.mean == pytest.approx(mat.mean()) and s.episodes == 40
    assert s.std == pytest.approx(np.std(mat.mean(axis=1), ddof=1))

    # the same crossed bootstrap written as plain indexing into the matrix, through scipy
    def grand(si: np.ndarray, ei: np.ndarray, axis: int = -1) -> np.ndarray:
        return mat[si[..., :, None], ei[..., None, :]].mean(axis=(-2, -1))

    ref = bootstrap(
        (np.arange(5), np.arange(40)), grand, method="percentile", n_resamples=stats.N_RESAMPLES,
        random_state=np.random.default_rng(stats.BOOTSTRAP_SEED), paired=False, batch=1000,
    ).confidence_interval  # fmt: skip
    assert (s.ci_low, s.ci_high) == pytest.approx((ref.low, ref.high))
    # the test resets add their own spread: wider than resampling the seed averages alone
    seeds_only = stats.summarise(mat.mean(axis=1))
    assert s.ci_high - s.ci_low > seeds_only.ci_high - seeds_only.ci_low
    # ragged matrices (a seed with fewer episodes) fall back to the seed averages
    ragged = [list(mat[0]), *map(list, mat[1:, :-1])]
    assert stats.summarise(mat.mean(axis=1), ragged).episodes is None


def test_claims_read_holds_not_resolved_or_reversed() -> None:
    a = np.array([9.8, 10.1, 9.9, 10.2, 10.0])
    far, close = a + 2.0, a + np.array([0.3, -0.2, 0.1, -0.3, 0.05])
    holds = stats.compare_claim("A < B", a, far)
    assert holds.verdict == stats.HOLDS and holds.diff == pytest.approx(-2.0) and holds.ci_high < 0
    assert holds.p_improve == pytest.approx(mannwhitneyu(far, a).statistic / 25)
    assert stats.compare_claim("B < A", far, a).verdict == stats.REVERSED
    unresolved = stats.compare_claim("A < B", a, close)
    assert unresolved.verdict == stats.NOT_RESOLVED and unresolved.ci_low < 0 < unresolved.ci_high
    # the paired difference per seed, through scipy
    d = a - close
    ref = bootstrap(
        (d,), np.mean, method="percentile", n_resamples=stats.N_RESAMPLES,
        random_state=np.random.default_rng(stats.BOOTSTRAP_SEED),
    ).confidence_interval  # fmt: skip
    assert (unresolved.ci_low, unresolved.ci_high) == pytest.approx((ref.low, ref.high))
    one = stats.compare_claim("A < B", [3.0], [9.0])
    assert one.verdict == stats.NOT_RESOLVED and one.ci_low is None and one.p_improve == 1.0
    with pytest.raises(ValueError, match="same seeds"):
        stats.compare_claim("A < B", [1.0, 2.0], [1.0])
    ties = stats.compare_claim("A < B", [2.0, 2.0], [2.0, 2.0])
    assert ties.p_improve == 0.5 and ties.verdict == stats.NOT_RESOLVED


def test_claims_pair_episodes_when_both_sides_have_them() -> None:
    rng = np.random.default_rng(0)
    base = rng.integers(2, 12, size=(4, 30)).astype(float)
    better = base - 1.0  # one step shorter on every (seed, reset)
    c = stats.compare_claim("better < base", better.mean(1), base.mean(1), better, base)
    assert c.diff == pytest.approx(-1.0) and (c.ci_low, c.ci_high) == pytest.approx((-1.0, -1.0))
    assert c.verdict == stats.HOLDS
