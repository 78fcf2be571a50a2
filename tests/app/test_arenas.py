"""Arenas over the API: open, draw, record whole pairs, edit with history, reveal, rank."""

from __future__ import annotations

import pytest
from sqlmodel import func, select

from app.models import ArenaPair, ArenaTrial

API = "/api/v1"
POOL = ["ViTacFormer", "ACT", "DP"]


def _join(client, researcher: dict, headers: dict, site: str) -> None:
    """Put the user behind ``headers`` in ``site`` (their pairs then carry it)."""
    me = client.get(f"{API}/auth/me", headers=headers).json()["username"]
    r = client.post(f"{API}/sites/members", headers=researcher, json={"site": site, "username": me})
    assert r.status_code == 201, r.text


@pytest.fixture
def arena(client, rubric, researcher, grader) -> dict:
    _join(client, researcher, grader, "lab-a")
    r = client.post(f"{API}/arenas", headers=researcher, json={
        "name": "Touch arena", "policies": POOL, "tasks": ["peg_insertion"],
        "open_tasks": ["put the red cup on the plate"], "seed": 11})
    assert r.status_code == 201, r.text
    return r.json()


def _run(client, arena_id: int, headers: dict, *, task: str = "peg_insertion", preference: str = "A") -> dict:
    draw = client.post(f"{API}/arenas/{arena_id}/draws", headers=headers).json()
    trial = {"scores": [3, 2]} if task == "peg_insertion" else {"progress": 40}
    r = client.post(f"{API}/arenas/{arena_id}/pairs", headers=headers, json={
        "draw_id": draw["id"], "task": task, "a": trial, "b": trial, "preference": preference,
        "reason": "A grasped on the first try", "initial_condition": "peg left", "station": "rig 1"})
    assert r.status_code == 201, r.text
    return r.json()


def test_a_grader_sees_only_a_and_b_until_the_reveal(client, arena, grader, researcher):
    draw = client.post(f"{API}/arenas/{arena['id']}/draws", headers=grader).json()
    assert (draw["a"], draw["b"]) == ("A", "B")
    pair = _run(client, arena["id"], grader)
    assert (pair["a"], pair["b"]) == ("A", "B")
    seen = client.get(f"{API}/arenas/{arena['id']}", headers=grader).json()
    assert seen["policies"] is None and seen["n_policies"] == 3
    for path in (f"/arenas/{arena['id']}", f"/arenas/{arena['id']}/pairs", f"/arenas/pairs/{pair['id']}",
                 f"/arenas/pairs/{pair['id']}/history", "/arenas"):
        text = client.get(API + path, headers=grader).text
        assert not any(p in text for p in POOL), (path, text)
    r = client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader)
    assert r.status_code == 403 and r.json()["error"]["code"] == "results_withheld"
    full = client.get(f"{API}/arenas/pairs/{pair['id']}", headers=researcher).json()
    assert {full["a"], full["b"]} <= set(POOL)
    assert client.post(f"{API}/arenas/{arena['id']}/reveal", headers=grader).status_code == 403
    assert client.post(f"{API}/arenas/{arena['id']}/reveal", headers=researcher).status_code == 200
    after = client.get(f"{API}/arenas/pairs/{pair['id']}", headers=grader).json()
    assert (after["a"], after["b"]) == (full["a"], full["b"])


def test_a_pair_is_stored_whole_or_not_at_all(client, arena, grader, db):
    draw = client.post(f"{API}/arenas/{arena['id']}/draws", headers=grader).json()
    bad = client.post(f"{API}/arenas/{arena['id']}/pairs", headers=grader, json={
        "draw_id": draw["id"], "task": "peg_insertion", "a": {"scores": [3, 2]}, "b": {"scores": [3, 2, 1]},
        "preference": "A"})
    assert bad.status_code == 422 and "2 stages" in bad.json()["error"]["message"]
    assert db.exec(select(func.count()).select_from(ArenaPair)).one() == 0
    assert db.exec(select(func.count()).select_from(ArenaTrial)).one() == 0
    ok = client.post(f"{API}/arenas/{arena['id']}/pairs", headers=grader, json={
        "draw_id": draw["id"], "task": "peg_insertion", "a": {"scores": [3, 2]}, "b": {"scores": [1, 0]},
        "preference": "A"}).json()
    assert ok["trials"]["A"]["hns"] == pytest.approx((1 * 3 + 2 * 2) / 9)
    again = client.post(f"{API}/arenas/{arena['id']}/pairs", headers=grader, json={
        "draw_id": draw["id"], "task": "peg_insertion", "a": {"scores": [3, 2]}, "b": {"scores": [1, 0]},
        "preference": "A"})
    assert again.status_code == 409 and "already recorded" in again.json()["error"]["message"]


