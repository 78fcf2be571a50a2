"""Comparisons whose tests and intervals agree: Boschloo's p-values, the exact unconditional
interval of Δ success, and the studentized permutation test of Δ HNS with its interval."""

from __future__ import annotations

import itertools
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.special import xlog1py, xlogy

import scoring
from scoring import _exact, _permutation
from scoring._histogram import histogram

ALPHA = 0.05


# --- Boschloo's p-values ---------------------------------------------------------------------


@pytest.mark.parametrize("k1,n1,k2,n2,alternative,want", [
    (47, 100, 48, 100, "less", 0.47183),  # S = ½ exactly: every tied table counts as extreme
    (47, 100, 48, 100, "two-sided", 0.94365),
    (2, 3, 1895, 2500, "less", 0.526596),  # a large arm: the supremum needs refinement
    (0, 1, 4932, 5000, "less", 0.010649),
])
def test_boschloo_matches_scipy_where_the_grid_and_the_ties_used_to_fail(k1, n1, k2, n2,
                                                                         alternative, want):
    p = scoring.exact_test_pvalue(k1, n1, k2, n2, alternative=alternative)
    ref = stats.boschloo_exact([[k1, k2], [n1 - k1, n2 - k2]], alternative=alternative).pvalue
    assert p == pytest.approx(want, abs=5e-6)
    assert p == pytest.approx(ref, abs=2e-6)


