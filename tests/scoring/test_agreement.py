"""Rank agreement between an offline metric and real-robot numbers."""

from __future__ import annotations

import pytest
from scipy import stats

import scoring


def test_rank_agreement_matches_scipy_and_brackets_its_estimate():
    offline = [0.31, 0.22, 0.27, 0.12, 0.18, 0.25]
    hns = [0.20, 0.55, 0.30, 0.80, 0.50, 0.61]
    found = scoring.rank_agreement(offline, hns, seed=3, resamples=500)
    assert found.n == 6
    assert found.spearman == pytest.approx(stats.spearmanr(offline, hns).statistic)
    assert found.kendall == pytest.approx(stats.kendalltau(offline, hns).statistic)
    for value, (low, high) in ((found.spearman, found.spearman_ci), (found.kendall, found.kendall_ci)):
        assert -1 <= low <= value <= high <= 1
    assert scoring.rank_agreement(offline, hns, seed=3, resamples=500) == found  # seeded


def test_too_few_or_constant_points_give_no_numbers():
    assert scoring.rank_agreement([1.0, 2.0], [2.0, 1.0], seed=0).spearman is None
    assert scoring.rank_agreement([1.0, 2.0, 3.0], [0.5, 0.5, 0.5], seed=0).kendall is None
    with pytest.raises(ValueError, match="differ in length"):
        scoring.rank_agreement([1.0, 2.0, 3.0], [1.0, 2.0], seed=0)
