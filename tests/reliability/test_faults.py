"""Faults against real processes, on both engines: `serve` killed (SIGKILL) while graders post
and while a bulk import writes, a backup killed half-way, and a full disk (a file size limit) under
an import. Afterwards each write is all there or not at all, the database passes its integrity
check and `check-counts`, and no file that `restore` would accept is left behind."""

# The fixtures imported by name are used as arguments.
# ruff: noqa: F811

from __future__ import annotations

import os
import resource
import signal
import subprocess
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine
from sqlalchemy.engine import make_url
from sqlmodel import Session

from app.core.db import create_db_engine
from app.core.settings import Settings
from app.services import imports, outcomes, tallies
from app.services.backup import read_archive
from app.services.db_copy import DatabaseMoveError
from tests.app._imports import SMALL_CSV, big_csv, kill_during_import
from tests.app.conftest import campaign  # noqa: F401 - a fixture

from .conftest import API, LiveServer, scalar, vitaceval


def assert_intact(settings: Settings) -> None:
    """The database passes SQLite's integrity check (or PostgreSQL's key sweep), every trial has
    all its stage scores, and the outcome counts and tallies match the trials."""
    url = settings.database_uri
    if settings.is_sqlite:
        assert scalar(url, "PRAGMA integrity_check") == "ok"
        assert scalar(url, "SELECT count(*) FROM pragma_foreign_key_check") == 0
    else:
        for child, key, parent in (("stage_score", "trial_id", "trial"),
                                   ("trial", "campaign_id", "campaign"),
                                   ("trial", "import_id", "import_batch"),
                                   ("outcome_count", "campaign_id", "campaign")):
            assert scalar(url, f"SELECT count(*) FROM {child} c WHERE c.{key} IS NOT NULL AND "
                               f"NOT EXISTS (SELECT 1 FROM {parent} p WHERE p.id = c.{key})") == 0
    partial = scalar(url, "SELECT count(*) FROM trial t JOIN campaign c ON c.id = t.campaign_id "
                          "JOIN task k ON k.id = c.task_id WHERE (SELECT count(*) FROM "
                          "stage_score s WHERE s.trial_id = t.id) <> (SELECT count(*) FROM "
                          "stage g WHERE g.task_id = k.id AND g.deleted_at IS NULL)")
    assert partial == 0, f"{partial} trial(s) without all their stage scores"
    engine = create_db_engine(settings)
    try:
        with Session(engine) as session:
            assert outcomes.differences(session) == []
            assert tallies.differences(session) == []
    finally:
        engine.dispose()


@pytest.mark.slow
def test_sigkill_of_serve_while_graders_post_keeps_every_acknowledged_trial_whole(
        live_server, settings, grader, campaign):
    server = live_server()
    acknowledged: list[str] = []
    stop = threading.Event()

    def post_until_gone(_: int) -> None:
        with httpx.Client(base_url=server.url, headers=grader, timeout=30) as http:
            while not stop.is_set():
                key = str(uuid.uuid4())
                try:
                    r = http.post(f"{API}/trials", json={"campaign_id": campaign["id"],
                                                          "client_uuid": key,
                                                          "scores": [{"score": 3}, {"score": 1}]})
                except httpx.HTTPError:
                    return
                if r.status_code == 201:
                    acknowledged.append(key)

    with ThreadPoolExecutor(4) as pool:
        futures = [pool.submit(post_until_gone, i) for i in range(4)]
        deadline = time.monotonic() + 60
        while len(acknowledged) < 40 and time.monotonic() < deadline:
            time.sleep(0.01)
        server.kill()  # while four posts are in flight
        stop.set()
        for f in futures:
            f.result()
    assert len(acknowledged) >= 40
    engine = create_engine(settings.database_uri)
    with engine.connect() as conn:
        stored = {row[0] for row in conn.exec_driver_sql("SELECT client_uuid FROM trial")}
    engine.dispose()
    assert set(acknowledged) <= stored, "a trial answered 201 was lost"
    assert_intact(settings)
    again = live_server()
    r = httpx.post(f"{again.url}{API}/trials", headers=grader, timeout=30, json={
        "campaign_id": campaign["id"], "scores": [{"score": 2}, {"score": 2}]})
    assert r.status_code == 201, r.text


@pytest.mark.slow
def test_sigkill_of_serve_during_a_bulk_import_leaves_all_or_nothing_and_exact_counts(
        live_server, settings, grader, rubric):
    n_trials = 20_000
    kill_during_import(live_server(), settings, grader, n_trials)
    trials = scalar(settings.database_uri, "SELECT count(*) FROM trial")
    assert trials in (0, n_trials)
    assert_intact(settings)


