"""The comparison rule ("best", "not shown worse", equivalence) and the inputs that used to mislead."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import scoring
from scoring import ComparisonRule, ScoringError, success_matrix


def _cell(table, task, policy):
    return next(c for c in table.cells if c.task == task and c.policy == policy)


def test_a_verdict_does_not_depend_on_the_other_columns(paper_trials):
    five = success_matrix(paper_trials)
    one = success_matrix(paper_trials, tasks=["peg_insertion"])
    for policy in ("ACT", "HATO"):
        a, b = _cell(five, "peg_insertion", policy), _cell(one, "peg_insertion", policy)
        assert a.extra["p_adj"] == pytest.approx(b.extra["p_adj"])
        assert a.extra["not_shown_worse"] is b.extra["not_shown_worse"] is False
    wide = success_matrix(paper_trials, rule=ComparisonRule(family="table"))
    assert _cell(wide, "peg_insertion", "ACT").extra["p_adj"] > _cell(five, "peg_insertion",
                                                                      "ACT").extra["p_adj"]
    assert "Holm-adjusted over the comparisons of each task" in five.meta["comparison"]
    rule = five.meta["comparison_rule"]
    assert rule["family"] == "task" and rule["sidedness"].startswith("one-sided")
    assert rule["flag"] == "not_shown_worse" and "Boschloo" in rule["test"]


def _with_one_lucky_trial(paper_trials) -> scoring.TrialSet:
    frame = paper_trials.to_frame()
    dp = frame[(frame.policy == "DP") & (frame.task == "peg_insertion")]
    keep = frame.drop(dp.index)
    lucky = dp[dp.trial == dp.trial.min()].assign(score=3)
    return scoring.TrialSet.from_frame(pd.concat([keep, lucky]), paper_trials.benchmark)


def test_one_lucky_trial_is_not_the_best(paper_trials):
    table = success_matrix(_with_one_lucky_trial(paper_trials), tasks=["peg_insertion"])
    dp, ours = _cell(table, "peg_insertion", "DP"), _cell(table, "peg_insertion", "ViTacFormer")
    assert dp.n == 1 and dp.success["success"].rate == 1.0
    assert not dp.extra["best"] and ours.extra["best"]
    assert dp.extra["not_shown_worse"]  # one trial shows nothing either way
    act = _cell(table, "peg_insertion", "ACT")
    assert act.extra["not_shown_worse"] is False  # 4/10 against 10/10, one-sided
    md = scoring.export(table, "md")
    assert "**10/10" in md and "**1/1" not in md


def test_no_best_when_no_cell_has_enough_trials(paper_trials):
    table = success_matrix(paper_trials, tasks=["peg_insertion"], rule=ComparisonRule(min_n=20))
    assert not any(c.extra["best"] for c in table.cells)
    assert all(c.extra["not_shown_worse"] is None for c in table.cells)
    assert "no cell has enough trials to be best in: peg_insertion" in table.meta["comparison"]


def test_equivalence_is_a_separate_statement(paper_trials):
    table = success_matrix(paper_trials, rule=ComparisonRule(equivalence_margin=0.2))
    flags = [c.extra["equivalent_to_best"] for c in table.cells if c.extra["p_value"] is not None]
    assert flags and not any(flags)  # ten trials per arm cannot show equivalence within 0.2
    assert any(c.extra["not_shown_worse"] for c in table.cells if not c.extra["best"])
    assert "TOST" in table.meta["comparison"]
    with pytest.raises(ScoringError, match="family"):
        ComparisonRule(family="everything")


def test_one_trial_has_no_standard_deviation(paper_trials):
    cells = scoring.summarize(_with_one_lucky_trial(paper_trials), tasks=["peg_insertion"])
    dp = next(c for c in cells if c.policy == "DP")
    assert np.isnan(dp.hns_std) and all(np.isnan(s) for s in dp.stage_stds)
    assert dp.hns_ci_high - dp.hns_ci_low > 0.5  # honest: one trial says little


def test_ablation_with_a_one_trial_arm_runs(tmp_path, paper_trials):
    frame = paper_trials.to_frame()
    arm = (frame.policy == "ViTacFormer w/o CrossAttention") & (frame.task == "peg_insertion")
    frame = frame[~arm | (frame.trial == frame[arm].trial.min())]
    path = tmp_path / "trials.csv"
    path.write_text(scoring.TrialSet.from_frame(frame, paper_trials.benchmark).to_csv())
    out = subprocess.run([sys.executable, "-m", "app", "table", "ablation", "--trials", str(path),
                          "--ci"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "Peg Insertion: ViTacFormer w/o CrossAttention | 1/1" in out.stdout.replace("  ", " ")
