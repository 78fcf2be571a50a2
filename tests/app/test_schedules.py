"""Schedules through the API on SQLite and PostgreSQL: drawing, the queue following it,
recording trials for slots, skips and re-runs with who and when, the paired comparison,
the blind rule, and the paired power planner."""

from __future__ import annotations

import pytest

from app.services import outcomes

API = "/api/v1"
SUCCESS = [{"score": 3}, {"score": 3}]
FAIL = [{"score": 3}, {"score": 0}]


def _campaign(client, headers, policy, blind=False, task="peg_insertion"):
    r = client.post(f"{API}/campaigns", headers=headers,
                    json={"task": task, "policy": policy, "blind": blind, "planned_trials": 10})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _schedule(client, headers, ids, n_blocks=4, seed=11, **extra):
    body = {"task": "peg_insertion", "campaign_ids": ids, "n_blocks": n_blocks, "seed": seed,
            "initial_conditions": [f"peg at {i}" for i in range(1, n_blocks + 1)], **extra}
    r = client.post(f"{API}/schedules", headers=headers, json=body)
    assert r.status_code == 201, r.text
    return r.json()


def _record(client, headers, slot, scores):
    r = client.post(f"{API}/trials", headers=headers, json={
        "campaign_id": slot["campaign_id"], "schedule_slot_id": slot["id"], "scores": scores})
    assert r.status_code == 201, r.text
    return r.json()


@pytest.fixture
def two(client, rubric, researcher):
    return [_campaign(client, researcher, "ViTacFormer"), _campaign(client, researcher, "ACT")]


def test_a_schedule_is_balanced_and_reproducible_from_its_seed(client, researcher, two):
    first = _schedule(client, researcher, two, n_blocks=6, seed=42)
    again = _schedule(client, researcher, two, n_blocks=6, seed=42)
    assert first["seed"] == 42 and len(first["slots"]) == 12
    assert "Latin-square" in first["counterbalancing"]
    order = [(s["position"], s["campaign_id"], s["initial_condition"]) for s in first["slots"]]
    assert order == [(s["position"], s["campaign_id"], s["initial_condition"])
                     for s in again["slots"]]
    # Blocks of the second schedule continue after the first one's: they never pair up.
    assert {s["block"] for s in first["slots"]} == set(range(1, 7))
    assert {s["block"] for s in again["slots"]} == set(range(7, 13))
    for block in range(1, 7):
        runs = [s for s in first["slots"] if s["block"] == block]
        assert sorted(s["campaign_id"] for s in runs) == sorted(two)
        assert len({s["initial_condition"] for s in runs}) == 1
    firsts = [s["campaign_id"] for s in first["slots"] if s["position"] == 1]
    assert firsts.count(two[0]) == firsts.count(two[1]) == 3
    assert first["next_slot"] == first["slots"][0]


def test_recording_follows_the_schedule_and_the_comparison_is_paired(client, researcher,
                                                                     grader, two, db):
    sched = _schedule(client, researcher, two, n_blocks=4)
    vtf = two[0]
    for slot in sched["slots"]:
        trial = _record(client, grader, slot, SUCCESS if slot["campaign_id"] == vtf else FAIL)
        assert trial["block"] == slot["block"]
        assert trial["initial_condition"] == slot["initial_condition"]
    done = client.get(f"{API}/schedules/{sched['id']}", headers=grader).json()
    assert {s["status"] for s in done["slots"]} == {"done"} and done["next_slot"] is None
    out = client.get(f"{API}/schedules/{sched['id']}/comparison", headers=researcher).json()
    (cmp,) = out["comparisons"]
    assert cmp["design"] == "paired" and cmp["reason"] == "paired: 4 blocks matched"
    assert cmp["success"]["a_only"] + cmp["success"]["b_only"] == 4
    assert cmp["success"]["p_value"] == pytest.approx(0.125)
    assert cmp["success"]["test"].startswith("exact McNemar")
    assert abs(cmp["hns_diff"]["mean"]) == pytest.approx(2 / 3)
    by_task = client.get(f"{API}/comparisons/paired?task=peg_insertion",
                         headers=researcher).json()
    assert by_task["design"] == "paired" and by_task["comparisons"][0]["n_pairs"] == 4
    db.expire_all()
    assert outcomes.differences(db) == []  # the outcome counts kept up with every slot


