"""Exact two-proportion tests for a design (n1, n2): Boschloo's test, and its power.

Boschloo's test (Boschloo 1970) orders the (n1 + 1)(n2 + 1) tables of a design by Fisher's
one-sided p-value S(k1, k2) = P(K1 ≤ k1 | K1 + K2 = k1 + k2) and takes the supremum over the
common success rate π of the probability of a table at least as extreme:

    p(t) = sup_π P_π(S(T) ≤ S(t)),   P_π(k1, k2) = Binom(k1; n1, π)·Binom(k2; n2, π).

- **Order, exactly.** S is accumulated in log space (no cancellation, no underflow) and tables
  whose statistics lie within 10⁻⁹ of each other (relative) are ordered by their exact
  rational values (hypergeometric tails in integers), so exact ties — every table of S = ½
  when n1 = n2, every S = 1 — form one group: the extreme region of a table holds all of them.
- **Supremum, to a stated precision.** P_π(region) is evaluated on 401 points uniform in
  θ = arcsin √π (the scale on which a binomial's spread is the same everywhere) for every
  table at once — one cumulative sum per point — and each table's best point in the best
  quarter of the grid (and in the second best, where it comes within 0.005) is refined by
  golden-section search to 10⁻⁶ of the grid spacing (10⁻⁸ in θ). Near a maximum the error is
  quadratic in the distance, so the supremum is found to ≈ 10⁻¹⁰ (checked against a
  20,000-point search and scipy in the tests). Refinement is done per table when a p-value is
  read (and for the tables a power calculation decides near α), and kept.

Above :data:`BOSCHLOO_MAX_TABLES` tables Fisher's exact test is used: it is conditional, so its
size never exceeds α either, and at those sizes it differs little from Boschloo's.
"""

from __future__ import annotations

import math
import threading
from functools import lru_cache

import numpy as np
from scipy import stats
from scipy.special import gammaln, xlog1py, xlogy

BOSCHLOO_MAX_TABLES = 101 * 101  # both arms up to 100 trials, or 3 vs 2,500, or 10 vs 900
GRID_POINTS = 401
_NEAR = 1e-9  # log-space gap below which two statistics are compared as exact rationals
_GOLDEN = (math.sqrt(5) - 1) / 2
_GOLDEN_STEPS = 30  # a bracket of two grid spacings shrinks to 10⁻⁶ of one (θ to 10⁻⁸)
_CANDIDATES = 4  # blocks of the grid whose best point is refined, per table
_THETA = np.linspace(0.0, np.pi / 2, GRID_POINTS)
# A table refined for a power calculation: its grid value may fall short of the supremum by at
# most √N·h/2 (|dP/dθ| ≤ √N for any region, h the grid spacing), and by far less in practice
# (under 10⁻³ in every design the tests check), so tables within min(√N·h/2, 0.005) of α get
# the refined value; the others are decided by the grid.
_LIPSCHITZ_HALF_STEP = (_THETA[1] - _THETA[0]) / 2
_DOUBT = 0.005


def exact_method(n1: int, n2: int) -> str:
    """The exact test used for a design of n1 and n2 trials."""
    return "boschloo" if (n1 + 1) * (n2 + 1) <= BOSCHLOO_MAX_TABLES else "fisher"


def _log_comb(n: int) -> np.ndarray:
    k = np.arange(n + 1)
    return gammaln(n + 1) - gammaln(k + 1) - gammaln(n - k + 1)


@lru_cache(maxsize=64)
def log_fisher_less(n1: int, n2: int) -> np.ndarray:
    """log S[k1, k2] = log P(K1 ≤ k1 | K1 + K2 = k1 + k2) for every table (hypergeometric).

    The pmf is laid out by (k of the smaller arm, total) and accumulated with ``logaddexp``
    along the smaller arm: P(K1 ≤ k1 | t) = P(K2 ≥ k2 | t) when arm 2 is the smaller one.
    """
    small, large, lower = (n1, n2, True) if n1 <= n2 else (n2, n1, False)
    k = np.arange(small + 1)[:, None]
    j = np.arange(large + 1)[None, :]
    log_pmf = _log_comb(small)[k] + _log_comb(large)[j] - _log_comb(small + large)[k + j]
    by_total = np.full((small + 1, small + large + 1), -np.inf)
    rows = np.broadcast_to(k, log_pmf.shape)
    by_total[rows, k + j] = log_pmf
    flip = slice(None) if lower else slice(None, None, -1)  # accumulate from the top
    acc = np.logaddexp.accumulate(by_total[flip], axis=0)[flip]
    out = np.minimum(acc[rows, k + j], 0.0)
    return out if lower else out.T


