"""Does an offline metric rank checkpoints as the robot does? Rank correlations with intervals."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

MIN_POINTS = 3


@dataclass(frozen=True)
class RankAgreement:
    """Spearman's rho and Kendall's tau-b between two paired series, with bootstrap intervals.

    ``None`` where fewer than ``MIN_POINTS`` pairs exist or a series is constant; an interval is
    ``None`` where too few resamples were defined.
    """

    n: int
    spearman: float | None
    spearman_ci: tuple[float, float] | None
    kendall: float | None
    kendall_ci: tuple[float, float] | None


def _statistic(name: str):  # noqa: ANN202
    """rho or tau of two samples (nan when undefined)."""
    test = stats.spearmanr if name == "spearman" else stats.kendalltau

    def value(x: np.ndarray, y: np.ndarray) -> float:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return float(test(x, y).statistic)

    return value


def _interval(x: np.ndarray, y: np.ndarray, name: str, *, seed: int, resamples: int, confidence: float):
    """Percentile bootstrap over pairs; resamples where the statistic is undefined are dropped."""
    rng = np.random.default_rng(seed)
    value = _statistic(name)
    draws = rng.integers(0, len(x), size=(resamples, len(x)))
    values = np.array([value(x[d], y[d]) for d in draws])
    values = values[np.isfinite(values)]
    if len(values) < resamples // 2:
        return None
    alpha = (1 - confidence) / 2
    return float(np.quantile(values, alpha)), float(np.quantile(values, 1 - alpha))


def rank_agreement(
    x: Sequence[float], y: Sequence[float], *, seed: int, resamples: int = 2000, confidence: float = 0.95
) -> RankAgreement:
    """rho = Pearson correlation of the ranks; tau-b = (concordant - discordant) pairs over
    sqrt((n0 - ties_x)(n0 - ties_y)); intervals: percentile bootstrap over resampled pairs."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if xs.shape != ys.shape:
        raise ValueError(f"paired series differ in length: {xs.size} and {ys.size}")
    if xs.size < MIN_POINTS or np.ptp(xs) == 0 or np.ptp(ys) == 0:
        return RankAgreement(int(xs.size), None, None, None, None)
    found = {}
    for name in ("spearman", "kendall"):
        found[name] = _statistic(name)(xs, ys)
        found[f"{name}_ci"] = _interval(xs, ys, name, seed=seed, resamples=resamples, confidence=confidence)
    return RankAgreement(int(xs.size), **found)
