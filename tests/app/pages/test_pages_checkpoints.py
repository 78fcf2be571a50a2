"""The checkpoint and offline-evaluation pages through the ASGI app (no browser): roles, CSRF,
uploads into the store, datasets, launching and cancelling evaluations, linked campaigns."""

from __future__ import annotations

import hashlib
import json
import re

import pytest
from sqlmodel import select

from app.models import CampaignCreate, Job, PolicyCreate, StageScoreBase, TrialCreate
from app.services import campaigns, policies, registry, trials, users

WEIGHTS = b"\x00fake-weights" * 50


@pytest.fixture
def roots(settings, synth_dataset):
    """Let the server read the session's synthetic dataset by path."""
    settings.storage_roots = [synth_dataset.parent]
    return settings


def policy_id(client, name: str) -> str:
    """The id the upload form's policy menu gives ``name``."""
    html = client.get("/checkpoints/new").text
    return re.search(rf'<option value="(\d+)"[^>]*>{re.escape(name)}\b', html).group(1)


def upload(client, csrf: str | None, *, policy: str = "ViTacFormer", name: str = "model.pt",
           body: bytes = WEIGHTS, **fields):
    data = {"policy_id": policy_id(client, policy), **fields}
    if csrf is not None:
        data["csrf_token"] = csrf
    return client.post("/checkpoints/upload", data=data, files=[("files", (name, body))],
                       follow_redirects=False)


def test_viewers_read_but_only_researchers_change(client, sign_in, rubric):
    csrf = sign_in("vic")
    page = client.get("/checkpoints")
    assert page.status_code == 200 and "No checkpoints yet" in page.text
    assert "ask one to upload" in page.text and 'href="/checkpoints/new"' not in page.text
    assert client.get("/checkpoints/new").status_code == 403
    r = client.post("/checkpoints/register", data={"csrf_token": csrf, "path": "/tmp"},
                    follow_redirects=False)
    assert r.status_code == 403 and "researcher role" in r.text
    assert client.post("/datasets", data={"csrf_token": csrf, "path": "/tmp"}).status_code == 403
    assert "Register a dataset" not in client.get("/datasets").text


def test_an_upload_without_the_csrf_token_is_refused(client, sign_in, rubric, settings):
    sign_in("rhea")
    r = upload(client, None)
    assert r.status_code == 403 and "security token" in r.text
    assert not settings.checkpoint_store.exists() or not any(
        p.is_file() for p in settings.checkpoint_store.rglob("*"))


def test_upload_through_the_page_stores_the_file_and_lists_it(client, sign_in, rubric, settings):
    csrf = sign_in("rhea")
    r = upload(client, csrf, aliases="paper, best", task="peg_insertion")
    assert r.status_code == 303, r.text
    ckpt_id = int(r.headers["location"].rsplit("/", 1)[1])
    sha = hashlib.sha256(WEIGHTS).hexdigest()
    stored = settings.checkpoint_store / sha / "model.pt"
    assert stored.read_bytes() == WEIGHTS
    page = client.get(f"/checkpoints/{ckpt_id}")
    assert "stored" in page.text and "inspection pending" in page.text
    listing = client.get("/checkpoints").text
    row = re.search(rf'<tr data-checkpoint="{ckpt_id}">.*?</tr>', listing, re.S).group(0)
    assert sha[:12] in row and "model.pt" in row and "pending" in row
    assert re.findall(r'badge-alias">(\w+)<', row) == ["best", "paper"]


def test_refused_uploads_say_why_in_the_page(client, sign_in, rubric, settings):
    csrf = sign_in("rhea")
    settings.max_checkpoint_bytes = 4096
    r = upload(client, csrf, body=b"\0" * 10_000)
    assert r.status_code == 413 and "larger than the limit" in r.text
    assert 'id="upload-form"' in r.text  # the form again, with the reason in it
    r = upload(client, csrf, name="run.exe")
    assert r.status_code == 422 and "is not a checkpoint file" in r.text
    assert not any(p.is_file() for p in settings.checkpoint_store.rglob("*"))


