"""Fixtures for the dashboard tests: a signed-in TestClient, and for browser tests a real
uvicorn process on a free port with a fresh SQLite data dir, driven by Playwright + Chromium."""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from sqlmodel import Session

from app.core.db import create_db_engine
from app.core.migrate import upgrade
from app.core.settings import Settings
from app.models import CampaignCreate, PolicyCreate, Role
from app.services import campaigns, policies, seed, users

ROOT = Path(__file__).resolve().parents[3]
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
PASSWORDS = {"admin": "admin-pass-1", "rhea": "researcher-pass-1", "grace": "grader-pass-1",
             "vic": "viewer-pass-1"}
ROLES = {"admin": Role.admin, "rhea": Role.researcher, "grace": Role.grader, "vic": Role.viewer}


@pytest.fixture
def database_url(tmp_path, sqlite_template) -> Iterator[str]:
    """Pages are tested on SQLite only (the service's tests cover PostgreSQL)."""
    import shutil

    path = tmp_path / "db" / "vitaceval.sqlite"
    path.parent.mkdir()
    shutil.copy(sqlite_template, path)
    yield f"sqlite:///{path}"


def csrf_of(html: str) -> str:
    """The first CSRF token in a page."""
    return re.search(r'name="csrf_token" value="([^"]+)"', html).group(1)


@pytest.fixture
def sign_in(client, db) -> Callable[[str], str]:
    """Create one of the standard users and sign the test client in; returns its CSRF token."""

    def login(username: str) -> str:
        users.create_user(db, username=username, role=ROLES[username],
                          password=PASSWORDS[username])
        page = client.get("/login")
        r = client.post("/login", data={"username": username, "password": PASSWORDS[username],
                                        "csrf_token": csrf_of(page.text), "next": "/"},
                        follow_redirects=False)
        assert r.status_code == 303, r.text
        return csrf_of(client.get("/").text)

    return login


# --- the live server -------------------------------------------------------------------------


@dataclass(frozen=True)
class LiveServer:
    """A running vitaceval: its URL, data dir and the ids the tests need."""

    url: str
    data_dir: Path
    campaign_id: int
    blind_campaign_id: int
    admin_token: str
    storage_root: Path  # shared storage whose datasets and checkpoints may be registered


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _prepare(data_dir: Path) -> tuple[int, int, str]:
    """Migrate, load the paper's benchmark and trials, users, a fresh policy and campaigns."""
    settings = Settings(data_dir=data_dir)
    upgrade(settings)
    engine = create_db_engine(settings)
    with Session(engine, expire_on_commit=False) as session:
        seed.seed_paper(session, with_trials=True)
        for name, role in ROLES.items():
            users.create_user(session, username=name, role=role, password=PASSWORDS[name])
        admin = users.get_user(session, username="admin")
        policies.create_policy(session, actor=admin, data=PolicyCreate(
            benchmark="vitacformer", name="Newcomer", role="baseline", family="test"))
        camp = campaigns.create_campaign(session, actor=admin, data=CampaignCreate(
            task="peg_insertion", policy="Newcomer", planned_trials=3))
        blind = campaigns.create_campaign(session, actor=admin, data=CampaignCreate(
            task="cap_twist", policy="ACT", planned_trials=5, blind=True))
        token = users.create_token(session, user=admin, name="tests").token
        ids = camp.id, blind.id
    engine.dispose()
    return ids[0], ids[1], token


@pytest.fixture(scope="session")
def _prepared(tmp_path_factory) -> tuple[Path, tuple[int, int, str]]:
    """A data dir ``_prepare`` filled, made once per worker; each module's server gets a copy."""
    template = tmp_path_factory.mktemp("live-template")
    return template, _prepare(template)