def _comb_row(n: int) -> list[int]:
    """C(n, 0…n) by the recurrence C(n, j + 1) = C(n, j)·(n − j)/(j + 1) (math.comb per entry
    is quadratic in n)."""
    row = [1]
    for j in range(n):
        row.append(row[-1] * (n - j) // (j + 1))
    return row


def _exact_numerators(n1: int, n2: int) -> dict[int, list[int]]:
    """A[t][k1] = Σ_{j ≤ k1} C(n1, j)·C(n2, t − j) in integers: S(k1, k2) = A / C(n1 + n2, t)."""
    c1, c2 = _comb_row(n1), _comb_row(n2)
    out: dict[int, list[int]] = {}
    for t in range(n1 + n2 + 1):
        acc, row = 0, []
        for j in range(n1 + 1):
            if 0 <= t - j <= n2:
                acc += c1[j] * c2[t - j]
            row.append(acc)
        out[t] = row
    return out


@lru_cache(maxsize=64)
def table_ranks(n1: int, n2: int) -> np.ndarray:
    """Dense rank of every table by S, 0 = most extreme; exactly equal statistics share a rank."""
    log_s = log_fisher_less(n1, n2).ravel()
    order = np.argsort(log_s, kind="stable")
    s_sorted = log_s[order]
    new = np.ones(len(order), dtype=bool)
    new[1:] = np.diff(s_sorted) >= _NEAR
    starts = np.flatnonzero(new)
    sizes = np.diff(np.append(starts, len(order)))
    runs = np.flatnonzero(sizes > 1)  # runs of near-equal statistics: ordered exactly
    if len(runs):
        numerators, totals = _exact_numerators(n1, n2), _comb_row(n1 + n2)
        # floor(S·2^bits) is equal for equal rationals and differs for unequal ones (their gap
        # is at least 1 / C(N, t)² > 2^-bits): exact integer keys.
        bits = 2 * max(totals).bit_length() + 2
        run_of = np.repeat(runs, sizes[runs])
        first = starts[runs]
        pos = np.arange(len(run_of)) - np.repeat(np.cumsum(sizes[runs]) - sizes[runs],
                                                 sizes[runs]) + np.repeat(first, sizes[runs])
        members = order[pos]
        k1s, k2s = np.divmod(members, n2 + 1)
        exact = [(numerators[a + b][a] << bits) // totals[a + b]
                 for a, b in zip(k1s.tolist(), k2s.tolist(), strict=True)]
        distinct = {v: i for i, v in enumerate(sorted(set(exact)))}
        key = np.fromiter((distinct[v] for v in exact), dtype=np.int64, count=len(exact))
        by_value = np.lexsort((key, run_of))  # within each run, by exact value
        order[pos] = members[by_value]
        key = key[by_value]
        same = np.zeros(len(pos), dtype=bool)
        same[1:] = (run_of[1:] == run_of[:-1]) & (key[1:] == key[:-1])
        new[pos] = ~same
        new[first] = True
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.cumsum(new) - 1
    return rank.reshape(n1 + 1, n2 + 1)


def thresholds(n1: int, n2: int, k1: int, k2: int) -> np.ndarray:
    """c[k1'] = the smallest k2' whose table is as extreme as (k1, k2) ("less": S ≤ S(k1, k2)).

    S falls as k2 grows, so the extreme region is {k2' ≥ c[k1']} in every row.
    """
    rank = table_ranks(n1, n2)
    return np.count_nonzero(rank > rank[k1, k2], axis=1)


class Regions:
    """Extreme regions {K2 ≥ c[K1]} of several designs, stacked on axis 0, whose probability
    :meth:`prob` gives at points (p1, p2) of shape (regions, E).

    ``c`` has shape (regions, m1 + 1) with m1 ≥ every n1 (rows beyond an n1 are ignored).
    Log binomial coefficients are computed once, so a search calls ``prob`` cheaply.
    """

    def __init__(self, n1: np.ndarray, n2: np.ndarray, c: np.ndarray) -> None:
        m1, m2 = c.shape[1] - 1, int(np.max(n2))
        self.k1, self.k2 = np.arange(m1 + 1, dtype=np.float64), np.arange(m2 + 1, dtype=np.float64)
        self.n1 = np.asarray(n1, dtype=np.float64)[:, None]
        self.n2 = np.asarray(n2, dtype=np.float64)[:, None]
        self.lc1, self.rest1 = _log_comb_rows(self.n1, self.k1)
        self.lc2, self.rest2 = _log_comb_rows(self.n2, self.k2)
        self.index = np.minimum(c, m2 + 1)[:, None, :]

    def prob(self, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
        """P(K2 ≥ c[K1]) at each (p1, p2); both of shape (regions, E)."""
        pmf1 = _pmf(self.lc1, self.k1, self.rest1, p1)  # (R, E, m1 + 1)
        pmf2 = _pmf(self.lc2, self.k2, self.rest2, p2)  # (R, E, m2 + 1)
        tail = np.zeros(pmf2.shape[:2] + (pmf2.shape[2] + 1,))
        tail[..., :-1] = np.cumsum(pmf2[..., ::-1], axis=-1)[..., ::-1]
        idx = np.broadcast_to(self.index, pmf1.shape)
        return np.einsum("rek,rek->re", pmf1, np.take_along_axis(tail, idx, axis=-1))


def region_probability(n1, n2, c, p1, p2) -> np.ndarray:
    """P(K2 ≥ c[K1]) for regions stacked on axis 0 at points of shape (regions, E)."""
    return Regions(n1, n2, c).prob(p1, p2)


def _log_comb_rows(n: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """log C(n, k) per row ((rows, len(k)); −inf where k > n) and n − k (0 there)."""
    valid = k[None, :] <= n
    rest = np.where(valid, n - k[None, :], 0.0)
    log_c = np.where(valid, gammaln(n + 1) - gammaln(k[None, :] + 1) - gammaln(rest + 1), -np.inf)
    return log_c[:, None, :], rest[:, None, :]


def _pmf(log_c: np.ndarray, k: np.ndarray, rest: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Binom(k; n, p) of shape (rows, E, len(k)) from a row's log C(n, k); zero where k > n."""
    pp = np.clip(p, 0.0, 1.0)[..., None]
    with np.errstate(invalid="ignore"):
        return np.exp(log_c + xlogy(k, pp) + xlog1py(rest, -pp))


def golden_max(fn, low: np.ndarray, high: np.ndarray, steps: int = _GOLDEN_STEPS) -> np.ndarray:
    """max of fn over brackets [low, high] (same shape), golden-section search, all at once.

    Returns the largest value evaluated (a lower bound of the maximum, on the bracket's
    local maximum to (high − low)·0.618^steps).
    """
    a, b = low.copy(), high.copy()
    x1, x2 = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    f1, f2 = fn(x1), fn(x2)
    best = np.maximum(np.maximum(f1, f2), np.maximum(fn(a), fn(b)))
    for _ in range(steps):
        right = f1 < f2  # the maximum lies in [x1, b]
        a = np.where(right, x1, a)
        b = np.where(right, b, x2)
        x1_new = np.where(right, x2, b - _GOLDEN * (b - a))
        x2_new = np.where(right, a + _GOLDEN * (b - a), x1)
        f_new = fn(np.where(right, x2_new, x1_new))
        f1, f2 = np.where(right, f2, f_new), np.where(right, f_new, f1)
        x1, x2 = x1_new, x2_new
        best = np.maximum(best, f_new)
    return best


class _Design:
    """One design's "less" p-values: a grid bound for every table, refined ones on demand."""

    def __init__(self, n1: int, n2: int) -> None:
        self.n1, self.n2 = n1, n2
        self.rank = table_ranks(n1, n2)
        self.grid, self.candidates, self.candidate_values = _grid_pass(n1, n2, self.rank)
        self.refined = np.full(self.rank.shape, np.nan)
        self._lock = threading.Lock()

    def pvalues(self, k1: np.ndarray, k2: np.ndarray) -> np.ndarray:
        """Refined one-sided p-values of tables (k1, k2) (computed once each)."""
        k1, k2 = np.asarray(k1, dtype=np.int64), np.asarray(k2, dtype=np.int64)
        with self._lock:
            have = self.refined[k1, k2]
            missing = np.isnan(have)
            if missing.any():
                flat = np.unique(k1[missing] * (self.n2 + 1) + k2[missing])
                a, b = np.divmod(flat, self.n2 + 1)
                self.refined[a, b] = self._refine(a, b)
            return self.refined[k1, k2].copy()

    def all_pvalues(self) -> np.ndarray:
        """Every table's refined p-value."""
        k1, k2 = np.indices(self.rank.shape)
        return self.pvalues(k1.ravel(), k2.ravel()).reshape(self.rank.shape)

    def reject(self, level: float) -> np.ndarray:
        """Tables whose refined p-value is ≤ level; only those near it are refined."""
        n = self.n1 + self.n2
        band = min(math.sqrt(n) * _LIPSCHITZ_HALF_STEP, _DOUBT)
        doubt = (self.grid <= level) & (self.grid > level - band)
        out = self.grid <= level
        if doubt.any():
            k1, k2 = np.nonzero(doubt)
            out[k1, k2] = self.pvalues(k1, k2) <= level
        return out

    def _refine(self, k1: np.ndarray, k2: np.ndarray) -> np.ndarray:
        best = self.grid[k1, k2].copy()
        for chunk in np.array_split(np.arange(len(k1)), max(1, len(k1) // 256)):
            if len(chunk):
                best[chunk] = np.maximum(best[chunk], self._refine_chunk(k1[chunk], k2[chunk]))
        return np.minimum(best, 1.0)

    def _refine_chunk(self, k1: np.ndarray, k2: np.ndarray) -> np.ndarray:
        c = np.stack([np.count_nonzero(self.rank > self.rank[a, b], axis=1)
                      for a, b in zip(k1.tolist(), k2.tolist(), strict=True)])
        flat = k1 * (self.n2 + 1) + k2
        cand, value = self.candidates[:, flat].T, self.candidate_values[:, flat].T
        # The two best blocks of each table; the second only where it comes within _DOUBT of
        # the best (a grid value falls short of its block's supremum by less than that).
        top = np.argsort(-value, axis=1)[:, :2]
        cand = np.take_along_axis(cand, top, axis=1)
        near = np.take_along_axis(value, top, axis=1)
        cand[:, 1] = np.where(near[:, 1] > near[:, 0] - _DOUBT, cand[:, 1], cand[:, 0])
        step = _THETA[1] - _THETA[0]
        low = np.clip(_THETA[cand] - step, 0.0, np.pi / 2)
        high = np.clip(_THETA[cand] + step, 0.0, np.pi / 2)
        regions = Regions(np.full(len(k1), self.n1), np.full(len(k1), self.n2), c)

        def prob(theta: np.ndarray) -> np.ndarray:
            pi = np.sin(theta) ** 2
            return regions.prob(pi, pi)

        return golden_max(prob, low, high).max(axis=1)


def _grid_pass(n1: int, n2: int, rank: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P_π(region of t) on the θ grid for every table t at once: its maximum over the grid
    and the grid index and value of its best point in each block of the grid (where refinement
    searches).

    P_π(t) = C(n1,k1)·C(n2,k2) · π^s (1 − π)^(N − s) with s = k1 + k2: π enters only through
    s, so exp is taken of a (π, s) table and of each table's coefficient, not of every (π, t);
    both are scaled by the largest log-coefficient of tables with the same s, so neither
    overflows; products below 1e-300 count as 0 (subnormals slow the sums).
    """
    r = rank.ravel()
    order = np.argsort(r, kind="stable")
    r_sorted = r[order]
    last = np.searchsorted(r_sorted, r_sorted, side="right") - 1  # ties count as extreme
    k1 = np.repeat(np.arange(n1 + 1), n2 + 1)[order]
    k2 = np.tile(np.arange(n2 + 1), n1 + 1)[order]
    log_c = _log_comb(n1)[k1] + _log_comb(n2)[k2]
    total, n = k1 + k2, n1 + n2
    top = np.full(n + 1, -np.inf)
    np.maximum.at(top, total, log_c)
    coef = np.exp(log_c - top[total])
    s_all = np.arange(n + 1)
    pis = np.sin(_THETA) ** 2
    cand = np.zeros((_CANDIDATES, len(r)), dtype=np.int64)
    cand_value = np.full((_CANDIDATES, len(r)), -1.0)
    columns = np.arange(len(r))
    chunk = max(1, 250_000 // len(r))
    # The grid in _CANDIDATES blocks of θ: each table's best point in each block is refined.
    for block, rows_of_block in enumerate(np.array_split(np.arange(len(pis)), _CANDIDATES)):
        for start in range(0, len(rows_of_block), chunk):
            rows = rows_of_block[start:start + chunk]
            pi = pis[rows, None]
            log_w = xlogy(s_all, pi) + xlog1py(n - s_all, -pi) + top
            prob = coef * np.exp(np.where(log_w < -700, -np.inf, log_w))[:, total]
            prob[prob < 1e-300] = 0.0
            values = np.cumsum(prob, axis=1)[:, last]
            at = values.argmax(axis=0)
            value = values[at, columns]
            better = value > cand_value[block]
            cand_value[block] = np.where(better, value, cand_value[block])
            cand[block] = np.where(better, rows[at], cand[block])
    out_grid = np.empty(len(r))
    out_grid[order] = np.minimum(cand_value.max(axis=0), 1.0)
    out_cand = np.empty_like(cand)
    out_cand[:, order] = cand
    out_value = np.empty_like(cand_value)
    out_value[:, order] = cand_value
    return out_grid.reshape(n1 + 1, n2 + 1), out_cand, out_value


_DESIGNS: dict[tuple[int, int], _Design] = {}
_DESIGNS_LOCK = threading.Lock()
_MAX_DESIGNS = 64


def design(n1: int, n2: int) -> _Design:
    """The cached p-value state of design (n1, n2) ("less" direction)."""
    key = (n1, n2)
    with _DESIGNS_LOCK:
        found = _DESIGNS.get(key)
    if found is None:
        found = _Design(n1, n2)
        with _DESIGNS_LOCK:
            while len(_DESIGNS) >= _MAX_DESIGNS:
                _DESIGNS.pop(next(iter(_DESIGNS)))
            _DESIGNS[key] = found
    return found


def clear_caches() -> None:
    """Forget every design's p-values (benchmarks time a cold start)."""
    with _DESIGNS_LOCK:
        _DESIGNS.clear()
    table_ranks.cache_clear()
    log_fisher_less.cache_clear()


def boschloo_pvalues(n1: int, n2: int, k1, k2, alternative: str) -> np.ndarray:
    """Boschloo p-values of tables (k1, k2) of design (n1, n2), refined (vectorised)."""
    k1, k2 = np.asarray(k1, dtype=np.int64), np.asarray(k2, dtype=np.int64)
    if alternative == "less":
        return design(n1, n2).pvalues(k1, k2)
    if alternative == "greater":
        return design(n2, n1).pvalues(k2, k1)
    if alternative == "two-sided":
        less = design(n1, n2).pvalues(k1, k2)
        greater = design(n2, n1).pvalues(k2, k1)
        return np.minimum(1.0, 2 * np.minimum(less, greater))
    raise ValueError("alternative must be 'two-sided', 'less' or 'greater'")


def one_sided_pvalues(n1: int, n2: int, alternative: str) -> np.ndarray:
    """P[k1, k2] for H1: p1 < p2 ("less") or p1 > p2 ("greater"), every table of the design."""
    if alternative == "greater":
        return one_sided_pvalues(n2, n1, "less").T
    if alternative != "less":
        raise ValueError("alternative must be 'less' or 'greater'")
    if exact_method(n1, n2) == "boschloo":
        return design(n1, n2).all_pvalues()
    return np.exp(log_fisher_less(n1, n2))


def two_sided_pvalues(n1: int, n2: int) -> np.ndarray:
    """Two-sided p-values, twice the smaller one-sided one (scipy's definition), capped at 1."""
    less, greater = one_sided_pvalues(n1, n2, "less"), one_sided_pvalues(n1, n2, "greater")
    return np.minimum(1.0, 2 * np.minimum(less, greater))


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


def reject_region(n: int, alpha: float) -> np.ndarray:
    """Outcomes (k_a, k_b) of n vs n trials where the two-sided test rejects at ``alpha``."""
    if exact_method(n, n) == "fisher":
        return two_sided_pvalues(n, n) <= alpha
    less = design(n, n).reject(alpha / 2)  # 2·min(p_less, p_greater) ≤ α: one side ≤ α/2
    greater = design(n, n).reject(alpha / 2).T  # the same design, arms swapped
    return less | greater


def exact_power(p_a: float, p_b: float, n: int, alpha: float) -> float:
    """Σ Binom(k_a; n, p_a)·Binom(k_b; n, p_b) over the outcomes the two-sided test rejects."""
    reject = reject_region(n, alpha)
    k = np.arange(n + 1)
    return float(stats.binom.pmf(k, n, p_a) @ reject @ stats.binom.pmf(k, n, p_b))