def test_a_recorded_slot_cannot_be_recorded_twice(client, researcher, grader, two):
    slot = _schedule(client, researcher, two)["slots"][0]
    _record(client, grader, slot, SUCCESS)
    r = client.post(f"{API}/trials", headers=grader, json={
        "campaign_id": slot["campaign_id"], "schedule_slot_id": slot["id"], "scores": SUCCESS})
    assert r.status_code == 409 and r.json()["error"]["code"] == "slot_not_pending"
    other = next(c for c in two if c != slot["campaign_id"])
    r = client.post(f"{API}/trials", headers=grader, json={
        "campaign_id": other, "schedule_slot_id": slot["id"], "scores": SUCCESS})
    assert r.status_code == 422 and r.json()["error"]["code"] == "wrong_slot"
    trials = client.get(f"{API}/trials?campaign_id={slot['campaign_id']}", headers=grader).json()
    assert trials["total"] == 1  # the refused writes left nothing behind


def test_skip_and_rerun_are_recorded_with_who_when_and_why(client, researcher, grader, two):
    sched = _schedule(client, researcher, two)
    first, second = sched["slots"][0], sched["slots"][1]
    r = client.post(f"{API}/schedules/slots/{first['id']}/skip", headers=grader, json={})
    assert r.status_code == 422  # a reason is required
    r = client.post(f"{API}/schedules/slots/{first['id']}/skip", headers=grader,
                    json={"reason": " "})
    assert r.status_code == 422 and r.json()["error"]["code"] == "reason_required"
    r = client.post(f"{API}/schedules/slots/{first['id']}/skip", headers=grader,
                    json={"reason": "gripper cable loose"})
    assert r.status_code == 200, r.text
    skipped = r.json()
    assert skipped["status"] == "skipped" and skipped["reason"] == "gripper cable loose"
    assert skipped["changed_by"].startswith("grader-") and skipped["changed_at"]
    now = client.get(f"{API}/schedules/{sched['id']}", headers=grader).json()
    assert now["next_slot"]["id"] == second["id"]
    trial = _record(client, grader, second, FAIL)
    r = client.post(f"{API}/schedules/slots/{second['id']}/rerun", headers=grader,
                    json={"reason": "peg dropped by the operator"})
    assert r.status_code == 201, r.text
    again = r.json()
    assert (again["block"], again["position"], again["attempt"]) == (
        second["block"], second["position"], 2)
    assert again["status"] == "pending"
    now = client.get(f"{API}/schedules/{sched['id']}", headers=grader).json()
    assert now["next_slot"]["id"] == again["id"]  # a re-run comes first
    old = next(s for s in now["slots"] if s["id"] == second["id"])
    assert old["status"] == "rerun" and old["trial_id"] == trial["id"]
    assert client.get(f"{API}/trials/{trial['id']}", headers=grader).status_code == 200
    history = client.get(f"{API}/schedules/{sched['id']}/history", headers=grader).json()
    assert [h["action"] for h in history] == ["create", "skip", "record", "rerun"]
    assert history[1]["reason"] == "gripper cable loose"
    r = client.post(f"{API}/schedules/slots/{first['id']}/skip", headers=grader,
                    json={"reason": "again"})
    assert r.status_code == 409


