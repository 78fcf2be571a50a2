"""Statistics for small real-robot evaluations, all from scipy/statsmodels.

- one success rate: Wilson score interval;
- mean HNS: BCa bootstrap with a fixed seed (degenerate samples give a zero-width interval);
- two success rates: Boschloo's exact test (uniformly more powerful than Fisher's; the
  score test above 30 trials per arm), and the Newcombe hybrid score interval for the
  difference;
- many comparisons: Holm's step-down adjustment;
- planning: power of the exact test by full enumeration of outcomes for small n.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import stats
from statsmodels.stats.power import NormalIndPower
from statsmodels.stats.proportion import (
    confint_proportions_2indep,
    proportion_confint,
    proportion_effectsize,
    test_proportions_2indep,
)

CONFIDENCE = 0.95
N_RESAMPLES = 4999
_BATCH = 200  # resamples per pass: bounds memory (cells × n × 200 floats) without changing results
EXACT_MAX_N = 30
WILSON = "Wilson score interval"
BCA = "BCa bootstrap ({n} resamples, seed {seed})"
NEWCOMBE = "Newcombe hybrid score interval"


def wilson_interval(k, n, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval for k successes of n (vectorised; n = 0 gives [0, 1])."""
    k = np.asarray(k, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    safe_n = np.where(n > 0, n, 1)
    low, high = proportion_confint(k, safe_n, alpha=1 - confidence, method="wilson")
    low = np.where(n > 0, low, 0.0)
    high = np.where(n > 0, high, 1.0)
    return np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)


