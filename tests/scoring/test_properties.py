"""Property tests: vectorised HNS and criteria agree with the one-trial definitions."""

from __future__ import annotations

import pandas as pd
from hypothesis import given, settings
from hypothesis import strategies as st

import scoring
from scoring import Criterion, Stage, Task

weights = st.lists(st.integers(1, 5), min_size=1, max_size=6)


@st.composite
def task_and_trials(draw):
    w = draw(weights)
    k = len(w)
    stages = tuple(Stage(f"s{i}", float(x), ("0", "1", "2", "3")) for i, x in enumerate(w))
    mins = tuple(draw(st.lists(st.integers(0, 3), min_size=k, max_size=k)))
    crits = (Criterion("success", mins), Criterion("strict", mins, no_intervention=True))
    task = Task("t", "T", "short", stages, crits)
    n = draw(st.integers(1, 12))
    scores = draw(st.lists(st.lists(st.integers(0, 3), min_size=k, max_size=k), min_size=n, max_size=n))
    iv = draw(st.lists(st.lists(st.booleans(), min_size=k, max_size=k), min_size=n, max_size=n))
    return task, scores, iv


@settings(max_examples=150, deadline=None)
@given(task_and_trials())
def test_vectorised_results_match_single_trial_definitions(case):
    task, scores, iv = case
    bm = scoring.Benchmark("b", "B", (task,))
    rows = [{"task": "t", "policy": "P", "trial": i + 1, "stage": j + 1, "score": s,
             "intervention": iv[i][j]} for i, trial in enumerate(scores) for j, s in enumerate(trial)]
    block = scoring.TrialSet.from_frame(pd.DataFrame(rows), bm).block("t")
    for i, trial in enumerate(scores):
        h = task.hns(trial)
        assert 0.0 <= h <= 1.0
        assert abs(block.hns[i] - h) < 1e-12
        for c in task.criteria:
            assert bool(block.success(c.name)[i]) == c.passes(trial, iv[i])
    (cell,) = scoring.summarize(scoring.TrialSet.from_frame(pd.DataFrame(rows), bm), intervals=False)
    assert abs(cell.hns - sum(task.hns(t) for t in scores) / len(scores)) < 1e-12
    assert cell.success["strict"].k <= cell.success["success"].k


@given(weights, st.data())
def test_hns_is_monotone_and_bounded(w, data):
    stages = tuple(Stage(f"s{i}", float(x), ("0", "1", "2", "3")) for i, x in enumerate(w))
    task = Task("t", "T", "short", stages, (Criterion("c", (0,) * len(w)),))
    scores = data.draw(st.lists(st.integers(0, 2), min_size=len(w), max_size=len(w)))
    j = data.draw(st.integers(0, len(w) - 1))
    better = list(scores)
    better[j] += 1
    assert task.hns(better) > task.hns(scores)
    assert task.hns([3] * len(w)) == 1.0 and task.hns([0] * len(w)) == 0.0
