"""Who is using a database: ``vitaceval serve`` holds a *shared* claim on its database for as
long as it runs; ``db restore`` and ``db copy`` take the *exclusive* claim on their target for as
long as they write, so a restore is refused while a server serves that database, and a server
does not start while a restore or copy writes it.

- SQLite: ``flock`` on ``DATABASE-serving`` beside the database file. The file also records the
  pid and host of the server that last took it, for the message.
- PostgreSQL: a session-level advisory lock in that database, on a connection the claimant keeps
  open (its ``application_name`` names the server's pid and host, for the message).

Either is released by the kernel or the server when the process ends, SIGKILL included, so a
killed server never leaves a claim behind. (Windows has no ``flock``: there SQLite databases are
not claimed.)
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Iterator
from pathlib import Path

from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None  # type: ignore[assignment]

# The advisory lock's two keys: "vita" and 26 (PostgreSQL's advisory locks are per database).
_KEYS = (0x76697461, 26)
_APP_NAME = "vitaceval serve"


class DatabaseInUse(Exception):
    """The database is claimed by someone else; the message says who and what to do."""


def _who() -> str:
    return f"pid {os.getpid()} on {socket.gethostname()}"


@contextlib.contextmanager
def serving(url: str) -> Iterator[None]:
    """The shared claim of a server on ``url`` for the block (refused while a restore or copy
    writes the database)."""
    refused = ("a `vitaceval db restore` or `db copy` is writing this database right now: "
               "wait until it has finished, then start the server again")
    if make_url(url).get_backend_name() == "sqlite":
        with _flock(url, shared=True, refused=refused) as fd:
            if fd is not None:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"vitaceval serve, {_who()}\n".encode(), 0)
            yield
        return
    with _advisory(url, shared=True, name=f"{_APP_NAME} ({_who()})", refused=refused):
        yield


@contextlib.contextmanager
def exclusive(url: str, what: str) -> Iterator[None]:
    """The exclusive claim of ``what`` (a restore, a copy) on ``url`` for the block: refused,
    naming the server, while a vitaceval server serves that database."""
    def refused(holder: str) -> str:
        return (f"this database is in use by {holder}: {what} would change it under that "
                "process. Stop the server (Ctrl-C where it runs, or your service manager's "
                "stop), run the command again, then start the server")

    if make_url(url).get_backend_name() == "sqlite":
        with _flock(url, shared=False, refused=refused):
            yield
        return
    with _advisory(url, shared=False, name=f"vitaceval {what} ({_who()})", refused=refused):
        yield


@contextlib.contextmanager
def _flock(url: str, *, shared: bool, refused) -> Iterator[int | None]:  # noqa: ANN001
    database = make_url(url).database
    if fcntl is None or not database or database == ":memory:":
        yield None
        return
    path = Path(database).with_name(Path(database).name + "-serving")
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except BlockingIOError:
            if shared:
                raise DatabaseInUse(refused) from None
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "vitaceval serve"
            raise DatabaseInUse(refused(holder)) from None
        yield fd
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def _advisory(url: str, *, shared: bool, name: str, refused) -> Iterator[None]:  # noqa: ANN001
    engine = create_engine(url, poolclass=NullPool, connect_args={"application_name": name[:63]})
    try:
        with engine.connect() as conn:
            conn = conn.execution_options(isolation_level="AUTOCOMMIT")
            fn = "pg_try_advisory_lock_shared" if shared else "pg_try_advisory_lock"
            if not conn.execute(text(f"SELECT {fn}(:a, :b)"),
                                {"a": _KEYS[0], "b": _KEYS[1]}).scalar_one():
                if shared:
                    raise DatabaseInUse(refused)
                raise DatabaseInUse(refused(_holders(conn)))
            yield
    finally:
        engine.dispose()  # the connection closes: the lock is released


def _holders(conn) -> str:  # noqa: ANN001
    """The application names of the sessions that hold the claim."""
    names = conn.execute(text(
        "SELECT DISTINCT a.application_name FROM pg_locks l "
        "JOIN pg_stat_activity a ON a.pid = l.pid "
        "WHERE l.locktype = 'advisory' AND l.granted AND l.database = "
        "(SELECT oid FROM pg_database WHERE datname = current_database()) "
        "AND l.classid = :a AND l.objid = :b AND l.objsubid = 2 AND l.pid <> pg_backend_pid()"),
        {"a": _KEYS[0], "b": _KEYS[1]}).scalars().all()
    return ", ".join(n or "a server" for n in names) or _APP_NAME
