"""Outcome histograms: a (task, policy) sample as its distinct per-trial values with counts.

Every statistic the tables print is a function of the histogram, so its cost follows the
number of distinct outcomes, not of trials:

- means, variances, success counts: weighted sums;
- betting intervals (:mod:`scoring._betting`): constant bets make wealth a product over
  trials, a weighted sum of logs over distinct values;
- the BCa bootstrap: resampling n trials with replacement is, in distribution, one
  multinomial draw of n over the histogram's frequencies; the jackknife of a mean has the
  closed form θ₍ⱼ₎ = (n·x̄ − v_j)/(n − 1), each value v_j weighted by its count c_j.

So the histogram path and the trial path give the same intervals (the betting interval
exactly, BCa equal in distribution), which the tests check against scipy.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import special

Histogram = tuple[np.ndarray, np.ndarray]  # (distinct values, counts)


def histogram(values: np.ndarray, counts: np.ndarray | None = None) -> Histogram:
    """Distinct values (sorted) and their total counts; ``counts`` weights each value (default 1)."""
    values = np.asarray(values, dtype=np.float64)
    weights = np.ones(len(values)) if counts is None else np.asarray(counts, dtype=np.float64)
    distinct, inverse = np.unique(values, return_inverse=True)
    return distinct, np.bincount(inverse.ravel(), weights=weights, minlength=len(distinct))


def padded(hists: Sequence[Histogram]) -> tuple[np.ndarray, np.ndarray]:
    """Histograms as two (cells, max distinct) arrays; padding has value 0 and count 0."""
    width = max((len(v) for v, _ in hists), default=0) or 1
    values = np.zeros((len(hists), width))
    counts = np.zeros((len(hists), width))
    for i, (v, c) in enumerate(hists):
        values[i, : len(v)] = v
        counts[i, : len(c)] = c
    return values, counts


def mean_and_sd(hist: Histogram) -> tuple[float, float]:
    """Mean and sample standard deviation (n − 1); the SD of one trial is NaN, not 0."""
    v, c = hist
    n = c.sum()
    if n == 0:
        return float("nan"), float("nan")
    mean = float(v @ c / n)
    if n < 2:
        return mean, float("nan")
    return mean, float(np.sqrt(max(((v - mean) ** 2) @ c / (n - 1), 0.0)))


def bca_interval(hist: Histogram, *, confidence: float, n_resamples: int,
                 rng: np.random.Generator) -> tuple[float, float]:
    """BCa bootstrap interval of the mean from a histogram (multinomial resampling).

    z₀ = Φ⁻¹((#{θ* < θ̂} + ½·#{θ* = θ̂}) / B): resampled means that equal the sample mean
    (common on a lattice such as HNS) count half, so ties do not shift the interval.
    a = Σ c_j (θ̄ − θ₍ⱼ₎)³ / (6·(Σ c_j (θ̄ − θ₍ⱼ₎)²)^{3/2}) from the closed-form jackknife.
    One trial gives NaN; equal values give the zero-width [v, v] (the bootstrap sees no spread).
    """
    v, c = hist
    n = int(c.sum())
    if n < 2:
        return float("nan"), float("nan")
    if np.ptp(v[c > 0]) == 0:
        return float(v[c > 0][0]), float(v[c > 0][0])
    theta = float(v @ c / n)
    boot = rng.multinomial(n, c / n, size=n_resamples) @ v / n
    jack = (n * theta - v) / (n - 1)
    return _bca_bounds(boot, theta, [(jack, c)], confidence)


def bca_diff_interval(a: Histogram, b: Histogram, *, confidence: float, n_resamples: int,
                      rng: np.random.Generator) -> tuple[float, float]:
    """BCa interval of mean(a) − mean(b), each arm resampled independently (multinomial).

    The jackknife leaves out one trial of either arm in turn (as scipy's multi-sample BCa);
    an arm of one trial cannot be left out, so it contributes no jackknife term.
    """
    (va, ca), (vb, cb) = a, b
    na, nb = int(ca.sum()), int(cb.sum())
    if na == 0 or nb == 0:
        return float("nan"), float("nan")
    ma, mb = float(va @ ca / na), float(vb @ cb / nb)
    if np.ptp(va[ca > 0]) == 0 and np.ptp(vb[cb > 0]) == 0:
        return ma - mb, ma - mb
    boot = (rng.multinomial(na, ca / na, size=n_resamples) @ va / na
            - rng.multinomial(nb, cb / nb, size=n_resamples) @ vb / nb)
    jack = []
    if na > 1:
        jack.append(((na * ma - va) / (na - 1) - mb, ca))
    if nb > 1:
        jack.append((ma - (nb * mb - vb) / (nb - 1), cb))
    return _bca_bounds(boot, ma - mb, jack, confidence)


def _bca_bounds(boot: np.ndarray, theta: float, jack: list[Histogram], confidence: float):
    """Percentiles of ``boot`` at the BCa-adjusted levels (Efron & Tibshirani 1993, §14.3)."""
    tol = 1e-12 * max(1.0, abs(theta))
    below = np.count_nonzero(boot < theta - tol) + 0.5 * np.count_nonzero(np.abs(boot - theta) <= tol)
    z0 = special.ndtri(np.clip(below / len(boot), 0.5 / len(boot), 1 - 0.5 / len(boot)))
    a = _acceleration(jack)
    alpha = (1 - confidence) / 2
    levels = []
    for z in (special.ndtri(alpha), special.ndtri(1 - alpha)):
        levels.append(special.ndtr(z0 + (z0 + z) / (1 - a * (z0 + z))))
    low, high = np.quantile(boot, levels)
    return float(low), float(high)


def _acceleration(jack: list[Histogram]) -> float:
    """a = Σ_arms Σ U³/n³ / (6·(Σ_arms Σ U²/n²)^{3/2}), U = (n − 1)(θ̄ − θ₍ⱼ₎) per arm (as scipy)."""
    num = den = 0.0
    for values, weights in jack:
        n = weights.sum()
        u = (n - 1) * (values @ weights / n - values)
        num += float(u**3 @ weights) / n**3
        den += float(u**2 @ weights) / n**2
    return num / (6 * den**1.5) if den > 0 else 0.0
