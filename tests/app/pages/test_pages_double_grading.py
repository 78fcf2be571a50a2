"""Double grading pages without a browser: the campaign form, refusals shown as pages."""

from __future__ import annotations

from tests.app.pages.conftest import csrf_of

API = "/api/v1"


def test_a_researcher_opens_a_double_graded_campaign_from_the_form(client, sign_in, rubric):
    sign_in("rhea")
    page = client.get("/campaigns/new")
    assert 'name="grades_per_trial"' in page.text
    r = client.post("/campaigns/new", data={
        "csrf_token": csrf_of(page.text), "task": "peg_insertion", "policy": "ACT",
        "planned_trials": "4", "grades_per_trial": "2", "adjudication_threshold": "0"},
        follow_redirects=False)
    assert r.status_code == 303, r.text
    detail = client.get(r.headers["location"])
    assert "Double grading: 2 independent grades per trial" in detail.text
    assert "more than 0 points apart" in detail.text
    assert "Adjudication queue" in detail.text
    queue = client.get("/adjudication")
    assert queue.status_code == 200 and "Nothing to adjudicate" in queue.text


def test_graders_cannot_open_the_queue_nor_grade_a_single_graded_trial(client, sign_in,
                                                                       campaign):
    sign_in("grace")
    assert client.get("/adjudication").status_code == 403
    form = client.get(f"/campaigns/{campaign['id']}/grade")
    r = client.post(f"/campaigns/{campaign['id']}/trials", data={
        "csrf_token": csrf_of(form.text), "score_1": "3", "score_2": "2"},
        follow_redirects=False)
    assert r.status_code == 303, r.text
    trial = int(r.headers["location"].split("saved=")[1])
    page = client.get(f"/trials/{trial}/grade")
    assert page.status_code == 422 and "one grade per trial" in page.text