def test_open_tasks_take_progress_and_rubric_tasks_take_scores(client, arena, grader):
    draw = client.post(f"{API}/arenas/{arena['id']}/draws", headers=grader).json()
    r = client.post(f"{API}/arenas/{arena['id']}/pairs", headers=grader, json={
        "draw_id": draw["id"], "task": "fold the towel twice", "a": {"scores": [3, 3]}, "b": {"progress": 10},
        "preference": "B"})
    assert r.status_code == 422 and "open task" in r.json()["error"]["message"]
    pair = _run(client, arena["id"], grader, task="fold the towel twice", preference="tie")
    assert pair["trials"]["A"]["progress"] == 40 and pair["task"] == "fold the towel twice"
    assert "fold the towel twice" in client.get(f"{API}/arenas/{arena['id']}", headers=grader).json()["tasks"]


def test_edits_need_the_version_and_a_reason_and_go_to_the_history(client, arena, grader, make_user,
                                                                    researcher):
    pair = _run(client, arena["id"], grader)
    assert pair["site"] == "lab-a"  # the recorder's site
    other = make_user("grader")
    _join(client, researcher, other, "lab-a")
    r = client.patch(f"{API}/arenas/pairs/{pair['id']}", headers=other, json={
        "version": 1, "reason_for_change": "typo", "preference": "B"})
    assert r.status_code == 403
    r = client.patch(f"{API}/arenas/pairs/{pair['id']}", headers=grader, json={
        "version": 1, "reason_for_change": "I swapped them", "preference": "B", "a": {"scores": [1, 1]}})
    assert r.status_code == 200 and r.json()["version"] == 2 and r.json()["preference"] == "B"
    stale = client.patch(f"{API}/arenas/pairs/{pair['id']}", headers=grader, json={
        "version": 1, "reason_for_change": "again", "preference": "A"})
    assert stale.status_code == 409
    history = client.get(f"{API}/arenas/pairs/{pair['id']}/history", headers=grader).json()
    assert [h["action"] for h in history] == ["create", "update"]
    assert history[1]["reason"] == "I swapped them"
    assert history[1]["changes"]["preference"] == {"old": "A", "new": "B"}
    assert history[1]["changes"]["trial A"]["old"]["scores"] == [3, 2]


def test_draws_balance_the_pool_and_the_ranking_comes_after_the_reveal(client, arena, grader, researcher):
    prefs = ["A", "B", "tie"]
    pairs = [_run(client, arena["id"], grader, preference=prefs[k % 3]) for k in range(12)]
    seen = [client.get(f"{API}/arenas/pairs/{p['id']}", headers=researcher).json() for p in pairs]
    met = {}
    for p in seen:
        key = frozenset((p["a"], p["b"]))
        met[key] = met.get(key, 0) + 1
    assert sorted(met.values()) == [4, 4, 4]
    firsts = {(p["a"], p["b"]) for p in seen}
    assert len(firsts) == 6  # both orders of every pair of policies
    client.post(f"{API}/arenas/{arena['id']}/reveal", headers=researcher)
    board = client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader).json()
    assert board["ready"], board
    assert sorted(r["policy"] for r in board["rows"]) == sorted(POOL)
    assert sum(r["pairs"] for r in board["rows"]) == 24
    assert all(r["ability_ci"][0] <= r["ability"] <= r["ability_ci"][1] for r in board["rows"])
    assert board["meetings"][0][0] == 0 and sum(map(sum, board["meetings"])) == 24
    assert [r["trials"] for r in board["hns"]["rows"]] == [8, 8, 8]
    cut = client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader, params={"site": "elsewhere"}).json()
    assert cut["n_pairs"] == 0 and not cut["ready"]


def test_only_researchers_open_arenas_and_bad_pools_are_named(client, rubric, researcher, grader):
    body = {"name": "x", "policies": ["ACT", "DP"], "tasks": ["peg_insertion"]}
    assert client.post(f"{API}/arenas", headers=grader, json=body).status_code == 403
    r = client.post(f"{API}/arenas", headers=researcher, json={**body, "policies": ["ACT", "Nobody"]})
    assert r.status_code == 404 and "Nobody" in r.json()["error"]["message"]
    r = client.post(f"{API}/arenas", headers=researcher, json={**body, "tasks": []})
    assert r.status_code == 422 and "at least one task" in r.json()["error"]["message"]


