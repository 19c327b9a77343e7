"""One place for the figures a table prints: mean, spread, a 95% interval, and ordering claims.

Used by ``april reproduce`` (every row and claim of ``results/table{2,3}.*``) and by the compare API
(:mod:`server.compare`, hence the Compare page and its CSV), so the same runs read the same there.

**The unit is the seed.** Each seed is one independent training run; its test episodes share one
policy, so they are not independent draws. For a setting evaluated on S seeds:

- ``mean``: the mean over seeds of each seed's average over the test episodes (with every seed on
  the same episodes, the mean of the S × E matrix of episode lengths).
- ``std``: the sample standard deviation (ddof = 1) of the S seed averages; **None with one seed**
  (no spread can be measured; never 0).
- ``ci_low``, ``ci_high``: a 95% percentile bootstrap interval of the mean, by
  :func:`scipy.stats.bootstrap` (no resampler of our own), seeded (:data:`BOOTSTRAP_SEED`) so a
  results file reproduces. With the per-episode lengths (an S × E matrix over the same E test
  resets) it resamples **seeds × test episodes** as a crossed design: the seeds (rows) and the test
  resets (columns) are drawn with replacement independently, so the interval holds both the
  seed-to-seed spread and the choice of the fixed test resets (stratifying by episode and drawing
  seeds afresh for each, as rliable's runs × tasks bootstrap does, would treat the episodes of one
  policy as independent runs and shrink the interval by about √E). Without them, the seeds'
  averages are resampled. **None with one seed.**
- **Claims** (:func:`compare_claim`): "A < B" (shorter episodes are better) is judged on the paired
  difference A − B, seed s of A against seed s of B (they share their exploration data and test
  resets). **The verdict's interval is over seeds**: a paired Student-t interval over the S per-seed
  mean differences (:func:`paired_t_ci`, :data:`CLAIM_METHOD`). Percentile bootstraps over 5-10
  seeds cover the true difference too rarely (at 5 seeds 0.83-0.88 of the time for a nominal 0.95,
  the hierarchical one included; ``results/claim_methods.json``), and over 3 seeds they collapse to
  [min, max]; the t-interval covers at its nominal rate (0.94-0.95; ``tests/test_stats.py``). The test resets
  are common to A and B, so their shared part cancels in the difference and the seeds carry what
  is left. Verdict: ``holds`` (the interval lies below 0), ``reversed`` (above 0), ``not resolved``
  (it spans 0), ``too few seeds`` (fewer than :data:`MIN_CLAIM_SEEDS`: no verdict, the interval is
  still given from 2 seeds on). With the claim: the probability of improvement P(A_s < B_t) over
  all pairs of seeds (ties ½; rliable's definition).
- The other intervals over seeds, for comparison (``april bench claims``, docs/results.md's
  appendix): :func:`hierarchical_bootstrap_ci` (seeds drawn with replacement, then each drawn
  seed's resets with replacement) and :func:`stratified_bootstrap_ci` (rliable's stratified
  bootstrap: runs resampled within each task; with one task, a percentile bootstrap over seeds).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

CONFIDENCE = 0.95
N_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
HOLDS, NOT_RESOLVED, REVERSED, TOO_FEW = "holds", "not resolved", "reversed", "too few seeds"
VERDICTS = (HOLDS, NOT_RESOLVED, REVERSED, TOO_FEW)
MIN_CLAIM_SEEDS = 5  # a claim over fewer seeds gets no verdict
CLAIM_METHOD = "paired t over seeds"  # the method of every claim's ci_low, ci_high


@dataclass(frozen=True)
class Summary:
    """One setting over its seeds (module doc). ``std``, ``ci_low`` and ``ci_high`` are None with one
    seed; ``episodes`` is E when the interval resampled test episodes too, else None."""

    mean: float
    std: float | None
    ci_low: float | None
    ci_high: float | None
    seeds: int
    episodes: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Claim:
    """An ordering "A < B" judged on the paired difference A − B (module doc)."""

    claim: str
    diff: float
    ci_low: float | None
    ci_high: float | None
    method: str
    verdict: str
    seeds: int
    p_improve: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _matrix(episodes: Sequence[Sequence[float]] | np.ndarray | None, seeds: int) -> np.ndarray | None:
    """The S × E matrix of episode lengths, or None when absent or ragged (then: seed averages only)."""
    if episodes is None:
        return None
    rows = [np.asarray(e, dtype=float).ravel() for e in episodes]
    if len(rows) != seeds or not rows or any(len(r) != len(rows[0]) or len(r) == 0 for r in rows):
        return None
    return np.stack(rows)


def bootstrap_mean_ci(
    values: Sequence[float] | np.ndarray,
    episodes: Sequence[Sequence[float]] | np.ndarray | None = None,
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float] | None:
    """The percentile bootstrap interval of the mean (module doc); None with fewer than two seeds.

    ``values``: one figure per seed; ``episodes``: optionally each seed's per-episode figures over the
    same test resets (S × E), resampled as a crossed design."""
    from scipy.stats import bootstrap

    v = np.asarray(values, dtype=float)
    if v.size < 2:
        return None
    rng = np.random.default_rng(seed)
    mat = _matrix(episodes, v.size)
    if mat is None:
        res = bootstrap(
            (v,), np.mean, vectorized=True, method="percentile", confidence_level=confidence,
            n_resamples=n_resamples, random_state=rng,
        )  # fmt: skip
    else:
        n_s, n_e = mat.shape

        def grand_mean(s: np.ndarray, e: np.ndarray, axis: int = -1) -> np.ndarray:
            # s (..., S), e (..., E): resampled row and column indices of `mat`; the mean of
            # mat[s][:, e] is the mean over the drawn rows of each row's mean over the drawn columns
            lead = s.shape[:-1]
            s2, e2 = s.reshape(-1, n_s), e.reshape(-1, n_e)
            b = len(e2)
            counts = np.bincount((e2 + n_e * np.arange(b)[:, None]).ravel(), minlength=b * n_e)
            row_means = counts.reshape(b, n_e) @ mat.T / n_e  # (b, S)
            return np.take_along_axis(row_means, s2, axis=-1).mean(axis=-1).reshape(lead)

        res = bootstrap(
            (np.arange(mat.shape[0]), np.arange(mat.shape[1])), grand_mean, vectorized=True,
            paired=False, method="percentile", confidence_level=confidence, n_resamples=n_resamples,
            batch=1000, random_state=rng,
        )  # fmt: skip
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return lo, hi


def sample_std(values: Sequence[float] | np.ndarray) -> float | None:
    """Sample standard deviation (ddof = 1); None for fewer than two values (no spread measured)."""
    v = np.asarray(values, dtype=float)
    return float(np.std(v, ddof=1)) if v.size >= 2 else None


def summarise(
    values: Sequence[float] | np.ndarray,
    episodes: Sequence[Sequence[float]] | np.ndarray | None = None,
    **kw: Any,
) -> Summary:
    """Mean, sample std and 95% interval of one setting over its seeds (module doc)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return Summary(math.nan, None, None, None, 0)
    mat = _matrix(episodes, v.size)
    ci = bootstrap_mean_ci(v, mat, **kw)
    mean = float(mat.mean()) if mat is not None else float(v.mean())
    return Summary(
        mean=mean,
        std=sample_std(v),
        ci_low=None if ci is None else ci[0],
        ci_high=None if ci is None else ci[1],
        seeds=int(v.size),
        episodes=None if mat is None or ci is None else int(mat.shape[1]),
    )


