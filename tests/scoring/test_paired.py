"""Paired analysis: exact McNemar against statsmodels and by hand, the paired bootstrap,
matching by block and by initial condition, and the paired power planner."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.contingency_tables import mcnemar

import scoring


def _arm(name, blocks, success, hns=None, conditions=None, trials=None):
    n = len(blocks)
    return scoring.ArmTrials.of(name, trial=trials or list(range(1, n + 1)), block=blocks,
                                initial_condition=conditions or [""] * n, success=success,
                                hns=hns if hns is not None else [float(s) for s in success])


def test_mcnemar_matches_statsmodels_on_random_pairs():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 30))
        a, b = rng.random(n) < rng.random(), rng.random(n) < rng.random()
        res = scoring.mcnemar_exact(a, b)
        table = [[res.both, res.a_only], [res.b_only, res.neither]]
        assert res.both + res.a_only + res.b_only + res.neither == n
        assert res.p_value == mcnemar(table, exact=True).pvalue


def test_mcnemar_by_hand():
    # 10 blocks: a alone succeeds in 6, b alone in 1, both in 2, neither in 1.
    a = [1] * 6 + [0] + [1, 1] + [0]
    b = [0] * 6 + [1] + [1, 1] + [0]
    res = scoring.mcnemar_exact(a, b)
    assert (res.both, res.a_only, res.b_only, res.neither) == (2, 6, 1, 1)
    # Two-sided binomial test of 1 of 7 discordant pairs: 2·(C(7,0) + C(7,1)) / 2⁷.
    assert res.p_value == pytest.approx(2 * (1 + 7) / 128)
    assert scoring.mcnemar_exact([1, 1], [1, 1]).p_value == 1.0


def test_the_planners_test_is_statsmodels_mcnemar():
    for b, c in itertools.product(range(21), repeat=2):
        d = b + c
        ours = 1.0 if d == 0 else min(1.0, 2 * stats.binom.cdf(min(b, c), d, 0.5))
        assert ours == pytest.approx(mcnemar([[0, b], [c, 0]], exact=True).pvalue, abs=1e-12)


def test_paired_power_equals_brute_force_enumeration():
    p_a, p_b, n, alpha = 0.8, 0.4, 6, 0.1
    p10, p01, disc = scoring.discordant_pairs(p_a, p_b, 0.5)
    cells = {"both": (p_a - p10), "a": p10, "b": p01, "neither": 1 - p_a - p01}
    power = 0.0
    for counts in itertools.product(range(n + 1), repeat=3):
        if sum(counts) > n:
            continue
        k = (*counts, n - sum(counts))
        prob = stats.multinomial.pmf(k, n, list(cells.values()))
        p = mcnemar([[k[0], k[1]], [k[2], k[3]]], exact=True).pvalue
        power += prob * (p <= alpha)
    res = scoring.power_paired(p_a, p_b, n, alpha, discordant=0.5)
    assert res.power == pytest.approx(power, abs=1e-12)
    assert res.discordant == disc == 0.5


def test_paired_sample_size_is_the_first_n_reaching_the_target():
    res = scoring.sample_size_paired(0.9, 0.5, 0.8)
    assert res.power >= 0.8
    assert scoring.power_paired(0.9, 0.5, res.n - 1).power < 0.8
    with pytest.raises(ValueError, match="between 0.40 and 0.60"):
        scoring.power_paired(0.9, 0.5, 10, discordant=0.2)
    with pytest.raises(ValueError, match="no number of pairs"):
        scoring.sample_size_paired(0.5, 0.5)


def test_paired_bootstrap_is_deterministic_and_right_on_known_cases():
    rng = np.random.default_rng(0)
    a, b = rng.random(12), rng.random(12)
    one = scoring.paired_bootstrap_diff(a, b, seed=5)
    assert one == scoring.paired_bootstrap_diff(a, b, seed=5)
    assert one != scoring.paired_bootstrap_diff(a, b, seed=6)
    assert one.mean == pytest.approx(float(np.mean(a - b)))
    assert one.ci_low < one.mean < one.ci_high
    assert "12 matched pairs" in one.method and "seed 5" in one.method
    # Every block differs by 0.25: no resample can say otherwise.
    same = scoring.paired_bootstrap_diff([0.75] * 5, [0.5] * 5)
    assert (same.mean, same.ci_low, same.ci_high) == (0.25, 0.25, 0.25)
    # Differences 0 and 1: resampled means are 0, ½, 1 with chances ¼, ½, ¼.
    two = scoring.paired_bootstrap_diff([1.0, 0.0], [0.0, 0.0], seed=1)
    assert (two.ci_low, two.ci_high) == (0.0, 1.0)
    lone = scoring.paired_bootstrap_diff([1.0], [0.0])
    assert lone.mean == 1.0 and math.isnan(lone.ci_low)


def test_blocks_match_and_a_rerun_counts_with_its_latest_trial():
    a = _arm("A", [1, 2, 3, 3, 0], [1, 1, 0, 1, 1], trials=[1, 2, 3, 4, 5])
    b = _arm("B", [1, 2, 3, 4], [0, 1, 0, 0])
    m = scoring.match_trials(a, b)
    assert m.matched_by == "block" and m.n_pairs == 3
    assert list(a.trial[m.index_a]) == [1, 2, 4]  # block 3's re-run (trial 4) replaces trial 3
    assert (m.dropped_a, m.dropped_b) == (2, 1)
    assert m.reason() == "paired: 3 blocks matched; 3 unmatched trials left out"
    res = scoring.compare_paired(a, b)
    assert res.design == "paired"
    assert (res.success.a_only, res.success.b_only, res.success.both) == (2, 0, 1)


def test_initial_conditions_match_when_there_are_no_blocks():
    a = _arm("A", [0] * 4, [1, 1, 1, 0], conditions=["left", "left", "right", "up"])
    b = _arm("B", [0] * 3, [0, 0, 1], conditions=["left", "right", "right"])
    m = scoring.match_trials(a, b)
    assert m.matched_by == "initial_condition" and m.n_pairs == 2
    assert (m.dropped_a, m.dropped_b) == (2, 1)


def test_without_matching_the_design_is_unpaired():
    res = scoring.compare_paired(_arm("A", [0, 0], [1, 0]), _arm("B", [0, 0], [1, 1]))
    assert res.design == "unpaired" and res.success is None and res.hns_diff is None
    assert res.reason.startswith("unpaired: no blocks")
    disjoint = scoring.compare_paired(_arm("A", [1, 2], [1, 0]), _arm("B", [3, 4], [1, 1]))
    assert disjoint.design == "unpaired" and disjoint.n_pairs == 0
