"""Fixtures for the service tests: a fresh, migrated database per test on SQLite and on
PostgreSQL (the ``database_url`` fixture is parametrized over both), the app, a client,
users with tokens, and the seed paper's data."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlmodel import Session

from app.core.migrate import upgrade
from app.core.settings import Settings
from app.models import Role
from app.services import seed, users
from app.web.main import create_app

PG_ADMIN_URL = os.environ.get("VITACEVAL_TEST_POSTGRES",
                              "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")
ROOT = Path(__file__).resolve().parents[2]
PAPER_CSV = ROOT / "scoring" / "data" / "vitacformer_trials.csv"


def _pg_admin():
    return create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT", pool_pre_ping=True)


def pg_url(name: str) -> str:
    """The URL of database ``name`` on the test server."""
    return make_url(PG_ADMIN_URL).set(database=name).render_as_string(hide_password=False)


def create_pg_database(template: str | None = None) -> str:
    """A new database (optionally copied from ``template``); returns its name."""
    name = f"vt_{uuid.uuid4().hex[:16]}"
    engine = _pg_admin()
    with engine.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'
                          + (f' TEMPLATE "{template}"' if template else "")))
    engine.dispose()
    return name


def drop_pg_database(name: str) -> None:
    """Drop a test database, disconnecting whoever is still connected."""
    engine = _pg_admin()
    with engine.connect() as conn:
        conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    engine.dispose()


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory) -> Path:
    """A migrated SQLite file that each test copies."""
    folder = tmp_path_factory.mktemp("sqlite-template")
    upgrade(Settings(data_dir=folder, secret_key="t"))
    return folder / "vitaceval.sqlite"


@pytest.fixture(scope="session")
def pg_template() -> Iterator[str | Exception]:
    """A migrated PostgreSQL database that each test copies (or why there is none)."""
    try:
        engine = _pg_admin()
        with engine.connect():
            pass
        engine.dispose()
    except Exception as exc:  # noqa: BLE001 - any failure to connect means "skip"
        yield exc
        return
    name = create_pg_database()
    upgrade(Settings(database_url=pg_url(name), secret_key="t"))
    yield name
    drop_pg_database(name)


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def database_url(request, tmp_path, sqlite_template) -> Iterator[str]:
    """A fresh, migrated database for one test: SQLite, then PostgreSQL."""
    if request.param == "sqlite":
        path = tmp_path / "db" / "vitaceval.sqlite"
        path.parent.mkdir()
        shutil.copy(sqlite_template, path)
        yield f"sqlite:///{path}"
        return
    template = request.getfixturevalue("pg_template")
    if isinstance(template, Exception):
        pytest.skip(f"PostgreSQL at {make_url(PG_ADMIN_URL).host}:5432 is not reachable "
                    f"({type(template).__name__}); start it to run the postgres tests")
    name = create_pg_database(template)
    yield pg_url(name)
    drop_pg_database(name)


@pytest.fixture
def second_database_url(database_url, request, tmp_path, sqlite_template) -> Iterator[str]:
    """Another fresh database of the same kind as ``database_url`` (two-world tests)."""
    if database_url.startswith("sqlite"):
        path = tmp_path / "db2" / "vitaceval.sqlite"
        path.parent.mkdir()
        shutil.copy(sqlite_template, path)
        yield f"sqlite:///{path}"
        return
    name = create_pg_database(request.getfixturevalue("pg_template"))
    yield pg_url(name)
    drop_pg_database(name)


@pytest.fixture
def settings(database_url, tmp_path) -> Settings:
    """Settings for one test (own data dir, fixed secret, small upload limit)."""
    return Settings(data_dir=tmp_path / "data", database_url=database_url,
                    secret_key="test-secret-key", max_upload_bytes=2 * 1024 * 1024)


@pytest.fixture
def app(settings):
    """The application, on the test's database."""
    application = create_app(settings)
    yield application
    application.state.engine.dispose()


@pytest.fixture
def client(app) -> Iterator[TestClient]:
    """An HTTP client for the app (no credentials)."""
    with TestClient(app) as c:
        yield c


@pytest.fixture
def db(app) -> Iterator[Session]:
    """A session on the test's database, for setting up and checking what is stored."""
    with Session(app.state.engine, expire_on_commit=False) as session:
        yield session


@pytest.fixture
def make_user(db) -> Callable[..., dict[str, str]]:
    """Create a user of a role; returns bearer headers for them."""

    def make(role: Role | str, username: str | None = None,
             password: str | None = None) -> dict[str, str]:
        user = users.create_user(db, username=username or f"{role}-{uuid.uuid4().hex[:6]}",
                                 role=Role(role), password=password)
        token = users.create_token(db, user=user).token
        return {"Authorization": f"Bearer {token}"}

    return make


