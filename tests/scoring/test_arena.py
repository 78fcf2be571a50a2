"""Arena rankings: Bradley–Terry / Davidson fits, the task-aware EM, intervals, pair choice, planning."""

from __future__ import annotations

import choix
import numpy as np
import pytest
from scipy import stats

import scoring
from scoring import ArenaError, ArenaPairs

EIGHT = np.linspace(-1.0, 1.0, 8)


def _no_ties(seed: int, n_pairs: int = 2000) -> ArenaPairs:
    return scoring.simulate_pairs(EIGHT, n_pairs=n_pairs, seed=seed, tie=0.0)


def _as_choix(pairs: ArenaPairs) -> list[tuple[int, int]]:
    return [(int(a), int(b)) if o == 1 else (int(b), int(a))
            for a, b, o in zip(pairs.a, pairs.b, pairs.outcome, strict=True)]


@pytest.mark.parametrize("seed", [0, 1])
def test_plain_bradley_terry_equals_choix(seed):
    pairs = _no_ties(seed)
    ours = scoring.fit_ranking(pairs, model="bradley-terry").ability
    by_lsr = choix.ilsr_pairwise(8, _as_choix(pairs), alpha=0.0, tol=1e-12, max_iter=1000)
    by_opt = choix.opt_pairwise(8, _as_choix(pairs), alpha=0.0, tol=1e-10)
    np.testing.assert_allclose(ours, by_lsr - by_lsr.mean(), atol=1e-6)
    np.testing.assert_allclose(ours, by_opt - by_opt.mean(), atol=1e-6)
    assert abs(ours.sum()) < 1e-9


def test_davidson_recovers_the_tie_rate_and_the_order():
    pairs = scoring.simulate_pairs(EIGHT * 1.5, n_pairs=2000, seed=3, tie=0.8)
    fit = scoring.fit_ranking(pairs)
    assert 0.6 < fit.tie < 1.0
    assert stats.kendalltau(fit.ability, EIGHT).statistic >= 0.9
    assert fit.pairs.sum() == 2 * len(pairs)


def test_intervals_cover_the_true_abilities_over_repeated_arenas():
    """8 policies, 2,000 pairs with ties: the 95% percentile intervals cover at least 90%."""
    covered = []
    for seed in range(30):
        pairs = scoring.simulate_pairs(EIGHT, n_pairs=2000, seed=100 + seed, tie=0.5)
        fit = scoring.fit_ranking(pairs, resamples=300, seed=seed)
        lo, hi = fit.ability_ci.T
        covered.append((lo <= EIGHT) & (hi >= EIGHT))
    assert np.mean(covered) >= 0.90
    assert all(lo < hi for lo, hi in fit.ability_ci)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_task_aware_model_ranks_arenas_with_task_buckets(seed):
    """Hard and easy task buckets with policy–task offsets: Kendall tau(fitted, true) >= 0.9."""
    truth = np.linspace(-2.0, 2.0, 8)
    pairs, _ = scoring.simulate_task_arena(truth, difficulty=np.array([-1.5, 0.0, 1.5]), n_tasks=40,
                                           n_pairs=2000, seed=seed)
    assert (pairs.outcome == 0).mean() > 0.3  # both succeeded or both failed: ties are common
    fit = scoring.fit_task_aware(pairs, buckets=3, seed=seed, penalty=4.0)
    assert fit.converged
    assert stats.kendalltau(fit.ability, truth).statistic >= 0.9
    assert np.ptp(fit.difficulty) > 1.5  # the hard and the easy bucket are found
    np.testing.assert_allclose(fit.task_buckets.sum(axis=1), 1.0)


@pytest.mark.parametrize("offset_sd", [0.5, 0.3])
def test_task_aware_intervals_cover_the_true_abilities_over_repeated_arenas(offset_sd):
    """8 policies, 2,000 pairs over 40 tasks in 3 buckets, offsets drawn afresh in each arena (sd
    1/sqrt(penalty), and smaller): the 95% intervals cover the true centred abilities at least 90%."""
    covered = []
    for seed in range(20):
        pairs, _ = scoring.simulate_task_arena(EIGHT, difficulty=np.array([-1.5, 0.0, 1.5]), n_tasks=40,
                                               n_pairs=2000, seed=500 + seed, offset_sd=offset_sd)
        ranked = scoring.task_aware_ranking(pairs, buckets=3, seed=seed, penalty=4.0, resamples=400)
        lo, hi = ranked.ability_ci.T
        covered.append((lo <= EIGHT) & (hi >= EIGHT))
    assert (pairs.outcome == 0).mean() > 0.3
    assert np.mean(covered) >= 0.90


