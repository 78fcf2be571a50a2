"""The database engine: SQLite (WAL, foreign keys, one writer at a time) or PostgreSQL via psycopg 3.

SQLite allows one writer; a transaction that took a read snapshot and writes later fails at
once with "database is locked" when another writer committed in between (the busy timeout does
not help then). So on SQLite reads run outside a transaction (each sees the latest commit, as
PostgreSQL's READ COMMITTED does), and a unit of work's first write statement waits for the
process's write gate (in the worker thread running the request, never on the event loop) and
starts ``BEGIN IMMEDIATE``, which holds SQLite's write lock until the commit. Writers in this
process therefore queue on the gate instead of colliding, and only other processes (the job
worker, the CLI) are met by SQLite's busy timeout. Services take their row lock
(``lock_benchmark``) first and check what must be unique after it, on both databases.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

from sqlalchemy import Engine, event
from sqlmodel import create_engine

from app.errors import Busy
from app.settings import Settings

# Statements that never need the write lock (a WITH … INSERT is rare, and SQLite still locks it).
_NOT_WRITES = ("SELECT", "PRAGMA", "WITH", "BEGIN", "COMMIT", "ROLLBACK", "RELEASE", "END")


def create_db_engine(settings: Settings) -> Engine:
    """An engine for ``settings.database_uri`` with the per-connection settings we rely on."""
    url = settings.database_uri
    if url.startswith("sqlite"):
        return _sqlite_engine(url, settings.sqlite_busy_timeout_ms, settings.debug_sql)
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20,
                         echo=settings.debug_sql)


def _sqlite_engine(url: str, busy_timeout_ms: int, echo: bool) -> Engine:
    if url not in ("sqlite://", "sqlite:///:memory:"):
        _private_file(Path(url.removeprefix("sqlite:///")))
    engine = create_engine(
        url,
        echo=echo,
        # isolation_level=None: the driver leaves transactions to us (BEGIN below).
        connect_args={"check_same_thread": False, "timeout": busy_timeout_ms / 1000,
                      "isolation_level": None},
        pool_size=20,
        max_overflow=40,
    )
    _add_write_gate(engine, busy_timeout_ms / 1000)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record) -> None:  # noqa: ANN001
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        # WAL + NORMAL is durable across process crashes (only an OS crash can lose the tail).
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    return engine


def _add_write_gate(engine: Engine, timeout_s: float) -> None:
    """One writer at a time through this engine: a reader becomes a writer at its first write."""
    gate = threading.Lock()  # not an RLock: a request may commit in another thread than it began

    def release(info: dict) -> None:
        if info.pop("writing", False):
            gate.release()

    @event.listens_for(engine, "before_cursor_execute")
    def _before(conn, cursor, statement, _params, _context, _many) -> None:  # noqa: ANN001
        if conn.info.get("writing") or statement.lstrip()[:8].upper().startswith(_NOT_WRITES):
            return
        if not gate.acquire(timeout=timeout_s):
            raise Busy(f"other writers held the database for {timeout_s:.0f} s; "
                               "retry in a moment")
        conn.info["writing"] = True
        try:
            conn.connection.dbapi_connection.execute("BEGIN IMMEDIATE")
        except Exception:
            release(conn.info)
            raise

    for name in ("commit", "rollback"):
        event.listen(engine, name, lambda conn: release(conn.info))
    event.listen(engine.pool, "checkin", lambda _dbapi, record: release(record.info))


def _private_file(path: Path) -> None:
    """Create the database's folder 0700 and the file 0600 (password hashes, the blind mapping)."""
    if not path.parent.exists():
        path.parent.mkdir(parents=True, mode=0o700, exist_ok=True)
    if not path.exists():
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT, 0o600))
