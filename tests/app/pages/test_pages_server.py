"""The pages through the ASGI app (no browser): forms, roles, errors, downloads, the planner."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from sqlmodel import select

from app.models import CampaignCreate, CampaignUpdate, HistoryEntry, Trial
from app.services import campaigns, users

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def open_campaign(db, paper):
    """An open, non-blind campaign of ACT on Peg Insertion."""
    admin = users.create_user(db, username="owner", role="admin", password="owner-pass-1")
    return campaigns.create_campaign(db, actor=admin, data=CampaignCreate(
        task="peg_insertion", policy="ACT", planned_trials=4))


def grade(client, campaign_id: int, csrf: str, **fields) -> object:
    """Post the grading form."""
    return client.post(f"/campaigns/{campaign_id}/trials", data={"csrf_token": csrf, **fields},
                       follow_redirects=False)


def test_the_web_process_never_imports_torch(tmp_path):
    code = textwrap.dedent(f"""
        import sys
        from fastapi.testclient import TestClient
        from app.web.main import create_app
        from app.core.migrate import upgrade
        from app.core.settings import Settings
        settings = Settings(data_dir={str(tmp_path)!r}, secret_key="k")
        upgrade(settings)
        import app.web.charts, app.web.pages
        with TestClient(create_app(settings)) as client:
            assert client.get("/login").status_code == 200
            assert client.get("/static/vendor/plotly.min.js").status_code == 200
        loaded = sorted(m for m in sys.modules if m == "torch" or m.startswith("torch."))
        assert not loaded, loaded
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


def test_pages_send_strangers_to_sign_in(client, paper):
    r = client.get("/tasks/peg_insertion?criterion=success", follow_redirects=False)
    assert r.status_code == 303
    assert r.headers["location"] == "/login?next=%2Ftasks%2Fpeg_insertion%3Fcriterion%3Dsuccess"


def test_errors_are_pages_not_stack_traces(client, sign_in, paper):
    sign_in("vic")
    r = client.get("/tasks/no_such_task")
    assert r.status_code == 404 and r.headers["content-type"].startswith("text/html")
    assert "no task &#39;no_such_task&#39;" in r.text and "Traceback" not in r.text
    assert client.get("/campaigns/99999").status_code == 404


def test_grading_form_keeps_what_was_typed_when_a_stage_is_missing(client, sign_in,
                                                                   open_campaign):
    csrf = sign_in("grace")
    r = grade(client, open_campaign.id, csrf, score_1="3", notes="peg dropped late")
    assert r.status_code == 422
    assert "stage 2 (Insertion) has no score yet" in r.text
    assert 'id="score-1-3" name="score_1" value="3" checked' in r.text
    assert "peg dropped late" in r.text


def test_a_graded_trial_is_stored_once_even_if_the_form_is_sent_twice(client, sign_in, db,
                                                                      open_campaign):
    csrf = sign_in("grace")
    page = client.get(f"/campaigns/{open_campaign.id}/grade").text
    uuid = re.search(r'name="client_uuid" value="([^"]+)"', page).group(1)
    fields = dict(score_1="3", score_2="2", intervention_1="1", client_uuid=uuid,
                  station="robot-2", video_url="https://example.org/v/1")
    first = grade(client, open_campaign.id, csrf, **fields)
    assert first.status_code == 303
    assert "Trial 1 saved. HNS 0.78 · success ✓" in client.get(first.headers["location"]).text
    again = grade(client, open_campaign.id, csrf, **fields)
    assert again.status_code == 303
    assert "Trial 1 was already saved" in client.get(again.headers["location"]).text
    rows = db.exec(select(Trial).where(Trial.campaign_id == open_campaign.id)).all()
    assert len(rows) == 1 and rows[0].station == "robot-2"


def test_editing_a_trial_needs_a_reason_and_shows_its_history(client, sign_in, db,
                                                              open_campaign):
    csrf = sign_in("grace")
    grade(client, open_campaign.id, csrf, score_1="3", score_2="2")
    trial = db.exec(select(Trial).where(Trial.campaign_id == open_campaign.id)).one()
    edit = f"/trials/{trial.id}/edit"
    r = client.post(edit, data={"csrf_token": csrf, "score_1": "3", "score_2": "3",
                                "version": trial.version}, follow_redirects=False)
    assert r.status_code == 422 and "Say why you change this trial" in r.text
    r = client.post(edit, data={"csrf_token": csrf, "score_1": "3", "score_2": "3",
                                "version": trial.version, "reason": "re-watched the video"},
                    follow_redirects=False)
    assert r.status_code == 303
    page = client.get(edit).text
    assert "re-watched the video" in page and "score: 2 → 3" in page
    entries = db.exec(select(HistoryEntry).where(HistoryEntry.trial_id == trial.id)).all()
    assert [e.reason for e in entries] == ["re-watched the video"]
    # An edit of the old version is refused, and the page says why.
    r = client.post(edit, data={"csrf_token": csrf, "score_1": "1", "score_2": "1",
                                "version": trial.version, "reason": "late"})
    assert r.status_code == 409 and "changed this trial after you opened it" in r.text


