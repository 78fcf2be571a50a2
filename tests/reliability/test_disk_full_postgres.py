"""A full disk under a PostgreSQL server: a throwaway cluster (initdb, pg_ctl) whose data live
on a small tmpfs (its WAL on a disk of its own), filled up to a few MB, and a bulk import
through a real `vitaceval serve` that runs out of space. The API answers 507 storage_full
saying nothing was stored; the database holds no trace of the import, passes the key sweep and
the count checks, and takes the same import once space is freed.

Needs root (to mount the tmpfs and run the cluster as the ``postgres`` user) and PostgreSQL's
server binaries; skipped, saying which is missing, otherwise."""

from __future__ import annotations

import glob
import os
import shlex
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, text
from sqlmodel import Session

from app.core.db import create_db_engine
from app.core.migrate import upgrade
from app.core.settings import Settings
from app.models import Role
from app.services import seed, users
from tests.app._imports import SMALL_CSV, big_csv

from .conftest import API, LiveServer, scalar
from .test_faults import assert_intact

pytestmark = [pytest.mark.postgres, pytest.mark.slow]

DISK_MB, LEFT_MB = 80, 3


def _as_postgres(command: str) -> subprocess.CompletedProcess:
    return subprocess.run(["su", "postgres", "-s", "/bin/sh", "-c", command],
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def small_disk_postgres() -> Iterator[tuple[str, Path]]:
    """A PostgreSQL cluster on its own 80 MB tmpfs; yields a database URL and the mount."""
    binaries = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if os.geteuid() != 0 or not binaries or shutil.which("su") is None:
        pytest.skip("needs root and PostgreSQL's server binaries (/usr/lib/postgresql/*/bin)")
    bindir = Path(binaries[-1]).parent
    mount = Path(tempfile.mkdtemp(prefix="vitaceval-small-disk-"))  # postgres may enter /tmp
    os.chmod(mount, 0o755)
    wal = Path(tempfile.mkdtemp(prefix="vitaceval-wal-"))
    os.chmod(wal, 0o755)
    shutil.chown(wal, "postgres", "postgres")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={DISK_MB}M,mode=0755", "tmpfs",
                           str(mount)], capture_output=True, text=True)
    if done.returncode != 0:
        mount.rmdir()
        wal.rmdir()
        pytest.skip(f"cannot mount a small tmpfs here: {done.stderr.strip()}")
    try:
        shutil.chown(mount, "postgres", "postgres")
        data = mount / "data"
        # The WAL on a disk of its own that stays free: a full data disk gives every write the
        # disk_full error (53100). A WAL that cannot grow makes the server PANIC and restart
        # instead, which a busy machine reaches or not depending on when checkpoints run.
        # 1 MB WAL segments: the cluster fits the small disk with room for the test's database.
        made = _as_postgres(f"{bindir}/initdb -D {data} --waldir={wal}/pg_wal -U postgres "
                            "-A trust --wal-segsize=1")
        assert made.returncode == 0, made.stdout + made.stderr
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        options = (f"-p {port} -k {mount} -c listen_addresses=127.0.0.1 -c shared_buffers=16MB "
                   "-c min_wal_size=2MB -c max_wal_size=4MB")
        started = _as_postgres(f"{bindir}/pg_ctl -D {data} -l {mount}/log -w "
                               f"-o {shlex.quote(options)} start")
        assert started.returncode == 0, started.stdout + started.stderr
        try:
            admin = create_engine(f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres",
                                  isolation_level="AUTOCOMMIT")
            with admin.connect() as conn:
                conn.execute(text("CREATE DATABASE vitaceval"))
            admin.dispose()
            yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/vitaceval", mount
        finally:
            _as_postgres(f"{bindir}/pg_ctl -D {data} -m immediate -w stop")
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)
        shutil.rmtree(mount, ignore_errors=True)
        shutil.rmtree(wal, ignore_errors=True)


def _fill_disk(mount: Path, leave_mb: int) -> Path:
    """A file taking all but ``leave_mb`` MB of the filesystem's free space."""
    st = os.statvfs(mount)
    filler = mount / "filler"
    with open(filler, "wb") as fh:
        size = st.f_bavail * st.f_frsize - leave_mb * 1024 * 1024
        for _ in range(size // (1 << 20)):
            fh.write(b"\0" * (1 << 20))
    return filler


def test_a_full_disk_under_postgresql_during_an_import_gives_507_and_an_intact_database(
        small_disk_postgres, tmp_path):
    url, mount = small_disk_postgres
    settings = Settings(database_url=url, data_dir=tmp_path / "data",
                        secret_key="test-secret-key")
    upgrade(settings)
    engine = create_db_engine(settings)
    with Session(engine, expire_on_commit=False) as session:
        seed.seed_paper(session, with_trials=False)
        user = users.create_user(session, username="grader1", role=Role.grader, password=None)
        headers = {"Authorization": f"Bearer {users.create_token(session, user=user).token}",
                   "Content-Type": "text/csv"}
    engine.dispose()
    server = LiveServer(settings, tmp_path / "serve.log")
    try:
        filler = _fill_disk(mount, LEFT_MB)
        body = big_csv(20_000)
        r = httpx.post(f"{server.url}{API}/imports/trials", content=body, headers=headers,
                       timeout=300)
        assert r.status_code == 507, r.text
        error = r.json()["error"]
        assert error["code"] == "storage_full"
        assert "disk is full" in error["message"]
        assert "nothing of this request was stored" in error["message"]
        assert "No space left on device" in (mount / "log").read_text(), \
            "the server's log shows no full disk: the test filled nothing"
        assert scalar(url, "SELECT count(*) FROM trial") == 0
        assert scalar(url, "SELECT count(*) FROM import_batch") == 0
        assert_intact(settings)

        filler.unlink()  # space freed: the same import is taken whole
        r = httpx.post(f"{server.url}{API}/imports/trials", content=body, headers=headers,
                       timeout=300)
        assert r.status_code == 201, r.text
        r = httpx.post(f"{server.url}{API}/imports/trials", content=SMALL_CSV, headers=headers,
                       timeout=60)
        assert r.status_code == 201, r.text
    finally:
        server.stop()
    assert scalar(url, "SELECT count(*) FROM trial") == 20_001
    assert_intact(settings)


def test_a_database_server_that_goes_away_mid_request_gives_503_not_an_internal_error(
        small_disk_postgres):
    from app.core.errors import to_app_error

    url, _ = small_disk_postgres
    engine, admin = create_engine(url), create_engine(url, isolation_level="AUTOCOMMIT")
    try:
        with engine.connect() as conn:
            pid = conn.execute(text("SELECT pg_backend_pid()")).scalar_one()
            with admin.connect() as other:  # what a restart does to every open connection
                other.execute(text("SELECT pg_terminate_backend(:pid)"), {"pid": pid})
            with pytest.raises(Exception) as lost:
                conn.execute(text("SELECT 1"))
        error = to_app_error(lost.value)
        assert (error.status_code, error.code) == (503, "database_unavailable")
        assert "connection to the database was lost" in error.message
    finally:
        engine.dispose()
        admin.dispose()