def test_bad_schedules_are_refused_and_nothing_is_written(client, researcher, grader, rubric):
    vtf = _campaign(client, researcher, "ViTacFormer")
    vtf2 = _campaign(client, researcher, "ViTacFormer")
    cap = _campaign(client, researcher, "ACT", task="cap_twist")
    act = _campaign(client, researcher, "ACT")
    cases = [
        ([vtf, vtf2], {}, "invalid_schedule"),  # one campaign per policy
        ([vtf, cap], {}, "invalid_schedule"),  # another task
        ([vtf, act], {"initial_conditions": ["a", "b"]}, "invalid_schedule"),  # 2 for 4 blocks
        ([vtf, act], {"initial_conditions": ["a", "a"], "draw": True}, "invalid_schedule"),
    ]
    for ids, extra, code in cases:
        body = {"task": "peg_insertion", "campaign_ids": ids, "n_blocks": 4,
                "initial_conditions": ["a", "b", "c", "d"], **extra}
        r = client.post(f"{API}/schedules", headers=researcher, json=body)
        assert r.status_code == 422 and r.json()["error"]["code"] == code, (extra, r.text)
    body = {"task": "peg_insertion", "campaign_ids": [vtf, act], "n_blocks": 4,
            "initial_conditions": ["a", "b", "c", "d"]}
    assert client.post(f"{API}/schedules", headers=grader, json=body).status_code == 403
    assert client.get(f"{API}/schedules", headers=researcher).json() == []
    drawn = client.post(f"{API}/schedules", headers=researcher, json={
        **body, "n_blocks": 5, "initial_conditions": ["left", "right"], "draw": True}).json()
    conditions = [s["initial_condition"] for s in drawn["slots"] if s["position"] == 1]
    assert sorted(conditions).count("left") in (2, 3) and set(conditions) == {"left", "right"}


def test_graders_see_a_blind_schedule_by_codes_only(client, researcher, grader, rubric):
    ids = [_campaign(client, researcher, "ViTacFormer", blind=True),
           _campaign(client, researcher, "ACT", blind=True)]
    sched = _schedule(client, researcher, ids, name="ViTacFormer vs ACT")
    seen = client.get(f"{API}/schedules/{sched['id']}", headers=grader)
    assert seen.status_code == 200
    text = seen.text
    assert "ViTacFormer" not in text and "ACT" not in text.replace("ACTION", "")
    body = seen.json()
    assert body["name"] == f"Schedule {sched['id']} on Peg Insertion"
    assert all(s["policy"] is None and s["label"].startswith("Policy ") for s in body["slots"])
    for slot in body["slots"]:
        _record(client, grader, slot, SUCCESS)
    r = client.get(f"{API}/schedules/{sched['id']}/comparison", headers=grader)
    assert r.status_code == 403 and r.json()["error"]["code"] == "results_withheld"
    r = client.get(f"{API}/schedules/{sched['id']}/comparison", headers=researcher)
    assert r.status_code == 200 and r.json()["comparisons"][0]["design"] == "paired"


def test_unmatched_trials_leave_the_comparison_unpaired(client, researcher, grader, two):
    for cid in two:
        r = client.post(f"{API}/trials", headers=grader,
                        json={"campaign_id": cid, "scores": SUCCESS})
        assert r.status_code == 201
    out = client.get(f"{API}/comparisons/paired?task=peg_insertion", headers=grader).json()
    assert out["design"] == "unpaired" and out["note"].startswith("unpaired: no trial")
    assert out["comparisons"] == []


def test_trials_matched_by_initial_condition_pair_up(client, researcher, grader, two):
    for cid, scores in zip(two, (SUCCESS, FAIL), strict=True):
        for cond in ("left", "right", "centre"):
            r = client.post(f"{API}/trials", headers=grader, json={
                "campaign_id": cid, "scores": scores, "initial_condition": cond})
            assert r.status_code == 201
    r = client.post(f"{API}/trials", headers=grader, json={
        "campaign_id": two[0], "scores": SUCCESS, "initial_condition": "tilted"})
    out = client.get(f"{API}/comparisons/paired?task=peg_insertion", headers=grader).json()
    (cmp,) = out["comparisons"]
    assert cmp["matched_by"] == "initial_condition" and cmp["n_pairs"] == 3
    assert cmp["reason"] == "paired: 3 initial-condition pairs matched; 1 unmatched trial left out"


