"""Every row of every table, engine to engine: reading a consistent view, writing it in key order,
advancing PostgreSQL's sequences, and an ordered digest per table that both sides must agree on.

Rows travel as JSON lists, one per row, in the column order of the table (the *row format* of
``db backup --format rows`` and of ``db copy``): timestamps as ISO 8601 in UTC with microseconds,
JSON columns as JSON, everything else as JSON scalars. A table's digest is the sha256 of its rows
in that form, one per line, in primary-key order; equal digests mean equal tables whatever the
engine stored them as.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import orjson
from sqlalchemy import (
    JSON,
    Boolean,
    Column,
    Connection,
    DateTime,
    Engine,
    Integer,
    MetaData,
    String,
    Table,
    func,
    inspect,
    select,
    text,
)
from sqlalchemy.engine import make_url
from sqlmodel import SQLModel

import app.models  # noqa: F401 - registers every table on SQLModel.metadata
from app.models._types import UTCDateTime

CHUNK = 5_000


class DatabaseMoveError(Exception):
    """A backup, restore or copy that cannot go on; the message says what to do."""


@dataclass
class CopyReport:
    """What a copy wrote: rows per table, their digests, and how long it took."""

    rows: dict[str, int] = field(default_factory=dict)
    digests: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def trials(self) -> int:
        """How many trial rows were copied."""
        return self.rows.get("trial", 0)


def tables() -> list[Table]:
    """The application's tables, each after the tables its keys name."""
    return list(SQLModel.metadata.sorted_tables)


def safe_url(url: str) -> str:
    """A URL to print: the password hidden."""
    return make_url(url).render_as_string(hide_password=True)


def engine_name(url: str) -> str:
    """``sqlite`` or ``postgresql``."""
    return make_url(url).get_backend_name()


# --- reading ----------------------------------------------------------------------------------


@contextlib.contextmanager
def consistent_reader(engine: Engine) -> Iterator[Connection]:
    """A connection whose reads all see one moment of the database while others write."""
    with engine.connect() as conn:
        if conn.dialect.name == "sqlite":
            # The engines leave transactions to us (isolation_level=None): a deferred BEGIN
            # fixes the snapshot at the first read, and WAL lets writers go on meanwhile.
            conn.exec_driver_sql("BEGIN")
            try:
                yield conn
            finally:
                conn.exec_driver_sql("ROLLBACK")
        else:
            conn = conn.execution_options(isolation_level="REPEATABLE READ")
            with conn.begin():
                yield conn


def encode(value: Any) -> Any:
    """One value in the row format (from what SQLAlchemy's column types return)."""
    if isinstance(value, datetime):
        return value.isoformat(timespec="microseconds")
    return value


def encoded_rows(conn: Connection, table: Table) -> Iterator[list]:
    """The rows of ``table`` in the row format, in primary-key order, read through the driver's
    own cursor (no SQLAlchemy rows or type processing): each column's raw value is turned into
    the row format by one function of its type and engine (see ``_readers``)."""
    keys = list(table.primary_key.columns)
    if not keys:
        raise DatabaseMoveError(f"table {table.name} has no primary key to read its rows in order")
    by_sql = all(c.type.python_type is int for c in keys)
    quote = conn.dialect.identifier_preparer.quote
    pg = conn.dialect.name == "postgresql"
    listed = [quote(c.name) + ("::text" if pg and _kind(c) == "json" else "")
              for c in table.columns]
    sql = (f"SELECT {', '.join(listed)} FROM {quote(table.name)}"
           + (f" ORDER BY {', '.join(quote(c.name) for c in keys)}" if by_sql else ""))
    readers = [(i, fn) for i, fn in enumerate(_readers(table, conn.dialect.name)) if fn]
    raw = _raw_rows(conn, sql)
    rows = (_converted(r, readers) for r in raw) if readers else map(list, raw)
    if by_sql:
        yield from rows
        return
    # Text keys sort differently per engine (collations); Python's order is the same everywhere.
    positions = [list(table.columns).index(c) for c in keys]
    yield from sorted(rows, key=lambda r: [r[i] for i in positions])


def _converted(raw: tuple, readers: list[tuple[int, Callable[[Any], Any]]]) -> list:
    row = list(raw)
    for i, fn in readers:
        if row[i] is not None:
            row[i] = fn(row[i])
    return row


_cursors = itertools.count()