@pytest.fixture
def admin(make_user) -> dict[str, str]:
    return make_user("admin")


@pytest.fixture
def researcher(make_user) -> dict[str, str]:
    return make_user("researcher")


@pytest.fixture
def grader(make_user) -> dict[str, str]:
    return make_user("grader")


@pytest.fixture
def viewer(make_user) -> dict[str, str]:
    return make_user("viewer")


@pytest.fixture
def rubric(db):
    """The seed paper's benchmark without trials."""
    return seed.seed_paper(db, with_trials=False)[0]


@pytest.fixture
def paper(db):
    """The seed paper's benchmark with its reconstructed trials."""
    return seed.seed_paper(db, with_trials=True)[0]


@pytest.fixture
def campaign(client, rubric, researcher) -> dict:
    """An open campaign: ViTacFormer on Peg Insertion (2 stages)."""
    r = client.post("/api/v1/campaigns", headers=researcher,
                    json={"task": "peg_insertion", "policy": "ViTacFormer"})
    assert r.status_code == 201, r.text
    return r.json()


@pytest.fixture(scope="session")
def paper_csv() -> Path:
    """The reconstructed paper trials (tidy CSV) shipped with the scoring library."""
    return PAPER_CSV


class LiveServer:
    """The app in a real uvicorn process on a free port, configured through the environment
    (``workers`` processes on that port, as ``vitaceval serve --workers`` runs it)."""

    start_timeout_s = 90

    def __init__(self, settings: Settings, log_path: Path, workers: int = 1,
                 port: int | None = None) -> None:
        if port is None:
            with socket.socket() as sock:
                sock.bind(("127.0.0.1", 0))
                port = sock.getsockname()[1]
        self.port = port
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(ROOT), "VITACEVAL_DATA_DIR": str(settings.data_dir),
               "VITACEVAL_DATABASE_URL": settings.database_url or "",
               "VITACEVAL_SECRET_KEY": "test-secret-key",
               "VITACEVAL_MAX_UPLOAD_BYTES": str(64 * 1024 * 1024)}
        self.log_path = log_path
        self._log = open(log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app", "serve", "--host", "127.0.0.1", "--port",
             str(self.port), "--workers", str(workers), "--no-worker"],
            cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        self._wait_ready()

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                break
            try:
                if httpx.get(f"{self.url}/api/v1/health", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"uvicorn did not start:\n{self.log()}")

    def log(self) -> str:
        """What the server printed."""
        return self.log_path.read_text(errors="replace")

    def kill(self) -> None:
        """SIGKILL: no shutdown, no cleanup, like a power cut of the process."""
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        """Stop the server (gracefully, then firmly)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._log.close()


@pytest.fixture
def live_server(settings, tmp_path) -> Iterator[Callable[..., LiveServer]]:
    """Start uvicorn processes on the test's database; all are stopped afterwards."""
    started: list[LiveServer] = []

    def start(workers: int = 1, port: int | None = None) -> LiveServer:
        server = LiveServer(settings, tmp_path / f"uvicorn-{len(started)}.log", workers, port)
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()


@pytest.fixture
def ray_head(tmp_path, monkeypatch):
    """A local Ray head started with token authentication and a freshly generated token:
    (address, token file). Its node inherits this process's environment as it is now."""
    import secrets
    import tempfile

    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.ray/auth_token of the machine's
    for name in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_ADDRESS"):
        monkeypatch.delenv(name, raising=False)
    token_file = tmp_path / "ray_token"
    token_file.write_text(secrets.token_hex(32))
    env = dict(os.environ, RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(token_file))
    for attempt in range(3):  # Ray gives its raylet 30 s to register: a loaded machine can miss that
        temp = tempfile.mkdtemp(prefix="vr", dir="/tmp")  # Ray's socket paths must stay short
        head = subprocess.run(["ray", "start", "--head", "--port=0", "--num-cpus=1",
                               "--include-dashboard=false", f"--temp-dir={temp}"],
                              capture_output=True, text=True, timeout=180, env=env)
        if head.returncode == 0 or "timed out during startup" not in head.stderr or attempt == 2:
            break
        subprocess.run(["ray", "stop", "--force"], capture_output=True, timeout=120, env=env)
    if head.returncode != 0:
        pytest.fail(f"could not start a local Ray head: {head.stderr[-1000:]}")
    address = next(line.split("'")[1] for line in head.stdout.splitlines()
                   if "ray start --address=" in line)
    try:
        yield address, token_file
    finally:
        import ray

        ray.shutdown()
        subprocess.run(["ray", "stop", "--force"], capture_output=True, timeout=120, env=env)
