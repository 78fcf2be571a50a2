"""The blind rule and the ownership of work, as a grader, a viewer and a researcher meet them.
(Every route is walked in ``test_blind_every_route.py``; these are the rule's own promises.)"""

from __future__ import annotations

import csv
import io

API = "/api/v1"
CSV = {"Content-Type": "text/csv"}
HEADER = "task,policy,trial,stage,score,intervention,grader,notes\n"


def _blind(client, researcher, policy="ACT", task="cap_twist"):
    r = client.post(f"{API}/campaigns", headers=researcher,
                    json={"task": task, "policy": policy, "blind": True})
    assert r.status_code == 201, r.text
    return r.json()


def _trial(client, who, campaign_id, *scores, **extra):
    r = client.post(f"{API}/trials", headers=who, json={
        "campaign_id": campaign_id, "scores": [{"score": s} for s in scores], **extra})
    assert r.status_code == 201, r.text
    return r.json()


def test_a_blind_campaign_has_a_neutral_name_and_a_code(client, researcher, grader, viewer,
                                                        rubric):
    ck = client.post(f"{API}/checkpoints", headers=researcher, json={
        "policy_id": next(p["id"] for p in client.get(f"{API}/policies?limit=100",
                                                      headers=researcher).json()["items"]
                          if p["name"] == "ACT"), "name": "act-50", "sha256": "c" * 64}).json()
    camp = client.post(f"{API}/campaigns", headers=researcher, json={
        "task": "cap_twist", "policy": "ACT", "blind": True, "checkpoint_id": ck["id"]}).json()
    assert camp["name"] == "Blind campaign on Cap Twist" and camp["policy"] == "ACT"
    for who in (grader, viewer):
        seen = client.get(f"{API}/campaigns/{camp['id']}", headers=who).json()
        assert seen["policy"] is None and seen["checkpoint_id"] is None
        assert seen["name"] == f"Blind campaign: Policy {camp['code']} on Cap Twist"


def test_freezing_reveals_and_the_history_says_when(client, researcher, grader, rubric):
    camp = _blind(client, researcher)
    _trial(client, grader, camp["id"], 3, 2)
    history = client.get(f"{API}/campaigns/{camp['id']}/history", headers=grader)
    assert history.status_code == 403
    assert client.get(f"{API}/tasks/cap_twist/leaderboard", headers=grader).status_code == 403
    r = client.patch(f"{API}/campaigns/{camp['id']}", headers=researcher,
                     json={"version": 1, "status": "frozen", "reason": "ten trials done"})
    assert r.status_code == 200
    assert client.get(f"{API}/campaigns/{camp['id']}", headers=grader).json()["policy"] == "ACT"
    history = client.get(f"{API}/campaigns/{camp['id']}/history", headers=grader).json()
    reveal = history[-1]
    assert reveal["action"] == "reveal" and reveal["changes"]["policy"] == "ACT"
    assert reveal["reason"] == "ten trials done"
    board = client.get(f"{API}/tasks/cap_twist/leaderboard", headers=grader).json()
    assert [(r["policy"], r["n"]) for r in board["rows"]] == [("ACT", 1)]


def test_tables_leave_out_a_withheld_task_and_keep_the_others(client, researcher, grader, rubric):
    peg = client.post(f"{API}/campaigns", headers=researcher,
                      json={"task": "peg_insertion", "policy": "DP"}).json()
    _trial(client, grader, peg["id"], 3, 3)
    _trial(client, grader, _blind(client, researcher)["id"], 3, 3)
    matrix = client.get(f"{API}/tables/success-matrix?format=json", headers=grader).json()
    assert {r["task"] for r in matrix["rows"]} == {"peg_insertion"}
    full = client.get(f"{API}/tables/success-matrix?format=json", headers=researcher).json()
    assert {r["task"] for r in full["rows"]} == {"peg_insertion", "cap_twist"}
    r = client.get(f"{API}/tables/task-detail?task=cap_twist", headers=grader)
    assert r.status_code == 403 and r.json()["error"]["code"] == "results_withheld"
    export = client.get(f"{API}/exports/trials?task=cap_twist&policy=ACT", headers=grader)
    assert export.text == HEADER