def test_the_planner_plans_paired_designs(client, viewer):
    r = client.get(f"{API}/planning/power?p_a=0.9&p_b=0.5&n=10&paired=true", headers=viewer)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["design"] == "paired" and plan["unit"] == "blocks (pairs)"
    assert "McNemar" in plan["method"] and plan["discordant"] == pytest.approx(0.5)
    assert plan["n_needed"] == 25
    # Matching that makes outcomes agree (fewer discordant blocks) needs fewer blocks.
    loose = client.get(f"{API}/planning/power?p_a=0.9&p_b=0.5&n=20&paired=true",
                       headers=viewer).json()
    tight = client.get(f"{API}/planning/power?p_a=0.9&p_b=0.5&n=20&paired=true"
                       "&discordant=0.4", headers=viewer).json()
    assert tight["power"] > 0.8 > loose["power"] and tight["n_needed"] == 19
    unpaired = client.get(f"{API}/planning/power?p_a=0.9&p_b=0.5&n=10", headers=viewer).json()
    assert unpaired["design"] == "unpaired" and unpaired["power"] == pytest.approx(0.47, abs=0.03)
    r = client.get(f"{API}/planning/power?p_a=0.9&p_b=0.5&paired=true&discordant=0.1",
                   headers=viewer)
    assert r.status_code == 422 and "between 0.40" in r.json()["error"]["message"]


def test_the_trial_csv_carries_blocks_and_initial_conditions(client, researcher, rubric):
    header = "task,policy,trial,stage,score,intervention,grader,notes"
    plain = f"{header}\npeg_insertion,DP,1,1,3,false,rita,\npeg_insertion,DP,1,2,0,false,rita,\n"
    r = client.post(f"{API}/imports/trials", headers={**researcher, "Content-Type": "text/csv"},
                    content=plain)
    assert r.status_code == 201, r.text
    exported = client.get(f"{API}/exports/trials", headers=researcher)
    assert exported.text.splitlines()[0] == header  # no matched trials: today's columns
    rows = [f"peg_insertion,{p},{b},{s},{3 if p == 'ACT' else 3 * (s == 1)},false,rita,,{b},"
            f"pos {b}" for p in ("ACT", "HATO") for b in (1, 2, 3) for s in (1, 2)]
    matched = f"{header},block,initial_condition\n" + "\n".join(rows) + "\n"
    r = client.post(f"{API}/imports/trials", headers={**researcher, "Content-Type": "text/csv"},
                    content=matched)
    assert r.status_code == 201, r.text
    stored = client.get(f"{API}/trials?task=peg_insertion&limit=100", headers=researcher).json()
    act = [t for t in stored["items"] if t["policy"] == "ACT"]
    assert [(t["block"], t["initial_condition"]) for t in act] == [
        (1, "pos 1"), (2, "pos 2"), (3, "pos 3")]
    dp = next(t for t in stored["items"] if t["policy"] == "DP")
    assert (dp["block"], dp["initial_condition"]) == (None, "")
    exported = client.get(f"{API}/exports/trials", headers=researcher).text.splitlines()
    assert exported[0] == f"{header},block,initial_condition"
    assert "peg_insertion,DP,1,1,3,false,rita,,," in exported
    assert "peg_insertion,ACT,2,1,3,false,rita,,2,pos 2" in exported
    out = client.get(f"{API}/comparisons/paired?task=peg_insertion&policies=ACT,HATO",
                     headers=researcher).json()
    (cmp,) = out["comparisons"]
    assert cmp["reason"] == "paired: 3 blocks matched"
    assert (cmp["success"]["a_only"], cmp["success"]["b_only"]) == (3, 0)


