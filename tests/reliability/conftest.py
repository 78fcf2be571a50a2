"""Fixtures for the reliability tests: the service fixtures of ``tests/app`` (a fresh database per
test on SQLite and PostgreSQL, the app, users, a live server), a database filled with every kind
of row a lab's record holds, and the ``vitaceval`` command line as a user runs it."""

# The service fixtures are imported by name, so fixture arguments reuse those names.
# ruff: noqa: F811

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import typer
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlmodel import Session, select
from typer.testing import CliRunner

from app.cli import register
from app.core.settings import Settings, get_settings
from app.models import Checkpoint, CheckpointArtifact, Dataset, Job, Policy, Role
from app.services import seed, users
from app.web.main import create_app
from tests.app._video import write_video
from tests.app.conftest import (  # noqa: F401 - fixtures, shared with the service tests
    PG_ADMIN_URL,
    ROOT,
    LiveServer,
    admin,
    app,
    client,
    create_pg_database,
    database_url,
    db,
    drop_pg_database,
    grader,
    live_server,
    make_user,
    paper,
    pg_template,
    pg_url,
    researcher,
    rubric,
    settings,
    sqlite_template,
)
from vitaceval.client import Client

API = "/api/v1"
PASSWORD = "correct-horse-battery"


@dataclass
class World:
    """What ``filled`` stored, to look for after a backup, restore or copy."""

    tokens: dict[str, str] = field(default_factory=dict)  # username -> bearer token
    blind_campaign: int = 0
    snapshot: int = 0
    edited_trial: int = 0
    exports: dict[str, bytes] = field(default_factory=dict)


def ok(r, status: int = 200):
    """The JSON of a response that must have ``status``."""
    assert r.status_code == status, r.text
    return r.json()


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def populate(client, make_user) -> World:
    """The paper's trials plus users with passwords and tokens, a blind campaign, double grades
    with an adjudication, an edited trial (history with a reason), a schedule and a snapshot."""
    world = World()
    for role in ("admin", "researcher", "grader", "viewer"):
        headers = make_user(role, username=f"{role}1", password=PASSWORD)
        world.tokens[f"{role}1"] = headers["Authorization"].removeprefix("Bearer ")
    res, gr = bearer(world.tokens["researcher1"]), bearer(world.tokens["grader1"])
    ann = make_user("grader", username="ann", password=PASSWORD)
    blind = ok(client.post(f"{API}/campaigns", headers=res,
                           json={"task": "cap_twist", "policy": "ACT", "blind": True}), 201)
    world.blind_campaign = blind["id"]
    ok(client.post(f"{API}/trials", headers=gr, json={
        "campaign_id": blind["id"], "scores": [{"score": 3}, {"score": 1}]}), 201)
    double = ok(client.post(f"{API}/campaigns", headers=res, json={
        "task": "peg_insertion", "policy": "ViTacFormer", "grades_per_trial": 2}), 201)
    t = ok(client.post(f"{API}/trials", headers=gr, json={
        "campaign_id": double["id"], "scores": [{"score": 3}, {"score": 3}]}), 201)
    ok(client.post(f"{API}/trials/{t['id']}/grades", headers=ann,
                   json={"scores": [{"score": 1}, {"score": 3}]}), 201)
    ok(client.post(f"{API}/trials/{t['id']}/adjudication", headers=res,
                   json={"scores": [{"score": 3}, {"score": 3}], "reason": "the video"}))
    edited = ok(client.post(f"{API}/trials", headers=gr, json={
        "campaign_id": blind["id"], "scores": [{"score": 2}, {"score": 2}],
        "notes": "tab\there, ünïcode, line\nbreak"}), 201)
    ok(client.patch(f"{API}/trials/{edited['id']}", headers=gr, json={
        "version": edited["version"], "scores": [{"score": 1}, {"score": 2}],
        "reason": "regraded from the video"}))
    world.edited_trial = edited["id"]
    camps = ok(client.get(f"{API}/campaigns", headers=res, params={"limit": 1000}))["items"]
    peg = [c["id"] for c in camps if c["task"] == "peg_insertion" and not c.get("blind")][:2]
    ok(client.post(f"{API}/schedules", headers=res, json={
        "task": "peg_insertion", "campaign_ids": peg, "n_blocks": 2,
        "initial_conditions": ["left", "right"]}), 201)
    frozen = [c["id"] for c in camps if c["task"] in ("book_flip", "make_hamburger")]
    world.snapshot = ok(client.post(f"{API}/snapshots", headers=res, json={
        "name": "RSS camera-ready", "campaign_ids": frozen}), 201)["id"]
    world.exports = snapshot_exports(client, res, world.snapshot)
    return world


