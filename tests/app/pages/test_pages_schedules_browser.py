"""A schedule in a real browser (Playwright + Chromium, live uvicorn): a researcher draws it,
the grading queue shows the next policy code and initial condition, the grader records trials
following it and skips one slot, and the comparison says the test is paired."""

from __future__ import annotations

import httpx
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("browser")]
CONDITIONS = ["cap loose", "cap tight", "cap tilted"]


def _api(live_server, method: str, path: str, **kwargs) -> httpx.Response:
    return httpx.request(method, f"{live_server.url}/api/v1{path}", timeout=30,
                         headers={"Authorization": f"Bearer {live_server.admin_token}"}, **kwargs)


def _record_with_keyboard(page, expected_condition: str, expected_code: str) -> None:
    assert page.inner_text(".slot-condition") == expected_condition
    assert page.inner_text(".slot-policy") == expected_code
    page.keyboard.press("3")
    page.keyboard.press("3")
    with page.expect_navigation():
        page.keyboard.press("Enter")
    assert "saved" in page.inner_text(".flash")


def test_a_schedule_drives_the_grading_queue(page_for, live_server, shot):
    other = _api(live_server, "POST", "/campaigns", json={
        "task": "cap_twist", "policy": "ViTacFormer", "blind": True, "planned_trials": 5})
    assert other.status_code == 201, other.text
    ids = [live_server.blind_campaign_id, other.json()["id"]]

    rhea = page_for("rhea")
    rhea.goto("/schedules/new")
    rhea.select_option("#task", "cap_twist")
    for cid in ids:
        rhea.check(f"input[name=campaign_ids][value='{cid}']")
    rhea.fill("#n_blocks", "3")
    rhea.fill("#seed", "5")
    rhea.fill("#name", "ACT against ViTacFormer")
    rhea.fill("#conditions", "\n".join(CONDITIONS))
    with rhea.expect_navigation():
        rhea.click("text=Draw schedule")
    assert "Schedule drawn with seed 5" in rhea.inner_text(".flash")
    schedule_url = rhea.url
    drawn = _api(live_server, "GET", "/schedules").json()[0]
    slots = drawn["slots"]
    assert [s["initial_condition"] for s in slots if s["position"] == 1] == CONDITIONS
    codes = {s["campaign_id"]: s["code"] for s in slots}
    shot(rhea, "schedule-drawn")

    grace = page_for("grace")
    grace.goto("/grade")
    first = slots[0]
    assert grace.inner_text("#scheduled .next-policy") == f"Policy {codes[first['campaign_id']]}"
    assert grace.inner_text("#scheduled .next-condition") == first["initial_condition"]
    queue = grace.content()
    assert "ViTacFormer" not in queue and "ACT against" not in queue
    shot(grace, "schedule-queue")
    with grace.expect_navigation():
        grace.click("#scheduled >> text=Grade next")
    for slot in slots[:4]:  # blocks 1 and 2, in the schedule's order
        _record_with_keyboard(grace, slot["initial_condition"],
                              f"Policy {codes[slot['campaign_id']]}")
    assert "ViTacFormer" not in grace.content()

    # Block 3: the first run is skipped with a reason, the second is recorded.
    grace.goto(schedule_url)
    skip = slots[4]
    grace.fill(f"#skip-{skip['id']}", "cap fell off the table")
    with grace.expect_navigation():
        grace.click(f"tr[data-slot='{skip['id']}'] button:has-text('Skip')")
    assert grace.get_attribute(f"tr[data-slot='{skip['id']}']", "data-status") == "skipped"
    assert "cap fell off the table" in grace.inner_text(f"tr[data-slot='{skip['id']}']")
    with grace.expect_navigation():
        grace.click("text=Grade next slot")
    _record_with_keyboard(grace, slots[5]["initial_condition"],
                          f"Policy {codes[slots[5]['campaign_id']]}")
    assert grace.url.endswith(schedule_url.split(live_server.url)[1])  # finished: back to it
    assert grace.js_errors == []

    trials = _api(live_server, "GET", "/trials?task=cap_twist&limit=1000").json()["items"]
    matched = sorted((t["block"], t["initial_condition"]) for t in trials if t["block"])
    assert matched == [(1, CONDITIONS[0])] * 2 + [(2, CONDITIONS[1])] * 2 + [(3, CONDITIONS[2])]

    rhea.goto(schedule_url)
    assert rhea.inner_text("#paired .paired-reason") == (
        "paired: 2 blocks matched; 1 unmatched trial left out")
    assert "exact McNemar" in rhea.inner_text("#paired")
    rhea.goto("/tables/comparison?tasks=cap_twist")
    assert "Design: paired where trials are matched" in rhea.inner_text("#paired-h")
    assert "paired: 2 blocks matched" in rhea.inner_text("#paired")
    shot(rhea, "schedule-paired-comparison")
    history = _api(live_server, "GET", f"/schedules/{drawn['id']}/history").json()
    skips = [h for h in history if h["action"] == "skip"]
    assert len(skips) == 1 and skips[0]["actor"] == "grace"
    assert skips[0]["reason"] == "cap fell off the table"
