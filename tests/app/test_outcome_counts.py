"""Outcome counts follow every trial write, and results read them (SQLite and PostgreSQL)."""

from __future__ import annotations

import json

import pandas as pd
import pytest

import scoring
from app.services import outcomes, results, seed
from app.services._rubric import scoring_benchmark

API = "/api/v1"


def _scores(*values: int, intervention: bool = False) -> list[dict]:
    return [{"score": v, "intervention": intervention} for v in values]


def _check(db) -> None:
    db.rollback()  # a fresh snapshot
    assert outcomes.differences(db) == []


def test_create_edit_delete_keep_the_counts_exact(client, grader, campaign, db):
    cid = campaign["id"]
    ids = []
    for values in ((3, 2), (3, 2), (1, 0), (3, 3)):
        r = client.post(f"{API}/trials", headers=grader,
                        json={"campaign_id": cid, "scores": _scores(*values)})
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    _check(db)
    assert outcomes.stored(db)[(cid, "32/00")] == 2
    r = client.patch(f"{API}/trials/{ids[0]}", headers=grader,
                     json={"version": 1, "scores": _scores(0, 0, intervention=True),
                           "reason": "regraded"})
    assert r.status_code == 200, r.text
    r = client.patch(f"{API}/trials/{ids[1]}", headers=grader, json={"version": 1, "notes": "x", "reason": "note"})
    assert r.status_code == 200, r.text
    _check(db)
    assert outcomes.stored(db)[(cid, "32/00")] == 1 and outcomes.stored(db)[(cid, "00/11")] == 1
    gone = client.delete(f"{API}/trials/{ids[2]}?reason=aborted%20run",
                         headers={**grader, "If-Match": "1"})
    assert gone.status_code == 204, gone.text
    _check(db)
    assert (cid, "10/00") not in outcomes.stored(db)
    board = client.get(f"{API}/tasks/peg_insertion/leaderboard", headers=grader).json()
    (row,) = board["rows"]
    assert row["n"] == 3 and row["success"]["success"]["k"] == 2


def test_import_counts_and_results_from_counts_equal_results_from_trials(paper, db):
    _check(db)
    bench_id = paper.id
    by_count, _, _ = results.load_trials(db, benchmark_id=bench_id)
    frame = results.trial_frame(db, benchmark_id=bench_id)
    bench, _ = scoring_benchmark(db, benchmark_id=bench_id)
    by_trial = scoring.TrialSet.from_frame(frame, bench)
    assert len(by_count) == len(by_trial) == 350
    assert len(by_count.to_frame()) < len(frame)
    for name in ("success-matrix", "long-horizon", "ablation"):
        a = json.loads(scoring.export(scoring.build_table(name, by_trial), "json"))
        b = json.loads(scoring.export(scoring.build_table(name, by_count), "json"))
        for ra, rb in zip(a["rows"], b["rows"], strict=True):
            ra.pop("hns_values"), rb.pop("hns_values")
            assert _same(ra, rb), ra["policy"]


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float):
        return b == pytest.approx(a, rel=1e-12, abs=1e-12)
    return a == b


def test_rebuild_repairs_and_the_check_finds_drift(paper, db):
    db.execute(outcomes.OutcomeCount.__table__.update().values(n=outcomes.OutcomeCount.n + 1))
    assert len(outcomes.differences(db)) > 0
    outcomes.rebuild(db)
    assert outcomes.differences(db) == []
    db.rollback()


def test_a_second_import_adds_to_the_counts(db, rubric):
    rows = pd.DataFrame([{"task": "peg_insertion", "policy": "ACT", "trial": t, "stage": s,
                          "score": 3, "intervention": False} for t in (1, 2) for s in (1, 2)])
    seed.import_trials(db, csv_text=rows.to_csv(index=False), source="a.csv", actor=None)
    more = rows.assign(trial=rows.trial + 2)
    seed.import_trials(db, csv_text=more.to_csv(index=False), source="b.csv", actor=None)
    _check(db)
    assert sum(outcomes.stored(db).values()) == 4
