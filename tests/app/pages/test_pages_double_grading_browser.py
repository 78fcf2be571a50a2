"""Double grading in a real browser: two graders grade the same trials blind to each other, a
disagreement goes through the adjudication queue, the tables count it."""

from __future__ import annotations

import re

import httpx
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("browser")]

HANA = ("hana", "grader-pass-2")


def _api(live_server, method: str, path: str, **kw) -> httpx.Response:
    return httpx.request(method, f"{live_server.url}/api/v1{path}", timeout=30,
                         headers={"Authorization": f"Bearer {live_server.admin_token}"}, **kw)


def _sign_in(page, username: str, password: str) -> None:
    page.goto("/login")
    page.fill("#username", username)
    page.fill("#password", password)
    with page.expect_navigation():
        page.press("#password", "Enter")
    assert "/login" not in page.url


def _score(page, *values: int) -> None:
    for stage, value in enumerate(values, 1):
        page.check(f"#score-{stage}-{value}")


@pytest.fixture(scope="module")
def double(live_server) -> int:
    r = _api(live_server, "POST", "/users", json={"username": HANA[0], "role": "grader",
                                                  "password": HANA[1]})
    assert r.status_code == 201, r.text
    r = _api(live_server, "POST", "/campaigns", json={
        "task": "peg_insertion", "policy": "Newcomer", "grades_per_trial": 2,
        "planned_trials": 2, "name": "Newcomer double-graded"})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_two_graders_grade_blind_and_a_disagreement_is_adjudicated(page_for, live_server,
                                                                   double, shot):
    grace = page_for("grace")
    grace.goto(f"/campaigns/{double}/grade")
    for values in ((3, 3), (3, 2)):
        _score(grace, *values)
        with grace.expect_navigation():
            grace.click("[data-submit]")
        assert "saved" in grace.inner_text(".flash")
    assert grace.js_errors == []

    # Hana has graded nothing: the trials wait for her, their scores hidden everywhere.
    hana = page_for(None)
    _sign_in(hana, *HANA)
    hana.goto(f"/campaigns/{double}")
    assert hana.locator("[data-hidden-scores]").count() == 2
    rows = re.sub(r"\d{4}-\d{2}-\d{2} \d{2}:\d{2}", "", hana.inner_text("#trials"))  # not the times
    assert "3 3" not in rows and "3 2" not in rows
    hana.goto(f"/campaigns/{double}/grade")
    waiting = hana.locator("#awaiting li")
    assert waiting.count() == 2
    shot(hana, "double-grading-waiting")
    for index, values in ((1, (3, 3)), (2, (1, 2))):
        hana.goto(f"/campaigns/{double}/grade")
        with hana.expect_navigation():
            hana.click(f"#awaiting a[aria-label='Grade trial {index}']")
        assert hana.is_visible("[data-second-grade]")
        assert hana.locator("input[type=radio]:checked").count() == 0  # nothing pre-filled
        _score(hana, *values)
        if index == 2:
            hana.fill("#notes", "from the video: the grasp slipped")
        with hana.expect_navigation():
            hana.click("[data-submit]")
        assert f"Your grade of trial {index} is saved" in hana.inner_text(".flash")
    hana.goto(f"/campaigns/{double}")
    assert hana.locator("[data-hidden-scores]").count() == 0  # she graded both: she sees them
    assert hana.js_errors == []

    # Trial 2 disagrees (stage 1: 3 vs 1): the researcher sees both grades side by side.
    rhea = page_for("rhea")
    rhea.goto("/adjudication")
    items = rhea.locator("section.adjudication")
    assert items.count() == 1
    item = items.first
    text = item.inner_text()
    assert "grace" in text and "hana" in text and "the grasp slipped" in text
    assert "stage 1 (Grasp): scores 3/1 differ by more than 1" in text
    shot(rhea, "adjudication-queue")
    trial_id = item.get_attribute("data-trial")
    item.locator(f"#adj-{trial_id}-score-1").select_option("3")
    item.locator(f"#adj-{trial_id}-score-2").select_option("2")
    item.locator(f"#adj-{trial_id}-reason").fill("video: a clean grasp, the peg went in halfway")
    with rhea.expect_navigation():
        item.locator("button[type=submit]").click()
    assert "adjudicated" in rhea.inner_text(".flash")
    assert rhea.locator("section.adjudication").count() == 0

    # The tables and the campaign page count what happened; the adjudicated scores are in.
    stored = _api(live_server, "GET", f"/trials/{trial_id}").json()
    assert [s["score"] for s in stored["scores"]] == [3, 2]
    history = _api(live_server, "GET", f"/trials/{trial_id}/history").json()
    assert any(h["entity"] == "adjudication" and "clean grasp" in h["reason"] for h in history)
    rhea.goto("/tasks/peg_insertion")
    assert "2 trials double-graded, 1 adjudicated" in rhea.inner_text("[data-grading]")
    rhea.goto(f"/campaigns/{double}")
    assert rhea.locator("#agreement-table").is_visible()
    assert rhea.get_attribute("[data-double-graded]", "data-double-graded") == "2"
    shot(rhea, "double-grading-campaign")
    assert rhea.js_errors == []
