"""Comparing frozen trial sets cell by cell, comparing trial lists, and the snapshot stamp."""

from __future__ import annotations

import json

import pytest

import scoring
from tests.scoring.conftest import csv_text

ROWS = ["peg_insertion,ACT,1,1,3,false", "peg_insertion,ACT,1,2,3,false",
        "peg_insertion,ACT,2,1,3,false", "peg_insertion,ACT,2,2,0,false",
        "cap_twist,DP,1,1,2,false", "cap_twist,DP,1,2,2,true"]


def _trials(bench, rows) -> scoring.TrialSet:
    return scoring.read_trials_csv(csv_text(rows), bench)


def test_one_changed_score_changes_exactly_its_cell_numbers(seed_benchmark):
    old = _trials(seed_benchmark, ROWS)
    new = _trials(seed_benchmark, [r.replace("2,2,0,false", "2,2,3,false") for r in ROWS])
    diff = scoring.compare_numbers(old, new)
    # Peg Insertion weights 1, 2: HNS (9/9 + 3/9) / 2 = 2/3 becomes 1; success 1/2 becomes 2/2.
    got = {r.column: (r.old, r.new) for r in diff.itertuples()}
    assert set(diff["task"]) == {"peg_insertion"} and set(diff["policy"]) == {"ACT"}
    assert got == {"stage 2": (1.5, 3.0), "hns": (pytest.approx(2 / 3), 1.0),
                   "success:success": (0.5, 1.0)}
    assert scoring.compare_numbers(old, old).empty


def test_cells_on_one_side_only_have_none_on_the_other(seed_benchmark):
    old = _trials(seed_benchmark, ROWS[:4])
    new = _trials(seed_benchmark, ROWS)
    diff = scoring.compare_numbers(old, new)
    assert set(diff["task"]) == {"cap_twist"}
    assert diff["old"].isna().all()
    assert dict(zip(diff["column"], diff["new"], strict=True))["interventions"] == 1.0


def test_trial_lists_compare_by_id_and_version():
    old = [{"id": 1, "version": 1, "outcome": "33/00"}, {"id": 2, "version": 1},
           {"id": 3, "version": 2}]
    new = [{"id": 1, "version": 2, "outcome": "30/00"}, {"id": 3, "version": 2},
           {"id": 4, "version": 1}]
    diff = scoring.compare_trials(old, new)
    assert [t["id"] for t in diff["added"]] == [4]
    assert [t["id"] for t in diff["removed"]] == [2]
    assert [(t["id"], t["old_version"], t["new_version"], t["old_outcome"], t["new_outcome"])
            for t in diff["changed"]] == [(1, 1, 2, "33/00", "30/00")]


def test_the_stamp_names_the_snapshot_in_every_format(seed_benchmark):
    trials = _trials(seed_benchmark, ROWS)
    table = scoring.build_table("task-detail", trials, task="peg_insertion")
    stamped = scoring.stamp_snapshot(table, snapshot_id=7, name='camera "ready" -->',
                                     trials_hash="ab" * 32)
    words = f' snapshot=7 name="camera \\"ready\\" --\\u003e" trials=sha256:{"ab" * 32}'
    for fmt, first in (("csv", "# "), ("latex", "% "), ("md", "<!-- ")):
        line = scoring.export(stamped, fmt).splitlines()[0]
        plain = scoring.export(table, fmt).splitlines()[0]
        assert line.startswith(first) and words in line
        assert line.replace(words, "") == plain
    assert json.loads(scoring.export(stamped, "json"))["meta"]["snapshot"]["id"] == 7
    assert "snapshot" not in table.meta