def _fill(settings: Settings, n_trials: int) -> None:
    engine = create_db_engine(settings)
    try:
        with Session(engine, expire_on_commit=False) as session:
            imports.import_trials(session, csv_text=big_csv(n_trials), source="big.csv",
                                  benchmark=None, create_policies=False, actor=None)
    finally:
        engine.dispose()


@pytest.mark.slow
def test_a_backup_killed_half_way_leaves_nothing_restore_accepts(rubric, settings, cli,
                                                                 tmp_path):
    _fill(settings, 20_000)
    folder = tmp_path / "backups"
    folder.mkdir()
    archive = folder / "lab.tar"
    proc = vitaceval("db", "backup", str(archive), url=settings.database_url,
                     data_dir=settings.data_dir, start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(folder.glob(".lab.tar.*")) and proc.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.001)
    os.killpg(proc.pid, signal.SIGKILL)  # the command and a pg_dump it started
    proc.wait(10)
    assert proc.returncode == -signal.SIGKILL, proc.stdout.read().decode()
    assert not archive.exists(), "the killed backup left a file under the name asked for"
    leftovers = list(folder.iterdir())
    assert leftovers, "the kill came before the backup wrote anything"
    for path in leftovers:
        with pytest.raises(DatabaseMoveError, match="not a complete vitaceval backup"):
            read_archive(path)
        r = cli("db", "restore", str(path), url=f"sqlite:///{tmp_path / 'r' / 'v.sqlite'}")
        assert r.exit_code == 1 and "not a complete vitaceval backup" in r.output, r.output
    assert_intact(settings)


@pytest.mark.slow
def test_a_backup_taken_while_graders_post_restores_to_a_consistent_database(
        live_server, settings, grader, campaign, cli, empty_url, tmp_path):
    server = live_server()
    stop = threading.Event()

    def post() -> None:
        with httpx.Client(base_url=server.url, headers=grader, timeout=30) as http:
            while not stop.is_set():
                http.post(f"{API}/trials", json={"campaign_id": campaign["id"],
                                                 "scores": [{"score": 3}, {"score": 2}]})

    writer = threading.Thread(target=post)
    writer.start()
    try:
        deadline = time.monotonic() + 60
        while scalar(settings.database_uri, "SELECT count(*) FROM trial") < 10 \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        archive = tmp_path / "lab.tar"
        r = cli("db", "backup", str(archive))
    finally:
        stop.set()
        writer.join(30)
    assert r.exit_code == 0, r.output
    after = scalar(settings.database_uri, "SELECT count(*) FROM trial")
    manifest = read_archive(archive)
    assert 10 <= manifest.trials <= after
    target = empty_url()
    assert cli("db", "restore", str(archive), url=target).exit_code == 0
    restored = Settings(database_url=target, data_dir=tmp_path / "restored")
    assert scalar(target, "SELECT count(*) FROM trial") == manifest.trials
    assert_intact(restored)


class LimitedServer(LiveServer):
    """``vitaceval serve`` whose files may not grow past ``limit`` bytes (RLIMIT_FSIZE; SIGXFSZ
    ignored, so a write past it fails with EFBIG as on a full disk)."""

    def __init__(self, settings: Settings, log_path: Path, limit: int) -> None:
        def limited() -> None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

        real_popen = subprocess.Popen
        subprocess.Popen = lambda *a, **kw: real_popen(*a, preexec_fn=limited, **kw)
        try:
            super().__init__(settings, log_path)
        finally:
            subprocess.Popen = real_popen


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
@pytest.mark.slow
def test_a_full_disk_during_an_import_gives_a_clear_error_and_an_intact_database(
        settings, grader, rubric, tmp_path):
    path = Path(make_url(settings.database_uri).database)
    limit = max(p.stat().st_size for p in path.parent.iterdir() if p.is_file()) + 1024 * 1024
    server = LimitedServer(settings, tmp_path / "limited.log", limit)
    try:
        r = httpx.post(f"{server.url}{API}/imports/trials", content=big_csv(20_000), timeout=120,
                       headers={**grader, "Content-Type": "text/csv"})
        assert r.status_code == 507, r.text
        assert r.json()["error"]["code"] == "storage_full"
        assert "disk is full" in r.json()["error"]["message"]
        assert "nothing of this request was stored" in r.json()["error"]["message"]
        assert scalar(settings.database_uri, "SELECT count(*) FROM trial") == 0
        assert_intact(settings)
        r = httpx.post(f"{server.url}{API}/imports/trials", content=SMALL_CSV, timeout=30,
                       headers={**grader, "Content-Type": "text/csv"})
        assert r.status_code == 201, r.text
    finally:
        server.stop()
    assert_intact(settings)
