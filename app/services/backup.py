"""Backups of the whole database while the service serves and writes, and restores into an
empty database.

An archive is an uncompressed tar of two members: ``manifest.json`` and ``payload``. The
manifest records the archive ``format`` (``vitaceval-backup``, version 1), the ``engine`` it was
taken from, the ``payload`` kind, the schema ``revision``, the payload's ``sha256`` and ``bytes``,
the ``trials`` it holds, the rows of every table (``tables``), ``created_at`` and ``software``.
Payloads:

- ``sqlite``: the database file, copied page by page by SQLite's online backup API;
- ``pg_dump``: ``pg_dump -Fc`` of the database, taken in the snapshot the counts were read in
  (when a ``pg_dump`` at least as new as the server is on the PATH);
- ``rows``: gzip'd lines in the row format of :mod:`app.services.db_copy` (a ``{"table", "columns"}``
  object, then one JSON list per row), restorable into either engine.

An archive is written under a temporary name, fsynced, and renamed into place only when
complete, so a backup that is killed leaves no file under the name asked for; what it does leave
(``.NAME.partial-PID``) fails the checksum or the format check, and ``restore`` refuses it.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import io
import itertools
import json
import os
import shutil
import sqlite3
import subprocess
import tarfile
import tempfile
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import orjson
from alembic.script import ScriptDirectory
from alembic.util.exc import CommandError
from sqlalchemy import Connection, Engine, create_engine, inspect, text
from sqlalchemy.engine import make_url

from app.core import in_use
from app.core.migrate import alembic_config, current_revision, head_revision, upgrade
from app.core.settings import Settings
from app.core.storage import sha256_file
from app.services import db_copy
from app.services.db_copy import DatabaseMoveError

FORMAT, FORMAT_VERSION = "vitaceval-backup", 1
PAYLOADS = ("sqlite", "pg_dump", "rows")


@dataclass(frozen=True)
class Manifest:
    """What an archive holds (see the module docstring)."""

    engine: str
    payload: str
    revision: str
    sha256: str
    bytes: int
    trials: int
    tables: dict[str, int] = field(default_factory=dict)
    created_at: str = ""
    software: str = ""
    tool: str = ""
    format: str = FORMAT
    format_version: int = FORMAT_VERSION


# --- backup -----------------------------------------------------------------------------------


def backup(settings: Settings, path: Path, *, payload: str = "auto") -> Manifest:
    """Write a consistent archive of the configured database to ``path``."""
    url = settings.database_uri
    engine = db_copy.engine_name(url)
    if payload == "auto":
        payload = "sqlite" if engine == "sqlite" else ("pg_dump" if _pg_tool("pg_dump", url)
                                                       else "rows")
    fits = payload == "rows" or (payload == "sqlite") == (engine == "sqlite")
    if payload not in PAYLOADS or not fits:
        raise DatabaseMoveError(f"a {engine} database cannot be backed up as {payload!r}; "
                                f"use auto or rows")
    path = Path(path)
    if path.is_dir():
        raise DatabaseMoveError(f"{path} is a folder; give the archive's file name")
    data = path.with_name(f".{path.name}.payload-{os.getpid()}")
    try:
        revision, counts, tool = _write_payload(payload, url, data)
        manifest = Manifest(engine=engine, payload=payload, revision=revision,
                            sha256=sha256_file(data), bytes=data.stat().st_size,
                            trials=counts.get("trial", 0), tables=counts,
                            created_at=datetime.now(UTC).isoformat(timespec="seconds"),
                            software=_software(), tool=tool)
        _write_archive(path, manifest, data)
    finally:
        data.unlink(missing_ok=True)
    return manifest


def _write_payload(payload: str, url: str, out: Path) -> tuple[str, dict[str, int], str]:
    if payload == "sqlite":
        return _sqlite_payload(Path(make_url(url).database), out)
    if payload == "pg_dump":
        return _pg_dump_payload(url, out)
    return _rows_payload(url, out)


def _sqlite_payload(source: Path, out: Path) -> tuple[str, dict[str, int], str]:
    """SQLite's online backup, in one step: a read snapshot in WAL mode, writers go on."""
    if not source.is_file():
        raise DatabaseMoveError(f"there is no database at {source}")
    src = sqlite3.connect(source, timeout=15)
    dst = sqlite3.connect(_private(out))
    try:
        src.backup(dst)
        dst.execute("PRAGMA journal_mode=DELETE")  # one self-contained file, no -wal beside it
    finally:
        src.close()
        dst.close()
    engine = create_engine(f"sqlite:///{out}")
    try:
        with engine.connect() as conn:
            return _revision(conn), db_copy.row_counts(conn), f"sqlite {sqlite3.sqlite_version}"
    finally:
        engine.dispose()


