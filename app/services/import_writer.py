"""The bulk writer of an import: its rows into the database in one pass per table, with the
raw SQL of each engine (SQLite: executemany; PostgreSQL: COPY into staging tables, then one
set-based ``INSERT … SELECT`` under the declared keys). The rules are ``imports``' job."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import select
from sqlmodel import Session

from app.models import (
    ImportBatch,
    Trial,
    TrialGrade,
    TrialGradeScore,
    User,
)
from app.models._types import MAX_ID, utcnow


@dataclass
class TrialRows:
    """What an import writes, taken from the sorted frame before the lock: per trial its
    (task, policy), number, grader, initial condition and block; per stage score its trial's
    position, stage, score, intervention and note. Who imported is the import batch's
    ``created_by_id``, not each trial's: an imported trial's author column stays NULL (a
    NULL key is not checked; ``trials.trial_history`` reads the batch's)."""

    pairs: list[tuple[str, str]]
    index: np.ndarray
    graders: list[str]
    conditions: list[str]
    blocks: list[int | None]
    sizes: np.ndarray
    stages: list[int]
    scores: list[int]
    interventions: list[bool]
    notes: list[str]

    @classmethod
    def of(cls, columns: dict[str, np.ndarray]) -> TrialRows:
        task, policy, trial = columns["task"], columns["policy"], columns["trial"]
        new = np.ones(len(task), dtype=bool)  # rows sorted by task, policy, trial, stage
        new[1:] = (trial[1:] != trial[:-1]) | (policy[1:] != policy[:-1]) | (task[1:] != task[:-1])
        starts = np.flatnonzero(new)
        sizes = np.diff(np.append(starts, len(task)))
        blocks = columns["block"][starts].tolist() if "block" in columns else [None] * len(starts)
        conditions = (columns["initial_condition"][starts].tolist()
                      if "initial_condition" in columns else [""] * len(starts))
        return cls(
            pairs=list(zip(task[starts].tolist(), policy[starts].tolist(), strict=True)),
            index=trial[starts], graders=[g[:200] for g in columns["grader"][starts].tolist()],
            conditions=conditions, blocks=[None if b is None else int(b) for b in blocks],
            sizes=sizes, stages=columns["stage"].tolist(), scores=columns["score"].tolist(),
            interventions=columns["intervention"].tolist(), notes=columns["notes"].tolist())


def insert_trials(session: Session, rows: TrialRows, campaigns: dict[tuple, int],
            batch: ImportBatch) -> tuple[int, int]:
    """Insert trials then their scores through the driver (executemany on SQLite; on
    PostgreSQL COPY into staging tables, then one set-based ``INSERT … SELECT``), in the
    service's transaction; returns (trials, stage scores).

    Timestamps go through the column's own bind processor, so rows are stored exactly as
    single-trial writes store them.
    """
    conn = session.connection()
    stamp = Trial.__table__.c.created_at.type.bind_processor(conn.dialect)
    now = stamp(utcnow()) if stamp else utcnow()
    camp = np.array([campaigns[pair] for pair in rows.pairs], dtype=np.int64)
    cursor = conn.connection.driver_connection.cursor()
    try:
        if conn.dialect.name == "postgresql":
            return _insert_staged(cursor, rows, camp, batch.id, now)
        return _insert_rows(cursor, rows, camp, batch.id, now.isoformat(" "))
    finally:
        cursor.close()


# each trial's own cells first, then those every trial of the import shares
_TRIAL_COLUMNS = ('campaign_id, "index", grader, initial_condition, block, import_id, '
                  "created_at, updated_at, version, station, video_url, notes")
# The trials' ids, taken from their sequence in one statement, in the rows' order (as an
# insert's defaults take them). Staging tables (no index, no key, no WAL; dropped at the end
# of the transaction) then hold the rows as sent, each score with its trial's id, and an
# ``INSERT … SELECT`` per table moves them under the declared keys, counted by the driver: no
# join, and no stored trial is read. (Per 100k trials, COPY straight into the tables, keys
# checked there, measured 0.3 s more server CPU; finding each score's trial by a join on the
# ids the trials' insert returned, 0.1 s more; one statement counting both inserts' RETURNING
# rows, 0.1 s more.)
_TAKE_IDS = ("SELECT nextval((SELECT CAST(pg_get_serial_sequence('trial', 'id') AS regclass))) "
             "FROM generate_series(1, %(n)s)")
_STAGE_TRIALS = ('CREATE TEMP TABLE import_trial (id integer, campaign_id integer, '
                 '"index" integer, grader text, initial_condition text, block integer) '
                 "ON COMMIT DROP")
_STAGE_SCORES = ("CREATE TEMP TABLE import_score (trial_id integer, stage integer, "
                 "score integer, intervention boolean, rationale text) ON COMMIT DROP")
_MOVE_TRIALS = (f"INSERT INTO trial (id, {_TRIAL_COLUMNS}) SELECT id, campaign_id, "
                '"index", grader, initial_condition, block, %(batch)s, %(now)s, %(now)s, 1, '
                "'', '', '' FROM import_trial")
_MOVE_SCORES = ("INSERT INTO stage_score (trial_id, stage, score, intervention, rationale) "
                "SELECT trial_id, stage, score, intervention, rationale FROM import_score")


def _insert_staged(cursor: Any, rows: TrialRows, camp: np.ndarray, batch_id: int,
                   now: Any) -> tuple[int, int]:
    """PostgreSQL: the trials' ids taken, the rows COPY'd into staging tables, then moved
    under the declared keys (the trials first: the scores' keys find them). A score's id is
    its column's default, taken in the rows' (stage) order."""
    cursor.execute(_TAKE_IDS, {"n": len(camp)})
    ids = np.sort(np.array(cursor.fetchall(), dtype=np.int64).reshape(-1))
    cursor.execute(_STAGE_TRIALS)
    _copy(cursor, "COPY import_trial FROM STDIN", [
        ids, camp, rows.index, _copy_cells(rows.graders), _copy_cells(rows.conditions),
        _copy_cells(rows.blocks)])
    cursor.execute(_STAGE_SCORES)
    _copy(cursor, "COPY import_score FROM STDIN", [
        np.repeat(ids, rows.sizes), np.asarray(rows.stages),
        np.asarray(rows.scores), np.asarray(rows.interventions, dtype=bool),
        _copy_cells(rows.notes)])
    cursor.execute(_MOVE_TRIALS, {"batch": batch_id, "now": now})
    n_trials = cursor.rowcount
    cursor.execute(_MOVE_SCORES)
    return n_trials, cursor.rowcount


def _insert_rows(cursor: Any, rows: TrialRows, camp: np.ndarray, batch_id: int,
                 now: str) -> tuple[int, int]:
    """SQLite: executemany of the trials, their new ids read back by range, then the scores.
    ``now``: what sqlite3's datetime adapter writes, made once, not per row."""
    cursor.execute("SELECT COALESCE(MAX(id), 0) FROM trial")
    before = int(cursor.fetchone()[0])  # new ids are larger: read them back by range
    index = rows.index
    cursor.executemany(  # the shared integers and empty texts written in the SQL
        f"INSERT INTO trial ({_TRIAL_COLUMNS}) VALUES (?, ?, ?, ?, ?, {int(batch_id)}, ?, ?, "
        "1, '', '', '')",
        [(c, i, g, ic, b, now, now) for c, i, g, ic, b in zip(
            camp.tolist(), index.tolist(), rows.graders, rows.conditions, rows.blocks,
            strict=True)])
    cursor.execute('SELECT campaign_id, "index", id FROM trial WHERE id > '
                   f"{before} AND import_id = {int(batch_id)}")
    got = np.array(cursor.fetchall(), dtype=np.int64).reshape(-1, 3)
    order = np.lexsort((got[:, 1], got[:, 0]))
    stored_keys = got[order, 0] * (MAX_ID + 1) + got[order, 1]
    ids = got[order, 2][np.searchsorted(stored_keys, camp * (MAX_ID + 1) + index)]
    cursor.executemany("INSERT INTO stage_score (trial_id, stage, score, intervention, "
                       "rationale) VALUES (?, ?, ?, ?, ?)",
                       zip(np.repeat(ids, rows.sizes).tolist(), rows.stages, rows.scores,
                           rows.interventions, rows.notes, strict=True))
    return len(ids), int(rows.sizes.sum())


_COPY_ESCAPES = str.maketrans({"\\": "\\\\", "\t": "\\t", "\n": "\\n", "\r": "\\r"})
_COPY_CHUNK = 50_000
_TAB, _NEWLINE = ord("\t"), ord("\n")


def _copy_cells(values: list) -> list[str]:
    """Cells in COPY's text format: None as ``\\N``, text with its backslashes, tabs and line
    breaks escaped. Each distinct value is escaped once (a column holds few)."""
    shown = {v: "\\N" if v is None else str(v).translate(_COPY_ESCAPES) for v in set(values)}
    return [shown[v] for v in values]


def _copy(cursor: Any, statement: str, columns: list[np.ndarray | list[str]]) -> None:
    """COPY rows given as columns (arrays of booleans or of integers ≥ 0, or lists of text
    cells), written in chunks so that PostgreSQL stores one while the next is built."""
    n = len(columns[0])
    with cursor.copy(statement) as copy:
        for start in range(0, n, _COPY_CHUNK):
            copy.write(_copy_text([c[start:start + _COPY_CHUNK] for c in columns]))


def _copy_text(columns: list[np.ndarray | list[str]]) -> bytes:
    """Rows in COPY's text format. Where every text cell is the same in every row (an
    import's scores, mostly: their notes are empty), each row has one length (integers
    written with leading zeros, which PostgreSQL reads as written without), so numpy fills
    the rows as one table of bytes; otherwise a string is joined per row, at about three times
    the cost (psycopg's ``write_row``, adapting each cell in turn, costs four times more)."""
    n = len(columns[0])
    fixed = [_fixed_cells(c) if isinstance(c, np.ndarray) else _same_cell(c) for c in columns]
    if n == 0 or any(f is None for f in fixed):
        cells = [c if isinstance(c, list) else ["t" if v else "f" for v in c.tolist()]
                 if c.dtype == bool else map(str, c.tolist()) for c in columns]
        return ("\n".join(map("\t".join, zip(*cells, strict=True))) + "\n").encode(
            "utf-8", "surrogatepass")
    width = sum(f.shape[1] + 1 for f in fixed)  # each cell and the tab (or line end) after it
    out = np.full((n, width), _TAB, dtype=np.uint8)
    at = 0
    for f in fixed:
        out[:, at:at + f.shape[1]] = f
        at += f.shape[1] + 1
    out[:, -1] = _NEWLINE
    return out.tobytes()


def _fixed_cells(values: np.ndarray) -> np.ndarray | None:
    """Booleans as ``t``/``f``, integers ≥ 0 as decimal digits as wide as the largest: one row
    of bytes per value (None if an integer is negative)."""
    if values.dtype == bool:
        return np.where(values, ord("t"), ord("f")).astype(np.uint8)[:, None]
    values = values.astype(np.int64)
    if not len(values) or values.min() < 0:
        return None
    powers = 10 ** np.arange(len(str(int(values.max()))) - 1, -1, -1, dtype=np.int64)
    return (values[:, None] // powers % 10 + 48).astype(np.uint8)


def _same_cell(cells: list[str]) -> np.ndarray | None:
    """A text column whose cells are all one value, as rows of its bytes (None otherwise)."""
    if not cells or cells.count(cells[0]) != len(cells):
        return None
    value = np.frombuffer(cells[0].encode("utf-8", "surrogatepass"), dtype=np.uint8)
    return np.broadcast_to(value, (len(cells), len(value)))


def insert_grades(session: Session, graded: pd.DataFrame, campaigns: dict[tuple, int],
                   batch: ImportBatch, actor: User | None) -> None:
    """Every grade of the imported trials (``grade`` column), numbered 1… in grade order."""
    ids = {(c, n): i for c, n, i in session.execute(select(
        Trial.campaign_id, Trial.index, Trial.id).where(Trial.import_id == batch.id)).all()}
    heads = graded.drop_duplicates(["task", "policy", "trial", "grade"])
    number = heads.groupby(["task", "policy", "trial"], sort=False).cumcount() + 1
    grade_ids: dict[tuple, int] = {}
    for (t, p, n, g, who), k in zip(heads[["task", "policy", "trial", "grade", "grader"]]
                                    .itertuples(index=False, name=None), number, strict=True):
        row = TrialGrade(trial_id=ids[(campaigns[(t, p)], int(n))], number=int(k),
                         grader=str(who)[:200] or f"grade {int(g)}", notes="",
                         grader_id=actor.id if actor and actor.username == who else None)
        session.add(row)
        session.flush()
        grade_ids[(t, p, int(n), int(g))] = row.id
    session.connection().execute(TrialGradeScore.__table__.insert(), [
        {"grade_id": grade_ids[(t, p, int(n), int(g))], "stage": int(st), "score": int(sc),
         "intervention": bool(iv), "rationale": str(nt)}
        for t, p, n, g, st, sc, iv, nt in graded[
            ["task", "policy", "trial", "grade", "stage", "score", "intervention", "notes"]]
        .itertuples(index=False, name=None)])