@pytest.fixture(scope="module")
def live_server(tmp_path_factory, _prepared) -> Iterator[LiveServer]:
    """``uvicorn app.web.main:create_app`` in its own process, on a free localhost port, on a
    fresh copy of the prepared data dir (one server and database per test module)."""
    template, (campaign_id, blind_id, token) = _prepared
    data_dir = tmp_path_factory.mktemp("live-data")
    shutil.copytree(template, data_dir, dirs_exist_ok=True)
    port = _free_port()
    storage_root = tmp_path_factory.mktemp("live-storage")
    env = {**os.environ, "VITACEVAL_DATA_DIR": str(data_dir), "PYTHONPATH": str(ROOT),
           "VITACEVAL_STORAGE_ROOTS": json.dumps([str(storage_root)])}
    log = (data_dir / "server.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "--factory", "app.web.main:create_app", "--host",
         "127.0.0.1", "--port", str(port), "--log-level", "warning"],
        cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_until_up(url, proc)
        yield LiveServer(url, data_dir, campaign_id, blind_id, token, storage_root)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def _wait_until_up(url: str, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 180  # a busy CI box: importing the app alone took 30 s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited with {proc.returncode}")
        try:
            if httpx.get(f"{url}/api/v1/health", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError("the server did not come up within 180 s")


@pytest.fixture(scope="module")
def browser() -> Iterator:
    """Headless Debian Chromium through Playwright (skipped where there is none): one per
    module, because Playwright's sync API keeps an event loop running in the worker's main
    thread while it is open, and later tests there call ``asyncio.run``; every test gets fresh
    contexts (``page_for``), so no cookie or storage is shared."""
    sync_api = pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (.ci/run installs it with apt-get)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        yield b
        b.close()


@pytest.fixture
def page_for(browser, live_server) -> Iterator[Callable]:
    """A fresh browser page signed in as one of the standard users."""
    contexts = []

    def make(username: str | None, *, width: int = 1280, height: int = 900):
        ctx = browser.new_context(viewport={"width": width, "height": height},
                                  accept_downloads=True, base_url=live_server.url)
        contexts.append(ctx)
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.js_errors = errors
        if username:
            login(page, username)
        return page

    yield make
    for ctx in contexts:
        ctx.close()


def login(page, username: str) -> None:
    """Sign in with the keyboard only: type, Tab, type, Enter."""
    page.goto("/login")
    page.wait_for_function("() => document.activeElement && document.activeElement.id === 'username'")
    page.keyboard.type(username)
    page.keyboard.press("Tab")
    page.keyboard.type(PASSWORDS[username])
    with page.expect_navigation():
        page.keyboard.press("Enter")
    assert "/login" not in page.url, page.content()[:2000]


@pytest.fixture
def shot() -> Callable:
    """Save a full-page screenshot to test-artifacts/ (gitignored) for a person to look at."""

    def save(page, name: str) -> Path:
        ARTIFACTS.mkdir(exist_ok=True)
        path = ARTIFACTS / f"{name}.png"
        page.screenshot(path=str(path), full_page=True)
        return path

    return save


# --- offline evaluation: a synthetic dataset and a tiny trained checkpoint ------------------


@pytest.fixture(scope="session")
def offline_root(tmp_path_factory) -> Path:
    """A folder for the session's synthetic dataset and checkpoint."""
    return tmp_path_factory.mktemp("offline-pages")


@pytest.fixture(scope="session")
def synth_dataset(offline_root) -> Path:
    """A small synthetic visuo-tactile LeRobot dataset (6 episodes of 40 frames)."""
    from app.offline.synth import synthesize

    return Path(synthesize(offline_root / "data", episodes=6, seed=3, frames=40, height=24,
                           width=32))


@pytest.fixture(scope="session")
def tiny_checkpoint(offline_root, synth_dataset) -> Path:
    """A tiny ViTacFormer trained for a few steps on part of the dataset (once per session)."""
    from app.offline.models import ModelConfig
    from app.offline.train import TrainOptions, train_policy

    tiny = ModelConfig(hidden_dim=32, n_heads=4, ff_dim=32, latent_dim=4,
                       backbone_channels=(4, 8, 8, 8))
    out = train_policy(synth_dataset, offline_root / "ckpt", TrainOptions(
        policy="vitacformer", steps=12, batch_size=8, model=tiny, chunk_size=4))
    return Path(out.out_dir)