def test_graders_cannot_import_into_a_blind_task(client, researcher, grader, rubric):
    _blind(client, researcher)
    rows = HEADER + "cap_twist,DP,1,1,3,false,,\ncap_twist,DP,1,2,3,false,,\n"
    r = client.post(f"{API}/imports/trials", headers={**grader, **CSV}, content=rows)
    assert r.status_code == 403 and r.json()["error"]["code"] == "blind_import"
    assert "campaign " not in r.json()["error"]["message"].replace("blind campaign", "")
    r = client.post(f"{API}/imports/trials", headers={**researcher, **CSV}, content=rows)
    assert r.status_code == 201


def test_a_grader_imports_only_their_own_trials(client, grader, rubric):
    rows = HEADER + "peg_insertion,DP,1,1,3,false,ana,\npeg_insertion,DP,1,2,3,false,ana,\n"
    r = client.post(f"{API}/imports/trials", headers={**grader, **CSV}, content=rows)
    assert r.status_code == 403 and "'ana'" in r.json()["error"]["message"]
    r = client.post(f"{API}/imports/trials", headers={**grader, **CSV},
                    content=rows.replace("ana", ""))
    assert r.status_code == 201
    me = client.get(f"{API}/auth/me", headers=grader).json()["username"]
    assert {t["grader"] for t in client.get(f"{API}/trials", headers=grader).json()["items"]} \
        == {me}


def test_a_grader_changes_only_trials_they_graded(client, make_user, campaign):
    ana, bo = make_user("grader", "ana"), make_user("grader", "bo")
    trial = _trial(client, ana, campaign["id"], 2, 2)
    url = f"{API}/trials/{trial['id']}"
    r = client.patch(url, headers=bo, json={"version": 1, "notes": "x", "reason": "typo"})
    assert r.status_code == 403 and r.json()["error"]["code"] == "not_your_trial"
    assert client.delete(f"{url}?reason=dup", headers={**bo, "If-Match": '"1"'}).status_code \
        == 403
    r = client.patch(url, headers=ana, json={"version": 1, "notes": "x"})
    assert r.status_code == 422 and r.json()["error"]["code"] == "reason_required"
    assert client.delete(f"{url}?reason=dup", headers=ana).status_code == 428
    r = client.patch(url, headers=ana, json={"version": 1, "grader": "bo", "reason": "mine"})
    assert r.status_code == 403
    assert client.delete(f"{url}?reason=dup", headers={**ana, "If-Match": '"1"'}).status_code \
        == 204


def test_a_grader_records_as_themselves_a_researcher_for_anyone(client, grader, researcher,
                                                               campaign):
    r = client.post(f"{API}/trials", headers=grader, json={
        "campaign_id": campaign["id"], "grader": "someone", "scores": [{"score": 3}] * 2})
    assert r.status_code == 403
    trial = _trial(client, researcher, campaign["id"], 3, 3, grader="ana")
    assert trial["grader"] == "ana"
    created = client.get(f"{API}/trials/{trial['id']}/history", headers=grader).json()[0]
    assert created["action"] == "create" and created["changes"]["grader"] == "ana"
    assert created["actor"].startswith("researcher-")


def test_the_api_takes_the_clis_export_options(client, grader, paper):
    r = client.get(f"{API}/tables/success-matrix?format=latex&ci=true&digits=3"
                   "&caption=Main%20table&highlight=paper", headers=grader)
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/x-latex")
    assert "Main table" in r.text and r"\cellcolor{green!25}" in r.text
    text = client.get(f"{API}/tables/success-matrix?format=csv", headers=grader).text
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#"))
    rows = {r["policy"]: r for r in csv.DictReader(io.StringIO(body))}
    assert (rows["ACT"]["make_hamburger:k"], rows["ACT"]["make_hamburger:n"]) == ("1", "10")
    assert rows["DP"]["make_hamburger:n"] == ""  # no trials: empty, not NaN