def _pg_dump_payload(url: str, out: Path) -> tuple[str, dict[str, int], str]:
    """``pg_dump -Fc`` in a snapshot exported by the transaction that counts the rows."""
    tool = _pg_tool("pg_dump", url)
    engine = create_engine(url)
    try:
        with engine.connect().execution_options(isolation_level="REPEATABLE READ") as conn, \
                conn.begin():
            snapshot = conn.execute(text("SELECT pg_export_snapshot()")).scalar_one()
            revision, counts = _revision(conn), db_copy.row_counts(conn)
            _private(out)
            _run([tool, "--format=custom", f"--snapshot={snapshot}", "--no-owner",
                  "--no-privileges", "--file", str(out), "--dbname", _libpq(url)], url)
    finally:
        engine.dispose()
    return revision, counts, _tool_version(tool)


def _rows_payload(url: str, out: Path) -> tuple[str, dict[str, int], str]:
    """Every table in the row format, read in one consistent view."""
    engine = _engine(url)
    counts: dict[str, int] = {}
    try:
        with db_copy.consistent_reader(engine) as conn:
            revision = _revision(conn)
            _require_head(revision, "a rows backup")
            with gzip.open(_private(out), "wb", compresslevel=1) as fh:
                for table in db_copy.tables():
                    fh.write(db_copy.row_line({"table": table.name,  # type: ignore[arg-type]
                                               "columns": [c.name for c in table.columns]}))
                    line, rows = db_copy.line_encoder(table), db_copy.encoded_rows(conn, table)
                    counts[table.name] = 0
                    while chunk := list(itertools.islice(rows, db_copy.CHUNK)):
                        fh.write(b"".join(map(line, chunk)))  # one compress call per chunk
                        counts[table.name] += len(chunk)
    finally:
        engine.dispose()
    return revision, counts, "rows"


