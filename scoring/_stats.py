"""Statistics for small real-robot evaluations; every printed interval keeps its level at any n.

- one success rate: Clopper–Pearson exact interval (Wilson's dips to 92% at 10 trials);
- mean HNS and Δ HNS: betting intervals for bounded means (:mod:`scoring._betting`);
- Δ success: Clopper–Pearson per arm at 1 − α/2, differenced (Newcombe's dips to 91% at n = 2);
- two success rates: exact tests (:mod:`scoring._exact`): Boschloo's test while the design has
  at most 101² tables, Fisher's above; one- or two-sided; TOST equivalence with a margin;
- many comparisons: Holm's step-down adjustment;
- planning: power of the same exact test by enumerating every outcome, at every n;
- BCa bootstrap from outcome histograms for readers who want it (not printed in tables: it
  under-covers at real-robot sizes, see ``bench/coverage.py``).

Coverage of each printed interval is measured by ``bench/coverage.py``.
"""

from __future__ import annotations

import math
import threading
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from statsmodels.stats.power import NormalIndPower
from statsmodels.stats.proportion import (
    confint_proportions_2indep,
    proportion_confint,
    proportion_effectsize,
    tost_proportions_2indep,
)

from . import _diffci, _exact, _permutation
from ._betting import betting_interval
from ._histogram import Histogram, bca_diff_interval, bca_interval, histogram, padded

CONFIDENCE = 0.95
N_RESAMPLES = 4999
WILSON = "Wilson score interval"
CLOPPER_PEARSON = "Clopper–Pearson exact interval"
BETTING = "betting interval for a bounded mean (Waudby-Smith & Ramdas 2024), valid at every n"
BETTING_DIFF = ("difference of betting intervals at 1 − α/2 each (Waudby-Smith & Ramdas 2024, "
                "Bonferroni), valid at every n")
RATE_DIFF = "difference of Clopper–Pearson intervals at 1 − α/2 each (Bonferroni), valid at every n"
BCA = "BCa bootstrap ({n} resamples, seed {seed})"
NEWCOMBE = "Newcombe hybrid score interval"


def wilson_interval(k, n, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval for k successes of n (vectorised; n = 0 gives [0, 1])."""
    return _rate_interval(k, n, confidence, "wilson")


def clopper_pearson_interval(k, n, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """Clopper–Pearson interval for k of n: Beta quantiles, coverage ≥ confidence for every p."""
    return _rate_interval(k, n, confidence, "beta")


def _rate_interval(k, n, confidence, method):
    """The interval of each (k, n), computed once per distinct pair (a table's cells repeat a
    few designs: every cell of 10 trials has one of 11 intervals)."""
    k = np.asarray(k, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    shape = np.broadcast_shapes(k.shape, n.shape)
    pairs = np.stack(np.broadcast_arrays(k, n)).reshape(2, -1)
    if pairs.shape[1] == 0:
        return np.zeros(shape), np.ones(shape)
    if np.array_equal(pairs, np.rint(pairs)) and pairs.min() >= 0 and pairs.max() < 2**31:
        whole = pairs.astype(np.int64)  # one int64 key per pair: a 1-D unique, 10× faster
        codes, inverse = np.unique(whole[0] << 32 | whole[1], return_inverse=True)
        k, n = (codes >> 32).astype(np.float64), (codes & (2**32 - 1)).astype(np.float64)
    else:
        distinct, inverse = np.unique(pairs, axis=1, return_inverse=True)
        k, n = distinct
    safe_n = np.where(n > 0, n, 1)
    low, high = proportion_confint(k, safe_n, alpha=1 - confidence, method=method)
    low = np.where(n > 0, np.nan_to_num(low, nan=0.0), 0.0)
    high = np.where(n > 0, np.nan_to_num(high, nan=1.0), 1.0)
    inverse = inverse.ravel()
    return (np.clip(low, 0.0, 1.0)[inverse].reshape(shape),
            np.clip(high, 0.0, 1.0)[inverse].reshape(shape))


def rate_diff_interval(k1, n1, k2, n2, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """Interval of p1 − p2: [L1 − U2, U1 − L2] from Clopper–Pearson intervals at 1 − α/2 each.

    Both arms cover at once with probability ≥ 1 − α (Bonferroni), so the difference does.
    """
    k1, n1, k2, n2 = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (k1, n1, k2, n2))
    half = 1 - (1 - confidence) / 2
    lo1, hi1 = clopper_pearson_interval(k1, n1, half)
    lo2, hi2 = clopper_pearson_interval(k2, n2, half)
    ok = (n1 > 0) & (n2 > 0)
    return np.where(ok, lo1 - hi2, np.nan), np.where(ok, hi1 - lo2, np.nan)


def rate_diff_exact_ci(k1, n1, k2, n2, confidence: float = CONFIDENCE,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Interval of p1 − p2 that inverts the printed exact test (:mod:`scoring._diffci`).

    Excludes 0 exactly where ``compare_rates`` (two-sided) is ≤ 1 − confidence. Designs of more
    than ``_diffci.MAX_TABLES`` tables get :func:`rate_diff_interval` (NaN for an empty arm).
    """
    k1, n1, k2, n2 = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, dtype=np.int64))
                                           for x in (k1, n1, k2, n2)))
    low, high = np.full(k1.shape, np.nan), np.full(k1.shape, np.nan)
    ok = (n1 > 0) & (n2 > 0)
    exact = ok & ((n1 + 1) * (n2 + 1) <= _diffci.MAX_TABLES)
    if exact.any():
        a, na, b, nb = k1[exact], n1[exact], k2[exact], n2[exact]
        low[exact], high[exact] = _diffci.exact_bounds(
            a, na, b, nb, compare_rates(a, na, b, nb, alternative="less"),
            compare_rates(a, na, b, nb, alternative="greater"), confidence)
    big = ok & ~exact
    if big.any():
        low[big], high[big] = rate_diff_interval(k1[big], n1[big], k2[big], n2[big], confidence)
    return low, high


