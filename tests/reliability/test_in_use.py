"""`db restore` and `db copy` refuse a database that a running `vitaceval serve` serves (naming
the server and what to do), a server does not start while a restore writes its database, and a
killed server leaves no claim behind; real processes, both engines."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from app.core.in_use import exclusive
from app.core.settings import Settings

from .conftest import LiveServer, scalar, vitaceval
from .test_backup_restore import table_digests


def _run(*args: str, url: str, data_dir: Path) -> tuple[int, str]:
    proc = vitaceval(*args, url=url, data_dir=data_dir)
    out, _ = proc.communicate(timeout=300)
    return proc.returncode, out.decode(errors="replace")


@pytest.mark.slow
def test_restore_and_copy_refuse_a_database_that_serve_serves(settings, cli, empty_url,
                                                              tmp_path):
    archive = tmp_path / "lab.tar"
    assert cli("db", "backup", str(archive)).exit_code == 0
    target = empty_url()
    served = Settings(database_url=target, data_dir=tmp_path / "served",
                      secret_key="test-secret-key")
    server = LiveServer(served, tmp_path / "serve.log")
    try:
        before = table_digests(target)
        code, out = _run("db", "restore", str(archive), url=target, data_dir=served.data_dir)
        assert code == 1, out
        assert "this database is in use by vitaceval serve" in out, out
        assert f"pid {server.proc.pid}" in out, out
        assert "Stop the server" in out and "run the command again" in out, out
        code, out = _run("db", "copy", "--to", target, url=settings.database_url,
                         data_dir=settings.data_dir)
        assert code == 1 and f"pid {server.proc.pid}" in out, out
        assert "a copy into it would change it" in out, out
        assert table_digests(target) == before, "a refused restore or copy changed the database"
        server.kill()  # SIGKILL: the claim goes with the process
        code, out = _run("db", "restore", str(archive), url=target, data_dir=served.data_dir)
        assert code == 0, out
        assert "restored" in out, out
    finally:
        server.stop()
    assert scalar(target, "SELECT count(*) FROM alembic_version") == 1


@pytest.mark.slow
def test_serve_does_not_start_while_a_restore_writes_its_database(settings, tmp_path):
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = str(sock.getsockname()[1])
    with exclusive(settings.database_uri, "a restore"):
        code, out = _run("serve", "--port", port, "--no-worker", url=settings.database_url,
                         data_dir=settings.data_dir)
    assert code == 1, out
    assert "`vitaceval db restore` or `db copy` is writing this database" in out, out
    assert "start the server again" in out, out