@pytest.fixture(scope="session")
def filled_templates(request, tmp_path_factory, sqlite_template):
    """Per engine, built once: a database ``populate`` filled, and what it stored."""
    made: dict[str, tuple[str, World]] = {}

    def get(kind: str) -> tuple[str, World]:
        if kind not in made:
            folder = tmp_path_factory.mktemp(f"filled-{kind}")
            if kind == "sqlite":
                shutil.copy(sqlite_template, folder / "vitaceval.sqlite")
                url = f"sqlite:///{folder / 'vitaceval.sqlite'}"
            else:
                url = pg_url(create_pg_database(request.getfixturevalue("pg_template")))
            made[kind] = (url, _populate_at(url, folder))
        return made[kind]

    yield get
    for url, _ in made.values():
        if not url.startswith("sqlite"):
            drop_pg_database(make_url(url).database)


def _populate_at(url: str, folder: Path) -> World:
    application = create_app(Settings(data_dir=folder / "data", database_url=url,
                                      secret_key="test-secret-key"))
    try:
        with TestClient(application) as client, \
                Session(application.state.engine, expire_on_commit=False) as session:
            def make(role, username, password):
                user = users.create_user(session, username=username, role=Role(role),
                                         password=password)
                return bearer(users.create_token(session, user=user).token)

            seed.seed_paper(session, with_trials=True)
            world = populate(client, make)
            _station_and_arena_rows(client, session, world, folder)
            _offline_rows(session)
            _browser_session(client)
            return world
    finally:
        application.state.engine.dispose()


def _station_and_arena_rows(client, session: Session, world: World, folder: Path) -> None:
    """An arena with one recorded pair; a station run of a schedule slot with its video, the
    trial graded for that slot with stage marks, and an upload still in progress."""
    res, gr = bearer(world.tokens["researcher1"]), bearer(world.tokens["grader1"])
    arena = ok(client.post(f"{API}/arenas", headers=res, json={
        "name": "Cap Twist arena", "policies": ["ACT", "DP", "HATO"], "tasks": ["cap_twist"],
        "open_tasks": ["stack the cups"], "seed": 3}), 201)
    draw = ok(client.post(f"{API}/arenas/{arena['id']}/draws", headers=res), 201)
    ok(client.post(f"{API}/arenas/{arena['id']}/pairs", headers=res, json={
        "draw_id": draw["id"], "task": "cap_twist", "a": {"scores": [3, 2]},
        "b": {"scores": [1, 0]}, "preference": "A", "reason": "A finished the twist"}), 201)
    ok(client.post(f"{API}/sites/members", headers=res, json={"site": "lab-a", "username": "grader1"}), 201)
    ok(client.post(f"{API}/sites/shares", headers=res, json={"site": "lab-b", "with_site": "lab-a",
                                                             "arena_id": arena["id"]}), 201)
    station_user = users.create_user(session, username="robot", role=Role.grader, password=None)
    token = users.create_token(session, user=station_user, station="robot-1").token
    listed = ok(client.get(f"{API}/schedules", headers=res))
    schedule = (listed["items"] if isinstance(listed, dict) else listed)[0]
    schedule = ok(client.get(f"{API}/schedules/{schedule['id']}", headers=res))
    ok(client.post(f"{API}/schedules/{schedule['id']}/station", headers=res,
                   json={"station": "robot-1"}))
    station = TestClient(client.app, headers={"Authorization": f"Bearer {token}"})
    video = Client("http://testserver", token, http=station).upload_video(
        write_video(folder / "run.mp4"))
    slot = schedule["slots"][0]
    ok(station.post(f"{API}/station/runs", json={
        "client_uuid": str(uuid.uuid4()), "slot_id": slot["id"], "exit_status": 0,
        "started_at": "2026-12-23T10:00:00Z", "ended_at": "2026-12-23T10:01:00Z",
        "video_sha256": video.sha256}), 201)
    trial = ok(client.post(f"{API}/trials", headers=gr, json={
        "campaign_id": slot["campaign_id"], "schedule_slot_id": slot["id"],
        "scores": [{"score": 3}, {"score": 2}]}), 201)
    ok(client.put(f"{API}/trials/{trial['id']}/stage-marks", headers=gr,
                  json={"marks": [{"stage": 1, "at_s": 0.8}, {"stage": 2, "at_s": 1.6}]}))
    ok(client.post(f"{API}/videos/uploads", headers=res,
                   json={"sha256": "c" * 64, "size_bytes": 10_000}))


