"""Statistics against scipy/statsmodels reference values and the numbers in REFERENCE.md."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.proportion import confint_proportions_2indep

from scoring import (
    bootstrap_mean_ci,
    compare_rates,
    exact_test_pvalue,
    holm_adjust,
    newcombe_diff_ci,
    power_exact,
    sample_size,
    wilson_interval,
)
from scoring._stats import _pvalue, _rejection_region


def test_wilson_matches_scipy_and_known_values():
    lo, hi = wilson_interval([10, 9, 0, 3], [10, 10, 10, 7])
    assert lo[0] == pytest.approx(0.722, abs=1e-3) and hi[0] == pytest.approx(1.0)
    assert (round(lo[1], 2), round(hi[1], 2)) == (0.60, 0.98)
    for k, n, a, b in zip([10, 9, 0, 3], [10, 10, 10, 7], lo, hi, strict=True):
        ref = stats.binomtest(k, n).proportion_ci(method="wilson")
        assert (a, b) == pytest.approx((ref.low, ref.high), abs=1e-12)


def test_exact_test_is_boschloo_and_beats_fisher_at_n10():
    p = exact_test_pvalue(9, 10, 4, 10)
    assert p == pytest.approx(0.0228, abs=5e-4)
    assert p == pytest.approx(stats.boschloo_exact([[9, 4], [1, 6]]).pvalue, rel=1e-9)
    assert stats.fisher_exact([[9, 4], [1, 6]])[1] == pytest.approx(0.057, abs=1e-3)
    assert exact_test_pvalue(4, 10, 9, 10) == p  # symmetric
    assert exact_test_pvalue(5, 10, 5, 10) == 1.0


def test_large_samples_use_the_score_test_vectorised():
    from statsmodels.stats.proportion import test_proportions_2indep

    ref = test_proportions_2indep(60, 100, 40, 100, method="score", compare="diff").pvalue
    assert exact_test_pvalue(60, 100, 40, 100) == pytest.approx(ref)
    p = compare_rates([60, 50, 9], [100, 100, 10], [40, 50, 4], [100, 100, 10])
    assert p[1] == 1.0 and p[2] == pytest.approx(0.0228, abs=5e-4)


def test_newcombe_and_holm_match_statsmodels():
    lo, hi = newcombe_diff_ci([9, 3], [10, 10], [4, 3], [10, 10])
    ref = confint_proportions_2indep(9, 10, 4, 10, method="newcomb", compare="diff")
    assert (lo[0], hi[0]) == pytest.approx(ref)
    assert lo[1] < 0 < hi[1]
    p = [0.01, 0.04, 0.03, np.nan, 0.2]
    adj, rej = holm_adjust(p)
    ref_rej, ref_adj, _, _ = multipletests([0.01, 0.04, 0.03, 0.2], method="holm")
    assert np.isnan(adj[3]) and not rej[3]
    assert adj[[0, 1, 2, 4]].tolist() == pytest.approx(ref_adj.tolist())
    assert rej[[0, 1, 2, 4]].tolist() == ref_rej.tolist()


def test_holm_matches_statsmodels_on_random_and_tied_pvalues():
    rng = np.random.default_rng(3)
    for m in (1, 2, 7, 40):
        p = np.round(rng.uniform(0, 0.2, m), 2)  # rounding makes ties
        adj, rej = holm_adjust(p)
        ref_rej, ref_adj, _, _ = multipletests(p, method="holm")
        assert adj.tolist() == pytest.approx(ref_adj.tolist())
        assert rej.tolist() == ref_rej.tolist()


def test_bootstrap_is_seeded_bca_and_handles_degenerate_samples():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 4, 10) / 3
    lo1, hi1 = bootstrap_mean_ci([a, np.ones(10), np.array([])], seed=7)
    lo2, hi2 = bootstrap_mean_ci([a], seed=7)
    assert (lo1[0], hi1[0]) == (lo2[0], hi2[0])  # a cell's CI does not depend on its neighbours
    assert lo1[0] < a.mean() < hi1[0]
    assert (lo1[1], hi1[1]) == (1.0, 1.0)
    assert np.isnan(lo1[2])
    ref = stats.bootstrap((a,), np.mean, method="BCa", n_resamples=4999,
                          rng=np.random.default_rng([7, 10]))
    assert (lo1[0], hi1[0]) == pytest.approx((ref.confidence_interval.low, ref.confidence_interval.high))


def test_power_at_ten_and_twenty_trials():
    r = power_exact(0.9, 0.5, 10)
    assert r.power == pytest.approx(0.47, abs=0.01)
    assert "exact" in r.method and "Boschloo" in r.method
    assert power_exact(0.9, 0.5, 20).power == pytest.approx(0.81, abs=0.015)
    assert power_exact(0.5, 0.5, 10).power <= 0.05  # exact: size never above alpha
    assert "normal approximation" in power_exact(0.9, 0.5, 60).method


def test_rejection_region_bisection_equals_brute_force():
    for n in (5, 10, 12):
        brute = np.array([[float(_pvalue(a, n, b, n, n) <= 0.05) for b in range(n + 1)]
                          for a in range(n + 1)])
        assert (_rejection_region(n, 0.05) == brute).all()


def test_sample_size_reaches_target_power():
    r = sample_size(0.9, 0.5, power=0.8)
    assert r.power >= 0.8 and power_exact(0.9, 0.5, r.n - 1).power < 0.8
    with pytest.raises(ValueError, match="equals"):
        sample_size(0.5, 0.5)
    with pytest.raises(ValueError, match="between 0 and 1"):
        power_exact(1.5, 0.5, 10)
