"""Δ mean HNS: a studentized permutation test from two HNS histograms, and its interval.

Test (Janssen 1997; Chung & Romano 2013, Ann. Statist.): the statistic is Welch's
t = (x̄_a − x̄_b) / √(s²_a/n_a + s²_b/n_b); its null distribution is that of t over every way of
splitting the pooled trials into arms of n_a and n_b (all C(N, n_a) splits equally likely).
Where the arms are exchangeable under the null (same distribution) the test is exact at any n;
studentizing keeps it asymptotically valid when only the means are equal and the spreads
differ, where the plain difference of means is not (``bench/comparisons.py`` measures both). An
arm of one trial has no spread: then the plain difference of means is permuted (exact).
Two-sided p = min(1, 2·min(P(t* ≥ t), P(t* ≤ t))), scipy's definition (ties within 10⁻⁹).

Small-sample floor (:data:`FLOOR`): the printed p-value is never below that of the same Welch t
referred to Student's t with min(n_a, n_b) − 1 degrees of freedom (Hsu 1938; Mickey & Brown
1966: under normality that test keeps its level whatever the ratio of the spreads, the
Behrens–Fisher problem's conservative answer). With few trials and unequal spreads the
permutation distribution of t is too narrow (the test is liberal there); the floor takes over
exactly there and fades as n grows (t₉ at 10 trials, t₄₉ at 50). An arm whose trials all
scored the same shows no spread, and then Welch's t is infinite (or huge, the other arm's spread
alone): the permutation test rejects whatever the truth, an arm of [0, 1] outcomes all at 1 being
what a mean of 0.6 gives 0.6ⁿ of the time. And an arm that rarely reaches one end of the range
often shows no trial there at all, so its mean and its spread are off together: the worst of
the paper's pairs covered 93% with each arm's own variance. So the floor's t takes, for every
arm, the larger of its own variance and that of its trials with 0.15 pseudo-trials at 0 and 0.15
at 1 added, a whole pseudo-trial at each end where the arm shows no spread
(:func:`floor_variance`; Agresti & Caffo 2000 add one success and one failure per arm). An arm
whose trials all scored 0 or 1 also takes, where larger, the variance of its mean under H0
(:meth:`_Null._floor_se`: a coin arm that landed far from the null mean otherwise looks precise).
The floor's t is the printed test's only change (the permutation statistic is untouched, so the test
stays exact under exchangeability, and the p-value is the larger of two). Exact sizes, coverage
and what the pseudo-trials cost in power: README's "Comparisons", ``bench/comparisons.py``.

Counting, not resampling: a split is fixed by how many trials of each distinct outcome go to
arm a. Outcomes are coloured by value *and* arm (2d colours for d distinct values per arm), a
split is a vector x with Σ x = n_a, 0 ≤ x_j ≤ m_j, of probability Π C(m_j, x_j) / C(N, n_a),
and every split's t follows from four sums over x. Where there are at most
:data:`EXACT_MAX_SPLITS` such vectors (no more than the Monte Carlo would draw) they are all
enumerated (exact p); otherwise :data:`RESAMPLES` random splits of the N trials are used, drawn
once per design (n_a, n_b) and seed (a Generator seeded with (seed, n_a, n_b)) and shared by
every comparison of that design, and p = (1 + #{as extreme}) / (B + 1), a valid p-value at any
B, within ±2.58·√(p(1 − p)/B) of the exact one with 99% probability.

Interval (inversion under the shift model): δ is in the interval when the same test (floor
included) does not reject for arm a's values shifted by −δ (the model: arm a's distribution is
arm b's shifted by δ). The splits do not depend on δ, only the values do, so one enumeration
(or one set of draws) serves every δ. Each bound is the rejected end of a bracket of width
≤ :data:`PRECISION` next to an accepted point, starting from the printed decision at δ = 0:
the interval excludes 0 exactly when the printed p-value is ≤ α (:meth:`_Null.interval`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.special import gammaln, stdtr, stdtrit

from ._histogram import Histogram

EXACT_MAX_SPLITS = 2_000  # no more than the Monte Carlo would draw
RESAMPLES = 1999
_TIE = 1e-9
# A split's standard error below this is no spread at all (its variance formula leaves ~1e-16
# of rounding, a spread of ~1e-8); a difference below _FLAT_DIFF is none.
_FLAT_SE = 1e-7
_FLAT_DIFF = 1e-9
PRECISION = 1e-4  # width of the last bracket of each bound
_POINTS = 16  # evenly spaced points per narrowing round
_FIRST = (0.05, 0.15, 0.3, 0.5, 1.0, 2.0)  # round 1: the floor's end + se·f
PSEUDO_TRIALS = 0.15  # at each end of [0, 1], in every arm's floor variance (floor_variance)
MODEL = "location shift model (arm a = arm b + δ)"
FLOOR = ("p-value never below Welch's t against Student's t with min(n_a, n_b) − 1 degrees of "
         "freedom (Hsu 1938), each arm's variance at least that of its trials with "
         f"{PSEUDO_TRIALS:g} pseudo-trials at 0 and {PSEUDO_TRIALS:g} at 1 added (one at each "
         "end for an arm of no spread; Agresti & Caffo 2000), and that of its null mean for an "
         "arm whose trials all scored 0 or 1 (the score test's)")
TEST = "studentized permutation test of Δ mean HNS (Welch t; Janssen 1997, Chung & Romano 2013)"


@dataclass(frozen=True)
class HnsComparison:
    """Δ mean HNS of arm a − arm b with the studentized permutation test and its interval."""

    diff: float
    p_value: float
    ci_low: float
    ci_high: float
    exact: bool
    splits: int  # enumerated splits (exact) or random ones drawn (Monte Carlo)
    mc_error: float | None  # 99% bound on |p − exact p| (Monte Carlo only)
    method: str
    p_permutation: float | None = None  # the permutation test's own p (p_value: with the floor)


def method_name(*, exact: bool, splits: int, seed: int) -> str:
    """How a comparison's p-value and interval were computed, in words."""
    how = (f"exact over all {splits:,} distinct splits" if exact else
           f"Monte Carlo over {splits:,} random splits (seed {seed})")
    return f"{TEST}, {how}; {FLOOR}; interval by inverting it under a {MODEL}"


