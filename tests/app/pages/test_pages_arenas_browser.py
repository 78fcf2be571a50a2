"""An A/B session in a real browser (Playwright + Chromium, live uvicorn): a grader at the robot
draws pairs and records them seeing only "A" and "B" (nothing on the page or in the API names a
policy), a pair abandoned halfway stores nothing, and after the researcher's reveal the
leaderboard, who-met-whom matrix and win-rate heatmap appear."""

from __future__ import annotations

import re

import httpx
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("browser")]
POOL = ["ViTacFormer", "ACT", "DP"]


def _api(live_server, method: str, path: str, token: str | None = None, **kwargs) -> httpx.Response:
    return httpx.request(method, f"{live_server.url}/api/v1{path}", timeout=30,
                         headers={"Authorization": f"Bearer {token or live_server.admin_token}"}, **kwargs)


def _names_a_policy(text: str) -> list[str]:
    return [p for p in POOL if p in text]


def _run_pair(page, *, a: str, b: str, preference: str) -> None:
    with page.expect_navigation():
        page.click("#next-pair")
    assert page.inner_text("#run-pair h2") == "Run A first, then B"
    assert not _names_a_policy(page.content())
    page.fill("#pair-task", "peg_insertion")
    page.fill("#pair-ic", "peg at the left hole")
    page.fill("#a-scores", a)
    page.fill("#b-scores", b)
    page.check(f"input[name=preference][value='{preference}']")
    page.fill("#pair-reason", "A seated the peg, B slipped")
    with page.expect_navigation():
        page.click("#save-pair")


def test_an_operator_and_a_grader_run_an_ab_session(page_for, live_server, shot):
    arena = _api(live_server, "POST", "/arenas", json={
        "name": "Peg arena", "policies": POOL, "tasks": ["peg_insertion"], "seed": 3}).json()
    url = f"/arenas/{arena['id']}"
    grace = page_for("grace")
    grace.goto(url)
    assert "blind" in grace.inner_text(".sub") and not _names_a_policy(grace.content())
    for k in range(6):
        _run_pair(grace, a="3 2", b="1 0" if k % 2 else "3 3", preference="A" if k % 2 else "tie")
        assert "Pair recorded" in grace.inner_text(".flash")
    page = grace.content()
    assert not _names_a_policy(page), _names_a_policy(page)
    assert "Ranking withheld" in page
    shot(grace, "arena-blind")

    # Killed halfway: A was run and typed in, then the page went away before B and the preference.
    with grace.expect_navigation():
        grace.click("#next-pair")
    grace.fill("#pair-task", "peg_insertion")
    grace.fill("#a-scores", "3 3")
    grace.close()
    pairs = _api(live_server, "GET", f"/arenas/{arena['id']}/pairs").json()
    assert len(pairs) == 6

    # Over the API (the same signed-in grader) nothing names a policy either.
    station = page_for("grace")
    for path in (f"/arenas/{arena['id']}", f"/arenas/{arena['id']}/pairs", "/arenas"):
        answer = station.request.get(f"{live_server.url}/api/v1{path}")
        assert answer.status == 200 and not _names_a_policy(answer.text()), path
    assert station.request.get(f"{live_server.url}/api/v1/arenas/{arena['id']}/ranking").status == 403

    rhea = page_for("rhea")
    rhea.goto(url)
    assert set(POOL) <= set(rhea.inner_text("#pool").replace(",", " ").split())
    with rhea.expect_navigation():
        rhea.click("#reveal")
    assert "Arena revealed" in rhea.inner_text(".flash")

    vic = page_for("vic")
    vic.goto(url)
    board = vic.inner_text("#leaderboard")
    assert all(p in board for p in POOL)
    hns = vic.inner_text("#hns-ranking")  # success per criterion beside mean HNS: 6 A sides, 3 B
    cells = [tuple(map(int, m)) for m in re.findall(r"(\d+)/(\d+)", hns)]
    assert "success" in hns and sum(k for k, _ in cells) == 9 and sum(n for _, n in cells) == 12
    met = _api(live_server, "GET", f"/arenas/{arena['id']}/ranking").json()["meetings"]
    assert [met[i][j] for i in range(3) for j in range(3) if i != j] == [2] * 6  # balanced
    vic.wait_for_selector("[data-figure=wins-fig] .main-svg")
    shot(vic, "arena-revealed")
