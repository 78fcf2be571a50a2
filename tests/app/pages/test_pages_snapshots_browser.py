"""A snapshot in a real browser: a researcher freezes it, downloads an export; an edit opened
before the freeze is refused with the snapshot named; a grader records a new trial elsewhere;
the snapshot's export downloads the same bytes again."""

from __future__ import annotations

import hashlib
from pathlib import Path

import httpx
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("browser")]


def api(live_server, path: str) -> dict:
    r = httpx.get(f"{live_server.url}/api/v1{path}", timeout=30,
                  headers={"Authorization": f"Bearer {live_server.admin_token}"})
    assert r.status_code == 200, r.text
    return r.json()


def _download(page, selector: str) -> bytes:
    with page.expect_download() as info:
        page.click(selector)
    return Path(info.value.path()).read_bytes()


def test_a_snapshot_export_stays_identical_after_a_refused_edit_and_a_new_trial(
        page_for, live_server, shot):
    peg = [c for c in api(live_server, "/campaigns?task=peg_insertion&limit=1000")["items"]
           if c["n_trials"]]
    vita = next(c for c in peg if c["policy"] == "ViTacFormer")
    trial = api(live_server, f"/trials?campaign_id={vita['id']}")["items"][0]

    # An edit opened while the campaign is still open ...
    editor = page_for("rhea")
    editor.goto(f"/trials/{trial['id']}/edit")
    editor.check("#score-1-0")

    # ... then the researcher freezes the snapshot in the browser.
    page = page_for("rhea")
    page.goto("/snapshots")
    page.fill("#name", "RSS camera-ready")
    for c in peg:
        page.check(f"#camp-{c['id']}")
    with page.expect_navigation():
        page.click("#snapshot-form button[type=submit]")
    assert "RSS camera-ready" in page.inner_text("h1")
    assert "is frozen" in page.inner_text(".flash")
    shot(page, "snapshot-detail")
    selector = "a[data-table='task-detail'][data-format='latex']"
    first = _download(page, selector)
    trials_csv = _download(page, "#trials-csv")
    assert page.inner_text("#data-hash") == f"sha256:{hashlib.sha256(trials_csv).hexdigest()}"
    assert first.startswith(b"% vitaceval table=task-detail")
    assert b'name="RSS camera-ready"' in first.splitlines()[0]

    # The edit is refused, naming the snapshot and how to proceed; nothing changed.
    editor.fill("#reason", "misread the video")
    with editor.expect_navigation():
        editor.evaluate("() => { const b = document.querySelector('[data-submit]');"
                        " b.disabled = false; b.click(); }")
    message = editor.inner_text("main")
    assert "frozen in snapshot" in message and "RSS camera-ready" in message
    assert "new snapshot" in message
    assert api(live_server, f"/trials/{trial['id']}")["version"] == trial["version"]

    # A grader records a new trial in another (open) campaign of the same task.
    grader = page_for("grace")
    grader.goto(f"/campaigns/{live_server.campaign_id}/grade")
    grader.keyboard.press("1")
    grader.keyboard.press("0")
    with grader.expect_navigation():
        grader.keyboard.press("Enter")
    assert "saved" in grader.inner_text(".flash")

    # The live table moved; the snapshot's export did not, byte for byte.
    live = httpx.get(f"{live_server.url}/api/v1/tables/task-detail", timeout=30, params={
        "task": "peg_insertion", "format": "latex"},
        headers={"Authorization": f"Bearer {live_server.admin_token}"}).content
    assert b"Newcomer" in live and b"Newcomer" not in first
    page.reload()
    assert _download(page, selector) == first
    assert _download(page, "#trials-csv") == trials_csv
    assert page.js_errors == [] and editor.js_errors == [] and grader.js_errors == []