@pytest.mark.slow
def test_racing_a_record_and_a_skip_of_one_slot_leaves_one_outcome(live_server, researcher,
                                                                   grader, client, two):
    from concurrent.futures import ThreadPoolExecutor

    import httpx

    sched = _schedule(client, researcher, two, n_blocks=3)
    server = live_server()

    def attempt(job):
        slot, kind = job
        with httpx.Client(base_url=server.url, headers=grader, timeout=60) as http:
            if kind == "record":
                r = http.post(f"{API}/trials", json={"campaign_id": slot["campaign_id"],
                                                      "schedule_slot_id": slot["id"],
                                                      "scores": SUCCESS})
            else:
                r = http.post(f"{API}/schedules/slots/{slot['id']}/skip",
                              json={"reason": "race"})
        return slot["id"], kind, r.status_code

    jobs = [(s, k) for s in sched["slots"] for k in ("record", "skip", "record", "skip")]
    with ThreadPoolExecutor(8) as pool:
        results = list(pool.map(attempt, jobs))
    assert {code for _, _, code in results} <= {200, 201, 409}, results
    after = {s["id"]: s for s in client.get(f"{API}/schedules/{sched['id']}",
                                            headers=grader).json()["slots"]}
    trials = client.get(f"{API}/trials?limit=100", headers=grader).json()["items"]
    for slot_id, slot in after.items():
        wins = [(k, c) for s, k, c in results if s == slot_id and c in (200, 201)]
        assert len(wins) == 1, (slot_id, wins)
        if wins[0][0] == "record":
            assert slot["status"] == "done" and slot["trial_id"] is not None
        else:
            assert slot["status"] == "skipped" and slot["trial_id"] is None
    assert len(trials) == sum(s["status"] == "done" for s in after.values())


def test_a_frozen_campaigns_slots_leave_the_queue_and_do_not_change(client, researcher,
                                                                    grader, two):
    sched = _schedule(client, researcher, two, n_blocks=2)
    first = sched["slots"][0]
    camp = client.get(f"{API}/campaigns/{first['campaign_id']}", headers=researcher).json()
    r = client.patch(f"{API}/campaigns/{camp['id']}", headers=researcher,
                     json={"version": camp["version"], "status": "frozen"})
    assert r.status_code == 200
    now = client.get(f"{API}/schedules/{sched['id']}", headers=grader).json()
    assert now["next_slot"]["campaign_id"] != first["campaign_id"]
    r = client.post(f"{API}/schedules/slots/{first['id']}/skip", headers=grader,
                    json={"reason": "frozen"})
    assert r.status_code == 409 and r.json()["error"]["code"] == "campaign_frozen"
    r = client.post(f"{API}/trials", headers=grader, json={
        "campaign_id": first["campaign_id"], "schedule_slot_id": first["id"], "scores": SUCCESS})
    assert r.status_code == 409 and r.json()["error"]["code"] == "campaign_frozen"
    r = client.post(f"{API}/schedules", headers=researcher, json={
        "task": "peg_insertion", "campaign_ids": two, "n_blocks": 1,
        "initial_conditions": ["x"]})
    assert r.status_code == 409


def test_a_skipped_slot_can_be_run_after_all(client, researcher, grader, two):
    slot = _schedule(client, researcher, two, n_blocks=1)["slots"][1]
    client.post(f"{API}/schedules/slots/{slot['id']}/skip", headers=grader,
                json={"reason": "camera off"})
    again = client.post(f"{API}/schedules/slots/{slot['id']}/rerun", headers=grader,
                        json={"reason": "camera back"}).json()
    trial = _record(client, grader, again, SUCCESS)
    assert trial["block"] == slot["block"]
    r = client.post(f"{API}/schedules/slots/{again['id']}/rerun", headers=researcher,
                    json={"reason": "once more"})
    assert r.status_code == 201 and r.json()["attempt"] == 3


