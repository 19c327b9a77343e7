"""april.stats against scipy on known data (the interval, ddof = 1, the one-seed case, claims) and the
claim rule's coverage on simulated seeds × resets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import bootstrap, mannwhitneyu, ttest_1samp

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
    far, close = a + 2.0 + np.array([0.1, -0.1, 0.0, 0.05, -0.05]), a + np.array([0.3, -0.2, 0.1, -0.3, 0.05])
    holds = stats.compare_claim("A < B", a, far)
    assert holds.verdict == stats.HOLDS and holds.diff == pytest.approx(-2.0) and holds.ci_high < 0
    assert holds.method == stats.CLAIM_METHOD and holds.seeds == 5
    assert holds.p_improve == pytest.approx(mannwhitneyu(far, a).statistic / 25)
    assert stats.compare_claim("B < A", far, a).verdict == stats.REVERSED
    unresolved = stats.compare_claim("A < B", a, close)
    assert unresolved.verdict == stats.NOT_RESOLVED and unresolved.ci_low < 0 < unresolved.ci_high
    # the paired t-interval over the seeds' differences, through scipy
    d = a - close
    ref = ttest_1samp(d, 0.0).confidence_interval(0.95)
    assert (unresolved.ci_low, unresolved.ci_high) == pytest.approx((ref.low, ref.high))
    one = stats.compare_claim("A < B", [3.0], [9.0])
    assert one.verdict == stats.TOO_FEW and one.ci_low is None and one.p_improve == 1.0
    with pytest.raises(ValueError, match="same seeds"):
        stats.compare_claim("A < B", [1.0, 2.0], [1.0])
    ties = stats.compare_claim("A < B", [2.0] * 5, [2.0] * 5)
    assert ties.p_improve == 0.5 and ties.verdict == stats.NOT_RESOLVED


def test_fewer_than_five_seeds_get_no_verdict() -> None:
    a, b = np.array([1.0, 1.1, 0.9, 1.05]), np.array([5.0, 5.2, 4.9, 5.1])
    four = stats.compare_claim("A < B", a, b)
    # the interval is clearly below 0, and still no verdict: 4 seeds
    assert four.ci_high < 0 and four.verdict == stats.TOO_FEW
    assert stats.compare_claim("A < B", [*a, 1.0], [*b, 5.0]).verdict == stats.HOLDS


def test_crossed_bootstrap_over_three_seeds_collapses_to_their_range() -> None:
    """Why claims use the t-interval: a percentile bootstrap over 3 seeds is [min, max] (the issue's
    gt_agent_signed.json row), the t-interval is wider than the seeds' range."""
    v = np.array([45.14, 47.0, 49.02])
    lo, hi = stats.bootstrap_mean_ci(v)
    assert (lo, hi) == pytest.approx((45.14, 49.02), abs=0.05)
    tlo, thi = stats.paired_t_ci(v)
    assert tlo < 45.14 and thi > 49.02


def test_claims_pair_episodes_when_both_sides_have_them() -> None:
    rng = np.random.default_rng(0)
    base = rng.integers(2, 12, size=(5, 30)).astype(float)
    better = base - 1.0  # one step shorter on every (seed, reset)
    c = stats.compare_claim("better < base", better.mean(1), base.mean(1), better, base)
    assert c.diff == pytest.approx(-1.0) and (c.ci_low, c.ci_high) == pytest.approx((-1.0, -1.0))
    assert c.verdict == stats.HOLDS


def _two_level(rng: np.random.Generator, repeats: int, seeds: int, resets: int) -> tuple[np.ndarray, ...]:
    """Simulated A and B over seeds × resets with a known difference of means (``TRUE_DIFF``): each
    seed's own offset (sd 1.5), each reset's offset shared by A and B (sd 2), episode noise (sd 3)."""
    reset = rng.normal(0, 2.0, size=(repeats, 1, resets))
    a = (
        10.0
        + rng.normal(0, 1.5, size=(repeats, seeds, 1))
        + reset
        + rng.normal(0, 3.0, (repeats, seeds, resets))
    )
    b = 10.0 - TRUE_DIFF + rng.normal(0, 1.5, size=(repeats, seeds, 1)) + reset
    b = b + rng.normal(0, 3.0, (repeats, seeds, resets))
    return a, b


TRUE_DIFF = 0.8
REPEATS = 400
# binomial sd of a coverage estimate at 0.95 over 400 repeats is 0.011: 3 sd
COVERAGE_TOL = 0.035


@pytest.mark.parametrize("seeds", [5, 10])
def test_claim_interval_covers_the_true_difference_95_percent(seeds: int) -> None:
    """Coverage of the claim rule on a simulated two-level design (seeds × resets, known mean
    difference): the 95% interval of compare_claim covers it in 95% ± 3.5% of 400 seeded repeats."""
    rng = np.random.default_rng(34 + seeds)
    a, b = _two_level(rng, REPEATS, seeds, 50)
    hits = 0
    for ra, rb in zip(a, b, strict=True):
        c = stats.compare_claim("A < B", ra.mean(1), rb.mean(1), ra, rb)
        hits += c.ci_low <= TRUE_DIFF <= c.ci_high
    assert abs(hits / REPEATS - 0.95) <= COVERAGE_TOL, hits / REPEATS


def test_percentile_bootstraps_over_five_seeds_undercover() -> None:
    """The same coverage check fails the percentile bootstraps over 5 seeds (so it can fail): the
    seed-level (rliable, one task) and the hierarchical one cover well under 95%."""
    rng = np.random.default_rng(39)
    a, b = _two_level(rng, 200, 5, 50)
    d = a - b
    strat = sum(
        lo <= TRUE_DIFF <= hi
        for lo, hi in (stats.stratified_bootstrap_ci(x.mean(1), n_resamples=2000) for x in d)
    )
    hier = sum(
        lo <= TRUE_DIFF <= hi for lo, hi in (stats.hierarchical_bootstrap_ci(x, n_resamples=500) for x in d)
    )
    assert strat / 200 < 0.95 - COVERAGE_TOL and hier / 200 < 0.95 - COVERAGE_TOL, (strat, hier)


def test_hierarchical_and_stratified_bootstraps_against_plain_indexing() -> None:
    rng = np.random.default_rng(5)
    mat = rng.normal(5, 2, size=(6, 20))
    lo, hi = stats.hierarchical_bootstrap_ci(mat, n_resamples=3000, seed=2)
    r = np.random.default_rng(2)
    means = []
    for _ in range(3):
        si = r.integers(0, 6, size=(1000, 6))
        ei = r.integers(0, 20, size=(1000, 6, 20))
        means += [mat[s][np.arange(6)[:, None], e].mean() for s, e in zip(si, ei, strict=True)]
    assert (lo, hi) == pytest.approx(tuple(np.quantile(means, [0.025, 0.975])))
    # rliable's stratified bootstrap with one task: scipy's percentile bootstrap of the mean, same width
    v = mat.mean(1)
    s_lo, s_hi = stats.stratified_bootstrap_ci(v)
    ref = bootstrap((v,), np.mean, method="percentile", n_resamples=stats.N_RESAMPLES,
                    random_state=np.random.default_rng(1)).confidence_interval  # fmt: skip
    assert s_hi - s_lo == pytest.approx(ref.high - ref.low, rel=0.1)
    assert stats.hierarchical_bootstrap_ci(mat[:1]) is None and stats.stratified_bootstrap_ci([1.0]) is None