def test_rank_intervals_hold_the_fitted_rank_and_resampling_is_seeded():
    pairs = scoring.simulate_pairs(EIGHT, n_pairs=1500, seed=5, tie=0.3)
    one = scoring.fit_ranking(pairs, resamples=200, seed=9)
    two = scoring.fit_ranking(pairs, resamples=200, seed=9)
    other = scoring.fit_ranking(pairs, resamples=200, seed=10)
    np.testing.assert_array_equal(one.ability_ci, two.ability_ci)
    assert not np.array_equal(one.ability_ci, other.ability_ci)
    assert all(lo <= r <= hi for r, (lo, hi) in zip(one.rank, one.rank_ci, strict=True))
    rows = one.rows()
    assert [r["rank"] for r in rows] == sorted(r["rank"] for r in rows)
    assert rows[0]["policy"] == "policy 8"


def test_an_unbeaten_policy_is_named_not_given_an_infinite_ability():
    pairs = scoring.arena_pairs([("X", "Y", "A"), ("X", "Z", "A"), ("Y", "Z", "B"), ("Z", "Y", "tie")])
    with pytest.raises(ArenaError, match="X never lost"):
        scoring.fit_ranking(pairs)


@pytest.mark.parametrize(("rows", "message"), [
    ([], "no pairs yet"),
    ([("X", "X", "A")], "cannot meet itself"),
    ([("X", "Y", "better")], "must be A, B or tie"),
    ([("X", "Y", "tie"), ("Y", "X", "tie")], "every pair is a tie"),
])
def test_bad_pairs_are_refused_with_what_to_fix(rows, message):
    with pytest.raises(ArenaError, match=message):
        scoring.fit_ranking(scoring.arena_pairs(rows, policies=["X", "Y"]))


def test_a_pool_policy_without_pairs_is_named():
    pairs = scoring.arena_pairs([("X", "Y", "A"), ("Y", "X", "A")], policies=["X", "Y", "W"])
    with pytest.raises(ArenaError, match="no pairs for W"):
        scoring.fit_ranking(pairs)


def _run_selected(n_policies: int, n_pairs: int, *, seed: int) -> ArenaPairs:
    names = tuple(f"p{i}" for i in range(n_policies))
    a, b = [], []
    for k in range(n_pairs):
        pairs = ArenaPairs(names, np.array(a, dtype=np.int64), np.array(b, dtype=np.int64),
                           np.ones(len(a), dtype=np.int8))
        x, y = scoring.next_pair(pairs, seed=seed + k)
        a.append(x), b.append(y)
    return ArenaPairs(names, np.array(a), np.array(b), np.ones(len(a), dtype=np.int8))


def test_next_pair_balances_who_meets_whom_and_who_runs_first():
    pairs = _run_selected(5, 20, seed=0)  # 10 unordered pairs, each twice
    met = scoring.meetings(pairs)
    assert set(met[np.triu_indices(5, 1)]) == {2}
    first = scoring.first_counts(pairs)
    assert (first[np.triu_indices(5, 1)] == 1).all() and (first.T[np.triu_indices(5, 1)] == 1).all()


def test_the_uncertain_choice_picks_the_closest_pair():
    pairs = scoring.simulate_pairs(np.array([-2.0, 0.0, 0.1, 2.0]), n_pairs=2000, seed=1, tie=0.3)
    fit = scoring.fit_ranking(pairs)
    assert sorted(scoring.next_pair(pairs, seed=0, ranking=fit, uncertain=True)) == [1, 2]


def test_win_rates_count_a_tie_as_half():
    pairs = scoring.arena_pairs([("X", "Y", "A"), ("Y", "X", "tie"), ("Y", "X", "A")])
    rates = scoring.win_rates(pairs)
    assert rates[0, 1] == pytest.approx(0.5) and rates[1, 0] == pytest.approx(0.5)
    assert np.isnan(rates[0, 0])


