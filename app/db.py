"""The database engine: SQLite (WAL, foreign keys, busy timeout) or PostgreSQL via psycopg 3."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import Engine, event
from sqlmodel import create_engine

from app.settings import Settings


def create_db_engine(settings: Settings) -> Engine:
    """An engine for ``settings.database_uri`` with the per-connection settings we rely on."""
    url = settings.database_uri
    if url.startswith("sqlite"):
        return _sqlite_engine(url, settings.sqlite_busy_timeout_ms, settings.debug_sql)
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20,
                         echo=settings.debug_sql)


def _sqlite_engine(url: str, busy_timeout_ms: int, echo: bool) -> Engine:
    if url not in ("sqlite://", "sqlite:///:memory:"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url,
        echo=echo,
        connect_args={"check_same_thread": False, "timeout": busy_timeout_ms / 1000},
        pool_size=20,
        max_overflow=20,
    )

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