def compare_hns(a: Histogram, b: Histogram, *, confidence: float = 0.95, seed: int = 0,
                resamples: int = RESAMPLES, exact_max: int = EXACT_MAX_SPLITS) -> HnsComparison:
    """Test mean(a) = mean(b) and the interval of mean(a) − mean(b) (module docstring)."""
    va, ca = _clean(a)
    vb, cb = _clean(b)
    na, nb = int(ca.sum()), int(cb.sum())
    if na == 0 or nb == 0:
        nan = float("nan")
        return HnsComparison(nan, nan, nan, nan, True, 0, None, "no trials in an arm")
    with _quiet():
        null = _Null(va, ca, vb, cb, seed=seed, resamples=resamples, exact_max=exact_max)
        alpha = 1 - confidence
        p0, p_perm = null.p_at_zero()
        low, high = null.interval(p0, alpha)
    error = None if null.exact else 2.576 * math.sqrt(max(p_perm * (1 - p_perm), 0.0) / null.size)
    return HnsComparison(null.diff, p0, low, high, null.exact, null.size, error,
                         method_name(exact=null.exact, splits=null.size, seed=seed), p_perm)


def _quiet():
    """t of a split with no spread divides by zero (then set to ±∞ or 0): no warnings."""
    return np.errstate(divide="ignore", invalid="ignore")


def _clean(h: Histogram) -> tuple[np.ndarray, np.ndarray]:
    v, c = (np.asarray(x, dtype=np.float64) for x in h)
    keep = c > 0
    return v[keep], np.rint(c[keep]).astype(np.int64)