PERMUTATION_MODEL = _permutation.MODEL


def diff_rate_method(designs: Sequence[tuple[int, int]]) -> str:
    """The Δ success interval's method for the given (n1, n2) designs, in words."""
    return _diffci.method(designs)


def compare_hns_pairs(pairs: Sequence[tuple[Histogram, Histogram]], *,
                      confidence: float = CONFIDENCE, seed: int = 0,
                      ) -> list[_permutation.HnsComparison]:
    """Δ mean HNS of each (a, b) pair of histograms: the studentized permutation test and the
    interval that inverts it (:mod:`scoring._permutation`); a pair compared before (same
    histograms, level and seed) is remembered, as a cell's betting bounds are."""
    return [_MEMO.comparison(
        (confidence, seed, _hist_key(a), _hist_key(b)),
        lambda a=a, b=b: _permutation.compare_hns(a, b, confidence=confidence, seed=seed))
        for a, b in pairs]


def diff_hns_method(comparisons: Sequence[_permutation.HnsComparison], seed: int = 0) -> str:
    """One sentence for the Δ HNS method of a table's rows (exact, Monte Carlo, or both)."""
    exact = sum(c.exact for c in comparisons)
    drawn = len(comparisons) - exact
    how = []
    if exact or not comparisons:
        how.append(f"exact over every distinct split{f' ({exact} rows)' if drawn else ''}")
    if drawn:
        how.append(f"Monte Carlo over {_permutation.RESAMPLES:,} random splits, seed {seed} "
                   f"({drawn} row{'s' * (drawn != 1)}: more than "
                   f"{_permutation.EXACT_MAX_SPLITS:,} distinct splits)")
    return (f"{_permutation.TEST}, {' and '.join(how)}; {_permutation.FLOOR}; interval by "
            f"inverting it under a {_permutation.MODEL}")