def p_improve(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> float:
    """P(A_s < B_t) over all pairs of seeds, ties ½ (lower is better): the probability that a run
    of A beats a run of B (the Mann-Whitney U of B against A over n_A · n_B)."""
    x, y = np.asarray(a, dtype=float)[:, None], np.asarray(b, dtype=float)[None, :]
    if x.size == 0 or y.size == 0:
        return math.nan
    return float(np.mean((x < y) + 0.5 * (x == y)))


def paired_t_ci(
    diffs: Sequence[float] | np.ndarray, *, confidence: float = CONFIDENCE
) -> tuple[float, float] | None:
    """The Student-t interval of the mean of ``diffs`` (one paired difference per seed, S − 1
    degrees of freedom); None with fewer than two seeds. Equal differences give a point interval."""
    from scipy.stats import t

    d = np.asarray(diffs, dtype=float)
    if d.size < 2:
        return None
    half = float(t.ppf(0.5 + confidence / 2, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size))
    return float(d.mean()) - half, float(d.mean()) + half


def _percentile(stat: np.ndarray, confidence: float) -> tuple[float, float]:
    a = (1 - confidence) / 2
    lo, hi = np.quantile(stat, [a, 1 - a])
    return float(lo), float(hi)


def hierarchical_bootstrap_ci(
    episodes: Sequence[Sequence[float]] | np.ndarray,
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float] | None:
    """The two-level percentile bootstrap of the grand mean of an S × E matrix (seeds × resets):
    draw S seeds with replacement, then for each drawn seed E of its resets with replacement; None
    with fewer than two seeds. Vectorised in batches of 1000 resamples."""
    mat = np.asarray(episodes, dtype=float)
    if mat.ndim != 2 or mat.shape[0] < 2:
        return None
    n_s, n_e = mat.shape
    rng = np.random.default_rng(seed)
    out = np.empty(n_resamples)
    for start in range(0, n_resamples, 1000):
        b = min(1000, n_resamples - start)
        s_idx = rng.integers(0, n_s, size=(b, n_s))
        e_idx = rng.integers(0, n_e, size=(b, n_s, n_e))
        out[start : start + b] = mat[s_idx[:, :, None], e_idx].mean(axis=(1, 2))
    return _percentile(out, confidence)


def stratified_bootstrap_ci(
    scores: Sequence[Sequence[float]] | np.ndarray,
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float] | None:
    """rliable's stratified bootstrap (``rliable.library.StratifiedBootstrap``) of the mean of a
    runs × tasks matrix: each task's runs are resampled with replacement independently of the other
    tasks', the statistic is the mean over runs and tasks; percentile interval. A 1-D input is one
    task (a percentile bootstrap over runs). None with fewer than two runs."""
    m = np.asarray(scores, dtype=float)
    m = m[:, None] if m.ndim == 1 else m
    if m.shape[0] < 2:
        return None
    n_r, n_t = m.shape
    rng = np.random.default_rng(seed)
    out = np.empty(n_resamples)
    cols = np.arange(n_t)[None, None, :]
    for start in range(0, n_resamples, 1000):
        b = min(1000, n_resamples - start)
        idx = rng.integers(0, n_r, size=(b, n_r, n_t))
        out[start : start + b] = m[idx, cols].mean(axis=(1, 2))
    return _percentile(out, confidence)


def verdict(ci: tuple[float, float] | None, seeds: int | None = None) -> str:
    """``holds`` when the interval of A − B lies below 0, ``reversed`` above 0, else ``not resolved``;
    ``too few seeds`` with fewer than :data:`MIN_CLAIM_SEEDS` seeds (when ``seeds`` is given)."""
    if seeds is not None and seeds < MIN_CLAIM_SEEDS:
        return TOO_FEW
    if ci is None:
        return NOT_RESOLVED
    lo, hi = ci
    if hi < 0:
        return HOLDS
    if lo > 0:
        return REVERSED
    return NOT_RESOLVED


def _paired(
    claim: str,
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    a_episodes: Sequence[Sequence[float]] | np.ndarray | None,
    b_episodes: Sequence[Sequence[float]] | np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The per-seed figures of both sides and, when both have the same S × E episodes, their
    per-(seed, episode) difference."""
    va, vb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if va.shape != vb.shape or va.size == 0:
        raise ValueError(
            f"claim {claim!r}: needs the same seeds on both sides, got {va.size} and {vb.size} seed figures"
        )
    ma, mb = _matrix(a_episodes, va.size), _matrix(b_episodes, vb.size)
    paired = ma - mb if ma is not None and mb is not None and ma.shape == mb.shape else None
    return va, vb, paired


def compare_claim(
    claim: str,
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    a_episodes: Sequence[Sequence[float]] | np.ndarray | None = None,
    b_episodes: Sequence[Sequence[float]] | np.ndarray | None = None,
    *,
    confidence: float = CONFIDENCE,
) -> Claim:
    """Judge "A < B" from the per-seed figures of A and B, paired by seed (same length; seed i of
    each): the paired t-interval over the seeds' mean differences (module doc). With both episode
    matrices the seeds' differences are their episodes' mean differences (the same figure when each
    seed's figure is its episodes' mean)."""
    va, vb, paired = _paired(claim, a, b, a_episodes, b_episodes)
    d = paired.mean(axis=1) if paired is not None else va - vb
    ci = paired_t_ci(d, confidence=confidence)
    return Claim(
        claim=claim,
        diff=float(d.mean()),
        ci_low=None if ci is None else ci[0],
        ci_high=None if ci is None else ci[1],
        method=CLAIM_METHOD,
        verdict=verdict(ci, int(va.size)),
        seeds=int(va.size),
        p_improve=p_improve(va, vb),
    )


def claim_intervals(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    a_episodes: Sequence[Sequence[float]] | np.ndarray | None = None,
    b_episodes: Sequence[Sequence[float]] | np.ndarray | None = None,
    **kw: Any,
) -> dict[str, tuple[float, float] | None]:
    """Every interval of A − B this module can make, by method, for comparing them (``april bench
    claims``): ``crossed`` (seeds × resets, the rows' bootstrap), ``hierarchical`` (seeds, then resets
    within), ``paired_t`` (the verdicts'), ``stratified`` (rliable, one task: the seeds' mean
    differences) and ``stratified_resets`` (rliable with each reset a task). The last two and the
    reset-level ones need the episodes (else None)."""
    va, vb, paired = _paired("A < B", a, b, a_episodes, b_episodes)
    d = paired.mean(axis=1) if paired is not None else va - vb
    return {
        "crossed": bootstrap_mean_ci(d, paired, **kw),
        "hierarchical": None if paired is None else hierarchical_bootstrap_ci(paired, **kw),
        "paired_t": paired_t_ci(d),
        "stratified": stratified_bootstrap_ci(d, **kw),
        "stratified_resets": None if paired is None else stratified_bootstrap_ci(paired, **kw),
    }


def format_interval(mean: float, lo: float | None, hi: float | None, digits: int = 2) -> str:
    """A table cell: ``3.21 [2.95, 3.47]``; ``3.53 [1 seed]`` where no interval can be measured."""
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "–"
    if lo is None or hi is None:
        return f"{mean:.{digits}f} [1 seed]"
    return f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
