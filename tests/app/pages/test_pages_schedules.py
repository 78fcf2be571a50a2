"""Schedule pages through the test client: the researcher's form, the grading queue and the
grading form following the schedule, skips, the paired section of the comparison page, and
the paired planner."""

from __future__ import annotations

import re

from app.models import CampaignCreate
from app.services import campaigns
from tests.app.pages.conftest import csrf_of

STAGES = {"score_1": "3", "score_2": "3"}


def _campaigns(db, *, blind: bool) -> list[int]:
    return [campaigns.create_campaign(db, actor=None, data=CampaignCreate(
        task="peg_insertion", policy=p, planned_trials=4, blind=blind)).id
        for p in ("ViTacFormer", "ACT")]


def _draw(client, csrf, ids, n_blocks=2, conditions="peg left\npeg right"):
    form = {"csrf_token": csrf, "task": "peg_insertion", "n_blocks": str(n_blocks),
            "conditions": conditions, "seed": "7", "name": "VTF against ACT",
            "campaign_ids": [str(i) for i in ids]}
    return client.post("/schedules/new", data=form, follow_redirects=False)


def test_a_researcher_draws_a_schedule_and_a_grader_follows_it(client, sign_in, rubric, db):
    ids = _campaigns(db, blind=False)
    csrf = sign_in("rhea")
    assert "Initial conditions, one per line" in client.get("/schedules/new").text
    refused = _draw(client, csrf, ids, n_blocks=3)
    assert refused.status_code == 422 and "one initial condition per block" in refused.text
    assert 'value="3"' in refused.text and "peg right</textarea>" in refused.text
    r = _draw(client, csrf, ids)
    assert r.status_code == 303, r.text
    schedule = r.headers["location"]
    page = client.get(schedule).text
    assert "seed <strong id=\"seed\">7</strong>" in page and "Latin-square" in page

    client.cookies.clear()
    csrf = sign_in("grace")
    queue = client.get("/grade").text
    first = re.search(r'run <strong class="next-policy">([^<]+)</strong> on '
                      r'<strong class="next-condition">([^<]+)</strong>', queue)
    assert first and first.group(2) == "peg left"
    r = client.get(f"{schedule}/next", follow_redirects=False)
    grade_url = r.headers["location"]
    assert "?slot=" in grade_url
    form = client.get(grade_url).text
    assert f'<strong class="slot-policy">{first.group(1)}</strong>' in form
    assert 'name="schedule_slot_id"' in form and "readonly" in form
    slot_id = re.search(r'name="schedule_slot_id" value="(\d+)"', form).group(1)
    action = re.search(r'<form method="post" action="([^"]+)" class="grade-grid"', form).group(1)
    r = client.post(action, data={"csrf_token": csrf_of(form), "schedule_slot_id": slot_id,
                                  "client_uuid": "6f1c1c3e-9a43-4a55-8a47-34f9d1f3f0aa",
                                  "initial_condition": "typed over", **STAGES},
                    follow_redirects=False)
    assert r.status_code == 303 and "?slot=" in r.headers["location"]
    assert r.headers["location"] != grade_url  # on to the next slot
    stored = client.get("/api/v1/trials?task=peg_insertion").json()["items"]
    assert [(t["block"], t["initial_condition"]) for t in stored] == [(1, "peg left")]

    page = client.get(schedule).text
    pending = re.findall(r'<tr data-slot="(\d+)" data-status="pending">', page)
    r = client.post(f"/schedules/slots/{pending[0]}/skip", data={
        "csrf_token": csrf_of(page), "reason": "robot e-stop"}, follow_redirects=False)
    assert r.status_code == 303
    page = client.get(schedule).text
    assert f'<tr data-slot="{pending[0]}" data-status="skipped">' in page
    assert "robot e-stop" in page and "(grace," in page
    r = client.post(f"/schedules/slots/{pending[1]}/skip", data={
        "csrf_token": csrf_of(page), "reason": ""}, follow_redirects=True)
    assert "say why" in r.text


def test_the_comparison_page_says_paired_or_unpaired(client, sign_in, rubric, db):
    ids = _campaigns(db, blind=False)
    csrf = sign_in("rhea")
    page = client.get("/tables/comparison?tasks=peg_insertion").text
    assert "Design: paired" not in page
    _draw(client, csrf, ids)
    view = client.get("/api/v1/schedules").json()[0]
    for slot in view["slots"]:
        scores = [{"score": 3}, {"score": 3 if slot["campaign_id"] == ids[0] else 0}]
        r = client.post("/api/v1/trials", headers={"X-CSRF-Token": csrf},
                        json={"campaign_id": slot["campaign_id"],
                              "schedule_slot_id": slot["id"], "scores": scores})
        assert r.status_code == 201, r.text
    page = client.get("/tables/comparison?tasks=peg_insertion").text
    assert "Design: paired where trials are matched" in page
    assert "paired: 2 blocks matched" in page and "exact McNemar" in page
    detail = client.get(f"/schedules/{view['id']}").text
    assert "paired: 2 blocks matched" in detail


def test_a_grader_sees_a_blind_schedule_by_codes(client, sign_in, rubric, db):
    ids = _campaigns(db, blind=True)
    csrf = sign_in("rhea")
    assert _draw(client, csrf, ids).status_code == 303
    client.cookies.clear()
    sign_in("grace")
    for url in ("/grade", "/schedules", "/schedules/1"):
        text = client.get(url).text
        assert "ViTacFormer" not in text and "VTF against ACT" not in text, url
        assert "Policy " in text, url
    assert "shown to graders and viewers once it is frozen" in client.get("/schedules/1").text


def test_the_planner_plans_paired_designs(client, sign_in):
    sign_in("rhea")
    plan = client.get("/campaigns/planner.json?p_a=0.9&p_b=0.5&n=10&paired=true").json()
    assert plan["design"] == "paired" and "McNemar" in plan["method"]
    page = client.get("/campaigns/new?p_a=0.9&p_b=0.5&n=10&plan=1&paired=true").text
    assert "blocks (pairs)" in page and 'id="paired" name="paired" value="true" checked' in page
