"""Two labs on one server, in a real browser (Playwright + Chromium, live uvicorn): a researcher
puts a grader of each lab in its site on the Sites page; each grader runs an A/B pair at their
robot and then sees only their own lab's pair (page and download), until the researcher shares
the other lab's pairs in this arena."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("browser")]
POOL = ["ViTacFormer", "ACT", "DP"]
PASSWORD = "site-grader-pass-1"
READY = "domcontentloaded"  # the pair lists are server-rendered; the charts' script need not have run


def _api(live_server, method: str, path: str, **kwargs) -> httpx.Response:
    return httpx.request(method, f"{live_server.url}/api/v1{path}", timeout=30,
                         headers={"Authorization": f"Bearer {live_server.admin_token}"}, **kwargs)


def _sign_in(page, username: str) -> None:
    page.goto("/login")
    page.fill("#username", username)
    page.fill("#password", PASSWORD)
    with page.expect_navigation():
        page.keyboard.press("Enter")
    assert "/login" not in page.url, page.content()[:1000]


def _run_pair(page, url: str, reason: str, site: str) -> None:
    page.goto(url, wait_until=READY)
    with page.expect_navigation(wait_until=READY):
        page.click("#next-pair")
    assert page.inner_text("#run-pair h2") == "Run A first, then B"
    assert page.inner_text("#pair-site") == f"Site: {site}"  # the pair carries the grader's site
    page.fill("#pair-task", "peg_insertion")
    page.fill("#pair-ic", f"{reason} set-up")
    page.fill("#a-scores", "3 2")
    page.fill("#b-scores", "1 0")
    page.check("input[name=preference][value='A']")
    page.fill("#pair-reason", reason)
    with page.expect_navigation(wait_until=READY):
        page.click("#save-pair")
    assert "Pair recorded" in page.inner_text(".flash")


def _pairs_table(page) -> str:
    return page.inner_text("#pairs") if page.query_selector("#pairs") else ""


def test_each_lab_sees_only_its_own_pairs_until_a_researcher_shares_them(page_for, live_server, shot):
    for name in ("ana", "bob"):
        assert _api(live_server, "POST", "/users", json={"username": name, "role": "grader",
                                                         "password": PASSWORD}).status_code == 201
    rhea = page_for("rhea")
    for name, site in (("ana", "lab-a"), ("bob", "lab-b")):
        rhea.goto("/sites")
        rhea.fill("#member-site", site)
        rhea.fill("#member-user", name)
        with rhea.expect_navigation():
            rhea.click("#add-member-save")
        assert f"{name} is now in site {site}" in rhea.inner_text(".flash")
    assert "ana" in rhea.inner_text("#sites") and "lab-b" in rhea.inner_text("#sites")

    arena = _api(live_server, "POST", "/arenas", json={
        "name": "Two-lab arena", "policies": POOL, "tasks": ["peg_insertion"], "seed": 8}).json()
    url = f"/arenas/{arena['id']}"
    ana, bob = page_for(None), page_for(None)
    _sign_in(ana, "ana")
    _sign_in(bob, "bob")
    _run_pair(ana, url, "ana seated the peg in lab A", "lab-a")
    _run_pair(bob, url, "bob saw B slip in lab B", "lab-b")
    ana.goto(url, wait_until=READY)
    bob.goto(url, wait_until=READY)
    assert "ana seated the peg" in _pairs_table(ana) and "lab B" not in _pairs_table(ana)
    assert "bob saw B slip" in _pairs_table(bob) and "lab A" not in _pairs_table(bob)
    with ana.expect_download() as got:
        ana.click("#pairs-csv")
    csv = Path(got.value.path()).read_text(encoding="utf-8")
    assert "ana seated the peg" in csv and "bob saw" not in csv and "lab-a" in csv
    shot(ana, "sites-lab-a")

    rhea.goto("/sites")
    rhea.fill("#share-site", "lab-b")
    rhea.fill("#share-with", "lab-a")
    rhea.fill("#share-arena", str(arena["id"]))
    rhea.fill("#share-reason", "joint analysis")
    with rhea.expect_navigation():
        rhea.click("#share-save")
    assert "shared with lab-a" in rhea.inner_text(".flash")
    ana.reload(wait_until=READY)
    assert "bob saw B slip" in _pairs_table(ana)
    bob.reload(wait_until=READY)
    assert "lab A" not in _pairs_table(bob)  # a share goes one way
    assert _api(live_server, "GET", f"/arenas/{arena['id']}").json()["n_pairs"] == 2
