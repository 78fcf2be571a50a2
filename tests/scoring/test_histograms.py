"""Outcome counts: a frame of distinct outcomes with a ``count`` column gives the tables the
trials themselves give (property tests), and bad counts are refused."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import scoring
from scoring import Criterion, Stage, Task, TrialDataError


def outcome_counts(frame: pd.DataFrame) -> pd.DataFrame:
    """Collapse trials to one row per distinct outcome of each (task, policy), with its count."""
    parts = [_task_counts(f) for _, f in frame.groupby("task", sort=False)]
    out = pd.concat(parts, ignore_index=True)
    out["trial"] = out.groupby(["task", "policy"]).cumcount() // out.groupby(["task"]).stage.transform(
        "max") + 1
    return out


def _task_counts(frame: pd.DataFrame) -> pd.DataFrame:
    k = frame.stage.max()
    wide = frame.pivot_table(index=["task", "policy", "trial"], columns="stage",
                             values=["score", "intervention"], aggfunc="first")
    wide.columns = [f"{a}{b}" for a, b in wide.columns]
    keys = [f"score{i}" for i in range(1, k + 1)] + [f"intervention{i}" for i in range(1, k + 1)]
    grouped = wide.reset_index().groupby(["task", "policy", *keys]).size().reset_index(name="count")
    grouped["trial"] = np.arange(1, len(grouped) + 1)
    rows = [{"task": r.task, "policy": r.policy, "trial": r.trial, "stage": i,
             "score": getattr(r, f"score{i}"), "intervention": bool(getattr(r, f"intervention{i}")),
             "count": r.count} for r in grouped.itertuples() for i in range(1, k + 1)]
    return pd.DataFrame(rows)


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return (a is None and b is None) or (math.isnan(a) and math.isnan(b)) or a == pytest.approx(
            b, abs=1e-12)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def assert_same_cells(by_trial, by_count):
    for a, b in zip(by_trial, by_count, strict=True):
        da, db = a.to_dict(), b.to_dict()
        da["hns_values"], db["hns_values"] = sorted(da["hns_values"]), sorted(db["hns_values"])
        assert _same(da, db), (a.task, a.policy)


@st.composite
def benchmark_and_trials(draw):
    w = draw(st.lists(st.integers(1, 3), min_size=1, max_size=3))
    stages = tuple(Stage(f"s{i}", float(x), ("0", "1", "2", "3")) for i, x in enumerate(w))
    mins = tuple(draw(st.lists(st.integers(0, 3), min_size=len(w), max_size=len(w))))
    task = Task("t", "T", "short", stages, (Criterion("success", mins),
                                             Criterion("strict", mins, no_intervention=True)))
    rows = []
    for policy in ("A", "B", "C")[: draw(st.integers(1, 3))]:
        for trial in range(1, draw(st.integers(1, 12)) + 1):
            for j in range(len(w)):
                rows.append({"task": "t", "policy": policy, "trial": trial, "stage": j + 1,
                             "score": draw(st.integers(2, 3)) if policy == "A" else draw(
                                 st.integers(0, 3)),
                             "intervention": draw(st.booleans())})
    return scoring.Benchmark("b", "B", (task,)), pd.DataFrame(rows)


@settings(max_examples=25, deadline=None)
@given(benchmark_and_trials())
def test_counts_and_trials_give_the_same_summaries_and_tests(case):
    bm, frame = case
    by_trial = scoring.TrialSet.from_frame(frame, bm)
    by_count = scoring.TrialSet.from_frame(outcome_counts(frame), bm)
    assert len(by_trial) == len(by_count)
    assert_same_cells(scoring.summarize(by_trial), scoring.summarize(by_count))
    a = scoring.leaderboard(by_trial, task="t", rule=scoring.ComparisonRule(min_n=1))
    b = scoring.leaderboard(by_count, task="t", rule=scoring.ComparisonRule(min_n=1))
    assert_same_cells(a.cells, b.cells)


def test_all_four_tables_from_counts_match_the_paper_trials(paper_trials):
    counts = scoring.TrialSet.from_frame(outcome_counts(paper_trials.to_frame()),
                                         paper_trials.benchmark)
    assert len(counts.to_frame()) < len(paper_trials.to_frame())
    for name, opts in (("success-matrix", {}), ("task-detail", {"task": "cap_twist"}),
                       ("long-horizon", {}), ("ablation", {})):
        a = scoring.build_table(name, paper_trials, **opts)
        b = scoring.build_table(name, counts, **opts)
        assert_same_cells(a.cells, b.cells)
        assert scoring.export(a, "md").split("\n", 1)[1] == scoring.export(b, "md").split("\n", 1)[1]


def test_bad_counts_are_refused(paper_trials):
    frame = outcome_counts(paper_trials.to_frame())
    bad = frame.copy()
    bad.loc[0, "count"] = 0
    with pytest.raises(TrialDataError, match="not a trial count"):
        scoring.TrialSet.from_frame(bad, paper_trials.benchmark)
    bad = frame.copy()
    bad.loc[0, "count"] = bad.loc[0, "count"] + 1  # stage 1 differs from stage 2 of that trial
    with pytest.raises(TrialDataError, match="same count"):
        scoring.TrialSet.from_frame(bad, paper_trials.benchmark)
