"""Campaign tallies kept current with the outcome counts: a leaderboard sums one row per campaign.

``outcome_count`` holds each campaign's distinct raw outcomes, rubric-free. ``campaign_tally``
holds the same trials reduced to ``scoring.CellTally`` under the task's current rubric: stage
score counts, the HNS histogram, success and intervention counts, a few hundred numbers
whatever the number of trials. Every change to the outcome counts goes through
:func:`apply` in the same transaction (``outcomes.add`` calls it), which adds the changed
outcomes' tally to the stored one; a tally stored under another rubric fingerprint (the task
was edited) is recomputed from the outcome counts instead. Reads (:func:`read`) take the
stored tallies and recompute, without writing, any that are missing or stale, so a number
is never computed from an outdated tally.
"""

from __future__ import annotations

import threading
from collections import OrderedDict, defaultdict
from collections.abc import Collection, Iterable, Sequence

from sqlalchemy import bindparam, delete, select, text
from sqlmodel import Session

import scoring
from app.models import Benchmark, CampaignTally, OutcomeCount, Task
from app.models import Campaign as CampaignRow
from app.services._rubric import criterion_rows, penalty_rows, stage_rows, task_doc, validate_task

_TASKS: OrderedDict[tuple, scoring.Task] = OrderedDict()
_TASKS_LOCK = threading.Lock()
_TASKS_MAX = 512

_UPSERT = text(
    "INSERT INTO campaign_tally (campaign_id, fingerprint, n, tally) VALUES (:c, :f, :n, :t) "
    "ON CONFLICT (campaign_id) DO UPDATE SET fingerprint = excluded.fingerprint, "
    "n = excluded.n, tally = excluded.tally")


def scoring_task(session: Session, task_id: int) -> scoring.Task:
    """A task's rubric as the scoring library reads it (cached per database and task version:
    every rubric edit bumps the version)."""
    task = session.get(Task, task_id)
    bind = session.get_bind()
    url = getattr(bind, "url", None) or bind.engine.url  # an Engine, or a migration's Connection
    key = (url, task_id, task.version, task.updated_at)  # a URL is immutable and hashable
    with _TASKS_LOCK:
        hit = _TASKS.get(key)
        if hit is not None:
            _TASKS.move_to_end(key)
            return hit
    bench = session.get(Benchmark, task.benchmark_id)
    doc = task_doc(task, stage_rows(session, [task_id])[task_id],
                   criterion_rows(session, [task_id])[task_id],
                   penalty_rows(session, [task_id])[task_id])
    parsed = validate_task(bench.name, doc)
    with _TASKS_LOCK:
        _TASKS[key] = parsed
        while len(_TASKS) > _TASKS_MAX:
            _TASKS.popitem(last=False)
    return parsed


def apply(session: Session, changes: dict[tuple[int, str], int], *,
          new_campaigns: Collection[int] = ()) -> None:
    """Add the changed outcomes (``{(campaign, outcome): delta}``, already applied to the
    outcome counts) to the stored tallies of their campaigns. A campaign in ``new_campaigns``
    (made in this transaction) has no counts but these: its tally is theirs, not read back."""
    by_campaign: dict[int, list[tuple[str, int]]] = defaultdict(list)
    for (campaign_id, outcome), delta in changes.items():
        if delta:
            by_campaign[campaign_id].append((outcome, delta))
    if not by_campaign:
        return
    ids = sorted(by_campaign)
    task_of, stored = _tasks_and_stored(session, ids)
    stale: list[int] = []
    rows = []
    for cid in ids:
        task = scoring_task(session, task_of[cid])
        have = stored.get(cid)
        outs, deltas = zip(*by_campaign[cid], strict=True)
        if have is None and cid in new_campaigns:
            rows.append(_row(cid, scoring.outcome_tally(task, outs, deltas)))
            continue
        if have is None or have.fingerprint != task.fingerprint:
            stale.append(cid)
            continue
        new = have + scoring.outcome_tally(task, outs, deltas)
        if not new.valid:  # the stored tally drifted from the counts: start again from them
            stale.append(cid)
            continue
        rows.append(_row(cid, new))
    rows += [_row(cid, t) for cid, t in from_counts(session, stale, task_of=task_of).items()]
    if rows:
        session.execute(_UPSERT, rows)