def test_the_leaderboard_downloads_as_csv_and_latex_after_the_reveal(client, arena, grader, researcher):
    for k in range(9):
        _run(client, arena["id"], grader, preference=["A", "B", "tie"][k % 3])
    assert client.get(f"{API}/arenas/{arena['id']}/ranking.csv", headers=grader).status_code == 403
    client.post(f"{API}/arenas/{arena['id']}/reveal", headers=researcher)
    csv = client.get(f"{API}/arenas/{arena['id']}/ranking.csv", headers=grader)
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    lines = csv.text.splitlines()
    assert lines[0].startswith("# Touch arena: Bradley–Terry with ties (Davidson), 9 pairs")
    assert lines[1] == "rank,policy,ability,ability_ci_low,ability_ci_high,rank_ci_low,rank_ci_high,pairs"
    assert sorted(line.split(",")[1] for line in lines[2:]) == sorted(POOL)
    tex = client.get(f"{API}/arenas/{arena['id']}/ranking.tex", headers=grader).text
    assert "\\toprule" in tex and "\\label{tab:arena}" in tex and "ViTacFormer" in tex
    assert client.get(f"{API}/arenas/{arena['id']}/ranking.xls", headers=grader).status_code == 422


def test_the_uncertain_choice_draws_the_pair_the_fit_cannot_call(client, rubric, researcher):
    arena = client.post(f"{API}/arenas", headers=researcher, json={
        "name": "Close call", "policies": POOL, "tasks": ["peg_insertion"], "seed": 4,
        "selection": "uncertain"}).json()
    tied_once, close = False, 0
    for _ in range(9):
        draw = client.post(f"{API}/arenas/{arena['id']}/draws", headers=researcher).json()
        names = {draw["a"], draw["b"]}
        if names == {"ACT", "DP"}:  # they split their pairs: the fit cannot call them
            preference = "A" if draw["a"] == ("ACT", "DP")[close % 2] else "B"
            close += 1
        elif not tied_once:
            preference, tied_once = "tie", True
        else:
            preference = "A" if draw["a"] == "ViTacFormer" else "B"
        assert client.post(f"{API}/arenas/{arena['id']}/pairs", headers=researcher, json={
            "draw_id": draw["id"], "task": "peg_insertion", "a": {"scores": [3, 2]}, "b": {"scores": [3, 2]},
            "preference": preference}).status_code == 201
    drawn = [client.post(f"{API}/arenas/{arena['id']}/draws", headers=researcher).json() for _ in range(3)]
    assert all({d["a"], d["b"]} == {"ACT", "DP"} for d in drawn)


def test_the_task_aware_ranking_with_intervals_beside_davidson(client, arena, grader, researcher):
    prefs = ["A", "B", "tie", "A"]
    for k in range(16):
        _run(client, arena["id"], grader, task="peg_insertion" if k % 2 else "fold the towel", preference=prefs[k % 4])
    assert client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader,
                      params={"fit": "task-aware"}).status_code == 403
    client.post(f"{API}/arenas/{arena['id']}/reveal", headers=researcher)
    board = client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader, params={"fit": "task-aware"}).json()
    assert board["ready"], board
    assert board["model"] == "task-aware" and board["resamples"] == 1000 and board["buckets_fitted"] == 2
    assert sorted(r["policy"] for r in board["rows"]) == sorted(POOL)
    assert all(r["ability_ci"][0] <= r["ability"] <= r["ability_ci"][1] for r in board["rows"])
    assert sum(r["pairs"] for r in board["rows"]) == 32
    assert sorted(t for b in board["buckets"] for t in b["tasks"]) == ["fold the towel", "peg_insertion"]
    plain = client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader).json()
    assert plain["model"] == "davidson" and plain["rows"] != board["rows"]
    csv = client.get(f"{API}/arenas/{arena['id']}/ranking.csv", headers=grader, params={"fit": "task-aware"})
    assert csv.status_code == 200 and "task-aware Bradley–Terry (2 task buckets" in csv.text.splitlines()[0]
    assert "95% intervals from 1000 draws from the observed information" in csv.text.splitlines()[0]
    assert csv.headers["content-disposition"].endswith('ranking-task-aware.csv"')
    page = client.get(f"/arenas/{arena['id']}?fit=task-aware", headers=grader).text
    assert 'id="task-aware-leaderboard"' in page and 'id="task-buckets"' in page
    assert "1000 seeded draws of the abilities" in page and "Newton" not in page
    assert client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader,
                      params={"fit": "elo"}).status_code == 422