class _Null:
    """The coloured splits of one comparison (enumerated or drawn), as t's coefficients in δ.

    Per split, t(δ) = (A − B·δ) / √(C0 + C1·δ + C2·δ²) for arm a's values shifted by −δ; the
    observed split's t is (diff − δ) / se (its arms keep their spreads under a shift).
    """

    def __init__(self, va, ca, vb, cb, *, seed: int, resamples: int, exact_max: int) -> None:
        na, nb = self.na, self.nb = int(ca.sum()), int(cb.sum())
        values = np.concatenate([va, vb])
        from_a = np.concatenate([np.ones(len(va)), np.zeros(len(vb))])
        m = np.concatenate([ca, cb])
        splits = _enumerate(m, na, exact_max, values, from_a)
        self.exact = splits is not None
        if splits is None:
            # trials laid out colour by colour: a draw's count of colour j is the difference of
            # its running counts at the colour's two ends
            running = _draws(na, nb, seed, resamples)
            ends = np.cumsum(m)
            x = (running[:, ends] - running[:, ends - m]).astype(np.float64)
            sums = _sums(x, values, from_a)
            self.weight = None
        else:
            *sums, log_w = splits
            self.weight = np.exp(log_w - _log_comb(na + nb, na))
        self.size = len(sums[0])
        self.studentize = na > 1 and nb > 1
        self.coef = self._coefficients(sums, values, from_a, m)
        self.diff = float(va @ ca / na - vb @ cb / nb)
        if self.studentize:
            var_a = float(ca @ (va - va @ ca / na) ** 2) / (na - 1)
            var_b = float(cb @ (vb - vb @ cb / nb) ** 2) / (nb - 1)
            self.se = math.sqrt(var_a / na + var_b / nb)
            self.df = min(na, nb) - 1
            # Hsu's floor takes each arm's variance with pseudo-trials at 0 and 1 where that is
            # larger (:func:`floor_variance`)
            self.var_floor = (floor_variance(va, ca, var_a), floor_variance(vb, cb, var_b))
            self.se_floor = math.sqrt(self.var_floor[0] / na + self.var_floor[1] / nb)
            # an arm whose every trial scored 0 or 1 takes the variance of its null mean where
            # that is larger (:meth:`_floor_se`)
            self.binary = tuple(bool(np.all((v == 0.0) | (v == 1.0))) for v in (va, vb))
            self.means = (float(va @ ca) / na, float(vb @ cb) / nb)
        else:
            self.se, self.df, self.se_floor = 1.0, None, 1.0

    def _coefficients(self, sums, values, from_a, m) -> tuple[np.ndarray, ...]:
        """(A, B, C0, C1, C2) per split, from its sums (trials from arm a, Σ value, Σ value²,
        Σ value of arm-a trials): arm a's sum is s − δk, its sum of squares q − 2δ·v + δ²·k;
        arm b has the rest."""
        na, nb = self.na, self.nb
        k, s, q, v = sums
        total = m.astype(np.float64)
        t_s, t_q, t_v = (float(np.sum(total * f)) for f in (values, values**2, values * from_a))
        a = s / na - (t_s - s) / nb
        b = k / na - (na - k) / nb
        if not self.studentize:
            return a, b, np.ones_like(a), np.zeros_like(a), np.zeros_like(a)
        # arm b: na − k trials from arm a, sum t_s − s, squares t_q − q, Σ a-values t_v − v
        kb, sb, qb, vb = na - k, t_s - s, t_q - q, t_v - v
        c0 = (q - s**2 / na) / (na - 1) / na + (qb - sb**2 / nb) / (nb - 1) / nb
        c1 = -2 * (v - s * k / na) / (na - 1) / na - 2 * (vb - sb * kb / nb) / (nb - 1) / nb
        c2 = (k - k**2 / na) / (na - 1) / na + (kb - kb**2 / nb) / (nb - 1) / nb
        return a, b, c0, c1, c2

    def observed_t(self, delta: np.ndarray) -> np.ndarray:
        """The observed split's t at each δ (±∞ where neither arm has any spread)."""
        gap = self.diff - delta
        if self.se > _FLAT_SE:
            return gap / self.se
        return np.where(np.abs(gap) <= _FLAT_DIFF, 0.0, np.copysign(np.inf, gap))

    @staticmethod
    def _t(coef, delta: np.ndarray) -> np.ndarray:
        """Welch t (or the plain difference, where an arm has one trial) at each δ (rows)."""
        a, b, c0, c1, c2 = coef
        diff = a - b * delta
        se = np.sqrt(np.maximum(c0 + (c1 + c2 * delta) * delta, 0.0))
        t = diff / se  # (callers silence the 0/0 warnings: _quiet)
        flat = se <= _FLAT_SE  # no spread in either arm: the sign of the difference, or 0
        if flat.any():
            t = np.where(flat, np.where(np.abs(diff) <= _FLAT_DIFF, 0.0,
                                        np.copysign(np.inf, diff)), t)
        return t

    def _tails(self, keep, delta: np.ndarray, fixed=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """(P(t* ≥ t), P(t* ≤ t)) at each δ, over the splits ``keep`` (None: all) plus the mass
        ``fixed`` of splits already known to lie at or beyond t (weights; counts for Monte
        Carlo), ties within 10⁻⁹."""
        coef = self.coef if keep is None else tuple(c[keep] for c in self.coef)
        observed = self.observed_t(delta)[:, None]
        null = self._t(coef, delta[:, None])  # (δ, splits)
        gap = _TIE * np.where(np.isfinite(observed), np.maximum(1.0, np.abs(observed)), 0.0)
        ge = null >= observed - gap
        le = null <= observed + gap
        if self.weight is None:
            return ((1 + fixed[0] + np.count_nonzero(ge, axis=1)) / (self.size + 1),
                    (1 + fixed[1] + np.count_nonzero(le, axis=1)) / (self.size + 1))
        weight = self.weight if keep is None else self.weight[keep]
        return (fixed[0] + np.einsum("ds,s->d", ge, weight),
                fixed[1] + np.einsum("ds,s->d", le, weight))

    def floor(self, delta: np.ndarray) -> np.ndarray:
        """Welch's t against Student's t with min(n_a, n_b) − 1 df, two-sided (Hsu's bound),
        each arm taking its pseudo-trial variance where that is larger (:func:`floor_variance`)."""
        if self.df is None:
            return np.zeros(len(delta))
        delta = np.asarray(delta, dtype=np.float64)
        return 2 * stdtr(self.df, -np.abs(self.diff - delta) / self._floor_se(delta))

    def _floor_se(self, delta: np.ndarray) -> np.ndarray | float:
        """The standard error of Hsu's floor at each δ: each arm's :func:`floor_variance`, and
        for an arm whose trials all scored 0 or 1, the larger of that and p₀(1 − p₀)·n/(n − 1),
        p₀ its mean under H0 (the pooled mean of arm b and arm a shifted by −δ, as the pooled
        two-proportion test estimates it; arm a's is that + δ; both clipped to [0, 1]).

        A binary arm's sample variance is a function of its sample mean, m(1 − m)·n/(n − 1), so
        an arm that landed far from the null mean looks more precise than the null allows: one
        success in 20 coin flips of mean 0.2 has variance 0.05, the coin 0.16. Taking the
        variance at the null mean is the score test's answer (Wilson's interval against Wald's);
        without it, "c for sure against a coin of mean c" was rejected up to 11.5% of the time
        at 50 vs 100 (README, "Comparisons"). Arms with any other value keep their floor
        variance: a bounded outcome of mean μ may vary up to μ(1 − μ), but HNS piled at 1.0
        with a few 7/9s is not a coin, and that bound would cost every such comparison its power.
        """
        if not any(self.binary):
            return self.se_floor
        (ma, mb), (na, nb) = self.means, (self.na, self.nb)
        null_b = np.clip((na * (ma - delta) + nb * mb) / (na + nb), 0.0, 1.0)
        null_a = np.clip(null_b + delta, 0.0, 1.0)
        var = []
        for binary, floor, null, n in zip(self.binary, self.var_floor, (null_a, null_b), (na, nb),
                                          strict=True):
            var.append(np.maximum(floor, null * (1 - null) * n / (n - 1)) if binary else floor)
        return np.sqrt(var[0] / na + var[1] / nb)

    def pvalue(self, delta, keep=None, fixed=(0.0, 0.0)) -> np.ndarray:
        """The printed two-sided p-value of H0: mean(a) − mean(b) = δ, for each δ."""
        delta = np.asarray(delta, dtype=np.float64)
        p_ge, p_le = self._tails(keep, delta, fixed)
        return np.maximum(np.minimum(1.0, 2 * np.minimum(p_ge, p_le)), self.floor(delta))

    def p_at_zero(self) -> tuple[float, float]:
        """(the printed p-value, the permutation test's own) at δ = 0."""
        zero = np.zeros(1)
        p_ge, p_le = self._tails(None, zero)
        perm = float(min(1.0, 2 * min(p_ge[0], p_le[0])))
        return max(perm, float(self.floor(zero)[0])), perm

    def interval(self, p0: float, alpha: float) -> tuple[float, float]:
        """The bounds of {δ : p(δ) > α} around diff, on the side of 0 the printed p decides.

        Each side starts from a bracket [accepted, rejected]: where 0 lies on that side and the
        printed test rejects it, [diff, 0]; else [0 or diff, ±1.5] (beyond ±1 arm a lies wholly
        above or below arm b, the most extreme split; if even that is accepted the bound is the
        end of the range, ±1). Hsu's floor accepts every δ within diff ± c·se (c its critical
        value), so the search starts at that end; a first round tries points beyond it (the
        first 10⁻⁴ beyond, then up to 2·se), then rounds of :data:`_POINTS` evenly spaced points
        narrow the bracket to the outermost accepted point and the next one, to
        :data:`PRECISION`; the bound is that bracket's rejected end. Before those rounds every
        split whose t cannot cross the observed t inside the bracket (a bound on the slope of
        t* − t over it) is counted once and left out: they compute the same p-values on the few
        splits near the decision.
        """
        crit = float(stdtrit(self.df, 1 - alpha / 2)) if self.df is not None else None
        starts = {}
        for side in (-1.0, 1.0):
            zero_here = p0 <= alpha and self.diff * side < 0  # 0 on this side, and rejected
            accepted = self.diff if zero_here or self.diff * side >= 0 else 0.0
            rejected = 0.0 if zero_here else 1.5 * side
            if crit is not None:  # the floor accepts diff ± crit·se (its se: se_floor)
                floor_end = self.diff + side * crit * self.se_floor * (1 - 1e-12)
                if (floor_end - accepted) * side > 0:
                    accepted = min(floor_end, rejected) if side > 0 else max(floor_end, rejected)
                scale = self.se if self.se > _FLAT_SE else self.se_floor
            else:
                scale = abs(rejected - accepted) / 8
            starts[side] = (accepted, rejected, zero_here, scale)
        # Round 1, stage 1 (both sides at once): just beyond each start. Where the test rejects
        # there, the bracket is already narrow enough; else stage 2 tries points up to 2·se out.
        first = np.array([min(accepted + side * PRECISION, rejected) if side > 0 else
                          max(accepted + side * PRECISION, rejected)
                          for side, (accepted, rejected, _, _) in starts.items()])
        ok_first = self.pvalue(first) > alpha
        bounds = []
        for i, (side, (accepted, rejected, zero_here, scale)) in enumerate(starts.items()):
            if not ok_first[i] and first[i] != rejected:
                bounds.append(float(min(1.0, max(-1.0, first[i]))))
                continue
            points = accepted + side * np.array([PRECISION, *(scale * f for f in _FIRST)])
            points = np.append(points[(rejected - points) * side > 0], rejected)
            ok = self.pvalue(points) > alpha
            if not zero_here and ok[-1]:  # even the most extreme split is accepted
                bounds.append(side)
                continue
            bounds.append(self._narrow(points, ok, accepted, zero_here, alpha))
        return bounds[0], bounds[1]

    def _narrow(self, points, ok, accepted, zero_here, alpha) -> float:
        ok = ok.copy()
        ok[-1] = False
        last = np.flatnonzero(ok)
        if len(last):
            accepted = float(points[last[-1]])
        rejected = float(points[last[-1] + 1 if len(last) else 0])
        if abs(rejected - accepted) > PRECISION:
            keep, fixed = self._near(accepted, rejected)
        steps = np.arange(1, _POINTS + 1) / (_POINTS + 1)
        while abs(rejected - accepted) > PRECISION:
            points = accepted + (rejected - accepted) * steps
            ok = self.pvalue(points, keep, fixed) > alpha
            last = np.flatnonzero(ok)
            if len(last):
                accepted = float(points[last[-1]])
            rejected = float(points[last[-1] + 1] if len(last) and last[-1] + 1 < _POINTS
                             else (rejected if len(last) else points[0]))
        # The rejected end lies outside the accepted points, except a rejected 0 reached only
        # in the limit, where the accepted end keeps the printed decision.
        bound = accepted if zero_here and rejected == 0.0 else rejected
        return float(min(1.0, max(-1.0, bound)))

    def _near(self, lo: float, hi: float):
        """The splits whose t* − t may change sign on [lo, hi] (an index, or None: all), and
        the mass of the others on either side of t.

        On the bracket, t*(δ) = (A − Bδ)/√Q(δ) with Q convex: |dt*/dδ| ≤ (|B|·max Q +
        max|A − Bδ|·max|Q'|/2) / (min Q)^{3/2}, and the observed t has slope −1/se; a split
        whose gap |t* − t| at the midpoint exceeds that slope bound times half the width (plus
        the tie tolerance) keeps its side over the whole bracket. Splits of no spread somewhere
        on the bracket are always kept.
        """
        if self.se <= _FLAT_SE:
            return None, (0.0, 0.0)
        a, b, c0, c1, c2 = self.coef
        mid, half = (lo + hi) / 2, abs(hi - lo) / 2
        ends = np.array([lo, hi])[:, None]
        q_ends = c0 + (c1 + c2 * ends) * ends
        vertex = np.clip(-c1 / (2 * c2), min(lo, hi), max(lo, hi))
        vertex = np.where(c2 > 0, vertex, lo)
        q_min = np.minimum(q_ends.min(axis=0), c0 + (c1 + c2 * vertex) * vertex)
        slope = (np.abs(b) * q_ends.max(axis=0) + np.abs(a - b * ends).max(axis=0)
                 * np.abs(c1 + 2 * c2 * ends).max(axis=0) / 2) / q_min**1.5 + 1 / self.se
        o_mid = float(self.observed_t(np.array([mid]))[0])
        gap = self._t(self.coef, np.array([mid]))[0] - o_mid
        tie = 4 * _TIE * (1.0 + abs(o_mid) + half / self.se)
        sure = (q_min > 1e-24) & (np.abs(gap) > slope * half + tie)  # NaN/∞ slopes: not sure
        above, below = sure & (gap > 0), sure & (gap < 0)
        keep = np.flatnonzero(~sure)
        if self.weight is None:
            return keep, (float(np.count_nonzero(above)), float(np.count_nonzero(below)))
        return keep, (float(self.weight[above].sum()), float(self.weight[below].sum()))


@lru_cache(maxsize=32)
def _draws(na: int, nb: int, seed: int, resamples: int) -> np.ndarray:
    """``resamples`` random splits of na + nb trials, each uniform over the C(na + nb, na)
    subsets (a Generator seeded with (seed, na, nb)), as running counts: row r, column i holds
    how many of trials 0…i − 1 draw r puts in arm a.

    They depend only on the design, so they are drawn once per design and seed and serve every
    comparison of that design: each comparison's p-value is still a Monte Carlo permutation
    p-value with draws independent of its data.
    """
    rng = np.random.default_rng([seed, na, nb])
    n = na + nb
    picked = np.argsort(rng.random((resamples, n)), axis=1)[:, :na]
    chosen = np.zeros((resamples, n + 1), dtype=np.int32)
    np.put_along_axis(chosen, picked + 1, 1, axis=1)
    running = np.cumsum(chosen, axis=1, dtype=np.int32)  # trials 0…i−1 of each draw in arm a
    running.setflags(write=False)
    return running


def floor_variance(values: np.ndarray, counts: np.ndarray, own: float | None = None) -> float:
    """The variance Hsu's floor takes for an arm: the larger of its own (``own``, the sample
    variance) and that of the arm with :data:`PSEUDO_TRIALS` pseudo-trials at 0 and as many at 1
    added, or one at each end where every trial scored the same (:func:`pseudo_variance`).

    An outcome in [0, 1] of mean μ may vary up to μ(1 − μ), and a few trials rule out little of
    it: an arm that rarely reaches one end of the range shows no trial there in most small
    samples, and then both its mean and its spread are off in the same direction (Peg
    Insertion's DP scores 1.0 in a fifth of its trials: ten trials miss it 11% of the time). The
    pseudo-trials stand for that unseen mass. Their weight, 0.15 at each end, is the least of
    0.1, 0.15 and 0.2 that brings every one of the paper's 30 pairs to 95% coverage (README, "Comparisons"); an arm of
    no spread gets a whole pseudo-trial at each end (Agresti & Caffo 2000 add a success and a
    failure to each arm of a difference of proportions), else Welch's t of such an arm is
    infinite, or as large as the other arm's spread is small, and the test rejects whatever the
    truth.
    """
    values, counts = np.asarray(values, dtype=np.float64), np.asarray(counts, dtype=np.float64)
    if own is None:
        n = counts.sum()
        own = float(counts @ (values - values @ counts / n) ** 2) / (n - 1)
    flat = np.count_nonzero(counts) == 1
    return max(own, pseudo_variance(values, counts, 1.0 if flat else PSEUDO_TRIALS))


def pseudo_variance(values: np.ndarray, counts: np.ndarray, weight: float) -> float:
    """The sample variance of an arm (``counts`` trials at ``values``) with ``weight``
    pseudo-trials at 0 and ``weight`` at 1 added (frequency weights; divisor: their total − 1)."""
    values, counts = np.asarray(values, dtype=np.float64), np.asarray(counts, dtype=np.float64)
    total = float(counts.sum()) + 2 * weight
    first = float(counts @ values) + weight  # Σ x (the pseudo-trial at 1 adds weight)
    second = float(counts @ values**2) + weight  # Σ x²
    return max(second - first**2 / total, 0.0) / (total - 1)


def _log_comb(n: int, k) -> np.ndarray:
    return gammaln(n + 1) - gammaln(np.asarray(k) + 1) - gammaln(n - np.asarray(k) + 1)


def split_count(m: np.ndarray, n: int, cap: int | None = None) -> int:
    """How many vectors 0 ≤ x ≤ m have Σ x = n (the coefficient of zⁿ in Π (1 + … + z^m_j)).

    With ``cap``, counts stop at cap (min(count, cap)): every partial product's coefficients
    are at most the full product's, so capping each step keeps min(·, cap) exact and int64
    never overflows.
    """
    if cap is None:
        return _exact_split_count(m, n)
    poly = np.zeros(n + 1, dtype=np.int64)
    poly[0] = 1
    for width in m.tolist():  # out[i] = Σ_{x=0}^{width} poly[i − x], as a running-sum difference
        run = np.cumsum(poly)
        out = run.copy()
        if width < n:
            out[width + 1:] -= run[:n - width]
        poly = np.minimum(out, cap)
        if poly[n] >= cap:
            return cap
    return int(poly[n])


def _exact_split_count(m: np.ndarray, n: int) -> int:
    poly = [1] + [0] * n
    for cap in m.tolist():
        out = [0] * (n + 1)
        running = 0
        for i in range(n + 1):  # out[i] = Σ_{x=0}^{cap} poly[i − x]: a sliding window
            running += poly[i]
            if i - cap - 1 >= 0:
                running -= poly[i - cap - 1]
            out[i] = running
        poly = out
    return poly[n]


def _sums(x: np.ndarray, values: np.ndarray, from_a: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per split (rows of x): trials from arm a, Σ value, Σ value², Σ value of arm-a trials."""
    per_colour = np.stack([from_a, values, values**2, values * from_a])
    # einsum's own loop: BLAS would start threads for these small products
    return tuple(np.einsum("sc,fc->fs", x, per_colour))


def _enumerate(m: np.ndarray, n: int, limit: int, values: np.ndarray, from_a: np.ndarray):
    """Every split's four sums (:func:`_sums`) and log Π C(m_j, x_j), or None past ``limit``.

    Colour by colour, each partial split is extended by every count of the next colour that
    can still reach n; only the running sums are kept (the statistic is linear in x), so no
    split matrix is built.
    """
    if math.comb(int(m.sum()), n) > limit and split_count(m, n, cap=limit + 1) > limit:
        return None
    rest = np.concatenate([np.cumsum(m[::-1])[::-1][1:], [0]])  # capacity after colour j
    used = np.zeros(1, dtype=np.int64)
    k, s, q, v, log_w = (np.zeros(1) for _ in range(5))
    for j, cap in enumerate(m.tolist()):
        take = np.arange(cap + 1)
        new_used = used[:, None] + take[None, :]
        keep = (new_used <= n) & (new_used + rest[j] >= n)
        rows, cols = np.nonzero(keep)
        col = cols.astype(np.float64)
        k = k[rows] + col * from_a[j]
        s = s[rows] + col * values[j]
        q = q[rows] + col * values[j] ** 2
        v = v[rows] + col * (values[j] * from_a[j])
        log_w = log_w[rows] + _log_comb(cap, take)[cols]
        used = new_used[rows, cols]
    return k, s, q, v, log_w


def hns_pvalue(a: Histogram, b: Histogram, *, seed: int = 0) -> float:
    """The two-sided p-value of :func:`compare_hns` alone (no interval)."""
    va, ca = _clean(a)
    vb, cb = _clean(b)
    if not ca.sum() or not cb.sum():
        return float("nan")
    with _quiet():
        null = _Null(va, ca, vb, cb, seed=seed, resamples=RESAMPLES, exact_max=EXACT_MAX_SPLITS)
        return null.p_at_zero()[0]


LATTICE = 12  # HNS levels of the planning model: k/12 (two stages of weights 1, 2 give ninths)


def lattice_population(mean: float, sd: float, levels: int = LATTICE) -> Histogram:
    """A beta-binomial distribution on k/levels (k = 0…levels) with the given mean and SD.

    The planning model for per-trial HNS: K ~ BetaBinomial(levels, a, b), HNS = K/levels;
    the SD must lie strictly between the binomial's, √(μ(1 − μ)/levels), and √(μ(1 − μ)).
    """
    from scipy.stats import betabinom  # noqa: PLC0415 (planning only)

    if not 0 < mean < 1:
        raise ValueError(f"a planned mean HNS must lie strictly between 0 and 1, got {mean}")
    var, spread = sd**2, mean * (1 - mean)
    low, high = math.sqrt(spread / levels), math.sqrt(spread)
    if not low < sd < high:
        raise ValueError(f"with mean HNS {mean:g} the SD must lie between {low:.3f} and "
                         f"{high:.3f} (per trial), got {sd:g}")
    rho = (var * levels / spread - 1) / (levels - 1)
    total = 1 / rho - 1
    k = np.arange(levels + 1)
    return k / levels, betabinom.pmf(k, levels, mean * total, (1 - mean) * total)


@dataclass(frozen=True)
class HnsPowerResult:
    """Simulated power of the Δ HNS permutation test at n trials per arm."""

    mean_a: float
    mean_b: float
    sd: float
    n: int
    alpha: float
    power: float
    mc_error: float  # 99% bound of the simulation's error
    method: str


def power_hns(mean_a: float, mean_b: float, sd: float, n: int, alpha: float = 0.05, *,
              reps: int = 400, seed: int = 0) -> HnsPowerResult:
    """Power of the two-sided studentized permutation test of Δ mean HNS with n per arm.

    Both arms' per-trial HNS follow :func:`lattice_population` (same SD); ``reps`` pairs of
    samples are drawn from a Generator seeded with (seed, n) and tested.
    """
    if n < 2:
        raise ValueError("plan at least 2 trials per arm")
    pop_a, pop_b = lattice_population(mean_a, sd), lattice_population(mean_b, sd)
    rng = np.random.default_rng([seed, n])
    hits = 0
    for r in range(reps):
        a = (pop_a[0], rng.multinomial(n, pop_a[1]))
        b = (pop_b[0], rng.multinomial(n, pop_b[1]))
        hits += hns_pvalue(a, b, seed=seed + r) <= alpha
    power = hits / reps
    error = 2.576 * math.sqrt(max(power * (1 - power), 1 / reps) / reps)
    method = (f"simulated: {reps} pairs of samples (seed {seed}) from beta-binomial HNS on "
              f"k/{LATTICE} with SD {sd:g}, each tested by the {TEST}")
    return HnsPowerResult(mean_a, mean_b, sd, n, alpha, power, error, method)