def _raw_rows(conn: Connection, sql: str) -> Iterator[tuple]:
    """The rows of ``sql`` as the driver returns them, fetched in chunks (on PostgreSQL through
    a server-side cursor, so a large table is never held in memory)."""
    driver = conn.connection.driver_connection
    if conn.dialect.name == "postgresql":
        cur = driver.cursor(name=f"vitaceval_read_{next(_cursors)}")
        cur.itersize = CHUNK
    else:
        cur = driver.cursor()
    try:
        cur.execute(sql)
        while chunk := cur.fetchmany(CHUNK):
            yield from chunk
    finally:
        cur.close()


def _kind(column: Column) -> str:
    kind = column.type
    if isinstance(kind, UTCDateTime | DateTime):
        return "time"
    if isinstance(kind, JSON):
        return "json"
    if isinstance(kind, Boolean):
        return "bool"
    return "plain"


def _readers(table: Table, dialect: str) -> list[Callable[[Any], Any] | None]:
    """Per column, the function from the driver's value to the row format (None: as it is)."""
    out: list[Callable[[Any], Any] | None] = []
    for column in table.columns:
        kind = _kind(column)
        if kind == "time":
            out.append(_sqlite_time if dialect == "sqlite" else _aware_time)
        elif kind == "json":
            out.append(_json_value)
        elif kind == "bool" and dialect == "sqlite":
            out.append(bool)
        else:
            out.append(None)
    return out


def _sqlite_time(value: Any) -> str:
    """SQLite's stored ``YYYY-MM-DD HH:MM:SS.ffffff`` (naive UTC) as ISO 8601 in UTC."""
    if isinstance(value, str) and len(value) == 26 and value[10] == " ":
        return f"{value[:10]}T{value[11:]}+00:00"
    parsed = value if isinstance(value, datetime) else datetime.fromisoformat(value)
    return _aware_time(parsed)


def _aware_time(value: datetime) -> str:
    value = value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)
    return value.isoformat(timespec="microseconds")


def _json_value(value: Any) -> Any:
    """A JSON column's value from its text (PostgreSQL's read as ``::text``; SQLite gives a
    bare number as a number, its JSON column having numeric affinity)."""
    return json.loads(value) if isinstance(value, str | bytes) else value


_ROW_LINE = json.JSONEncoder(ensure_ascii=False, separators=(",", ":")).encode


def row_line(row: list) -> bytes:
    """A row as one line of the row format."""
    return _ROW_LINE(row).encode() + b"\n"


def line_encoder(table: Table) -> Callable[[list], bytes]:
    """``row_line`` for the rows of ``table``, through orjson (about 8x faster) when every column
    holds text, integers, booleans or timestamps: orjson writes the same bytes for those (a test
    holds them equal), but other bytes for some floats (``0.00001``, not ``1e-05``) and null for
    NaN, so tables with floating-point or JSON columns keep the standard library's."""
    plain = (Integer, String, Boolean, DateTime, UTCDateTime)
    if all(isinstance(c.type, plain) and not isinstance(c.type, JSON) for c in table.columns):
        return _orjson_line
    return row_line


def _orjson_line(row: list) -> bytes:
    return orjson.dumps(row, option=orjson.OPT_APPEND_NEWLINE)


def digests(conn: Connection) -> dict[str, str]:
    """The ordered digest of every table."""
    return {table.name: table_digest(conn, table) for table in tables()}


def row_counts(conn: Connection) -> dict[str, int]:
    """How many rows each application table holds (only the tables that exist)."""
    present = set(inspect(conn).get_table_names())
    return {t.name: conn.execute(select(func.count()).select_from(t)).scalar_one()
            for t in tables() if t.name in present}


# --- writing ----------------------------------------------------------------------------------


def decode(column: Column, value: Any) -> Any:
    """A value of the row format back to a Python value of the column's type."""
    if value is not None and _kind(column) == "time":
        return datetime.fromisoformat(value)
    return value


def insert_table(conn: Connection, name: str, columns: list[str]) -> Table:
    """A table to insert rows of ``columns`` into: the model's types where the model has the
    column (older archives may hold columns a later revision dropped), the database's otherwise."""
    model = SQLModel.metadata.tables.get(name)
    have = {c["name"]: c["type"] for c in inspect(conn).get_columns(name)}
    missing = [c for c in columns if c not in have]
    if missing:
        raise DatabaseMoveError(f"table {name} of the target has no column {missing[0]!r}; "
                                "the target's schema does not match the source's revision")
    keys = set(inspect(conn).get_pk_constraint(name)["constrained_columns"])
    cols = [Column(c, model.columns[c].type if model is not None and c in model.columns
                   else have.get(c, String()), primary_key=c in keys) for c in columns]
    return Table(name, MetaData(), *cols)


