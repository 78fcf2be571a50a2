"""Schedules: every block runs each policy once on one initial condition; positions are
counterbalanced; the seed reproduces the schedule."""

from __future__ import annotations

import numpy as np
import pytest

import scoring

CONDITIONS = [f"ic{i}" for i in range(1, 13)]


@pytest.mark.parametrize(("arms", "blocks"), [(2, 10), (3, 9), (4, 12), (5, 10)])
def test_positions_are_balanced_when_blocks_are_a_multiple_of_the_policies(arms, blocks):
    for seed in range(20):
        slots = scoring.draw_schedule(n_arms=arms, n_blocks=blocks, seed=seed,
                                      initial_conditions=[f"c{i}" for i in range(blocks)])
        counts = scoring.position_counts(slots, arms)
        assert (counts == blocks // arms).all(), counts
        for b in range(1, blocks + 1):
            block = [s for s in slots if s.block == b]
            assert sorted(s.arm for s in block) == list(range(arms))
            assert [s.position for s in block] == list(range(1, arms + 1))
            assert {s.initial_condition for s in block} == {f"c{b - 1}"}


def test_left_over_blocks_keep_positions_within_one():
    for seed in range(20):
        slots = scoring.draw_schedule(n_arms=3, n_blocks=7, seed=seed,
                                      initial_conditions=CONDITIONS[:7])
        counts = scoring.position_counts(slots, 3)
        assert counts.max() - counts.min() <= 1 and counts.sum() == 21
    assert "last 1 block(s)" in scoring.counterbalancing(3, 7)
    assert "equally often" in scoring.counterbalancing(2, 10)


def test_the_seed_reproduces_the_schedule_and_orders_are_random():
    one = scoring.draw_schedule(n_arms=2, n_blocks=12, seed=2026, initial_conditions=CONDITIONS)
    assert one == scoring.draw_schedule(n_arms=2, n_blocks=12, seed=2026,
                                        initial_conditions=CONDITIONS)
    orders = {tuple(s.arm for s in scoring.draw_schedule(
        n_arms=2, n_blocks=12, seed=seed, initial_conditions=CONDITIONS)) for seed in range(30)}
    assert len(orders) > 20  # not one fixed alternation


def test_drawn_conditions_use_the_declared_set_evenly():
    pool = ["left", "right", "centre"]
    for seed in range(10):
        slots = scoring.draw_schedule(n_arms=2, n_blocks=7, seed=seed, initial_conditions=pool,
                                      draw=True)
        per_block = [s.initial_condition for s in slots if s.position == 1]
        counts = sorted(per_block.count(c) for c in pool)
        assert counts == [2, 2, 3]
    small = scoring.draw_schedule(n_arms=2, n_blocks=2, seed=1, initial_conditions=CONDITIONS,
                                  draw=True)
    picked = [s.initial_condition for s in small if s.position == 1]
    assert len(set(picked)) == 2 and set(picked) <= set(CONDITIONS)
    firsts = {tuple(s.initial_condition for s in scoring.draw_schedule(
        n_arms=2, n_blocks=6, seed=seed, initial_conditions=pool, draw=True) if s.position == 1)
        for seed in range(20)}
    assert len(firsts) > 5  # the block order of conditions is drawn too


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"n_arms": 1}, "2 to 26 policies"),
    ({"n_blocks": 0}, "1 to 1000 blocks"),
    ({"initial_conditions": ["a", "b"]}, "one initial condition per block"),
    ({"initial_conditions": ["a", " "], "draw": True}, "none of them empty"),
    ({"initial_conditions": ["a", "a"], "draw": True}, "names one condition twice"),
])
def test_bad_schedules_say_why(kwargs, message):
    args = {"n_arms": 2, "n_blocks": 4, "seed": 0, "initial_conditions": list("abcd"), **kwargs}
    with pytest.raises(scoring.ScoringError, match=message):
        scoring.draw_schedule(**args)


def test_position_counts_shape():
    slots = scoring.draw_schedule(n_arms=2, n_blocks=2, seed=0, initial_conditions=["a", "b"])
    assert scoring.position_counts(slots, 2).shape == (2, 2)
    assert np.asarray(scoring.position_counts(slots, 2)).sum() == 4