def test_only_the_blocks_grader_or_a_researcher_skips_its_slots(client, researcher, make_user,
                                                               two):
    ann, bob = make_user("grader", "ann"), make_user("grader", "bob")
    sched = _schedule(client, researcher, two, n_blocks=2)
    first, second = sched["slots"][0], sched["slots"][1]
    assert first["block"] == second["block"]
    _record(client, ann, first, SUCCESS)  # ann runs this block now
    r = client.post(f"{API}/schedules/slots/{second['id']}/skip", headers=bob,
                    json={"reason": "not mine"})
    assert r.status_code == 403 and r.json()["error"]["code"] == "not_your_slot"
    assert "ann" in r.json()["error"]["message"]
    r = client.post(f"{API}/schedules/slots/{first['id']}/rerun", headers=bob,
                    json={"reason": "not mine either"})
    assert r.status_code == 403
    now = client.get(f"{API}/schedules/{sched['id']}", headers=researcher).json()
    assert next(s for s in now["slots"] if s["id"] == second["id"])["status"] == "pending"
    r = client.post(f"{API}/schedules/slots/{second['id']}/skip", headers=ann,
                    json={"reason": "peg bent"})
    assert r.status_code == 200
    third = next(s for s in sched["slots"] if s["block"] != first["block"])
    _record(client, bob, third, SUCCESS)  # bob takes the other block
    r = client.post(f"{API}/schedules/slots/{third['id']}/rerun", headers=researcher,
                    json={"reason": "a researcher may"})
    assert r.status_code == 201
    # who runs each block is shown: the first grader to take it (the re-run was a researcher's)
    shown = client.get(f"{API}/schedules/{sched['id']}", headers=bob).json()["block_graders"]
    assert shown[str(first["block"])] == ["ann"]
    assert "bob" in shown[str(third["block"])]


def test_an_import_into_a_driven_campaign_needs_the_reason_a_trial_would(client, researcher,
                                                                        two):
    """CSV bulk imports obey the off-schedule rule (``schedules.refuse_off_schedule``): rows
    going into a campaign whose schedule has pending slots are refused with 409 off_schedule,
    nothing stored (not even the rows of other campaigns), until the import says why; the
    reason is kept in the schedule's history with the import."""
    sched = _schedule(client, researcher, two, n_blocks=2)
    header = "task,policy,trial,stage,score,intervention,grader,notes"
    rows = (f"{header}\npeg_insertion,DP,1,1,3,false,rita,\npeg_insertion,DP,1,2,3,false,rita,\n"
            "peg_insertion,ACT,1,1,3,false,rita,\npeg_insertion,ACT,1,2,0,false,rita,\n")
    csv = {**researcher, "Content-Type": "text/csv"}
    before = client.get(f"{API}/trials?task=peg_insertion&limit=100", headers=researcher).json()
    r = client.post(f"{API}/imports/trials", headers=csv, content=rows)
    assert r.status_code == 409, r.text
    error = r.json()["error"]
    assert error["code"] == "off_schedule" and "off_schedule_reason" in error["message"]
    assert error["details"]["campaigns"] == [{"campaign_id": two[1], "schedule_id": sched["id"]}]
    after = client.get(f"{API}/trials?task=peg_insertion&limit=100", headers=researcher).json()
    assert after["total"] == before["total"]  # all or nothing: the DP rows were not stored
    r = client.post(f"{API}/imports/trials?off_schedule_reason=+", headers=csv, content=rows)
    assert r.status_code == 409  # a blank reason is no reason
    r = client.post(f"{API}/imports/trials", headers=csv, params={
        "off_schedule_reason": "warm-up runs logged on paper before the schedule"}, content=rows)
    assert r.status_code == 201, r.text
    history = client.get(f"{API}/schedules/{sched['id']}/history", headers=researcher).json()
    (entry,) = [h for h in history if h["action"] == "off_schedule"]
    assert entry["reason"] == "warm-up runs logged on paper before the schedule"
    assert entry["changes"]["import_id"] == r.json()["import_id"]
    assert entry["changes"]["campaign_id"] == two[1] and entry["changes"]["trials"] == 1
    # a campaign no schedule drives imports as before
    r = client.post(f"{API}/imports/trials", headers=csv,
                    content=f"{header}\npeg_insertion,DP,2,1,3,false,rita,\n"
                            "peg_insertion,DP,2,2,3,false,rita,\n")
    assert r.status_code == 201, r.text
