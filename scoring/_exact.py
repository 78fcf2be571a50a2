"""Exact two-proportion tests for every table of one design (n1, n2) at once, and their power.

Boschloo's test (Boschloo 1970) uses Fisher's one-sided p-value as its statistic and takes
the supremum over the common success rate π of the probability of a table at least as
extreme. scipy's ``boschloo_exact`` answers one table per call with a numerical optimiser
(≈ 0.3 s at 200 vs 200 trials, seconds at 3 vs 10,000); here the p-values of *all* (n1 + 1)(n2 + 1) tables of a design
come from one pass — sort the tables by the statistic, then a cumulative sum of binomial
probabilities for each π of a fine grid — so a column of cells or a power calculation costs
one cached pass. Above :data:`BOSCHLOO_MAX_TABLES` tables Fisher's exact test is used: it is
conditional, so its size never exceeds α either, and at those sizes it differs little from
Boschloo's.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import stats
from scipy.special import gammaln

BOSCHLOO_MAX_TABLES = 101 * 101  # both arms up to 100 trials, or 3 vs 2,500, or 10 vs 900
_GRID = np.concatenate([np.linspace(0.0, 1.0, 401)[1:-1], [1e-4, 1 - 1e-4]])
_TIE = 1 + 1e-13  # scipy's guard for equal statistics


def exact_method(n1: int, n2: int) -> str:
    """The exact test used for a design of n1 and n2 trials."""
    return "boschloo" if (n1 + 1) * (n2 + 1) <= BOSCHLOO_MAX_TABLES else "fisher"


def one_sided_pvalues(n1: int, n2: int, alternative: str) -> np.ndarray:
    """P[k1, k2] for H1: p1 < p2 ("less") or p1 > p2 ("greater"), every table of the design."""
    if alternative == "greater":
        return one_sided_pvalues(n2, n1, "less").T
    if alternative != "less":
        raise ValueError("alternative must be 'less' or 'greater'")
    if exact_method(n1, n2) == "boschloo":
        return _boschloo_less(n1, n2)
    return _fisher_less(n1, n2)


def two_sided_pvalues(n1: int, n2: int) -> np.ndarray:
    """Two-sided p-values, twice the smaller one-sided one (scipy's definition), capped at 1."""
    less, greater = one_sided_pvalues(n1, n2, "less"), one_sided_pvalues(n1, n2, "greater")
    return np.minimum(1.0, 2 * np.minimum(less, greater))


@lru_cache(maxsize=64)
def _fisher_statistic(n1: int, n2: int) -> np.ndarray:
    """S[k1, k2] = P(K1 ≤ k1 | K1 + K2 = k1 + k2): Fisher's one-sided p-value (hypergeometric).

    The hypergeometric pmf is laid out by (k1, k1 + k2) and summed along k1.
    """
    k1 = np.arange(n1 + 1)[:, None]
    k2 = np.arange(n2 + 1)[None, :]
    log_pmf = _log_comb(n1)[k1] + _log_comb(n2)[k2] - _log_comb(n1 + n2)[k1 + k2]
    by_total = np.zeros((n1 + 1, n1 + n2 + 1))
    by_total[np.broadcast_to(k1, log_pmf.shape), k1 + k2] = np.exp(log_pmf)
    cdf = np.cumsum(by_total, axis=0)
    return np.minimum(cdf[np.broadcast_to(k1, log_pmf.shape), k1 + k2], 1.0)


def _fisher_less(n1: int, n2: int) -> np.ndarray:
    return _fisher_statistic(n1, n2)


@lru_cache(maxsize=64)
def _boschloo_less(n1: int, n2: int) -> np.ndarray:
    """p(t) = sup_π Σ_{t': S(t') ≤ S(t)} Binom(k1'; n1, π)·Binom(k2'; n2, π), all tables t.

    The supremum is taken over 401 grid points of π (plus 1e-4 and 1 − 1e-4); the p-value
    as a function of π is a smooth polynomial, so the grid's shortfall is far below the
    precision tables print (checked against scipy in the tests).
    """
    s = _fisher_statistic(n1, n2).ravel()
    order = np.argsort(s, kind="stable")
    s_sorted = s[order]
    # last index of each group of (numerically) equal statistics: ties count as extreme
    last = np.searchsorted(s_sorted, s_sorted * _TIE, side="right") - 1
    k1 = np.repeat(np.arange(n1 + 1), n2 + 1)[order]
    k2 = np.tile(np.arange(n2 + 1), n1 + 1)[order]
    # P_π(t) = C(n1,k1)·C(n2,k2) · π^s (1 − π)^(N − s) with s = k1 + k2: π enters only through s,
    # so exp is taken of a (π, s) table and of each table's coefficient, not of every (π, t).
    # Both factors are scaled by the largest log-coefficient of tables with the same s, so
    # neither overflows at any n; products below 1e-300 count as 0 (subnormals slow the sums).
    log_c = _log_comb(n1)[k1] + _log_comb(n2)[k2]
    total, n = k1 + k2, n1 + n2
    top = np.full(n + 1, -np.inf)
    np.maximum.at(top, total, log_c)
    coef = np.exp(log_c - top[total])
    s_all = np.arange(n + 1)
    best = np.zeros(len(s))
    # π in chunks of about 250k (π, table) pairs: arrays that stay in cache
    for chunk in np.array_split(_GRID, max(1, len(s) * len(_GRID) // 250_000)):
        pi = chunk[:, None]
        log_w = s_all * np.log(pi) + (n - s_all) * np.log1p(-pi) + top
        prob = coef * np.exp(np.where(log_w < -700, -np.inf, log_w))[:, total]
        prob[prob < 1e-300] = 0.0
        cum = np.cumsum(prob, axis=1)
        best = np.maximum(best, cum[:, last].max(axis=0))
    out = np.empty(len(s))
    out[order] = np.minimum(best, 1.0)
    return out.reshape(n1 + 1, n2 + 1)


def _log_comb(n: int) -> np.ndarray:
    k = np.arange(n + 1)
    return gammaln(n + 1) - gammaln(k + 1) - gammaln(n - k + 1)


def fisher_pvalues(k1, n1, k2, n2, alternative: str) -> np.ndarray:
    """Fisher's exact p-values for single tables (vectorised), without the design's table.

    less: P(K1 ≤ k1 | K1 + K2 = k1 + k2) (hypergeometric); greater: P(K1 ≥ k1 | …);
    two-sided: twice the smaller, capped at 1 (the same definition as Boschloo's here).
    """
    k1, n1, k2, n2 = (np.asarray(x, dtype=np.int64) for x in (k1, n1, k2, n2))
    less = stats.hypergeom.cdf(k1, n1 + n2, k1 + k2, n1)
    greater = stats.hypergeom.sf(k1 - 1, n1 + n2, k1 + k2, n1)
    if alternative == "less":
        return np.minimum(less, 1.0)
    if alternative == "greater":
        return np.minimum(greater, 1.0)
    return np.minimum(1.0, 2 * np.minimum(less, greater))


def exact_power(p_a: float, p_b: float, n: int, alpha: float) -> float:
    """Σ Binom(k_a; n, p_a)·Binom(k_b; n, p_b) over the outcomes the two-sided test rejects."""
    reject = two_sided_pvalues(n, n) <= alpha
    k = np.arange(n + 1)
    return float(stats.binom.pmf(k, n, p_a) @ reject @ stats.binom.pmf(k, n, p_b))