def mean_interval(hists: Sequence[Histogram], confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """Betting interval of the mean of each histogram of [0, 1] scores (see :mod:`scoring._betting`)."""
    keys = [(confidence, _hist_key(h)) for h in hists]
    return _MEMO.intervals(keys, lambda missing: betting_interval(
        *padded([hists[i] for i in missing]), 1 - confidence))


def mean_diff_interval(pairs: Sequence[tuple[Histogram, Histogram]],
                       confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """Betting interval of mean(a) − mean(b) for each pair of histograms (independent arms).

    [L_a − U_b, U_a − L_b] from each arm's interval at 1 − α/2 (Bonferroni, as
    :func:`scoring._betting.betting_diff_interval`); an arm's interval is computed once however
    many pairs share it (a reference against each of its ablations).
    """
    if not pairs:
        return np.array([]), np.array([])
    low, high = mean_interval([h for pair in pairs for h in pair], 1 - (1 - confidence) / 2)
    return low[0::2] - high[1::2], high[0::2] - low[1::2]


def _hist_key(hist: Histogram) -> bytes:
    v, c = hist
    v = np.ascontiguousarray(v, dtype=np.float64)
    return len(v).to_bytes(4, "little") + v.tobytes() + np.ascontiguousarray(
        c, dtype=np.float64).tobytes()


class _IntervalMemo:
    """Betting bounds and Δ HNS comparisons already computed, by histogram (bounded, least
    recently used out).

    A cell's bounds depend only on its histogram and the level (padding to a common width adds
    zero counts), a comparison only on its two histograms, the level and the seed, so a table
    recomputed after one write computes only the cells and comparisons it changed.
    """

    def __init__(self, size: int = 8192) -> None:
        self._done: OrderedDict[tuple, tuple[float, float]] = OrderedDict()
        self._compared: OrderedDict[tuple, _permutation.HnsComparison] = OrderedDict()
        self._lock = threading.Lock()
        self._size = size

    def intervals(self, keys: list[tuple], compute) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            found = [self._done.get(k) for k in keys]
            for k, f in zip(keys, found, strict=True):
                if f is not None:
                    self._done.move_to_end(k)
        first: dict[tuple, int] = {}  # a key asked for twice is computed once
        for i, f in enumerate(found):
            if f is None:
                first.setdefault(keys[i], i)
        if first:
            missing = list(first.values())
            low, high = compute(missing)
            computed = {keys[i]: bounds for i, bounds in zip(
                missing, zip(low.tolist(), high.tolist(), strict=True), strict=True)}
            found = [computed[k] if f is None else f for k, f in zip(keys, found, strict=True)]
            with self._lock:
                self._done.update(computed)
                while len(self._done) > self._size:
                    self._done.popitem(last=False)
        if not keys:
            return np.array([]), np.array([])
        bounds = np.array(found, dtype=np.float64)
        return bounds[:, 0], bounds[:, 1]

    def comparison(self, key: tuple, compute) -> _permutation.HnsComparison:
        """The remembered comparison of key, or compute() (outside the lock) remembered."""
        with self._lock:
            found = self._compared.get(key)
            if found is not None:
                self._compared.move_to_end(key)
                return found
        found = compute()
        with self._lock:
            self._compared[key] = found
            while len(self._compared) > self._size:
                self._compared.popitem(last=False)
        return found

    def clear(self) -> None:
        """Forget every remembered bound and comparison (benchmarks time a table computed from
        nothing)."""
        with self._lock:
            self._done.clear()
            self._compared.clear()


_MEMO = _IntervalMemo()


def bootstrap_mean_ci(
    samples: list[np.ndarray], *, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """BCa bootstrap interval of the mean of each sample, computed from its outcome histogram.

    Equal in distribution to resampling trials (multinomial draw; closed-form jackknife, see
    :func:`scoring._histogram.bca_interval`). Each sample draws from a Generator seeded with
    ``(seed, n)``, so a cell's interval does not depend on the other cells. One trial or an
    empty sample gives NaN; equal values give [v, v]. Not printed in tables: it under-covers
    at real-robot sizes (``bench/coverage.py``).
    """
    out = [bca_interval(histogram(s), confidence=confidence, n_resamples=n_resamples,
                        rng=np.random.default_rng([seed, len(s)])) if len(s) else (np.nan, np.nan)
           for s in samples]
    return np.array([o[0] for o in out], dtype=float), np.array([o[1] for o in out], dtype=float)


def bootstrap_diff_ci(
    pairs: list[tuple[np.ndarray, np.ndarray]], *, confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES, seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """BCa interval of mean(a) − mean(b) from histograms; an arm of one trial is allowed."""
    out = [bca_diff_interval(histogram(a), histogram(b), confidence=confidence,
                             n_resamples=n_resamples, rng=np.random.default_rng([seed, len(a), len(b)]))
           for a, b in pairs]
    return np.array([o[0] for o in out], dtype=float), np.array([o[1] for o in out], dtype=float)


def compare_rates(k1, n1, k2, n2, *, alternative: str = "two-sided") -> np.ndarray:
    """Exact p-values comparing success rates k1/n1 and k2/n2 (vectorised).

    ``alternative``: "two-sided" (rates differ), "less" (p1 < p2) or "greater" (p1 > p2).
    Boschloo's exact test while the design has at most 101² possible tables (any arms up to
    100 trials, 3 vs 2,500…), Fisher's exact test above; both keep their size at or below α
    at every n. Where both rates are equal (or an arm is empty) the two-sided p is 1.
    """
    k1, n1, k2, n2 = (np.atleast_1d(np.asarray(x, dtype=np.int64)) for x in (k1, n1, k2, n2))
    k1, n1, k2, n2 = np.broadcast_arrays(k1, n1, k2, n2)
    p = np.ones(k1.shape)
    ok = (n1 > 0) & (n2 > 0)
    if alternative == "two-sided":
        ok &= k1 * n2 != k2 * n1
    if alternative not in ("two-sided", "less", "greater"):
        raise ValueError("alternative must be 'two-sided', 'less' or 'greater'")
    small = ok & ((n1 + 1) * (n2 + 1) <= _exact.BOSCHLOO_MAX_TABLES)
    if small.any():  # one lookup per design (n1, n2): a table's cells share a few
        designs = np.stack([n1[small], n2[small]], axis=1)
        distinct, which = np.unique(designs, axis=0, return_inverse=True)
        rows = np.flatnonzero(small)
        for j, (d1, d2) in enumerate(distinct.tolist()):
            sel = rows[which.ravel() == j]
            p[sel] = _exact.boschloo_pvalues(d1, d2, k1[sel], k2[sel], alternative)
    large = ok & ~small  # Fisher, table by table: cost independent of n
    if large.any():
        p[large] = _exact.fisher_pvalues(k1[large], n1[large], k2[large], n2[large], alternative)
    return p


def exact_test_pvalue(k1: int, n1: int, k2: int, n2: int, *, alternative: str = "two-sided") -> float:
    """p-value for one pair of success rates; see :func:`compare_rates`."""
    return float(compare_rates(k1, n1, k2, n2, alternative=alternative)[0])


def comparison_method(designs: Sequence[tuple[int, int]] = ()) -> str:
    """The name of the exact test(s) used for the given (n1, n2) designs."""
    used = {_exact.exact_method(a, b) for a, b in designs} or {"boschloo"}
    names = {"boschloo": "Boschloo's exact test", "fisher": "Fisher's exact test"}
    if used == {"boschloo"} or used == {"fisher"}:
        return names[used.pop()]
    return "Boschloo's exact test (Fisher's where an arm pair has more than 101² tables)"


def equivalence_pvalue(k1, n1, k2, n2, margin: float) -> np.ndarray:
    """TOST p-values for |p1 − p2| < margin (statsmodels score tests; asymptotic), vectorised."""
    if not 0 < margin < 1:
        raise ValueError("the equivalence margin must be between 0 and 1 (a rate difference)")
    k1, n1, k2, n2 = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, dtype=np.float64))
                                           for x in (k1, n1, k2, n2)))
    p = np.ones(k1.shape)
    for i in np.flatnonzero((n1 > 0) & (n2 > 0)):
        with np.errstate(invalid="ignore", divide="ignore"):
            res = tost_proportions_2indep(k1[i], n1[i], k2[i], n2[i], -margin, margin,
                                          method="score")
        p[i] = min(1.0, float(np.nan_to_num(res.pvalue, nan=1.0)))
    return p


