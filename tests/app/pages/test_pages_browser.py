"""The dashboard in a real browser: Playwright + Chromium against a uvicorn process."""

from __future__ import annotations

import re
from pathlib import Path

import httpx
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("browser")]

# (stage 1, stage 2, intervene in stage 1?): HNS = (1·s1 + 2·s2) / 9 for Peg Insertion.
TRIALS = [("3", "3", False), ("3", "2", True), ("1", "0", False)]


def api(live_server, path: str) -> httpx.Response:
    """The JSON API, as a script would call it (bearer token)."""
    return httpx.get(f"{live_server.url}/api/v1{path}", timeout=30,
                     headers={"Authorization": f"Bearer {live_server.admin_token}"})


def test_grader_grades_three_trials_with_the_keyboard_and_the_tables_show_them(
        page_for, live_server, shot):
    page = page_for("grace")
    page.goto(f"/campaigns/{live_server.campaign_id}/grade")
    # A draft survives a reload.
    page.keyboard.press("2")
    page.reload()
    assert page.is_checked("#score-1-2")
    assert page.is_visible("[data-draft-bar]")
    page.click("[data-draft-discard]")
    page.wait_for_load_state()
    assert not page.is_checked("#score-1-2")
    shot(page, "grading-empty")

    for i, (s1, s2, intervene) in enumerate(TRIALS, 1):
        page.keyboard.press(s1)  # stage 1 is focused on arrival
        if intervene:
            page.keyboard.press("ArrowUp")
            page.keyboard.press("i")
            page.keyboard.press("ArrowDown")
        page.keyboard.press(s2)
        expected = (int(s1) + 2 * int(s2)) / 9
        assert page.inner_text("[data-preview-hns]") == f"{expected:.2f}"
        if i == 2:
            shot(page, "grading-filled")
        with page.expect_navigation():
            page.keyboard.press("Enter")
        flash = page.inner_text(".flash")
        assert f"Trial {i} saved" in flash and f"HNS {expected:.2f}" in flash
    assert page.js_errors == []

    stored = api(live_server, f"/trials?campaign_id={live_server.campaign_id}").json()
    assert [[s["score"] for s in t["scores"]] for t in stored["items"]] == [
        [3, 3], [3, 2], [1, 0]]
    assert stored["items"][1]["scores"][0]["intervention"] is True

    board = api(live_server, "/tasks/peg_insertion/leaderboard").json()
    row = next(r for r in board["rows"] if r["policy"] == "Newcomer")
    assert row["n"] == 3 and row["success"]["success"]["k"] == 2

    page.goto("/tasks/peg_insertion")
    cells = page.locator('#leaderboard tr[data-policy="Newcomer"] td')
    assert cells.nth(2).inner_text() == "3"
    assert cells.nth(3).inner_text().startswith(f"{row['hns']:.2f}")
    assert cells.nth(4).inner_text().startswith("2/3")
    page.wait_for_selector("[data-figure='hns-fig'] .main-svg")
    shot(page, "task-peg-insertion")

    page.goto("/tables/comparison?tasks=peg_insertion&tasks=cap_twist")
    cell = page.locator('#success-matrix tr[data-policy="Newcomer"] td[data-task="peg_insertion"]')
    assert cell.locator(".kn").inner_text() == "2/3"
    shot(page, "comparison")


def test_latex_export_downloads_the_apis_bytes(page_for, live_server):
    page = page_for("admin")  # the API call below is the admin's: same viewer, same table
    page.goto("/tables/comparison?tasks=peg_insertion&tasks=cap_twist&tasks=make_hamburger")
    link = page.locator('a[data-format="latex"]').first
    with page.expect_download() as info:
        link.click()
    download = info.value
    assert download.suggested_filename == "success-matrix.tex"
    body = Path(download.path()).read_bytes()
    query = link.get_attribute("href").split("?", 1)[1]
    from_api = api(live_server, f"/tables/success-matrix?format=latex&{query}")
    assert from_api.status_code == 200
    assert body == from_api.content
    assert body.decode().startswith("% vitaceval table=success-matrix")
    # The copyable preview shows the same text.
    assert page.inner_text("#matrix-latex").strip() == body.decode().strip()


def test_viewer_cannot_reach_the_grading_page(page_for, live_server, shot):
    page = page_for("vic")
    assert page.locator("nav.mainnav a", has_text="Grade").count() == 0
    response = page.goto(f"/campaigns/{live_server.campaign_id}/grade")
    assert response.status == 403
    assert "needs the grader role" in page.inner_text("main")
    assert page.locator("form[data-grading]").count() == 0
    assert page.goto("/grade").status == 403
    shot(page, "viewer-forbidden")


def test_a_form_post_without_its_csrf_token_is_refused(page_for, live_server):
    page = page_for("grace")
    page.goto(f"/campaigns/{live_server.campaign_id}/grade")
    before = len(api(live_server, f"/trials?campaign_id={live_server.campaign_id}")
                 .json()["items"])
    page.evaluate("document.querySelector('form[data-grading] input[name=csrf_token]').remove()")
    page.keyboard.press("3")
    page.keyboard.press("3")
    with page.expect_navigation():
        page.keyboard.press("Enter")
    assert "security token is missing" in page.inner_text("main")
    after = len(api(live_server, f"/trials?campaign_id={live_server.campaign_id}")
                .json()["items"])
    assert after == before
    # A token from another session is refused too.
    r = page.request.post(f"/campaigns/{live_server.campaign_id}/trials",
                          form={"csrf_token": "forged", "score_1": "3", "score_2": "3"})
    assert r.status == 403


def test_blind_campaign_shows_graders_a_code_and_researchers_the_name(page_for, live_server):
    grader = page_for("grace")
    grader.goto(f"/campaigns/{live_server.blind_campaign_id}/grade")
    label = grader.inner_text(".policy-code")
    assert re.fullmatch(r"Policy [A-Z]\d*", label)
    assert "ACT" not in grader.inner_text(".grade-head")
    researcher = page_for("rhea")
    researcher.goto(f"/campaigns/{live_server.blind_campaign_id}")
    assert "ACT" in researcher.inner_text("h1") + researcher.inner_text(".sub")
    assert label in researcher.inner_text(".sub")


def test_main_pages_render_without_script_errors(page_for, live_server, shot):
    page = page_for("admin")
    for name, path in [("home", "/"), ("task-make-hamburger", "/tasks/make_hamburger"),
                       ("ablation", "/tables/ablation"), ("long-horizon", "/tables/long-horizon"),
                       ("campaigns", "/campaigns"), ("admin-task", "/admin/tasks/vase_wipe"),
                       ("admin-users", "/admin/users")]:
        assert page.goto(path).status == 200, path
        if page.locator("[data-figure]").count():
            page.wait_for_selector("[data-figure] .main-svg")
        shot(page, name)
    page.goto("/campaigns/new")
    page.fill("#p_a", "0.9")
    page.wait_for_function(
        "() => document.querySelector('[data-planner-answer]').textContent.includes('power')",
        timeout=60_000)
    assert "47%" in page.inner_text("[data-planner-answer]")
    shot(page, "campaign-new")
    assert page.js_errors == []


def test_grading_page_fits_a_tablet(page_for, live_server, shot):
    page = page_for("grace", width=768, height=1024)
    page.goto(f"/campaigns/{live_server.campaign_id}/grade")
    width = page.evaluate("document.documentElement.scrollWidth")
    assert width <= 768
    shot(page, "grading-tablet")
