"""The audit catches each kind of inconsistency in a printed table."""

from __future__ import annotations

from scoring import audit_tables
from scoring._audit import PublishedRow, PublishedTable


def _audit(rows, bm, n=10, task="peg_insertion"):
    return [(f.severity, f.field) for f in
            audit_tables([PublishedTable("t", "task-detail", tuple(rows), task=task, n=n)], bm)]


def test_consistent_row_has_no_findings(seed_benchmark):
    assert _audit([PublishedRow("A", (3.0, 2.7), 0.93, {"success": 1.0})], seed_benchmark) == []


def test_unreachable_mean_with_few_trials(seed_benchmark):
    # With 3 trials the means are k/3: 2.33 or 2.67, which print as 2.3 or 2.7 (2.6 truncated).
    found = _audit([PublishedRow("A", (2.5, 2.0), None, {})], seed_benchmark, n=3)
    assert ("error", "stage 1") in found


def test_hns_that_does_not_follow_from_the_means(seed_benchmark):
    assert ("error", "hns") in _audit([PublishedRow("A", (3.0, 3.0), 0.90, {})], seed_benchmark)


def test_impossible_success_count(seed_benchmark):
    # 10/10 successes need stage 1 = 3 in every trial, so its mean must be 3.0.
    assert ("error", "success:success") in _audit(
        [PublishedRow("A", (2.9, 3.0), None, {"success": 1.0})], seed_benchmark)
    # 0/10 successes with every stage at its maximum is impossible too.
    assert ("error", "success:success") in _audit(
        [PublishedRow("A", (3.0, 3.0), None, {"success": 0.0})], seed_benchmark)
    assert ("error", "success:success") in _audit(
        [PublishedRow("A", (3.0, 3.0), None, {"success": 0.55})], seed_benchmark)


def test_two_tables_disagree(seed_benchmark):
    tables = [
        PublishedTable("main", "success-matrix", (PublishedRow("A", counts={"peg_insertion": 6}),)),
        PublishedTable("detail", "task-detail", (PublishedRow("A", (3.0, 2.0), None, {"success": 0.7}),),
                       task="peg_insertion"),
    ]
    found = audit_tables(tables, seed_benchmark)
    assert [(f.table, f.field, f.severity) for f in found] == [
        ("detail", "peg_insertion:success", "error")]