def _checkpoint(client, researcher: dict, policy: str, name: str) -> int:
    policies = client.get(f"{API}/policies?limit=100", headers=researcher).json()["items"]
    policy_id = next(p["id"] for p in policies if p["name"] == policy)
    r = client.post(f"{API}/checkpoints", headers=researcher, json={
        "policy_id": policy_id, "name": name, "sha256": "a" * 64})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_checkpoints_join_the_pool_blind_until_the_reveal(client, rubric, researcher, grader):
    early, late = _checkpoint(client, researcher, "ACT", "epoch 10"), _checkpoint(client, researcher, "ACT", "epoch 90")
    r = client.post(f"{API}/arenas", headers=researcher, json={
        "name": "Which one", "policies": ["DP"], "checkpoints": [early, late], "tasks": ["peg_insertion"],
        "seed": 6})
    assert r.status_code == 201, r.text
    arena = r.json()
    assert arena["policies"] == ["DP", "ACT · epoch 10", "ACT · epoch 90"]
    assert arena["checkpoint_ids"] == [None, early, late]
    for k in range(6):
        draw = client.post(f"{API}/arenas/{arena['id']}/draws", headers=grader).json()
        assert (draw["a"], draw["b"]) == ("A", "B")
        assert client.post(f"{API}/arenas/{arena['id']}/pairs", headers=grader, json={
            "draw_id": draw["id"], "task": "peg_insertion", "a": {"scores": [3, 2]}, "b": {"scores": [1, 0]},
            "preference": ["A", "B", "tie"][k % 3]}).status_code == 201
    seen = client.get(f"{API}/arenas/{arena['id']}", headers=grader).json()
    assert seen["policies"] is None and seen["checkpoint_ids"] is None
    for path in (f"/arenas/{arena['id']}", f"/arenas/{arena['id']}/pairs", f"/arenas/{arena['id']}/pairs.csv"):
        text = client.get(API + path, headers=grader).text
        assert "epoch" not in text and "ACT" not in text, path
    assert "epoch" not in client.get(f"/arenas/{arena['id']}", headers=grader).text
    client.post(f"{API}/arenas/{arena['id']}/reveal", headers=researcher)
    board = client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader).json()
    assert sorted(r["policy"] for r in board["rows"]) == ["ACT · epoch 10", "ACT · epoch 90", "DP"]
    assert "ACT · epoch 90" in client.get(f"/arenas/{arena['id']}", headers=grader).text


def test_a_pool_names_real_checkpoints_of_its_benchmark(client, rubric, researcher):
    body = {"name": "x", "policies": ["DP"], "tasks": ["peg_insertion"]}
    r = client.post(f"{API}/arenas", headers=researcher, json={**body, "checkpoints": [999]})
    assert r.status_code == 404 and "checkpoint with id 999" in r.json()["error"]["message"]
    r = client.post(f"{API}/arenas", headers=researcher, json=body)
    assert r.status_code == 422 and "at least two members" in r.json()["error"]["message"]
    ckpt = _checkpoint(client, researcher, "ACT", "final")
    r = client.post(f"{API}/arenas", headers=researcher, json={**body, "checkpoints": [ckpt, ckpt]})
    assert r.status_code == 422 and "named twice" in r.json()["error"]["message"]


def test_the_hns_ranking_counts_success_per_criterion_and_follows_the_cut(client, arena, grader,
                                                                         researcher):
    pairs = []
    for k in range(6):
        draw = client.post(f"{API}/arenas/{arena['id']}/draws", headers=grader).json()
        r = client.post(f"{API}/arenas/{arena['id']}/pairs", headers=grader, json={
            "draw_id": draw["id"], "task": "peg_insertion", "a": {"scores": [3, 3]},
            "b": {"scores": [3, k % 2]}, "preference": "A"})
        assert r.status_code == 201, r.text
        pairs.append(r.json())
    _run(client, arena["id"], grader, task="put the red cup on the plate")
    client.post(f"{API}/arenas/{arena['id']}/reveal", headers=researcher)
    named = [client.get(f"{API}/arenas/pairs/{p['id']}", headers=researcher).json() for p in pairs]
    expected: dict[str, list[int]] = {}
    for p in named:  # Peg Insertion succeeds at [3, ≥2]: every A side, no B side
        expected.setdefault(p["a"], [0, 0])[0] += 1
        expected[p["a"]][1] += 1
        expected.setdefault(p["b"], [0, 0])[1] += 1
    board = client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader).json()
    assert board["hns"]["criteria"] == ["success"]
    got = {r["policy"]: [r["success"]["success"]["successes"], r["success"]["success"]["trials"]]
           for r in board["hns"]["rows"]}
    assert got == expected
    cut = client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader,
                     params={"task": "put the red cup on the plate"}).json()
    assert cut["n_pairs"] == 1 and cut["hns"]["rows"] == []  # an open task has no HNS
    other = client.get(f"{API}/arenas/{arena['id']}/ranking", headers=grader,
                       params={"site": "elsewhere"}).json()
    assert other["hns"]["rows"] == []