def _write_archive(path: Path, manifest: Manifest, payload: Path) -> None:
    """The tar under a temporary name, fsynced, then renamed into place (and the folder synced)."""
    partial = path.with_name(f".{path.name}.partial-{os.getpid()}")
    body = json.dumps(asdict(manifest), indent=2).encode()
    try:
        fd = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as fh:
            with tarfile.open(fileobj=fh, mode="w", format=tarfile.PAX_FORMAT) as tar:
                info = tarfile.TarInfo("manifest.json")
                info.size, info.mode = len(body), 0o600
                tar.addfile(info, io.BytesIO(body))
                tar.add(payload, arcname="payload", recursive=False)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(partial, path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


# --- reading an archive -----------------------------------------------------------------------


def read_archive(path: Path) -> Manifest:
    """The manifest of a complete, undamaged archive (the payload's checksum verified)."""
    path = Path(path)
    if not path.is_file():
        raise DatabaseMoveError(f"there is no backup at {path}")
    try:
        with tarfile.open(path, "r:") as tar:
            manifest = _manifest(tar)
            h, size = hashlib.sha256(), 0
            with _member(tar, "payload") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
                    size += len(block)
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise _damaged(path, f"it cannot be read ({exc})") from None
    if (h.hexdigest(), size) != (manifest.sha256, manifest.bytes):
        raise _damaged(path, f"its payload's sha256 is {h.hexdigest()[:16]}…, the manifest "
                             f"records {manifest.sha256[:16]}…")
    return manifest


def _manifest(tar: tarfile.TarFile) -> Manifest:
    with _member(tar, "manifest.json") as fh:
        try:
            raw = json.load(fh)
            manifest = Manifest(**raw)
        except (ValueError, TypeError) as exc:
            raise tarfile.TarError(f"its manifest is not a vitaceval manifest ({exc})") from None
    if manifest.format != FORMAT or manifest.payload not in PAYLOADS:
        raise tarfile.TarError("it is not a vitaceval backup")
    if manifest.format_version > FORMAT_VERSION:
        raise DatabaseMoveError(f"the backup's format {manifest.format_version} is newer than "
                                f"this vitaceval reads ({FORMAT_VERSION}): upgrade vitaceval")
    return manifest


@contextlib.contextmanager
def _member(tar: tarfile.TarFile, name: str) -> Iterator[io.BufferedReader]:
    try:
        fh = tar.extractfile(name)
    except KeyError:
        raise tarfile.TarError(f"it has no {name}") from None
    if fh is None:
        raise tarfile.TarError(f"its {name} is not a file")
    with fh:
        yield fh


def _damaged(path: Path, why: str) -> DatabaseMoveError:
    return DatabaseMoveError(f"{path} is not a complete vitaceval backup: {why}. It was cut "
                             "short or damaged; restore another backup (`vitaceval db backup` "
                             "writes a new one)")


# --- restore ----------------------------------------------------------------------------------


def restore(settings: Settings, path: Path) -> Manifest:
    """Restore an archive into the configured database, which must be empty; then upgrade it to
    this code's head and check that every table holds the rows the archive recorded."""
    manifest = read_archive(path)
    _refuse_newer(manifest.revision)
    url = settings.database_uri
    with in_use.exclusive(url, "a restore"):
        _refuse_full_target(url)
        with _extracted(path, url) as payload:
            if manifest.payload == "pg_dump":
                _restore_pg_dump(url, payload, manifest)
            elif manifest.payload == "sqlite" and db_copy.engine_name(url) == "sqlite":
                _restore_sqlite_file(url, payload)
            elif manifest.payload == "sqlite":
                _restore_sqlite_into_postgres(settings, payload)
            else:
                _restore_rows(settings, payload, manifest.revision)
        if manifest.payload != "sqlite" or db_copy.engine_name(url) == "sqlite":
            _check_counts(url, manifest)
        upgrade(settings)
    return manifest


def _refuse_newer(revision: str) -> None:
    try:
        ScriptDirectory.from_config(alembic_config()).get_revision(revision)
    except CommandError:
        raise DatabaseMoveError(
            f"the backup is at schema revision {revision}, which this vitaceval does not know "
            f"(its newest is {head_revision()}): the backup was taken by a newer vitaceval. "
            "Install that version or newer (pip install -U vitaceval) and restore again") from None


def _refuse_full_target(url: str) -> None:
    if db_copy.engine_name(url) == "sqlite" and not Path(make_url(url).database).exists():
        return
    engine = _engine(url)
    try:
        with engine.connect() as conn:
            db_copy.refuse_non_empty(conn, "a restore")
    finally:
        engine.dispose()


@contextlib.contextmanager
def _extracted(path: Path, url: str) -> Iterator[Path]:
    """The payload in a private temporary file (beside a SQLite target: the same filesystem)."""
    folder = (Path(make_url(url).database).parent if db_copy.engine_name(url) == "sqlite"
              else None)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    with tempfile.TemporaryDirectory(dir=folder, prefix=".vitaceval-restore-") as tmp:
        out = Path(tmp) / "payload"
        with tarfile.open(path, "r:") as tar, _member(tar, "payload") as src, \
                open(_private(out), "wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)
        yield out


def _restore_sqlite_file(url: str, payload: Path) -> None:
    """Put the checked file in place of the empty target (and its WAL files)."""
    target = Path(make_url(url).database)
    con = sqlite3.connect(payload)
    try:
        verdict = con.execute("PRAGMA integrity_check").fetchone()[0]
        con.execute("PRAGMA journal_mode=WAL")
    finally:
        con.close()
    if verdict != "ok":
        raise DatabaseMoveError(f"the backup's database fails SQLite's integrity check ({verdict})")
    _fsync_file(payload)
    for suffix in ("-wal", "-shm"):
        target.with_name(target.name + suffix).unlink(missing_ok=True)
    os.replace(payload, target)
    _fsync_dir(target.parent)


def _restore_sqlite_into_postgres(settings: Settings, payload: Path) -> None:
    """A SQLite archive into PostgreSQL: the file brought to head, then copied row by row."""
    source = Settings(database_url=f"sqlite:///{payload}", data_dir=payload.parent,
                      secret_key="restore")
    upgrade(source)
    upgrade(settings)
    src, dst = _engine(source.database_uri), _engine(settings.database_uri)
    try:
        db_copy.copy_database(src, dst)
    finally:
        src.dispose()
        dst.dispose()


def _restore_pg_dump(url: str, payload: Path, manifest: Manifest) -> None:
    if db_copy.engine_name(url) != "postgresql":
        raise DatabaseMoveError("this backup is a pg_dump archive: restore it into a PostgreSQL "
                                "database, then move it with `vitaceval db copy --to sqlite:///…`")
    _refuse_later_target(url, manifest.revision)
    tool = _pg_tool("pg_restore", url)
    if tool is None:
        raise DatabaseMoveError("pg_restore (at least as new as the server) is not on the PATH; "
                                "install the PostgreSQL client tools (apt install postgresql-client)")
    # --clean drops the empty tables a fresh `db upgrade` made; one transaction: all or nothing.
    _run([tool, "--clean", "--if-exists", "--no-owner", "--no-privileges", "--single-transaction",
          "--exit-on-error", "--dbname", _libpq(url), str(payload)], url)


def _restore_rows(settings: Settings, payload: Path, revision: str) -> None:
    """Rows into the target migrated to the archive's revision, in one transaction, every table
    read back and compared with the archive's rows before the commit."""
    url = settings.database_uri
    _refuse_later_target(url, revision)
    upgrade(settings, revision=revision)
    engine = _engine(url)
    try:
        with engine.connect() as conn, conn.begin(), gzip.open(payload, "rb") as fh:
            batches = ((db_copy.insert_table(conn, name, list(columns)),
                        (row for _, row in group))
                       for (name, columns), group in itertools.groupby(_tagged_rows(_lines(fh)),
                                                                       key=lambda t: t[0]))
            db_copy.load_verified(conn, batches, "the backup")
    finally:
        engine.dispose()


def _lines(fh: io.BufferedIOBase) -> Iterator[bytes]:
    """The lines of a (gzip) file, read in large blocks (its own readline is slow per line)."""
    rest = b""
    while block := fh.read(1 << 20):
        lines = (rest + block).split(b"\n")
        rest = lines.pop()
        yield from lines
    if rest.strip():
        yield rest


def _tagged_rows(lines: Iterator[bytes]) -> Iterator[tuple[tuple[str, tuple[str, ...]], list]]:
    tag: tuple[str, tuple[str, ...]] | None = None
    for line in lines:
        try:
            item = orjson.loads(line)
        except orjson.JSONDecodeError:  # what only the standard library reads (NaN, huge ints)
            item = json.loads(line)
        if isinstance(item, dict):
            tag = (item["table"], tuple(item["columns"]))
        elif tag is None:
            raise DatabaseMoveError("the backup's rows start before any table")
        else:
            yield tag, item


def _refuse_later_target(url: str, revision: str) -> None:
    """Refuse a target migrated past the archive's revision (its tables would not match)."""
    engine = _engine(url)
    try:
        have = current_revision(engine)
    finally:
        engine.dispose()
    script = ScriptDirectory.from_config(alembic_config())
    if have is None or have in {r.revision for r in script.iterate_revisions(revision, "base")}:
        return
    raise DatabaseMoveError(f"the target database is already at revision {have}, past the "
                            f"backup's {revision}: restore into a newly created, empty database")


def _check_counts(url: str, manifest: Manifest) -> None:
    engine = _engine(url)
    try:
        with engine.connect() as conn:
            have = db_copy.row_counts(conn)
    finally:
        engine.dispose()
    wrong = {t: (n, have.get(t)) for t, n in manifest.tables.items() if have.get(t) != n}
    if wrong:
        raise DatabaseMoveError(f"after the restore, table(s) hold other row counts than the "
                                f"backup recorded: {wrong}")


# --- copy -------------------------------------------------------------------------------------


def copy(source: Settings, target: Settings) -> db_copy.CopyReport:
    """Copy the whole source database (at this code's head) into the target, which is migrated
    to the same revision first and must be empty; verified table by table before committing."""
    if source.database_uri == target.database_uri:
        raise DatabaseMoveError("the target is the source database; give another one with --to")
    src = _engine(source.database_uri)
    try:
        with src.connect() as conn:
            _require_head(_revision(conn), "copying it")
        with in_use.exclusive(target.database_uri, "a copy into it"):
            upgrade(target)
            dst = _engine(target.database_uri)
            try:
                return db_copy.copy_database(src, dst)
            finally:
                dst.dispose()
    finally:
        src.dispose()


# --- helpers ----------------------------------------------------------------------------------


def _engine(url: str) -> Engine:
    """An engine for moving data (SQLite through the service's write gate and settings)."""
    from app.core.db import create_db_engine

    return create_db_engine(Settings(database_url=url, secret_key="-"))


def _revision(conn: Connection) -> str:
    if "alembic_version" not in inspect(conn).get_table_names():
        raise DatabaseMoveError("the database has no schema yet: run `vitaceval db upgrade`")
    return conn.execute(text("SELECT version_num FROM alembic_version")).scalar_one()


def _require_head(revision: str, what: str) -> None:
    if revision != head_revision():
        raise DatabaseMoveError(f"the database is at revision {revision}, this vitaceval's "
                                f"schema is {head_revision()}: run `vitaceval db upgrade` before "
                                f"{what}")


def _pg_tool(name: str, url: str) -> str | None:
    """``name`` from the PATH when its major version is at least the server's."""
    tool = shutil.which(name)
    if tool is None:
        return None
    engine = create_engine(url)
    try:
        with engine.connect() as conn:
            server = int(conn.execute(text("SHOW server_version_num")).scalar_one()) // 10_000
    finally:
        engine.dispose()
    mine = _tool_version(tool).split()[-1].split(".")[0]
    return tool if mine.isdigit() and int(mine) >= server else None


def _tool_version(tool: str) -> str:
    out = subprocess.run([tool, "--version"], capture_output=True, text=True, check=True)
    return out.stdout.strip()


def _libpq(url: str) -> str:
    """The URL as libpq reads it, without the password (that goes in PGPASSWORD)."""
    u = make_url(url)
    return u.set(drivername="postgresql", password=None).render_as_string(hide_password=False)


def _run(args: list[str], url: str) -> None:
    env = {**os.environ}
    if make_url(url).password:
        env["PGPASSWORD"] = make_url(url).password
    done = subprocess.run(args, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise DatabaseMoveError(f"{Path(args[0]).name} failed: {done.stderr.strip()[-2000:]}")


def _private(path: Path) -> Path:
    """Create ``path`` readable by its owner only (an archive holds password and token hashes)."""
    os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600))
    return path


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _software() -> str:
    try:
        return f"vitaceval {version('vitaceval')}"
    except PackageNotFoundError:  # pragma: no cover - running from a plain checkout
        return "vitaceval"
