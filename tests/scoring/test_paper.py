"""Golden tests: the seed paper's tables from the reconstructed trial data, and its audit."""

from __future__ import annotations

import math

import pytest

import scoring
from scoring import build_table, load_paper_tables

PRINTED = {t.id: t for t in load_paper_tables()}
TASK_TABLES = [t for t in PRINTED.values() if t.kind in ("task-detail", "long-horizon")]
# The only printed number that no trial data can reproduce (see test_audit_of_the_paper).
IRREPRODUCIBLE = {("tab:book-flip-results", "DP")}


def _two_digits(x: float, truncate: bool) -> float:
    return math.trunc(round(x * 100, 9)) / 100 if truncate else round(x + 1e-12, 2)


@pytest.mark.parametrize("printed", TASK_TABLES, ids=lambda t: t.id)
def test_every_stage_mean_hns_and_success_rate(paper_trials, printed):
    name = printed.kind
    table = build_table(name, paper_trials, task=printed.task, intervals=False)
    rows = {r["policy"]: r for r in table.rows}
    assert set(rows) == {r.policy for r in printed.rows}
    for want in printed.rows:
        got = rows[want.policy]
        assert got["n"] == printed.n
        assert [round(m, 1) for m in got["stage_means"]] == list(want.stage_means), want.policy
        for crit, rate in want.success_rates.items():
            assert got["success"][crit]["k"] == round(rate * printed.n), (want.policy, crit)
        if (printed.id, want.policy) in IRREPRODUCIBLE:
            assert want.hns not in {_two_digits(got["hns"], t) for t in (False, True)}
        else:
            assert want.hns in {_two_digits(got["hns"], t) for t in (False, True)}, want.policy


def test_main_success_table(paper_trials):
    printed = PRINTED["success_four"]
    tasks = sorted({t for r in printed.rows for t in r.counts})
    table = build_table("success-matrix", paper_trials, tasks=tasks, intervals=False)
    cells = {(r["task"], r["policy"]): r for r in table.rows}
    for row in printed.rows:
        for task, k in row.counts.items():
            assert cells[(task, row.policy)]["success"]["success"]["k"] == k
            assert cells[(task, row.policy)]["n"] == 10
    best = {r["task"] for r in table.rows if r["policy"] == "ViTacFormer" and r["best"]}
    assert best == set(tasks)  # the paper highlights "Ours" in every column


def test_long_horizon_success_and_strict(paper_trials):
    table = build_table("long-horizon", paper_trials, task="make_hamburger")
    rates = {r["policy"]: (r["success"]["success"]["rate"], r["success"]["strict"]["rate"])
             for r in table.rows}
    assert rates == {"ACT": (0.1, 0.0), "ACT w/T": (0.4, 0.1), "ViTacFormer": (0.8, 0.7)}


def test_audit_of_the_paper(seed_benchmark):
    findings = scoring.audit_tables(load_paper_tables(), seed_benchmark)
    errors = [(f.table, f.policy, f.field) for f in findings if f.severity == "error"]
    assert errors == [("tab:book-flip-results", "DP", "hns")]
    (err,) = [f for f in findings if f.severity == "error"]
    assert err.implied == pytest.approx(1 / 3) and err.printed == 0.35
    truncated = {(f.table, f.policy) for f in findings if f.field == "hns" and f.severity == "note"}
    assert ("success_long", "ACT") in truncated and ("tab:peg-insertion-results", "DP") in truncated
    strict_notes = {f.policy for f in findings if f.field == "success:strict"}
    assert strict_notes == {"ACT", "ACT w/T", "ViTacFormer"}