def from_counts(session: Session, campaign_ids: Sequence[int], *,
                task_of: dict[int, int] | None = None) -> dict[int, scoring.CellTally]:
    """Each campaign's tally recomputed from its outcome counts under its task's current
    rubric (an empty tally for a campaign with no trials)."""
    ids = sorted(set(campaign_ids))
    if not ids:
        return {}
    task_of = task_of if task_of is not None else _task_of(session, ids)
    grouped: dict[int, tuple[list[str], list[int]]] = {cid: ([], []) for cid in ids}
    for chunk in _chunks(ids):
        for cid, outcome, n in session.execute(
                select(OutcomeCount.campaign_id, OutcomeCount.outcome, OutcomeCount.n)
                .where(OutcomeCount.campaign_id.in_(chunk))):
            grouped[cid][0].append(outcome)
            grouped[cid][1].append(n)
    return {cid: scoring.outcome_tally(scoring_task(session, task_of[cid]), outs, ns)
            for cid, (outs, ns) in grouped.items()}


def read(session: Session, stored: Iterable[tuple[int, int, str | None, str | None]]
         ) -> dict[int, scoring.CellTally]:
    """Tallies of campaigns given as (campaign, task, stored fingerprint, stored tally):
    stored ones under the current rubric as they are, the others recomputed (not written)."""
    out: dict[int, scoring.CellTally] = {}
    recompute: dict[int, int] = {}
    rubrics: dict[int, scoring.Task] = {}
    for cid, task_id, fingerprint, body in stored:
        if task_id not in rubrics:
            rubrics[task_id] = scoring_task(session, task_id)
        task = rubrics[task_id]
        if body is not None and fingerprint == task.fingerprint:
            out[cid] = scoring.CellTally.from_json(body)
        else:
            recompute[cid] = task_id
    if recompute:
        out.update(from_counts(session, list(recompute), task_of=recompute))
    return out


def rebuild(session: Session, campaign_ids: Sequence[int] | None = None, *,
            task_ids: Sequence[int] | None = None) -> int:
    """Rewrite the tallies of the given campaigns (or of the tasks', or all) from the outcome
    counts; the caller commits. Returns the rows written."""
    stmt = select(CampaignRow.id)
    if campaign_ids is not None:
        stmt = stmt.where(CampaignRow.id.in_(list(campaign_ids)))
    if task_ids is not None:
        stmt = stmt.where(CampaignRow.task_id.in_(list(task_ids)))
    ids = [cid for cid, in session.execute(stmt)]
    if campaign_ids is None and task_ids is None:
        session.execute(delete(CampaignTally))
    rows = [_row(cid, t) for cid, t in from_counts(session, ids).items()]
    if rows:
        session.execute(_UPSERT, rows)
    return len(rows)


def differences(session: Session) -> list[dict]:
    """Every campaign whose stored tally differs from one recomputed from its outcome counts
    (missing and stale ones included)."""
    ids = [cid for cid, in session.execute(select(CampaignRow.id))]
    want = from_counts(session, ids)
    _, have = _tasks_and_stored(session, ids)
    out = []
    for cid in ids:
        stored = have.get(cid)
        if want[cid].n == 0 and stored is None:
            continue
        if stored is None or stored != want[cid]:
            out.append({"campaign_id": cid, "stored_n": None if stored is None else stored.n,
                        "trials": want[cid].n,
                        "reason": "missing" if stored is None else
                        "stale rubric" if stored.fingerprint != want[cid].fingerprint
                        else "counts differ"})
    return out


def _row(campaign_id: int, tally: scoring.CellTally) -> dict:
    return {"c": campaign_id, "f": tally.fingerprint, "n": tally.n, "t": tally.to_json()}


def _task_of(session: Session, campaign_ids: Sequence[int]) -> dict[int, int]:
    out: dict[int, int] = {}
    for chunk in _chunks(sorted(set(campaign_ids))):
        out.update(session.execute(select(CampaignRow.id, CampaignRow.task_id)
                                   .where(CampaignRow.id.in_(chunk))).all())
    return out


_STORED = (select(CampaignRow.id, CampaignRow.task_id, CampaignTally.tally)
           .outerjoin(CampaignTally, CampaignTally.campaign_id == CampaignRow.id)
           .where(CampaignRow.id.in_(bindparam("ids", expanding=True))))


def _tasks_and_stored(session: Session, campaign_ids: Sequence[int]
                      ) -> tuple[dict[int, int], dict[int, scoring.CellTally]]:
    """Each campaign's task and its stored tally (if any), in one statement per chunk."""
    task_of: dict[int, int] = {}
    stored: dict[int, scoring.CellTally] = {}
    for chunk in _chunks(sorted(set(campaign_ids))):
        for cid, task_id, body in session.execute(_STORED, {"ids": chunk}):
            task_of[cid] = task_id
            if body is not None:
                stored[cid] = scoring.CellTally.from_json(body)
    return task_of, stored


def _chunks(ids: Sequence[int], size: int = 900) -> Iterable[list[int]]:
    for i in range(0, len(ids), size):
        yield list(ids[i:i + size])