def test_form_posts_need_the_session_csrf_token(client, sign_in, db, open_campaign):
    sign_in("grace")
    r = grade(client, open_campaign.id, "", score_1="3", score_2="3")
    assert r.status_code == 403 and "security token is missing" in r.text
    assert db.exec(select(Trial).where(Trial.campaign_id == open_campaign.id)).all() == []


def test_only_graders_grade_and_only_researchers_freeze(client, sign_in, open_campaign):
    csrf = sign_in("vic")
    assert client.get(f"/campaigns/{open_campaign.id}/grade").status_code == 403
    assert grade(client, open_campaign.id, csrf, score_1="3", score_2="3").status_code == 403
    r = client.post(f"/campaigns/{open_campaign.id}/status",
                    data={"csrf_token": csrf, "status": "frozen", "version": "1"})
    assert r.status_code == 403


def test_a_frozen_campaign_refuses_trials_in_the_page(client, sign_in, open_campaign):
    csrf = sign_in("rhea")
    r = client.post(f"/campaigns/{open_campaign.id}/status", follow_redirects=False,
                    data={"csrf_token": csrf, "status": "frozen", "version": "1"})
    assert r.status_code == 303
    assert "is frozen" in client.get(f"/campaigns/{open_campaign.id}/grade").text
    r = grade(client, open_campaign.id, csrf, score_1="3", score_2="3")
    assert r.status_code == 422 and "frozen" in r.text


def test_blind_campaigns_show_graders_a_code(client, sign_in, db, paper):
    owner = users.create_user(db, username="owner", role="admin", password="owner-pass-1")
    camp = campaigns.create_campaign(db, actor=owner, data=CampaignCreate(
        task="book_flip", policy="HATO", blind=True))
    sign_in("grace")
    page = client.get(f"/campaigns/{camp.id}/grade").text
    code = re.search(r'class="policy-code"[^>]*>(Policy [A-Z]\d*)<', page).group(1)
    assert "HATO" not in page
    listing = client.get("/campaigns?status=open").text
    row = re.search(rf'<a href="/campaigns/{camp.id}">.*?</tr>', listing, re.S).group(0)
    assert code in row and "HATO" not in row
    assert code in client.get("/grade").text


@pytest.mark.parametrize("fmt,ext", [("csv", "csv"), ("latex", "tex"), ("md", "md"),
                                     ("json", "json")])
def test_downloads_are_the_apis_bytes(client, sign_in, paper, fmt, ext):
    sign_in("vic")
    for name, params in [("success-matrix", "tasks=peg_insertion,cap_twist&criterion=success"),
                         ("ablation", "reference=ViTacFormer"),
                         ("long-horizon", "task=make_hamburger"),
                         ("task-detail", "task=vase_wipe")]:
        page = client.get(f"/tables/{name}.{ext}?{params}")
        api = client.get(f"/api/v1/tables/{name}?format={fmt}&{params}")
        assert page.status_code == api.status_code == 200, page.text
        assert page.content == api.content
        assert page.headers["content-type"] == api.headers["content-type"]
        assert page.headers["content-disposition"].startswith("attachment; filename=")


def test_table_pages_render_the_tables(client, sign_in, paper):
    sign_in("vic")
    page = client.get("/tables/comparison").text
    assert 'id="success-matrix"' in page and "\\begin{tabular}" in page
    page = client.get("/tables/ablation").text
    assert "ViTacFormer w/o CrossAttention" in page and 'id="ablation-fig"' in page
    page = client.get("/tables/long-horizon").text
    assert "Make Hamburger" in page and 'id="funnel-fig"' in page
    r = client.get("/tables/comparison?criterion=no_such")
    assert r.status_code == 200 and "no task with trials has a criterion" in r.text


def test_task_page_shows_rubric_leaderboard_and_charts(client, sign_in, paper):
    sign_in("vic")
    page = client.get("/tasks/peg_insertion").text
    assert "Stable grasp" in page  # a level description
    assert page.count('data-policy="') >= 8
    assert "★ best" in page and "not shown worse" in page
    for figure in ("hns-fig", "stages-fig"):
        assert f'id="{figure}"' in page
    assert 'id="funnel-fig"' in client.get("/tasks/make_hamburger").text