def write_rows(conn: Connection, table: Table, rows: Iterable[list]) -> int:
    """Insert rows (row format), each value turned by one function of its column's type into
    what the driver stores: on PostgreSQL one COPY per table, on SQLite one prepared INSERT run
    over chunks of rows (executemany). A key naming a later row of the same table is set once
    every row is in (a policy's ablation, a task's predecessor). Returns the rows written."""
    names = [c.name for c in table.columns]
    pg = conn.dialect.name == "postgresql"
    writers = [(i, fn) for i, fn in enumerate(_writers(table, pg)) if fn]
    selfrefs = [(names.index(col), col) for col in _self_references(table)]
    at_id = names.index("id") if selfrefs else -1
    later: list[tuple[Any, str, Any]] = []

    def stored() -> Iterator[list]:
        for row in rows:
            if len(row) != len(names):
                raise DatabaseMoveError(f"a row of table {table.name} has {len(row)} values "
                                        f"for its {len(names)} columns")
            values = _converted(row, writers)
            for i, col in selfrefs:
                if values[i] is not None and values[i] >= values[at_id]:
                    later.append((values[at_id], col, row[i]))
                    values[i] = None
            yield values

    written = (_copy_rows if pg else _insert_rows)(conn, table, stored())
    for row_id, col, ref in later:
        conn.execute(table.update().where(table.c.id == row_id).values({col: ref}))
    return written


def _writers(table: Table, pg: bool) -> list[Callable[[Any], Any] | None]:
    """Per column, the function from the row format to what the driver stores (None: as it is).
    PostgreSQL's COPY parses ISO 8601 timestamps itself; SQLite keeps naive UTC text."""
    out: list[Callable[[Any], Any] | None] = []
    for column in table.columns:
        kind = _kind(column)
        if kind == "json":
            out.append(_json_text)
        elif kind == "time" and not pg:
            out.append(_sqlite_stored_time)
        else:
            out.append(None)
    return out


_JSON_TEXT = json.JSONEncoder().encode  # as SQLAlchemy's JSON type writes it


def _json_text(value: Any) -> str:
    return _JSON_TEXT(value)


def _sqlite_stored_time(value: str) -> str:
    """ISO 8601 in UTC as SQLite's column holds it (``YYYY-MM-DD HH:MM:SS.ffffff``, naive)."""
    if len(value) == 32 and value[10] == "T" and value.endswith("+00:00"):
        return f"{value[:10]} {value[11:26]}"
    parsed = datetime.fromisoformat(value)
    parsed = parsed.replace(tzinfo=UTC) if parsed.tzinfo is None else parsed.astimezone(UTC)
    return parsed.strftime("%Y-%m-%d %H:%M:%S.%f")


def _insert_rows(conn: Connection, table: Table, rows: Iterator[list]) -> int:
    """Chunks of rows through one prepared INSERT (through SQLAlchemy's connection, so the
    write gate is taken, but with no statement compilation or type processing per row)."""
    quote = conn.dialect.identifier_preparer.quote
    sql = (f"INSERT INTO {quote(table.name)} ({', '.join(quote(c.name) for c in table.columns)})"
           f" VALUES ({', '.join('?' for _ in table.columns)})")
    written = 0
    while chunk := list(itertools.islice(rows, CHUNK)):
        conn.exec_driver_sql(sql, [tuple(r) for r in chunk])
        written += len(chunk)
    return written


def _copy_rows(conn: Connection, table: Table, rows: Iterator[list]) -> int:
    """``COPY … FROM STDIN`` through psycopg (text format: PostgreSQL parses each value)."""
    quote = conn.dialect.identifier_preparer.quote
    sql = (f"COPY {quote(table.name)} ({', '.join(quote(c.name) for c in table.columns)}) "
           "FROM STDIN")
    written = 0
    with conn.connection.driver_connection.cursor() as cur, cur.copy(sql) as copy:
        for values in rows:
            copy.write_row(values)
            written += 1
    return written


def _self_references(table: Table) -> list[str]:
    model = SQLModel.metadata.tables.get(table.name)
    if model is None or "id" not in table.c:
        return []
    return [fk.parent.name for fk in model.foreign_keys
            if fk.column.table is model and fk.parent.name in table.c]