def bootstrap_mean_ci(
    samples: list[np.ndarray], *, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """BCa bootstrap interval of the mean for each sample; equal-size samples share one batch.

    A sample whose values are all equal gets the zero-width interval [v, v]; an empty one NaN.
    Each size-batch draws from its own Generator seeded with ``(seed, size)``, so a cell's
    interval does not depend on which other cells are in the table.
    """
    low = np.full(len(samples), np.nan)
    high = np.full(len(samples), np.nan)
    by_size: dict[int, list[int]] = {}
    for i, s in enumerate(samples):
        if len(s) == 0:
            continue
        if np.ptp(s) == 0 or len(s) < 2:
            low[i] = high[i] = float(s[0])
        else:
            by_size.setdefault(len(s), []).append(i)
    for size, idx in by_size.items():
        data = np.stack([samples[i] for i in idx])
        rng = np.random.default_rng([seed, size])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", stats.DegenerateDataWarning)
            res = stats.bootstrap((data,), np.mean, axis=-1, vectorized=True, method="BCa",
                                  n_resamples=n_resamples, confidence_level=confidence, rng=rng,
                                  batch=_BATCH)
        low[idx] = res.confidence_interval.low
        high[idx] = res.confidence_interval.high
    return low, high


def bootstrap_diff_ci(
    pairs: list[tuple[np.ndarray, np.ndarray]], *, confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES, seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """BCa bootstrap interval of mean(a) − mean(b) for each (a, b), resampling each independently."""
    low = np.full(len(pairs), np.nan)
    high = np.full(len(pairs), np.nan)
    by_shape: dict[tuple[int, int], list[int]] = {}
    for i, (a, b) in enumerate(pairs):
        if len(a) == 0 or len(b) == 0:
            continue
        if np.ptp(a) == 0 and np.ptp(b) == 0:
            low[i] = high[i] = float(a[0] - b[0])
        else:
            by_shape.setdefault((len(a), len(b)), []).append(i)
    for (na, nb), idx in by_shape.items():
        a = np.stack([pairs[i][0] for i in idx])
        b = np.stack([pairs[i][1] for i in idx])
        rng = np.random.default_rng([seed, na, nb])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", stats.DegenerateDataWarning)
            res = stats.bootstrap((a, b), _mean_diff, axis=-1, vectorized=True, method="BCa",
                                  n_resamples=n_resamples, confidence_level=confidence, rng=rng,
                                  batch=_BATCH)
        low[idx] = res.confidence_interval.low
        high[idx] = res.confidence_interval.high
    return low, high


def _mean_diff(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def compare_rates(k1, n1, k2, n2, *, max_exact_n: int = EXACT_MAX_N) -> np.ndarray:
    """Two-sided p-values that success rates k1/n1 and k2/n2 differ (vectorised).

    Boschloo's exact test (uniformly more powerful than Fisher's) where both arms have at
    most ``max_exact_n`` trials — the regime of real-robot evaluations; above that the score
    test (statsmodels ``test_proportions_2indep``), whose normal approximation holds there.
    Equal rates give p = 1.
    """
    k1, n1, k2, n2 = (np.atleast_1d(np.asarray(x, dtype=np.int64)) for x in (k1, n1, k2, n2))
    p = np.ones(np.broadcast(k1, n1, k2, n2).shape)
    k1, n1, k2, n2 = np.broadcast_arrays(k1, n1, k2, n2)
    differ = (n1 > 0) & (n2 > 0) & (k1 * n2 != k2 * n1)
    small = differ & (np.maximum(n1, n2) <= max_exact_n)
    for i in np.flatnonzero(small):
        p[i] = _pvalue(int(k1[i]), int(n1[i]), int(k2[i]), int(n2[i]), max_exact_n)
    large = differ & ~small
    if large.any():
        with np.errstate(divide="ignore", invalid="ignore"):
            res = test_proportions_2indep(k1[large], n1[large], k2[large], n2[large],
                                          method="score", compare="diff")
        p[large] = np.nan_to_num(np.asarray(res.pvalue, dtype=np.float64), nan=1.0)
    return p


def exact_test_pvalue(k1: int, n1: int, k2: int, n2: int, *, max_exact_n: int = EXACT_MAX_N) -> float:
    """Two-sided p-value for one pair of success rates; see :func:`compare_rates`."""
    return float(compare_rates(k1, n1, k2, n2, max_exact_n=max_exact_n)[0])


@lru_cache(maxsize=65536)
def _pvalue(k1: int, n1: int, k2: int, n2: int, max_exact_n: int) -> float:
    """Boschloo's exact p-value for one 2×2 table (cached; tables recur across cells)."""
    if n1 == 0 or n2 == 0 or k1 * n2 == k2 * n1:
        return 1.0
    if (k1, n1) > (k2, n2):  # canonical orientation so mirrored tables share a cache entry
        k1, n1, k2, n2 = k2, n2, k1, n1
    table = [[k1, k2], [n1 - k1, n2 - k2]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(min(1.0, stats.boschloo_exact(table, alternative="two-sided").pvalue))


def comparison_method(max_n: int, max_exact_n: int = EXACT_MAX_N) -> str:
    """The name of the two-proportion test used for samples of at most ``max_n`` trials."""
    if max_n <= max_exact_n:
        return "Boschloo exact test"
    return f"Boschloo exact test (n ≤ {max_exact_n}), score test above"


def newcombe_diff_ci(k1, n1, k2, n2, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """Newcombe hybrid score interval for p1 − p2 (vectorised)."""
    k1, n1, k2, n2 = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (k1, n1, k2, n2))
    low = np.full(k1.shape, np.nan)
    high = np.full(k1.shape, np.nan)
    ok = (n1 > 0) & (n2 > 0)
    if ok.any():
        lo, hi = confint_proportions_2indep(k1[ok], n1[ok], k2[ok], n2[ok], method="newcomb",
                                            compare="diff", alpha=1 - confidence)
        low[ok], high[ok] = lo, hi
    return low, high


def holm_adjust(pvalues, alpha: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Holm step-down adjusted p-values and rejections (NaN p-values are left out).

    With the m p-values sorted, p₍₁₎ ≤ … ≤ p₍ₘ₎: adjusted p₍ᵢ₎ = min(1, maxⱼ≤ᵢ (m − j + 1)·p₍ⱼ₎),
    rejected where adjusted ≤ alpha. The same numbers as statsmodels'
    ``multipletests(method="holm")``, which runs a full ``gc.collect()`` on every call: in the
    web process that held every thread (and the event loop) for tens of milliseconds per table.
    """
    p = np.asarray(pvalues, dtype=np.float64)
    adjusted = np.full(p.shape, np.nan)
    ok = ~np.isnan(p)
    if ok.any():
        q = p[ok]
        order = np.argsort(q, kind="mergesort")
        steps = q[order] * np.arange(q.size, 0, -1)
        adj = np.empty_like(q)
        adj[order] = np.minimum(1.0, np.maximum.accumulate(steps))
        adjusted[ok] = adj
    return adjusted, ok & (np.nan_to_num(adjusted, nan=np.inf) <= alpha)


@dataclass(frozen=True)
class PowerResult:
    """Power of a two-sided two-proportion test, and how it was computed."""

    p_a: float
    p_b: float
    n: int
    alpha: float
    power: float
    method: str


def power_exact(p_a: float, p_b: float, n: int, alpha: float = 0.05,
                max_exact_n: int = EXACT_MAX_N) -> PowerResult:
    """Power to tell success rates p_a and p_b apart with n trials per arm (two-sided).

    For n ≤ ``max_exact_n``: power = Σ P(k_a)·P(k_b) over every outcome (k_a, k_b) where
    Boschloo's exact test rejects at ``alpha``, with binomial P — an exact enumeration.
    Above that: the normal approximation on Cohen's h (statsmodels ``NormalIndPower``).
    """
    _check_rate(p_a, "p_a")
    _check_rate(p_b, "p_b")
    if n < 1:
        raise ValueError("n must be at least 1 trial per arm")
    if n <= max_exact_n:
        k = np.arange(n + 1)
        pa, pb = stats.binom.pmf(k, n, p_a), stats.binom.pmf(k, n, p_b)
        power = float(pa @ _rejection_region(n, alpha) @ pb)
        method = f"exact: Boschloo's test, all {(n + 1) ** 2} outcomes enumerated"
    else:
        h = abs(float(proportion_effectsize(p_a, p_b)))
        power = float(NormalIndPower().power(effect_size=h, nobs1=n, alpha=alpha, ratio=1.0))
        method = "normal approximation (Cohen's h)"
    return PowerResult(p_a, p_b, n, alpha, min(1.0, power), method)


@lru_cache(maxsize=128)
def _rejection_region(n: int, alpha: float) -> np.ndarray:
    """R[k_a, k_b] = 1 where the exact test at ``alpha`` rejects, for n trials per arm.

    For fixed k_a the p-value falls as k_b moves away from k_a, so the first rejecting k_b on
    each side is found by bisection (O(n log n) tests instead of O(n²)).
    """
    r = np.zeros((n + 1, n + 1))

    def rejects(ka: int, kb: int) -> bool:
        return _pvalue(ka, n, kb, n, n) <= alpha

    for ka in range(n + 1):
        lo, hi = ka + 1, n + 1  # first rejecting kb above ka lies in [lo, hi]
        while lo < hi:
            mid = (lo + hi) // 2
            if rejects(ka, mid):
                hi = mid
            else:
                lo = mid + 1
        r[ka, lo:] = 1.0
    return np.maximum(r, r.T)


def sample_size(p_a: float, p_b: float, power: float = 0.8, alpha: float = 0.05,
                max_n: int = 500, max_exact_n: int = EXACT_MAX_N) -> PowerResult:
    """The smallest n per arm whose power (see :func:`power_exact`) reaches ``power``.

    The search starts at 0.7× the normal-approximation estimate (exact tests need more
    trials than the approximation, never far fewer) and steps up one trial at a time.
    """
    _check_rate(p_a, "p_a")
    _check_rate(p_b, "p_b")
    if p_a == p_b:
        raise ValueError("p_a equals p_b: no number of trials detects no difference")
    h = abs(float(proportion_effectsize(p_a, p_b)))
    guess = float(NormalIndPower().solve_power(effect_size=h, alpha=alpha, power=power, ratio=1.0))
    for n in range(max(2, int(0.7 * guess)), max_n + 1):
        res = power_exact(p_a, p_b, n, alpha, max_exact_n)
        if res.power >= power:
            return res
    raise ValueError(f"more than {max_n} trials per arm would be needed")


def _check_rate(p: float, name: str) -> None:
    if not (0.0 <= p <= 1.0) or math.isnan(p):
        raise ValueError(f"{name} must be a success rate between 0 and 1, got {p}")