def test_tables_with_equal_statistics_share_one_rank():
    """For n vs n, every table with k1 = (t − 1)/2 has S = ½ exactly (symmetry): one group."""
    n = 100
    rank = _exact.table_ranks(n, n)
    halves = {int(rank[(t - 1) // 2, t - (t - 1) // 2]) for t in range(1, 2 * n, 2)}
    assert len(halves) == 1
    ones = {int(rank[n, k2]) for k2 in range(n + 1)}  # k1 = n1: S = 1
    assert ones == {int(rank.max())}


def test_the_one_sided_test_keeps_its_size_with_one_trial_against_five_thousand():
    reject = _exact.design(1, 5000).reject(ALPHA)
    k1, k2 = np.arange(2), np.arange(5001)
    size = max(float(stats.binom.pmf(k1, 1, pi) @ reject @ stats.binom.pmf(k2, 5000, pi))
               for pi in np.linspace(0.0005, 0.9995, 2000))
    assert size <= ALPHA


def test_refined_supremum_matches_a_dense_search():
    """The refined p-value equals the maximum over 20,000 points of π, never falls below it."""
    n1, n2 = 14, 9
    d = _exact.design(n1, n2)
    rng = np.random.default_rng(3)
    for k1, k2 in zip(rng.integers(0, n1 + 1, 8), rng.integers(0, n2 + 1, 8), strict=True):
        region = d.rank <= d.rank[k1, k2]
        pis = np.linspace(0, 1, 20_001)[:, None]
        pmf1 = stats.binom.pmf(np.arange(n1 + 1), n1, pis)
        pmf2 = stats.binom.pmf(np.arange(n2 + 1), n2, pis)
        dense = float(np.einsum("pi,ij,pj->p", pmf1, region.astype(float), pmf2).max())
        got = float(d.pvalues(np.array([k1]), np.array([k2]))[0])
        assert got >= dense - 1e-9
        assert got == pytest.approx(dense, abs=1e-7)


# --- Δ success: the exact unconditional interval -------------------------------------------


def _score(k1, n1, k2, n2, delta):
    """Z(Δ₀) with the restricted MLE found by a dense search of the likelihood (no cubic)."""
    p2 = np.linspace(max(0, -delta), min(1, 1 - delta), 4001)
    p1 = p2 + delta
    loglik = xlogy(k1, p1) + xlog1py(n1 - k1, -p1) + xlogy(k2, p2) + xlog1py(n2 - k2, -p2)
    t2 = p2[np.argmax(loglik)]
    t1 = t2 + delta
    var = t1 * (1 - t1) / n1 + t2 * (1 - t2) / n2
    diff = k1 / n1 - k2 / n2 - delta
    if var <= 1e-12:
        return 0.0 if abs(diff) < 1e-12 else np.copysign(np.inf, diff)
    return diff / np.sqrt(var)


def _brute_upper(k1, n1, k2, n2, half, deltas):
    """The largest Δ₀ of a grid the score-ordered exact test accepts, every table enumerated."""
    accepted = []
    for delta in deltas:
        z = np.array([[_score(a, n1, b, n2, delta) for b in range(n2 + 1)]
                      for a in range(n1 + 1)])
        region = z <= z[k1, k2] + 1e-6 * max(1.0, abs(z[k1, k2]))
        q = np.linspace(max(0, -delta), min(1, 1 - delta), 1001)[:, None]
        top = float(np.einsum("pi,ij,pj->p", stats.binom.pmf(np.arange(n1 + 1), n1, q + delta),
                              region.astype(float),
                              stats.binom.pmf(np.arange(n2 + 1), n2, q)).max())
        if top > half:
            accepted.append(delta)
    return max(accepted)


@pytest.mark.parametrize("k1,n1,k2,n2", [(4, 5, 1, 4), (2, 3, 0, 3)])
def test_exact_interval_matches_an_own_enumeration(k1, n1, k2, n2):
    lo, hi = scoring.rate_diff_exact_ci(k1, n1, k2, n2)
    grid = np.round(np.arange(-0.98, 1.0, 0.02), 10)
    up = _brute_upper(k1, n1, k2, n2, 0.025, grid)
    down = -_brute_upper(k2, n2, k1, n1, 0.025, grid)
    assert hi[0] == pytest.approx(up, abs=0.021)
    assert lo[0] == pytest.approx(down, abs=0.021)


@pytest.mark.slow
def test_interval_excludes_zero_exactly_when_the_test_rejects_on_designs_to_30():
    """Every design up to 30 vs 30 (all 900), at the two tables of the middle row
    k1 = n1 // 2 where the test's decision changes (the other tables of a row follow), and at
    the row's last table, where it rejects whenever any table of the row does."""
    rows = []
    for n1, n2 in itertools.product(range(1, 31), range(1, 31)):
        k1 = n1 // 2
        p = scoring.compare_rates(np.full(n2 + 1, k1), n1, np.arange(n2 + 1), n2)
        flips = np.flatnonzero(np.diff(p <= ALPHA))
        rows += [(k1, n1, int(f) + d, n2) for f in flips[:1] for d in (0, 1)]
        rows.append((k1, n1, n2, n2))
    k1, n1, k2, n2 = (np.array(c) for c in zip(*rows, strict=True))
    p = scoring.compare_rates(k1, n1, k2, n2)
    lo, hi = scoring.rate_diff_exact_ci(k1, n1, k2, n2)
    assert len({(a, b) for a, b in zip(n1.tolist(), n2.tolist(), strict=True)}) == 900
    assert len(rows) > 2000 and (p <= ALPHA).any() and (p > ALPHA).any()
    assert ((lo > 0) | (hi < 0)).tolist() == (p <= ALPHA).tolist()


@pytest.mark.parametrize("n1,n2", [(4, 4), (3, 6)])
def test_exact_interval_covers_exactly(n1, n2):
    """Coverage by enumeration of every outcome: at least 95% at every (p1, p2) tried."""
    k1, k2 = (g.ravel() for g in np.meshgrid(np.arange(n1 + 1), np.arange(n2 + 1),
                                             indexing="ij"))
    lo, hi = scoring.rate_diff_exact_ci(k1, n1, k2, n2)
    for p1, p2 in itertools.product((0.05, 0.3, 0.5, 0.8, 0.97), repeat=2):
        w = stats.binom.pmf(k1, n1, p1) * stats.binom.pmf(k2, n2, p2)
        assert w @ ((lo <= p1 - p2 + 1e-9) & (p1 - p2 - 1e-9 <= hi)) >= 0.95 - 1e-9


def test_the_issue_rows_no_longer_contradict_themselves():
    for k1, k2 in ((9, 4), (10, 6)):  # Boschloo p 0.023 and 0.042: the interval excludes 0
        lo, hi = scoring.rate_diff_exact_ci(k1, 10, k2, 10)
        assert scoring.exact_test_pvalue(k1, 10, k2, 10) <= ALPHA and lo[0] > 0
    lo, hi = scoring.rate_diff_exact_ci(5, 10, 5, 10)
    assert lo[0] < 0 < hi[0] and lo[0] == pytest.approx(-hi[0], abs=1e-3)


# --- Δ HNS: the studentized permutation test -----------------------------------------------


def _welch(x, y, axis):
    return stats.ttest_ind(x, y, equal_var=False, axis=axis).statistic


@pytest.mark.parametrize("na,nb,seed", [(4, 5, 0), (6, 6, 1), (3, 8, 2), (7, 5, 3)])
def test_permutation_p_matches_scipy_on_exact_cases(na, nb, seed):
    rng = np.random.default_rng(seed)
    levels = np.arange(10) / 9
    a = rng.choice(levels, na, p=np.linspace(1, 3, 10) / 20)
    b = rng.choice(levels, nb)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = stats.permutation_test((a, b), _welch, permutation_type="independent",
                                     n_resamples=np.inf, vectorized=True).pvalue
    got = scoring.compare_hns(histogram(a), histogram(b))
    assert got.exact and got.p_permutation == pytest.approx(ref, abs=1e-12)
    assert got.p_value >= got.p_permutation  # Hsu's floor only ever raises it


def test_an_arm_of_one_trial_permutes_the_plain_difference():
    a, b = np.array([1.0]), np.array([0.2, 0.5, 0.4, 0.0])
    pooled = np.concatenate([a, b])
    diffs = np.array([pooled[i] - np.delete(pooled, i).mean() for i in range(5)])
    obs = diffs[0]  # scipy's permutation_test needs two trials per arm: count by hand
    ref = min(1.0, 2 * min(np.mean(diffs >= obs - 1e-12), np.mean(diffs <= obs + 1e-12)))
    assert scoring.compare_hns(histogram(a), histogram(b)).p_value == pytest.approx(ref)


def test_monte_carlo_states_its_seed_and_stays_within_its_error_bound():
    rng = np.random.default_rng(5)
    levels = np.arange(13) / 12
    a, b = histogram(rng.choice(levels, 9)), histogram(rng.choice(levels, 9))
    exact = _permutation.compare_hns(a, b, exact_max=50_000)
    drawn = _permutation.compare_hns(a, b, exact_max=10, seed=7, resamples=4999)
    assert exact.exact and not drawn.exact and "seed 7" in drawn.method
    assert abs(drawn.p_permutation - exact.p_permutation) <= drawn.mc_error
    again = _permutation.compare_hns(a, b, exact_max=10, seed=7, resamples=4999)
    assert again == drawn  # seeded: the same numbers every time


def test_split_count_capped_matches_the_exact_count():
    """The enumeration's size check counts with a cap; it must agree with the exact count."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        m = rng.integers(1, 8, size=rng.integers(1, 12))
        n, cap = int(rng.integers(0, m.sum() + 1)), int(rng.integers(1, 60_000))
        assert _permutation.split_count(m, n, cap=cap) == min(_permutation.split_count(m, n), cap)


def test_remembered_hns_comparisons_are_the_ones_computed_for_that_level_and_seed():
    rng = np.random.default_rng(8)
    levels = np.arange(10) / 9
    a, b = histogram(rng.choice(levels, 12)), histogram(rng.choice(levels, 12))
    first = scoring.compare_hns_pairs([(a, b)])[0]
    assert scoring.compare_hns_pairs([(a, b)])[0] == first == scoring.compare_hns(a, b)
    wide = scoring.compare_hns_pairs([(a, b)], confidence=0.99)[0]
    assert wide == scoring.compare_hns(a, b, confidence=0.99) != first
    assert wide.ci_low < first.ci_low and wide.ci_high > first.ci_high
    many = [(histogram(rng.choice(levels, 60)), histogram(rng.choice(levels, 60)))] * 2
    seeded = [scoring.compare_hns_pairs(many[:1], seed=s)[0] for s in (1, 2)]
    assert not seeded[0].exact and seeded[0].p_value != seeded[1].p_value
    assert seeded[1] == scoring.compare_hns(*many[0], seed=2)


def test_hns_interval_excludes_zero_exactly_when_the_test_rejects(paper_trials):
    """The paper's 30 comparisons (ViTacFormer against every other policy of each task)."""
    cells = {(c.task, c.policy): c for c in scoring.summarize(paper_trials, intervals=False)}
    found = 0
    for (task, policy), c in cells.items():
        ours = cells.get((task, "ViTacFormer"))
        if policy == "ViTacFormer" or ours is None:
            continue
        res = scoring.compare_hns(ours.hns_histogram, c.hns_histogram)
        assert (res.ci_low > 0 or res.ci_high < 0) == (res.p_value <= ALPHA), (task, policy)
        assert res.ci_low <= res.diff <= res.ci_high
        found += res.p_value <= ALPHA
    assert found >= 16  # the Bonferroni betting interval found 1 of these 30


def test_peg_insertion_vitacformer_against_dp_is_found(paper_trials):
    table = scoring.build_table("ablation", paper_trials, reference="ViTacFormer", policies=["DP"],
                                tasks=["peg_insertion"])
    row = next(r for r in table.rows if r["policy"] == "DP")
    assert row["hns_p_value"] < 0.002 and row["delta_hns_ci_high"] < 0
    assert row["delta_hns"] == pytest.approx(-0.556, abs=1e-3)
    assert {"p_value", "hns_p_value", "delta_success_ci_low", "delta_hns_ci_low",
            "delta_success_method", "delta_hns_method"} <= row.keys()
    assert "location shift" in table.meta["delta_hns_model"]
    assert "permutation" in scoring.export(table, "latex")


def test_hns_interval_covers_under_the_shift_model():
    rng = np.random.default_rng(11)
    values, probs = np.array([0, 1 / 3, 2 / 3, 1]), np.array([0.1, 0.2, 0.3, 0.4])
    hits, reps = 0, 150
    for _ in range(reps):
        a = histogram(rng.choice(values, 8, p=probs) + 0.1)  # arm b shifted by δ = 0.1
        b = histogram(rng.choice(values, 8, p=probs))
        r = scoring.compare_hns(a, b)
        hits += r.ci_low <= 0.1 <= r.ci_high
    assert hits / reps >= 0.95 - 2.5 * np.sqrt(0.05 * 0.95 / reps)


def test_power_of_the_hns_test_is_simulated_with_a_seed():
    r = scoring.power_hns(0.9, 0.6, 0.2, 10, reps=100, seed=1)
    assert r.power > 0.5 and "seed 1" in r.method
    assert scoring.power_hns(0.9, 0.6, 0.2, 10, reps=100, seed=1) == r
    with pytest.raises(ValueError, match="SD must lie"):
        scoring.power_hns(0.9, 0.6, 0.6, 10)


# --- where comparisons are printed -----------------------------------------------------------


def test_options_a_table_does_not_take_are_refused(paper_trials):
    with pytest.raises(scoring.ScoringError, match="task does not apply to the ablation"):
        scoring.build_table("ablation", paper_trials, reference="ViTacFormer", task="cap_twist")
    with pytest.raises(scoring.ScoringError, match="comparison rule"):
        scoring.build_table("task-detail", paper_trials, task="cap_twist",
                            rule=scoring.ComparisonRule(family="table"))


def test_cli_ablation_honours_policies():
    out = subprocess.run([sys.executable, "-m", "app", "table", "ablation", "--trials",
                          str(_data()), "--reference", "ViTacFormer", "--policies", "DP,ACT,HATO",
                          "--format", "csv"], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    body = [line for line in out.stdout.splitlines() if not line.startswith("#")]
    policies = {line.split(",")[1] for line in body[1:]}
    assert policies == {"ViTacFormer", "DP", "ACT", "HATO"}
    assert "# Δ success interval: exact unconditional" in out.stdout
    refused = subprocess.run([sys.executable, "-m", "app", "table", "ablation", "--trials",
                              str(_data()), "--task", "cap_twist"], capture_output=True,
                             text=True, check=False)
    assert refused.returncode == 2 and "does not apply" in refused.stderr


def _data() -> Path:
    return Path(scoring.__file__).parent / "data" / "vitacformer_trials.csv"


def test_unpaired_fallback_carries_the_tables_tests():
    a = scoring.ArmTrials.of("A", trial=range(1, 11), block=[None] * 10, initial_condition=[""] * 10,
                             success=[1] * 9 + [0], hns=[1.0] * 9 + [0.5])
    b = scoring.ArmTrials.of("B", trial=range(1, 11), block=[None] * 10, initial_condition=[""] * 10,
                             success=[1] * 4 + [0] * 6, hns=[1.0] * 4 + [0.3] * 6)
    res = scoring.compare_paired(a, b)
    assert res.design == "unpaired" and res.unpaired is not None
    u = res.unpaired
    assert u.p_value == pytest.approx(scoring.exact_test_pvalue(9, 10, 4, 10))
    assert u.delta_success_ci_low > 0 and u.hns_p_value <= ALPHA and u.delta_hns_ci_low > 0
    assert res.to_dict()["unpaired"]["delta_hns_method"].startswith("studentized permutation")


def test_not_shown_worse_rows_carry_their_difference_to_the_best(paper_trials):
    """The leaderboard (task page, API) gives each row tested against the best its Δ success and
    Δ HNS with the ablation table's intervals, and its caption names both methods."""
    table = scoring.leaderboard(paper_trials, task="peg_insertion")
    best = next(r for r in table.rows if r["best"])
    assert best["delta_success"] is None and best["delta_hns_ci_low"] is None
    tested = [r for r in table.rows if not r["best"]]
    assert len(tested) == 7
    for r in tested:
        k, n = r["success"]["success"]["k"], r["success"]["success"]["n"]
        kb, nb = best["success"]["success"]["k"], best["success"]["success"]["n"]
        p = scoring.compare_rates(k, n, kb, nb)[0]
        assert (r["delta_success_ci_low"] > 0 or r["delta_success_ci_high"] < 0) == (p <= ALPHA)
        assert r["delta_success_ci_low"] <= r["delta_success"] <= r["delta_success_ci_high"]
        assert ((r["delta_hns_ci_low"] > 0 or r["delta_hns_ci_high"] < 0)
                == (r["hns_p_value"] <= ALPHA))
    dp = next(r for r in tested if r["policy"] == "DP")
    assert dp["delta_hns_ci_high"] < 0 and dp["delta_success_ci_high"] < 0
    caption = scoring.export(table, "latex")
    assert "Chan" in caption and "permutation" in caption and "against the best" in caption


@pytest.mark.parametrize("n1,n2", [(5, 10), (20, 10), (10, 10)])
def test_hsu_floor_keeps_the_size_where_the_permutation_test_alone_is_liberal(n1, n2):
    """Equal means, unequal spreads: arm a is 0.5 for sure, arm b 0 or 1 (each outcome of arm b
    enumerated, so the size is exact). The permutation test alone rejects 10.9% at 5 vs 10 and
    20 vs 10; with Hsu's floor the printed test keeps 5%."""
    a = (np.array([0.5]), np.array([float(n1)]))
    size = perm = 0.0
    for k in range(n2 + 1):
        r = scoring.compare_hns(a, (np.array([0.0, 1.0]), np.array([n2 - k, k], dtype=float)))
        w = stats.binom.pmf(k, n2, 0.5)
        size += w * (r.p_value <= ALPHA)
        perm += w * (r.p_permutation <= ALPHA)
        assert (r.ci_low > 0 or r.ci_high < 0) == (r.p_value <= ALPHA)
    assert size <= ALPHA
    if n1 != n2:
        assert perm > 0.1  # what the tables printed before the floor


def _compositions(n, k):
    if k == 1:
        yield (n,)
        return
    for i in range(n + 1):
        for rest in _compositions(n - i, k - 1):
            yield (i, *rest)


def _exact_size(pop_a, pop_b, n1, n2):
    """P(the printed test rejects at α), every pair of sample histograms enumerated; also checks
    that each one's interval excludes 0 exactly when the test rejects."""
    (va, pa), (vb, pb) = pop_a, pop_b
    size = 0.0
    for ca in _compositions(n1, len(va)):
        for cb in _compositions(n2, len(vb)):
            r = scoring.compare_hns((va, np.array(ca, float)), (vb, np.array(cb, float)))
            assert (r.ci_low > 0 or r.ci_high < 0) == (r.p_value <= ALPHA), (ca, cb)
            size += (stats.multinomial.pmf(ca, n1, pa) * stats.multinomial.pmf(cb, n2, pb)
                     * (r.p_value <= ALPHA))
    return size


HALF = (np.array([0.5]), np.array([1.0]))
COIN = (np.array([0.0, 1.0]), np.array([0.5, 0.5]))
NARROW = (np.array([2 / 3, 3 / 4]), np.array([0.6, 0.4]))  # mean 0.7
WIDE = (np.array([0.0, 1 / 3, 1.0]), np.array([0.1, 0.3, 0.6]))  # mean 0.7


@pytest.mark.parametrize("pop_a,pop_b,n1,n2,before", [
    (HALF, COIN, 5, 5, 0.0625),  # both arms flat with probability 1/16: t was infinite
    (COIN, HALF, 5, 10, 0.0625),  # the coin arm flat with probability 1/16
    (NARROW, WIDE, 5, 5, 0.088),  # the wide arm all at 1 with probability 0.6⁵
    (WIDE, NARROW, 5, 5, 0.088),
    (WIDE, NARROW, 6, 3, 0.265),  # the narrow arm flat with probability 0.6³ + 0.4³
    (NARROW, WIDE, 10, 5, 0.088),
    # c for sure against a coin of c: the coin arm all at 1 with probability cⁿ
    ((np.array([0.95]), np.array([1.0])), (np.array([0.0, 1.0]), np.array([0.05, 0.95])), 5, 5,
     0.774),
    ((np.array([0.9]), np.array([1.0])), (np.array([0.0, 1.0]), np.array([0.1, 0.9])), 10, 10,
     0.350),
])
def test_an_arm_of_no_spread_keeps_the_size_exactly(pop_a, pop_b, n1, n2, before):
    """Equal means, unequal spreads, where an arm can show no spread at all: the exact size of
    the printed test is at most α (README's "Comparisons"; before the pseudo-trial floor it was
    ``before``), and each interval agrees with its test."""
    assert _exact_size(pop_a, pop_b, n1, n2) <= ALPHA


@pytest.mark.parametrize("pop_a,pop_b,n1,n2", [
    (HALF, COIN, 100, 50),  # the coin arm's sample variance far from ½ (it was 0.0649)
    (COIN, HALF, 50, 100),
    (NARROW, WIDE, 20, 20),  # it was 0.0560
    (WIDE, NARROW, 20, 20),
])
def test_unequal_spreads_keep_the_size_at_the_larger_designs(pop_a, pop_b, n1, n2):
    """README's size table: every exact size ≤ α up to 50 vs 100, where the previous floor (each
    arm's own variance, no null variance for a binary arm) was above it."""
    assert _exact_size(pop_a, pop_b, n1, n2) <= ALPHA


@pytest.mark.parametrize("v", [0.0, 0.5, 2 / 3, 1.0])
@pytest.mark.parametrize("n", [2, 5, 10, 50])
def test_the_variance_floor_of_a_flat_arm_is_that_with_a_pseudo_trial_at_each_end(v, n):
    want = np.var(np.r_[np.full(n, v), 0.0, 1.0], ddof=1)
    got = _permutation.floor_variance(np.array([v]), np.array([float(n)]))
    assert got == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("values,counts", [
    ([7 / 9, 1.0], [3, 7]),  # Peg Insertion's ViTacFormer, ten trials
    ([0.0, 1 / 9, 2 / 9, 4 / 9], [1, 3, 1, 2]),  # DP's, when none of its trials reached 1.0
    ([0.0, 1.0], [5, 5]),  # coin flips: the pseudo-trials would narrow it; its own is kept
])
def test_every_arm_takes_the_variance_with_pseudo_trials_at_both_ends_where_it_is_larger(values,
                                                                                          counts):
    from statsmodels.stats.weightstats import DescrStatsW  # noqa: PLC0415

    v, c = np.array(values), np.array(counts, dtype=float)
    w = _permutation.PSEUDO_TRIALS
    own = DescrStatsW(v, weights=c).var_ddof(1)
    padded = DescrStatsW(np.r_[v, 0.0, 1.0], weights=np.r_[c, w, w]).var_ddof(1)
    assert _permutation.floor_variance(v, c) == pytest.approx(max(own, padded), rel=1e-12)
    assert (padded > own) == (values != [0.0, 1.0])


def test_two_flat_arms_are_compared_through_their_pseudo_trial_or_null_variances():
    """All 1 against all 0 (5 vs 5) is still found, both arms binary and so taking the variance
    of the pooled null mean ½; 0.5 for sure against all 0 no longer: arm a takes its
    pseudo-trial variance, arm b (binary) that of its null mean, ¼."""
    r = scoring.compare_hns((np.array([1.0]), np.array([5.0])), (np.array([0.0]), np.array([5.0])))
    se = np.sqrt(2 * (0.5 * 0.5 * 5 / 4) / 5)
    assert r.p_value == pytest.approx(2 * stats.t.sf(1 / se, 4), rel=1e-9) and r.p_value < ALPHA
    assert 0 < r.ci_low < 1 == r.ci_high and r.p_permutation == pytest.approx(2 / 252)
    r = scoring.compare_hns((np.array([0.5]), np.array([5.0])), (np.array([0.0]), np.array([5.0])))
    half = _permutation.floor_variance(np.array([0.5]), np.array([5.0]))
    se = np.sqrt((half + 0.25 * 0.75 * 5 / 4) / 5)
    assert r.p_value == pytest.approx(2 * stats.t.sf(0.5 / se, 4), rel=1e-9) and r.p_value > ALPHA
    assert r.ci_low < 0 < r.ci_high and "Agresti" in r.method


@pytest.mark.parametrize("n1,n2", [(10, 10), (20, 20), (20, 40), (40, 20), (50, 50)])
def test_a_constant_arm_against_a_coin_of_the_same_mean_keeps_the_size(n1, n2):
    """c for sure against a coin of mean c (c = 0.2, 0.5, 0.8), every outcome of the coin arm
    enumerated: a coin arm that lands far from c has a small sample variance (one success in 20
    flips of mean 0.2: 0.05, the coin's 0.16), and Hsu's floor with that variance rejected 7.2%
    at 20 vs 20 (c = 0.2; up to 11.5% at n vs 2n over c = 0.05…0.95, README); a binary arm now
    takes the variance of its null mean."""
    for c in (0.2, 0.5, 0.8):
        constant = (np.array([c]), np.array([float(n1)]))
        size = 0.0
        for k in range(n2 + 1):
            coin = (np.array([0.0, 1.0]), np.array([n2 - k, k], dtype=float))
            r = scoring.compare_hns(constant, coin)
            assert (r.ci_low > 0 or r.ci_high < 0) == (r.p_value <= ALPHA), (c, k)
            size += stats.binom.pmf(k, n2, c) * (r.p_value <= ALPHA)
        assert size <= ALPHA, c


def test_hns_interval_agrees_with_its_test_where_an_arm_shows_no_spread():
    """A flat arm (every trial the same value) against flat and varied arms, every pair of
    designs from 2 to 20 trials: the interval excludes 0 exactly when the test rejects, and it
    holds the observed difference."""
    rng = np.random.default_rng(31)
    levels = np.arange(13) / 12
    decisions = set()
    for n1, n2 in itertools.product((2, 3, 5, 10, 20), repeat=2):
        for v in (0.0, 1 / 3, 0.5, 1.0):
            flat = (np.array([v]), np.array([float(n1)]))
            others = [(np.array([w]), np.array([float(n2)])) for w in (0.0, 0.5, 1.0)]
            others += [histogram(rng.choice(levels, n2, p=rng.dirichlet(np.ones(13))))
                       for _ in range(3)]
            for other in others:
                for a, b in ((flat, other), (other, flat)):
                    r = scoring.compare_hns(a, b)
                    assert (r.ci_low > 0 or r.ci_high < 0) == (r.p_value <= ALPHA), (a, b)
                    assert r.ci_low <= r.diff <= r.ci_high
                    decisions.add(r.p_value <= ALPHA)
    assert decisions == {True, False}