def test_register_by_path_outside_the_roots_is_refused_in_the_page(client, sign_in, rubric,
                                                                    roots, tmp_path):
    csrf = sign_in("rhea")
    outside = tmp_path / "elsewhere.pt"
    outside.write_bytes(WEIGHTS)
    r = client.post("/checkpoints/register", data={
        "csrf_token": csrf, "policy_id": policy_id(client, "ACT"), "path": str(outside)})
    assert r.status_code == 403 and "outside the storage roots" in r.text
    assert 'id="register-form"' in r.text and str(outside) in r.text



def test_the_evaluation_form_queues_a_job_and_refuses_training_episodes(
        client, db, sign_in, rubric, roots, synth_dataset):
    csrf = sign_in("rhea")
    r = client.post("/datasets", data={"csrf_token": csrf, "path": str(synth_dataset),
                                       "name": "synthetic"}, follow_redirects=False)
    assert r.status_code == 303, r.text
    assert "6 episodes" in client.get("/datasets").text
    dataset = registry.list_datasets(db)[0]
    ckpt_id = int(upload(client, csrf).headers["location"].rsplit("/", 1)[1])
    # What an inspection found: trained on episodes 0-3 of this very dataset.
    registry.apply_inspection(db, checkpoint_id=ckpt_id, result={
        "source_format": "native", "io_spec": {"chunk_size": 4},
        "provenance": {"training_episodes": [0, 1, 2, 3],
                       "dataset": {"content_hash": dataset.content_hash}}})
    db.commit()
    form = {"csrf_token": csrf, "dataset_id": str(dataset.id)}

    r = client.post(f"/checkpoints/{ckpt_id}/evaluations", data={**form, "episodes": "3-5"})
    assert r.status_code == 422 and "trained on episode(s) 3" in r.text
    assert 'value="3-5"' in r.text and db.exec(select(Job).where(Job.kind == "evaluate")).all() == []

    r = client.post(f"/checkpoints/{ckpt_id}/evaluations",
                    data={**form, "episodes": "3-5", "allow_training_episodes": "1"},
                    follow_redirects=False)
    assert r.status_code == 303
    job = db.exec(select(Job).where(Job.kind == "evaluate")).one()
    assert job.status == "queued" and job.spec["episodes"] == [3, 4, 5]
    assert job.spec["allow_training_episodes"] is True and job.dataset_id == dataset.id
    page = client.get(f"/checkpoints/{ckpt_id}").text
    assert f'data-job="{job.id}" data-status="queued"' in page and "data-cancel" in page

    r = client.post(f"/evaluations/{job.id}/cancel", data={"csrf_token": csrf},
                    follow_redirects=False)
    assert r.status_code == 303
    db.refresh(job)
    assert job.status == "cancelled"


def _report() -> dict:
    frames = list(range(5))
    return {
        "episodes": [4, 5], "training_overlap": [],
        "metrics": {"action_l1": 0.21, "action_l1_std": 0.02, "action_l1_joint": 0.05,
                    "action_l1_by_group": {"arm": {"normalized": 0.2, "joint_units": 0.04}},
                    "tactile_l1": 0.08, "tactile_l1_std": 0.02},
        "trivial": {"action_l1": 0.3, "action_l1_joint": 0.07,
                    "action_l1_by_group": {"arm": {"normalized": 0.25, "joint_units": 0.05}},
                    "tactile_l1": 0.12},
        "latency_ms": {"p50": 12.5, "p95": 140.0, "budget_ms": 100.0, "device": "cpu"},
        "throughput": {"episodes_per_s": 3.0, "windows": 80},
        "traces": [{"episode": e, "frame": frames,
                    "action": {"names": ["arm.x"], "recorded": [[0.1 * f] for f in frames],
                               "predicted": [[0.1 * f + 0.01] for f in frames]},
                    "tactile": {"recorded": [[0.0, 1.0] for _ in frames],
                                "predicted": [[0.1, 0.9] for _ in frames]}}
                   for e in (4, 5)],
    }