def test_planned_pairs_separate_two_policies_about_as_often_as_planned():
    """Plan from a fit, run that many more pairs from the fitted model: separated at ≈ the power."""
    start = scoring.simulate_pairs(np.array([0.0, 0.3]), n_pairs=100, seed=0, tie=0.5)
    fit = scoring.fit_ranking(start)
    plan = scoring.pairs_needed(fit, confidence=0.95, power=0.8)
    assert len(plan) == 1 and not plan[0].separated and plan[0].pairs_needed > 100
    separated = 0
    for rep in range(40):
        more = scoring.simulate_pairs(fit.ability, n_pairs=plan[0].pairs_needed, seed=1000 + rep, tie=fit.tie,
                                      policies=start.policies)
        both = ArenaPairs(start.policies, np.r_[start.a, more.a], np.r_[start.b, more.b],
                          np.r_[start.outcome, more.outcome])
        separated += scoring.pairs_needed(scoring.fit_ranking(both))[0].separated
    assert 0.65 <= separated / 40 <= 0.95
    stricter = scoring.pairs_needed(fit, confidence=0.99, power=0.8)
    assert stricter[0].pairs_needed > plan[0].pairs_needed


def test_well_separated_ranks_need_no_more_pairs():
    pairs = scoring.simulate_pairs(np.array([-2.0, 0.0, 2.0]), n_pairs=3000, seed=4, tie=0.3)
    plan = scoring.pairs_needed(scoring.fit_ranking(pairs))
    assert [s.separated for s in plan] == [True, True]
    assert [s.pairs_needed for s in plan] == [0, 0]


def test_kendall_tau_between_two_rankings():
    assert scoring.kendall_tau([1, 2, 3], [1, 3, 2]) == pytest.approx(1 / 3)
    assert scoring.kendall_tau([1, 2, 3], [5, 5, 5]) is None


def test_task_aware_intervals_are_seeded_hold_the_fit_and_narrow_with_more_pairs():
    truth = np.linspace(-1.5, 1.5, 5)
    few, _ = scoring.simulate_task_arena(truth, difficulty=np.array([-1.0, 1.0]), n_tasks=4, n_pairs=300, seed=2)
    many, _ = scoring.simulate_task_arena(truth, difficulty=np.array([-1.0, 1.0]), n_tasks=4, n_pairs=2400, seed=2)
    one = scoring.task_aware_ranking(few, buckets=2, seed=3, penalty=4.0, resamples=300)
    two = scoring.task_aware_ranking(few, buckets=2, seed=3, penalty=4.0, resamples=300)
    other = scoring.task_aware_ranking(few, buckets=2, seed=4, penalty=4.0, resamples=300)
    np.testing.assert_array_equal(one.ability_ci, two.ability_ci)
    assert not np.array_equal(one.ability_ci, other.ability_ci)
    lo, hi = one.ability_ci.T
    assert np.all((lo < one.fit.ability) & (one.fit.ability < hi))
    assert all(lo <= r <= hi for r, (lo, hi) in zip(one.fit.rank, one.rank_ci, strict=True))
    wide = np.ptp(one.ability_ci, axis=1).mean()
    narrow = np.ptp(scoring.task_aware_ranking(many, buckets=2, seed=3, penalty=4.0, resamples=300).ability_ci,
                    axis=1).mean()
    # the offsets' share (sd 1/sqrt(penalty * buckets) = 0.35) stays however many pairs are run
    assert 2 * 1.96 * 0.35 * 0.9 < narrow < 0.9 * wide
    width = {n: np.ptp(scoring.task_aware_ranking(p, buckets=2, seed=3, penalty=1e4, resamples=300).ability_ci,
                       axis=1).mean() for n, p in (("few", few), ("many", many))}
    assert width["many"] < 0.6 * width["few"]  # offsets pinned at 0: 8 times the pairs, about a third of the width
    rows = one.rows()
    assert [r["policy"] for r in rows][0] == "policy 5" and sum(r["pairs"] for r in rows) == 600
    buckets = one.buckets()
    assert [b["bucket"] for b in buckets] == [1, 2] and buckets[0]["difficulty"] < buckets[1]["difficulty"]
    assert sorted(t for b in buckets for t in b["tasks"]) == sorted(few.tasks)
