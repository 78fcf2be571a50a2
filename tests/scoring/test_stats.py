"""Statistics against scipy/statsmodels reference values and the numbers in REFERENCE.md."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.proportion import confint_proportions_2indep, tost_proportions_2indep

from scoring import (
    bootstrap_diff_ci,
    bootstrap_mean_ci,
    clopper_pearson_interval,
    compare_rates,
    equivalence_pvalue,
    exact_test_pvalue,
    holm_adjust,
    mean_diff_interval,
    mean_interval,
    newcombe_diff_ci,
    power_exact,
    rate_diff_interval,
    sample_size,
    wilson_interval,
)
from scoring._betting import CAP, bet_grid, betting_diff_interval, betting_interval
from scoring._exact import one_sided_pvalues, two_sided_pvalues
from scoring._histogram import histogram, padded


def test_wilson_matches_scipy_and_known_values():
    lo, hi = wilson_interval([10, 9, 0, 3], [10, 10, 10, 7])
    assert lo[0] == pytest.approx(0.722, abs=1e-3) and hi[0] == pytest.approx(1.0)
    assert (round(lo[1], 2), round(hi[1], 2)) == (0.60, 0.98)
    for k, n, a, b in zip([10, 9, 0, 3], [10, 10, 10, 7], lo, hi, strict=True):
        ref = stats.binomtest(k, n).proportion_ci(method="wilson")
        assert (a, b) == pytest.approx((ref.low, ref.high), abs=1e-12)


def test_clopper_pearson_matches_scipy_and_difference_is_built_from_it():
    k, n = [10, 9, 0, 3, 1], [10, 10, 10, 7, 1]
    lo, hi = clopper_pearson_interval(k, n)
    for ki, ni, a, b in zip(k, n, lo, hi, strict=True):
        ref = stats.binomtest(ki, ni).proportion_ci(method="exact")
        assert (a, b) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert lo[0] == pytest.approx(0.6915, abs=1e-4)  # ten perfect trials
    d_lo, d_hi = rate_diff_interval(9, 10, 4, 10)
    l1, h1 = clopper_pearson_interval(9, 10, 0.975)
    l2, h2 = clopper_pearson_interval(4, 10, 0.975)
    assert (d_lo[0], d_hi[0]) == pytest.approx((l1 - h2, h1 - l2))


@pytest.mark.parametrize("n1,n2", [(10, 10), (3, 60), (31, 31), (7, 12), (1, 10), (2, 2)])
def test_boschloo_for_every_table_matches_scipy(n1, n2):
    less, greater, both = (one_sided_pvalues(n1, n2, "less"), one_sided_pvalues(n1, n2, "greater"),
                           two_sided_pvalues(n1, n2))
    rng = np.random.default_rng(n1 * 100 + n2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for k1, k2 in zip(rng.integers(0, n1 + 1, 6), rng.integers(0, n2 + 1, 6), strict=True):
            if k1 + k2 in (0, n1 + n2):
                continue
            table = [[k1, k2], [n1 - k1, n2 - k2]]
            for alt, mine in (("less", less), ("greater", greater), ("two-sided", both)):
                ref = stats.boschloo_exact(table, alternative=alt).pvalue
                assert mine[k1, k2] == pytest.approx(ref, abs=5e-5), (alt, k1, k2)


def test_exact_test_values_and_fisher_above_the_boschloo_range():
    p = exact_test_pvalue(9, 10, 4, 10)
    assert p == pytest.approx(0.0228, abs=5e-4)
    assert exact_test_pvalue(4, 10, 9, 10) == p  # symmetric
    assert exact_test_pvalue(5, 10, 5, 10) == 1.0
    one = exact_test_pvalue(4, 10, 9, 10, alternative="less")
    assert one == pytest.approx(p / 2, rel=1e-9)
    assert exact_test_pvalue(9, 10, 4, 10, alternative="less") > 0.9
    ref = stats.fisher_exact([[60, 40], [140, 160]], alternative="greater").pvalue
    assert exact_test_pvalue(60, 200, 40, 200, alternative="greater") == pytest.approx(ref)
    many = compare_rates([60, 50, 9], [100, 100, 10], [40, 50, 4], [100, 100, 10])
    assert many[1] == 1.0 and many[2] == pytest.approx(p)


@pytest.mark.parametrize("n1,n2", [(31, 31), (40, 40), (60, 3), (3, 60), (150, 150)])
def test_exact_tests_keep_their_size(n1, n2):
    """Where the score test was liberal (5.6–6.4% at nominal 5%), the exact test stays ≤ 5%."""
    for p_value in (two_sided_pvalues(n1, n2), one_sided_pvalues(n1, n2, "less")):
        reject = p_value <= 0.05
        size = max(float(stats.binom.pmf(np.arange(n1 + 1), n1, pi) @ reject
                         @ stats.binom.pmf(np.arange(n2 + 1), n2, pi))
                   for pi in np.linspace(0.01, 0.99, 99))
        assert size <= 0.05 + 1e-9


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


def test_equivalence_is_statsmodels_tost():
    p = equivalence_pvalue([45, 9], [50, 10], [46, 10], [50, 10], margin=0.2)
    ref = tost_proportions_2indep(45, 50, 46, 50, -0.2, 0.2, method="score").pvalue
    assert p[0] == pytest.approx(ref)
    assert p[1] > 0.05  # ten trials cannot show equivalence within 0.2
    with pytest.raises(ValueError, match="margin"):
        equivalence_pvalue(1, 2, 1, 2, margin=0)


def test_betting_interval_is_never_zero_width_and_shrinks_with_n():
    hists = [histogram(np.ones(10)), histogram(np.ones(1)), histogram(np.full(10, 0.5)),
             histogram(np.zeros(3)), histogram(np.r_[np.ones(50), np.zeros(50)])]
    lo, hi = mean_interval(hists)
    assert hi[0] == 1.0 and 0.6 < lo[0] < 0.69  # ten perfect trials: below Clopper–Pearson's 0.69
    assert lo[1] < 0.1 and hi[1] == 1.0  # one trial says almost nothing
    assert lo[2] < 0.5 < hi[2] and hi[2] - lo[2] > 0.2
    assert lo[3] == 0.0 and 0 < hi[3] < 1
    assert hi[4] - lo[4] < 0.35 and lo[4] < 0.5 < hi[4]
    lo99, hi99 = mean_interval(hists, confidence=0.99)
    assert (lo99 <= lo + 1e-12).all() and (hi99 >= hi - 1e-12).all()


def test_betting_interval_from_counts_equals_the_trials():
    rng = np.random.default_rng(4)
    x = rng.integers(0, 13, 40) / 12
    v, c = np.unique(x, return_counts=True)
    a = mean_interval([histogram(x)])
    b = mean_interval([(v, c.astype(float))])
    assert (a[0][0], a[1][0]) == (b[0][0], b[1][0])
    d_lo, d_hi = mean_diff_interval([(histogram(x), histogram(np.ones(1)))])  # a one-trial arm
    assert d_lo[0] < x.mean() - 1 < d_hi[0]


def test_a_cells_interval_is_its_own_whatever_else_the_table_holds():
    # Bounds are remembered per histogram, so a table recomputed after one write computes only
    # the changed cell: what it prints must equal a fresh computation, alone or in any company,
    # to the last bit (the other cells pad the arrays to their widths and bet grids).
    rng = np.random.default_rng(11)
    sizes = rng.choice([1, 2, 3, 5, 9, 10, 40, 100], 60)
    hists = [histogram(rng.integers(0, 64, n) / 63) for n in sizes] + [histogram(rng.random(300))]
    lo, hi = betting_interval(*padded(hists), 0.05)
    for i, h in enumerate(hists):
        alone_lo, alone_hi = betting_interval(*padded([h]), 0.05)
        assert (alone_lo[0], alone_hi[0]) == (lo[i], hi[i]), sizes[i] if i < len(sizes) else 300
    level = 1 - 0.95  # what mean_interval passes at 95%
    fresh_lo, fresh_hi = betting_interval(*padded(hists[:3]), level)
    lo, hi = mean_interval(hists[:3])
    assert lo.tolist() == fresh_lo.tolist() and hi.tolist() == fresh_hi.tolist()
    mixed_lo, mixed_hi = mean_interval([hists[2], histogram(np.ones(5)), hists[0]])
    assert (mixed_lo[0], mixed_hi[0]) == (lo[2], hi[2])
    assert (mixed_lo[2], mixed_hi[2]) == (lo[0], hi[0])
    alone = mean_interval([hists[1]], confidence=0.9)
    assert alone[0][0] >= lo[1] and alone[1][0] <= hi[1]  # the level is part of what is remembered
    assert (alone[0][0], alone[1][0]) != (lo[1], hi[1])


def _average_wealth(values, counts, m, alpha, side):
    """The mixed wealth of the module docstring, written out: K⁺ (side 1) or K⁻ (side −1)."""
    grid = bet_grid(int(counts.sum()), alpha)
    cap = CAP / m if side == 1 else CAP / (1 - m)
    return np.mean([np.prod((1 + side * min(lam, cap) * (values - m)) ** counts) for lam in grid])


@pytest.mark.parametrize("seed", range(4))
def test_betting_bounds_hold_the_whole_confidence_set_and_no_more(seed):
    # Each bound is the boundary of {m : K⁺(m) < 2/α and K⁻(m) < 2/α} taken from outside: the
    # wealth at the bound has reached 2/α (or the bound is 0 or 1), and 1e-10 inside it has not.
    rng = np.random.default_rng(seed)
    hists = [histogram(rng.integers(0, 22, n) / 21) for n in rng.choice([1, 3, 10, 40, 100], 12)]
    lo, hi = betting_interval(*padded(hists), 0.05)
    for (v, c), low, high in zip(hists, lo, hi, strict=True):
        assert low == 0 or _average_wealth(v, c, low, 0.05, 1) >= 40 * (1 - 1e-9)
        assert high == 1 or _average_wealth(v, c, high, 0.05, -1) >= 40 * (1 - 1e-9)
        assert _average_wealth(v, c, low + 1e-10, 0.05, 1) < 40
        assert _average_wealth(v, c, high - 1e-10, 0.05, -1) < 40


def test_a_difference_shares_each_arms_interval():
    rng = np.random.default_rng(2)
    reference = histogram(rng.integers(0, 13, 10) / 12)
    arms = [histogram(rng.integers(0, 13, n) / 12) for n in (1, 10, 30)]
    lo, hi = mean_diff_interval([(a, reference) for a in arms])
    for i, a in enumerate(arms):
        want = betting_diff_interval(padded([a]), padded([reference]), 1 - 0.95)
        assert (lo[i], hi[i]) == pytest.approx((want[0][0], want[1][0]), abs=1e-15)
    assert mean_diff_interval([]) == (pytest.approx([]), pytest.approx([]))


def test_rate_intervals_of_repeated_designs_equal_one_at_a_time():
    k = np.array([[0, 3, 10, 0], [3, 0, 7, 1]])
    n = np.array([[10, 10, 10, 0], [10, 12, 2**20, 1]])
    for interval in (clopper_pearson_interval, wilson_interval):
        lo, hi = interval(k, n)
        assert lo.shape == hi.shape == k.shape
        for idx in np.ndindex(k.shape):
            one = interval(k[idx], n[idx])
            assert (lo[idx], hi[idx]) == pytest.approx((float(one[0]), float(one[1])), abs=1e-15)
        assert (lo[0, 3], hi[0, 3]) == (0.0, 1.0)  # no trials: nothing known
    lo, hi = wilson_interval([2.5, 2.5], [5, 5])  # weighted counts take the general path
    assert lo[0] == lo[1] and 0 < lo[0] < 0.5 < hi[0] < 1


def test_p_values_of_mixed_designs_equal_one_at_a_time():
    k1, n1 = [9, 3, 60, 0, 5, 9], [10, 10, 200, 3, 10, 10]
    k2, n2 = [4, 8, 40, 3, 5, 2], [10, 12, 200, 3, 10, 12]
    for alternative in ("two-sided", "less", "greater"):
        many = compare_rates(k1, n1, k2, n2, alternative=alternative)
        one = [exact_test_pvalue(*args, alternative=alternative) for args in zip(k1, n1, k2, n2, strict=True)]
        assert many.tolist() == one


def test_bca_from_histograms_agrees_with_scipy():
    rng = np.random.default_rng(3)
    for n in (8, 15):
        a, b = rng.beta(2, 5, n), rng.beta(5, 2, n + 3)
        ref = stats.bootstrap((a,), np.mean, method="BCa", n_resamples=20000, rng=1).confidence_interval
        lo, hi = bootstrap_mean_ci([a], n_resamples=20000, seed=2)
        assert (lo[0], hi[0]) == pytest.approx((ref.low, ref.high), abs=0.01)
        ref = stats.bootstrap((a, b), lambda x, y, axis=-1: x.mean(axis) - y.mean(axis),
                              method="BCa", n_resamples=20000, rng=1).confidence_interval
        lo, hi = bootstrap_diff_ci([(a, b)], n_resamples=20000, seed=2)
        assert (lo[0], hi[0]) == pytest.approx((ref.low, ref.high), abs=0.01)


def test_bca_is_seeded_handles_one_trial_and_lattice_ties():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 4, 10) / 3
    lo1, hi1 = bootstrap_mean_ci([a, np.ones(10), np.array([]), np.ones(1)], seed=7)
    lo2, hi2 = bootstrap_mean_ci([a], seed=7)
    assert (lo1[0], hi1[0]) == (lo2[0], hi2[0])  # a cell's CI does not depend on its neighbours
    assert lo1[0] < a.mean() < hi1[0]
    assert (lo1[1], hi1[1]) == (1.0, 1.0)
    assert np.isnan(lo1[2]) and np.isnan(lo1[3])  # one trial has no bootstrap interval
    lo, hi = bootstrap_diff_ci([(np.ones(1), a)])  # used to crash scipy's jackknife
    assert lo[0] < 1 - a.mean() < hi[0]
    # Peg Insertion, ViTacFormer (seven perfect trials, three at 7/9): many resampled means tie
    # the sample mean; counted as "below" they pushed the upper bound to 1.0
    peg = np.r_[np.ones(7), np.full(3, 7 / 9)]
    _, hi = bootstrap_mean_ci([peg])
    assert hi[0] == pytest.approx(0.978, abs=0.002)


def test_power_at_ten_and_twenty_trials_and_continuous_across_the_switch():
    r = power_exact(0.9, 0.5, 10)
    assert r.power == pytest.approx(0.47, abs=0.01)
    assert "exact" in r.method and "Boschloo" in r.method
    assert power_exact(0.9, 0.5, 20).power == pytest.approx(0.81, abs=0.015)
    assert power_exact(0.5, 0.5, 10).power <= 0.05  # exact: size never above alpha
    around = [power_exact(0.7, 0.5, n).power for n in (29, 30, 31, 32)]
    assert np.all(np.abs(np.diff(around)) < 0.02)  # was a 2.5-point jump at 30 → 31
    assert "Fisher" in power_exact(0.7, 0.5, 101).method
    assert abs(power_exact(0.6, 0.5, 101).power - power_exact(0.6, 0.5, 100).power) < 0.03


def test_sample_size_reaches_target_power():
    r = sample_size(0.9, 0.5, power=0.8)
    assert r.power >= 0.8 and power_exact(0.9, 0.5, r.n - 1).power < 0.8
    with pytest.raises(ValueError, match="equals"):
        sample_size(0.5, 0.5)
    with pytest.raises(ValueError, match="between 0 and 1"):
        power_exact(1.5, 0.5, 10)
