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
  difference A − B (seed s of A against seed s of B, which share their exploration data and test
  resets; per episode where both have them), its bootstrap interval as above, and the probability
  of improvement P(A_s < B_t) over all pairs of seeds (ties count ½; rliable's definition).
  Verdict: ``holds`` (the interval lies below 0), ``reversed`` (above 0), ``not resolved``
  (it spans 0, or one seed: no interval).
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
HOLDS, NOT_RESOLVED, REVERSED = "holds", "not resolved", "reversed"
VERDICTS = (HOLDS, NOT_RESOLVED, REVERSED)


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
    p_improve: float
    verdict: str
    seeds: int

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


def verdict(ci: tuple[float, float] | None) -> str:
    """``holds`` when the interval of A − B lies below 0, ``reversed`` above 0, else ``not resolved``."""
    if ci is None:
        return NOT_RESOLVED
    lo, hi = ci
    if hi < 0:
        return HOLDS
    if lo > 0:
        return REVERSED
    return NOT_RESOLVED


def compare_claim(
    claim: str,
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    a_episodes: Sequence[Sequence[float]] | np.ndarray | None = None,
    b_episodes: Sequence[Sequence[float]] | np.ndarray | None = None,
    **kw: Any,
) -> Claim:
    """Judge "A < B" from the per-seed figures of A and B, paired by seed (same length; seed i of
    each); with both episode matrices, per (seed, episode) pair (module doc)."""
    va, vb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if va.shape != vb.shape or va.size == 0:
        raise ValueError(
            f"claim {claim!r}: needs the same seeds on both sides, got {va.size} and {vb.size} seed figures"
        )
    ma, mb = _matrix(a_episodes, va.size), _matrix(b_episodes, vb.size)
    paired = ma - mb if ma is not None and mb is not None and ma.shape == mb.shape else None
    d = va - vb
    ci = bootstrap_mean_ci(d, paired, **kw)
    diff = float(paired.mean()) if paired is not None else float(d.mean())
    return Claim(
        claim=claim,
        diff=diff,
        ci_low=None if ci is None else ci[0],
        ci_high=None if ci is None else ci[1],
        p_improve=p_improve(va, vb),
        verdict=verdict(ci),
        seeds=int(va.size),
    )


def format_interval(mean: float, lo: float | None, hi: float | None, digits: int = 2) -> str:
    """A table cell: ``3.21 [2.95, 3.47]``; ``3.53 [1 seed]`` where no interval can be measured."""
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "–"
    if lo is None or hi is None:
        return f"{mean:.{digits}f} [1 seed]"
    return f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