def advance_sequences(conn: Connection) -> None:
    """On PostgreSQL, set each serial id's sequence to the largest id, so new rows do not
    collide with copied ones (SQLite takes the next id from the rows themselves)."""
    if conn.dialect.name != "postgresql":
        return
    quote = conn.dialect.identifier_preparer.quote
    present = set(inspect(conn).get_table_names())
    for table in tables():
        if table.name not in present:
            continue
        keys = list(table.primary_key.columns)
        if len(keys) != 1 or keys[0].autoincrement is False or keys[0].foreign_keys:
            continue
        column = keys[0].name
        sequence = conn.execute(text("SELECT pg_get_serial_sequence(:t, :c)"),
                                {"t": table.name, "c": column}).scalar()
        if sequence is None:
            continue
        conn.execute(text(
            f"SELECT setval(:s, COALESCE(MAX({quote(column)}), 1), MAX({quote(column)}) IS NOT NULL) "
            f"FROM {quote(table.name)}"), {"s": sequence})


def refuse_non_empty(conn: Connection, what: str) -> None:
    """Refuse a target that holds any row: a restore or copy never merges."""
    full = {name: n for name, n in row_counts(conn).items() if n}
    if full:
        listed = ", ".join(f"{name} ({n})" for name, n in sorted(full.items())[:5])
        raise DatabaseMoveError(
            f"the target database is not empty: {listed}. {what} writes only into an empty "
            "database: create a new one (createdb, or a new SQLite file) and point --to / "
            "VITACEVAL_DATABASE_URL at it")


# --- copying ----------------------------------------------------------------------------------


def copy_database(source: Engine, target: Engine) -> CopyReport:
    """Copy every row of ``source`` into the empty, migrated ``target`` and verify each table by
    its ordered digest before committing; nothing is written when anything differs."""
    started = time.perf_counter()
    with consistent_reader(source) as src, target.connect() as dst, dst.begin():
        refuse_non_empty(dst, "a copy")
        report = load_verified(dst, ((t, encoded_rows(src, t)) for t in tables()), "the source")
    report.seconds = time.perf_counter() - started
    return report


def load_verified(conn: Connection, batches: Iterable[tuple[Table, Iterable[list]]],
                  origin: str) -> CopyReport:
    """Write each table's rows (row format) into the empty tables of ``conn``'s transaction,
    hashing them as they go; advance the sequences; then read every table back and compare its
    ordered digest with what was sent. Raises (the caller's transaction rolls back) on any
    difference. On PostgreSQL the foreign keys are dropped for the load and added back before
    the check, in the same transaction: each is then validated by one set-based query instead
    of a lookup per row, and a row they refuse fails the whole load."""
    report, written = CopyReport(), []
    with _keys_added_after(conn):
        for table, rows in batches:
            h, line = hashlib.sha256(), line_encoder(table)
            report.rows[table.name] = write_rows(conn, table, _hashed(rows, h, line))
            report.digests[table.name] = h.hexdigest()
            written.append(table)
    advance_sequences(conn)
    have = {table.name: table_digest(conn, table) for table in written}
    wrong = [name for name, digest in report.digests.items() if have[name] != digest]
    if wrong:
        raise DatabaseMoveError(f"table(s) {', '.join(wrong)} as written differ from {origin} "
                                "row by row; nothing was committed")
    return report


def table_digest(conn: Connection, table: Table) -> str:
    """The ordered digest of one table (``table`` may name some of its columns only)."""
    h, line = hashlib.sha256(), line_encoder(table)
    for row in encoded_rows(conn, table):
        h.update(line(row))
    return h.hexdigest()


def _hashed(rows: Iterable[list], h: Any, line: Callable[[list], bytes]) -> Iterator[list]:
    for row in rows:
        h.update(line(row))
        yield row


@contextlib.contextmanager
def _keys_added_after(conn: Connection) -> Iterator[None]:
    """PostgreSQL: the schema's foreign keys dropped while the block loads rows, then added back
    as they were (``pg_get_constraintdef``), which checks every row. SQLite checks a key per row
    through an index lookup at little cost, and cannot drop one; nothing changes there."""
    if conn.dialect.name != "postgresql":
        yield
        return
    keys = conn.execute(text(
        "SELECT c.conrelid::regclass::text, c.conname, pg_get_constraintdef(c.oid) "
        "FROM pg_constraint c JOIN pg_namespace n ON n.oid = c.connamespace "
        "WHERE c.contype = 'f' AND n.nspname = current_schema() ORDER BY c.oid")).all()
    quote = conn.dialect.identifier_preparer.quote
    for table, name, _ in keys:
        conn.exec_driver_sql(f"ALTER TABLE {table} DROP CONSTRAINT {quote(name)}")
    yield
    for table, name, definition in keys:
        conn.exec_driver_sql(f"ALTER TABLE {table} ADD CONSTRAINT {quote(name)} {definition}")