def _offline_rows(session: Session) -> None:
    """A checkpoint with its stored files, a dataset and a finished offline evaluation, as the
    registry and the job worker write them."""
    policy = session.exec(select(Policy).where(Policy.name == "ViTacFormer")).one()
    ck = Checkpoint(policy_id=policy.id, name="step-100k", uri="store://ab", sha256="ab" * 32,
                    step=100_000, attributes={"lr": 1e-4, "epochs": 100}, notes="best")
    session.add(ck)
    session.flush()
    data = Dataset(name="peg-heldout", path="/data/peg", format="lerobot-v3",
                   episodes=[40, 41, 42], lengths={"40": 812}, content_hash="cd" * 32,
                   details={"fps": 30})
    session.add_all([data, CheckpointArtifact(
        checkpoint_id=ck.id, path="/store/ab", stored=True, sha256="ab" * 32,
        size_bytes=1_100_000_000, files={"model.safetensors": "ef" * 32},
        source_format="vitacformer-official", aliases=["best"], inspection="ok")])
    session.flush()
    session.add(Job(kind="evaluate", status="succeeded", progress=1.0, spec={"stride": 10},
                    result={"l1": 0.0812345678901234, "windows": 3}, checkpoint_id=ck.id,
                    dataset_id=data.id, attempts=1, worker="host-1"))
    session.commit()


def _browser_session(client: TestClient) -> None:
    """A signed-in browser session (a user_session row)."""
    page = client.get("/login")
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', page.text).group(1)
    r = client.post("/login", data={"username": "viewer1", "password": PASSWORD,
                                    "csrf_token": csrf, "next": "/"}, follow_redirects=False)
    assert r.status_code == 303, r.text


@pytest.fixture
def filled(database_url, filled_templates) -> World:
    """The test's database, filled by ``populate`` (a copy of the session's filled template).
    Ask for it before ``client`` or ``app``: it replaces the database they would open."""
    kind = "sqlite" if database_url.startswith("sqlite") else "postgres"
    template, world = filled_templates(kind)
    if kind == "sqlite":
        shutil.copy(make_url(template).database, make_url(database_url).database)
    else:
        name = make_url(database_url).database
        drop_pg_database(name)
        engine = create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT")
        with engine.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}" TEMPLATE "{make_url(template).database}"'))
        engine.dispose()
    return world


def snapshot_exports(client, headers, sid: int) -> dict[str, bytes]:
    """A snapshot's trial CSV and two of its tables, as bytes."""
    out = {"trials.csv": client.get(f"{API}/snapshots/{sid}/trials.csv", headers=headers)}
    out["long-horizon.latex"] = client.get(f"{API}/snapshots/{sid}/tables/long-horizon",
                                           headers=headers,
                                           params={"task": "make_hamburger", "format": "latex"})
    for name, r in out.items():
        assert r.status_code == 200, (name, r.text)
    return {name: r.content for name, r in out.items()}


@pytest.fixture
def cli(settings, monkeypatch):
    """The service's commands in this process, configured through the environment."""
    monkeypatch.setenv("VITACEVAL_DATA_DIR", str(settings.data_dir))
    monkeypatch.setenv("VITACEVAL_DATABASE_URL", settings.database_url)
    monkeypatch.setenv("VITACEVAL_SECRET_KEY", "test-secret-key")
    get_settings.cache_clear()
    root = typer.Typer()
    register(root)
    runner = CliRunner()

    def run(*args: str, url: str | None = None):
        if url is not None:
            monkeypatch.setenv("VITACEVAL_DATABASE_URL", url)
        get_settings.cache_clear()
        try:
            return runner.invoke(root, list(args))
        finally:
            monkeypatch.setenv("VITACEVAL_DATABASE_URL", settings.database_url)
            get_settings.cache_clear()

    yield run
    get_settings.cache_clear()


def vitaceval(*args: str, url: str, data_dir: Path, **kw) -> subprocess.Popen:
    """``vitaceval ARGS`` as a process of its own (for killing it)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "VITACEVAL_DATA_DIR": str(data_dir),
           "VITACEVAL_DATABASE_URL": url, "VITACEVAL_SECRET_KEY": "test-secret-key"}
    return subprocess.Popen([sys.executable, "-m", "app", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **kw)


@pytest.fixture
def empty_url(database_url, tmp_path):
    """A URL of a database that does not exist yet, of the test's engine (created for
    PostgreSQL, an absent file for SQLite), dropped afterwards."""
    made: list[str] = []

    def make(engine: str | None = None) -> str:
        kind = engine or ("sqlite" if database_url.startswith("sqlite") else "postgres")
        if kind == "sqlite":
            return f"sqlite:///{tmp_path / f'empty-{uuid.uuid4().hex[:6]}' / 'vitaceval.sqlite'}"
        made.append(create_pg_database())
        return pg_url(made[-1])

    yield make
    for name in made:
        drop_pg_database(name)


def scalar(url: str, sql: str):
    """One value read by a connection of its own."""
    engine = create_engine(url)
    try:
        with engine.connect() as conn:
            return conn.execute(text(sql)).scalar()
    finally:
        engine.dispose()