def newcombe_diff_ci(k1, n1, k2, n2, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """Newcombe hybrid score interval for p1 − p2 (vectorised; not printed: it dips below 95%)."""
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

    p̃₍ᵢ₎ = max_{j ≤ i} min(1, (m − j + 1)·p₍ⱼ₎) over the sorted p-values; reject where
    p̃ ≤ α. Equal to statsmodels' ``multipletests(method="holm")`` (checked in the tests),
    which is not called here because it runs ``gc.collect()`` on every call (0.1 s with a
    large dataset in memory, once per task of a table).
    """
    p = np.asarray(pvalues, dtype=np.float64)
    adjusted = np.full(p.shape, np.nan)
    ok = np.flatnonzero(~np.isnan(p))
    if len(ok):
        order = ok[np.argsort(p[ok], kind="stable")]
        m = len(order)
        steps = (m - np.arange(m)) * p[order]
        adjusted[order] = np.minimum(1.0, np.maximum.accumulate(steps))
    return adjusted, ~np.isnan(adjusted) & (adjusted <= alpha)


@dataclass(frozen=True)
class PowerResult:
    """Power of a two-sided two-proportion test, and how it was computed."""

    p_a: float
    p_b: float
    n: int
    alpha: float
    power: float
    method: str


EXACT_POWER_MAX_N = 2000  # above this (≥ 4M outcomes) the normal approximation is used


def power_exact(p_a: float, p_b: float, n: int, alpha: float = 0.05,
                max_exact_n: int = EXACT_POWER_MAX_N) -> PowerResult:
    """Power to tell success rates p_a and p_b apart with n trials per arm (two-sided).

    power = Σ P(k_a)·P(k_b) over every outcome (k_a, k_b) where the exact test that
    :func:`compare_rates` applies to n vs n trials rejects at ``alpha``, with binomial P: an
    exact enumeration for the test the tables use, so the planner has no jump where a
    normal approximation used to take over. Above ``max_exact_n``: Cohen's h approximation.
    """
    p_a, p_b = _check_rate(p_a, "p_a"), _check_rate(p_b, "p_b")
    if n < 1:
        raise ValueError("n must be at least 1 trial per arm")
    if n <= max_exact_n:
        power = _exact.exact_power(p_a, p_b, n, alpha)
        test = comparison_method([(n, n)])
        method = f"exact: {test}, all {(n + 1) ** 2} outcomes enumerated"
    else:
        h = abs(float(proportion_effectsize(p_a, p_b)))
        power = float(NormalIndPower().power(effect_size=h, nobs1=n, alpha=alpha, ratio=1.0))
        method = "normal approximation (Cohen's h)"
    return PowerResult(p_a, p_b, n, alpha, min(1.0, power), method)


def sample_size(p_a: float, p_b: float, power: float = 0.8, alpha: float = 0.05,
                max_n: int = 500) -> PowerResult:
    """The smallest n per arm whose power (see :func:`power_exact`) reaches ``power``.

    The search starts at 0.7× the normal-approximation estimate (exact tests need more
    trials than the approximation, never far fewer) and steps up one trial at a time.
    """
    p_a, p_b = _check_rate(p_a, "p_a"), _check_rate(p_b, "p_b")
    if p_a == p_b:
        raise ValueError("p_a equals p_b: no number of trials detects no difference")
    h = abs(float(proportion_effectsize(p_a, p_b)))
    with warnings.catch_warnings():  # the solver may fail to converge (tiny alpha): then start at 2
        warnings.simplefilter("ignore")
        solved = NormalIndPower().solve_power(effect_size=h, alpha=alpha, power=power, ratio=1.0)
    guess = float(np.ravel(solved)[0]) if np.size(solved) else float("nan")
    start = int(0.7 * guess) if math.isfinite(guess) else 2
    for n in range(max(2, min(start, max_n)), max_n + 1):
        res = power_exact(p_a, p_b, n, alpha)
        if res.power >= power:
            return res
    raise ValueError(f"more than {max_n} trials per arm would be needed")


def _check_rate(p: float, name: str) -> float:
    """A planning rate, checked and rounded to 12 decimals (rates closer to 0 or 1 than that
    are 0 or 1 for any feasible number of trials, and subnormal ones overflow scipy's pmf)."""
    if not (0.0 <= p <= 1.0) or math.isnan(p):
        raise ValueError(f"{name} must be a success rate between 0 and 1, got {p}")
    return round(float(p), 12)