def test_a_finished_report_shows_metrics_verdict_latency_and_traces(client, db, sign_in,
                                                                     rubric):
    csrf = sign_in("rhea")
    ckpt_id = int(upload(client, csrf).headers["location"].rsplit("/", 1)[1])
    job = Job(kind="evaluate", status="succeeded", progress=1.0, checkpoint_id=ckpt_id,
              spec={"episodes": None}, result=_report())
    db.add(job)
    db.commit()
    client.cookies.clear()
    sign_in("vic")
    page = client.get(f"/checkpoints/{ckpt_id}?episode=5").text
    assert 'data-verdict="yes"' in page
    row = re.search(r'data-metric="Future-tactile L1 \(normalised\)">(.*?)</tr>', page, re.S)
    assert "0.0800" in row.group(1) and "± 0.0200" in row.group(1) and "0.1200" in row.group(1)
    assert "12.5 / 140.0 ms" in page and "p50 within, p95 over" in page
    figure = json.loads(re.search(r'id="tactile-fig">(.*?)</script>', page, re.S).group(1))
    assert figure["layout"]["title"]["text"].startswith("Episode 5")
    assert [(t["name"], t["line"]["dash"]) for t in figure["data"]] == [
        ("tactile 0", "solid"), ("tactile 0", "dash"), ("tactile 1", "solid"), ("tactile 1", "dash")]
    assert 'id="action-fig"' in page and 'id="eval-form"' not in page  # a viewer reads only


def test_the_checkpoint_page_shows_linked_campaign_numbers_equal_to_the_leaderboard(
        client, db, sign_in, rubric, make_user):
    csrf = sign_in("rhea")
    admin = users.create_user(db, username="owner", role="admin", password="owner-pass-1")
    policies.create_policy(db, actor=admin, data=PolicyCreate(
        benchmark="vitacformer", name="Newcomer", role="baseline", family="test"))
    ckpt_id = int(upload(client, csrf, policy="Newcomer").headers["location"].rsplit("/", 1)[1])
    camp = campaigns.create_campaign(db, actor=admin, data=CampaignCreate(
        task="peg_insertion", policy="Newcomer", planned_trials=4, checkpoint_id=ckpt_id))
    for s1, s2, intervene in [(3, 3, False), (3, 2, True), (1, 0, False), (3, 3, False)]:
        trials.create_trial(db, actor=admin, data=TrialCreate(campaign_id=camp.id, scores=[
            StageScoreBase(score=s1, intervention=intervene),
            StageScoreBase(score=s2)]))
    board = client.get("/api/v1/tasks/peg_insertion/leaderboard",
                       headers=make_user("viewer")).json()
    row = next(r for r in board["rows"] if r["policy"] == "Newcomer")

    page = client.get(f"/checkpoints/{ckpt_id}").text
    card = re.search(r'data-linked-task="peg_insertion">(.*?)</table>', page, re.S).group(1)
    cell = lambda attr: re.sub(r"<[^>]+>", " ", re.search(  # noqa: E731
        rf"<td[^>]*{attr}[^>]*>(.*?)</td>", card, re.S).group(1)).split()
    assert cell("data-n") == [str(row["n"])]
    hns = cell("data-hns")
    assert hns[0] == f"{row['hns']:.2f}"
    assert " ".join(hns[1:]) == f"[{row['hns_ci_low']:.2f}, {row['hns_ci_high']:.2f}]"
    for name, s in row["success"].items():
        assert cell(f'data-criterion="{name}"')[0] == f"{s['k']}/{s['n']}"
    assert f'/campaigns/{camp.id}"' in page