def test_task_page_shows_each_rows_difference_to_the_best(client, sign_in, paper):
    """Every row tested against the best shows its Δ success and Δ HNS with their intervals;
    the best row shows none, and the API's rows carry the same numbers."""
    sign_in("vic")
    page = client.get("/tasks/peg_insertion").text
    assert "Δ success vs best" in page and "Δ HNS vs best" in page
    shown = re.findall(r'data-delta-hns data-sort="([^"]+)">([^<]*)<span class="ci">', page)
    rows = client.get("/api/v1/tasks/peg_insertion/leaderboard").json()["rows"]
    tested = [r for r in rows if r["delta_hns"] is not None]
    assert len(shown) == len(tested) == 7
    dp = next(r for r in rows if r["policy"] == "DP")
    assert dp["delta_hns_ci_high"] < 0 and dp["delta_success_ci_high"] < 0
    assert f"{dp['delta_hns']:.2f}" in page


def test_empty_states_say_what_to_do(client, sign_in, rubric):
    sign_in("rhea")
    page = client.get("/tasks/peg_insertion").text
    assert "No trials on this task yet" in page and "/campaigns/new?task=peg_insertion" in page
    assert "No campaign is waiting for trials" in client.get("/").text


def test_the_planner_matches_the_library(client, sign_in):
    sign_in("rhea")
    plan = client.get("/campaigns/planner.json?p_a=0.9&p_b=0.5&n=10").json()
    assert round(plan["power"], 2) == 0.47 and plan["n_needed"] == 20
    assert client.get("/campaigns/planner.json?p_a=2&p_b=0.5&n=10").status_code == 422


def test_creating_a_campaign_from_the_form(client, sign_in, paper):
    csrf = sign_in("rhea")
    r = client.post("/campaigns/new", follow_redirects=False, data={
        "csrf_token": csrf, "task": "vase_wipe", "policy": "DP", "planned_trials": "12",
        "blind": "1"})
    assert r.status_code == 303
    page = client.get(r.headers["location"]).text
    assert "blind" in page and "12" in page
    r = client.post("/campaigns/new", data={"csrf_token": csrf, "task": "vase_wipe",
                                            "policy": "Nobody", "planned_trials": "x"})
    assert r.status_code == 422 and "whole number" in r.text


def test_admin_edits_a_rubric_weight_and_the_numbers_follow(client, sign_in, paper):
    csrf = sign_in("admin")
    before = client.get("/api/v1/tasks/peg_insertion/leaderboard").json()["rows"]
    form = {"csrf_token": csrf, "version": "1", "name": "Peg Insertion", "horizon": "short",
            "reason": "weights from the new protocol", "criterion_1_name": "success",
            "criterion_1_min_scores": "3, 2"}
    task = client.get("/api/v1/tasks/peg_insertion").json()
    for i, stage in enumerate(task["stages"], 1):
        form[f"stage_{i}_name"] = stage["name"]
        form[f"stage_{i}_weight"] = "1"
        for v, level in enumerate(stage["levels"]):
            form[f"stage_{i}_level_{v}"] = level
    r = client.post("/admin/tasks/peg_insertion", data=form, follow_redirects=False)
    assert r.status_code == 303, r.text
    after = client.get("/api/v1/tasks/peg_insertion/leaderboard").json()["rows"]
    assert {r["policy"]: r["hns"] for r in after} != {r["policy"]: r["hns"] for r in before}
    assert "weights from the new protocol" in client.get("/admin/tasks/peg_insertion").text


def test_admin_pages_need_the_admin_role(client, sign_in, paper):
    sign_in("rhea")
    for path in ("/admin", "/admin/tasks", "/admin/users", "/admin/policies"):
        assert client.get(path).status_code == 403, path
    assert client.get("/tokens").status_code == 200


def test_tokens_are_shown_once_and_work(client, sign_in):
    csrf = sign_in("grace")
    page = client.post("/tokens", data={"csrf_token": csrf, "name": "laptop"}).text
    token = re.search(r'id="new-token">(vte_[^<]+)<', page).group(1)
    client.cookies.clear()
    me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
    assert me.json()["username"] == "grace"


def test_plotly_is_served_locally(client):
    r = client.get("/static/vendor/plotly.min.js", headers={"Accept-Encoding": "gzip"})
    assert r.status_code == 200 and "immutable" in r.headers["cache-control"]
    assert b"plotly" in r.content[:2000].lower()


def test_graders_do_not_see_results_of_a_task_with_an_open_blind_campaign(client, sign_in, db,
                                                                          paper):
    owner = users.create_user(db, username="owner", role="admin", password="owner-pass-1")
    camp = campaigns.create_campaign(db, actor=owner, data=CampaignCreate(
        task="book_flip", policy="HATO", blind=True))
    sign_in("grace")
    page = client.get("/tasks/book_flip").text
    assert "Results are hidden while a blind campaign runs" in page
    assert 'data-policy="HATO"' not in page
    assert 'data-policy="HATO"' in client.get("/tasks/cap_twist").text
    campaigns.update_campaign(db, campaign_id=camp.id, if_match=None, actor=owner,
                              data=CampaignUpdate(status="frozen", version=1))
    assert 'data-policy="HATO"' in client.get("/tasks/book_flip").text
