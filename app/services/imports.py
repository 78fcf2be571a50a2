"""Bulk import of trials in the tidy CSV format (or the same rows as JSON): the rules.

An import is all-or-nothing: the scoring library validates every row (and reports every
problem with its line), the service checks names and trial numbers against the database,
and everything is written in one transaction. Each (task, policy) goes into that pair's
newest open campaign, or a new one. Trial numbers become campaign indices, so exporting
what was imported gives the same rows back.

A grader imports only trials they graded (an empty ``grader`` becomes them) and never into a
task with an open blind campaign (``campaigns.refuse_blind_import``); a researcher may
import anyone's. The rows are written by ``import_writer``; ``exports`` writes them back out.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import bindparam, func, select
from sqlmodel import Session

import scoring
from app.core.errors import Conflict, Forbidden, InvalidData
from app.models import (
    Benchmark,
    Campaign,
    ImportBatch,
    Policy,
    Role,
    Task,
    Trial,
    User,
)
from app.models._types import SLUG_RE, check_name, utcnow
from app.services import campaigns, import_writer, outcomes, schedules
from app.services._base import commit, lock_benchmark, unit_of_work
from app.services._cache import ResultCache
from app.services._rubric import scoring_benchmark
from app.services.benchmarks import default_benchmark

# Statements every import runs, built once (building one costs more than running it).
_IN_RANGE = (select(func.count()).select_from(Trial).where(
    Trial.campaign_id == Campaign.id, Trial.index.between(bindparam("first"), bindparam("last")))
    .correlate(Campaign).scalar_subquery())
# A pair's newest open campaign, and how many of its trials lie in the rows' number range.
_NEWEST_OPEN = (select(Campaign.id, Campaign.grades_per_trial, _IN_RANGE)
                .join(Policy, Policy.id == Campaign.policy_id).where(
    Campaign.task_id == bindparam("task_id"), Policy.name == bindparam("policy"),
    Policy.benchmark_id == bindparam("benchmark_id"), Policy.deleted_at.is_(None),
    Campaign.status == "open", Campaign.deleted_at.is_(None))
    .order_by(Campaign.id.desc()).limit(1))
_POLICY_ID = select(Policy.id).where(Policy.benchmark_id == bindparam("benchmark_id"),
                                     Policy.name == bindparam("policy"),
                                     Policy.deleted_at.is_(None))
_INDEXES_BETWEEN = select(Trial.index).where(
    Trial.campaign_id == bindparam("campaign_id"),
    Trial.index.between(bindparam("first"), bindparam("last")))
# The newest import of the same rows, and how many of its trials are still stored.
_EARLIER_IMPORT = (select(ImportBatch, select(func.count()).select_from(Trial).where(
    Trial.import_id == ImportBatch.id, Trial.deleted_at.is_(None))
    .correlate(ImportBatch).scalar_subquery()).where(
    ImportBatch.benchmark_id == bindparam("benchmark_id"),
    ImportBatch.sha256 == bindparam("sha256")).order_by(ImportBatch.id.desc()).limit(1))
_LIVE_TASKS = select(Task).where(Task.benchmark_id == bindparam("benchmark_id"),
                                 Task.deleted_at.is_(None))
_LIVE_BENCHMARKS = select(Benchmark).where(Benchmark.deleted_at.is_(None)).limit(2)


@dataclass
class ImportReport:
    """What an import stored."""

    import_id: int
    benchmark: str
    trials: int
    stage_scores: int
    campaigns: list[int] = field(default_factory=list)
    created_policies: list[str] = field(default_factory=list)
    replayed: bool = False


@unit_of_work
def import_trials(
    session: Session, *, csv_text: str | None = None, rows: list[dict[str, Any]] | None = None,
    source: str = "<upload>", benchmark: str | None = None, create_policies: bool = False,
    actor: User | None, cache: ResultCache | None = None, off_schedule_reason: str = "",
) -> ImportReport:
    """Validate and store trial rows (CSV text or JSON rows) in one transaction.

    Sending the same rows again while the trials they stored are still there is a retry:
    it returns the first import's report (``replayed``) and stores nothing. Only researchers
    (and the command line, ``actor=None``) may let an import create policies. Rows going into
    a campaign that a schedule drives (it has a pending slot) are trials recorded outside the
    schedule: the import needs ``off_schedule_reason`` (409 ``off_schedule`` otherwise,
    nothing stored; the rule is ``schedules.refuse_off_schedule``), kept in the schedule's
    history.
    """
    if create_policies and actor is not None and not Role(actor.role).at_least(Role.researcher):
        raise Forbidden("creating policies needs the researcher role")
    raw = csv_text if csv_text is not None else json.dumps(rows, sort_keys=True, default=str)
    digest = hashlib.sha256(raw.encode("utf-8", "surrogatepass")).hexdigest()
    bench = _target_benchmark(session, csv_text, rows, benchmark)
    if (earlier := _replayed(session, bench, digest)) is not None:
        return earlier
    rubric, _ = scoring_benchmark(session, benchmark_id=bench.id, cache=cache, loaded=bench)
    trials = _validate(csv_text, rows, rubric, source)
    columns = trials.columns
    columns["grader"] = _graded_by(columns["grader"], actor)
    graded = trials.grades_frame()
    if graded is not None and (graded["grade"] == scoring.ADJUDICATION).any():
        raise InvalidData("rows with grade 0 are an adjudication (a snapshot's trial CSV "
                          "carries them); an import takes grades 1 and up: leave those rows "
                          "out and adjudicate in the app", code="adjudication_rows")
    if graded is not None:
        graded["grader"] = _graded_by(graded["grader"].to_numpy(dtype=object), actor)
    known = {p.name for p in rubric.policies}
    new_policies = sorted(set(columns["policy"].tolist()) - known)
    if new_policies and not create_policies:
        raise InvalidData(
            f"unknown polic{'y' if len(new_policies) == 1 else 'ies'} "
            f"{', '.join(repr(p) for p in new_policies[:10])} in benchmark '{bench.name}'; "
            "create them first, or let the import create them (create_policies=true; "
            "--create-policies on the command line)",
            code="unknown_policy", details={"unknown": new_policies, "known": sorted(known)},
        )
    for name in new_policies:
        _check_policy_name(name)
    # The task rows, kept referenced: the tallies, under the lock, find them in the session.
    live_tasks = session.execute(_LIVE_TASKS, {"benchmark_id": bench.id}).scalars().all()
    task_ids = {t.slug: t.id for t in live_tasks}
    touched = [task_ids[t] for t in dict.fromkeys(columns["task"].tolist()) if t in task_ids]
    campaigns.refuse_blind_import(session, task_ids=touched, actor=actor)
    # Everything the rows decide is worked out before the first write: on SQLite the write
    # lock is held from that write to the commit, on PostgreSQL the benchmark's row lock.
    rows = import_writer.TrialRows.of(columns)
    groups = _groups(columns, graded)
    counted = outcomes.frame_outcomes(columns, {pair: pair for pair in groups})
    lock_benchmark(session, bench.id, task_ids=touched)
    # Under the lock: a concurrent retry of the same rows has committed or not started.
    if (earlier := _replayed(session, bench, digest)) is not None:
        session.rollback()  # nothing to write: release the lock, keep the data version
        return earlier
    created = _ensure_policies(session, bench.id, new_policies)
    batch = ImportBatch(benchmark_id=bench.id, source=source[:200], sha256=digest,
                        n_trials=len(trials), n_scores=len(columns["task"]),
                        created_by_id=actor.id if actor else None,
                        actor=actor.username if actor else "cli")
    session.add(batch)
    session.flush()
    targets, made = _target_campaigns(session, groups, bench.id, task_ids, created, actor)
    driven = schedules.refuse_off_schedule(
        session, campaign_ids=sorted(set(targets.values()) - made), reason=off_schedule_reason,
        what="these trials")
    n_trials, n_scores = import_writer.insert_trials(session, rows, targets, batch)
    if driven:
        per_campaign: dict[int, int] = {}
        for pair, group in groups.items():
            per_campaign[targets[pair]] = per_campaign.get(targets[pair], 0) + len(group.trials)
        schedules.mark_import_off_schedule(session, driven=driven, import_id=batch.id,
                                           trials_per_campaign=per_campaign,
                                           reason=off_schedule_reason, actor=actor)
    if graded is not None:
        import_writer.insert_grades(session, graded, targets, batch, actor)
    outcomes.add(session, {(targets[pair], outcome): n
                           for (pair, outcome), n in counted.items()}, new_campaigns=made)
    if (n_trials, n_scores) != (batch.n_trials, batch.n_scores):  # never: a broken invariant
        raise RuntimeError(f"import stored {n_trials} trials and {n_scores} scores, not "
                           f"{batch.n_trials} and {batch.n_scores}")
    commit(session)
    return ImportReport(import_id=batch.id, benchmark=bench.name, trials=n_trials,
                        stage_scores=n_scores, campaigns=sorted(set(targets.values())),
                        created_policies=new_policies)


# --- helpers ---------------------------------------------------------------------------------


def _replayed(session: Session, bench: Benchmark, digest: str) -> ImportReport | None:
    """The report of an earlier import of exactly these rows whose trials are all still stored."""
    row = session.execute(_EARLIER_IMPORT, {"benchmark_id": bench.id, "sha256": digest}).first()
    if row is None:
        return None
    batch, live = row
    if batch.n_trials == 0 or live != batch.n_trials:
        return None
    campaigns = sorted(session.execute(select(Trial.campaign_id).where(
        Trial.import_id == batch.id, Trial.deleted_at.is_(None)).distinct()).scalars())
    return ImportReport(import_id=batch.id, benchmark=bench.name, trials=batch.n_trials,
                        stage_scores=batch.n_scores, campaigns=campaigns, replayed=True)


def _target_benchmark(session: Session, csv_text: str | None, rows: list[dict] | None,
                      name: str | None) -> Benchmark:
    """The named benchmark, the only one there is, or the one the rows' tasks belong to."""
    if name:
        return default_benchmark(session, name=name)
    live = session.execute(_LIVE_BENCHMARKS).scalars().all()
    if len(live) == 1:
        return live[0]
    if not live:
        return default_benchmark(session, name=None)  # says there is none and what to do
    tasks = {t for t in _task_names(csv_text, rows) if SLUG_RE.match(t)}
    ids = set(session.execute(select(Task.benchmark_id).where(
        Task.slug.in_(tasks), Task.deleted_at.is_(None))).scalars()) if tasks else set()
    if len(ids) != 1:
        raise InvalidData("the rows name tasks of several benchmarks (or of none); import one "
                          "benchmark at a time and say which with benchmark=NAME",
                          code="several_benchmarks")
    return session.get(Benchmark, ids.pop())


def _graded_by(graders: np.ndarray, actor: User | None) -> np.ndarray:
    """A grader's rows are theirs: an empty grader becomes them, another name is refused."""
    if actor is None or campaigns.sees_everything(actor):
        return graders
    others = sorted(set(graders.tolist()) - {"", actor.username})
    if others:
        raise Forbidden(f"you import only trials you graded, as {actor.username}; these rows "
                        f"name {', '.join(repr(g) for g in others[:5])} (a researcher can "
                        "import trials graded by others)", code="not_your_trial")
    return np.full(len(graders), actor.username, dtype=object)


def _task_names(csv_text: str | None, rows: list[dict] | None) -> set[str]:
    """The task slugs a payload mentions (a first, forgiving look; validation comes later)."""
    if rows is not None:
        return {str(r.get("task", "")).strip() for r in rows if isinstance(r, dict)}
    try:
        head = pd.read_csv(io.StringIO(csv_text or ""), dtype=str, keep_default_na=False,
                           skipinitialspace=True)
        head.columns = [str(c).strip().lower() for c in head.columns]
        return set(head["task"].str.strip()) if "task" in head.columns else set()
    except (ValueError, pd.errors.ParserError):
        return set()


def _check_policy_name(name: str) -> None:
    try:
        check_name(name)
    except ValueError as exc:
        raise InvalidData(f"policy name {name!r} {exc}", code="invalid_name") from None
    if len(name) > 200:
        raise InvalidData("policy names are at most 200 characters", code="invalid_name")


def _validate(csv_text: str | None, rows: list[dict] | None, rubric: scoring.Benchmark,
              source: str) -> scoring.TrialSet:
    if csv_text is not None:
        if not csv_text.strip():
            raise InvalidData("the CSV is empty; expected the header "
                              "task,policy,trial,stage,score,intervention[,grader,notes]",
                              code="empty_import")
        return scoring.read_trials_csv(csv_text, rubric, source=source)
    if not rows:
        raise InvalidData("no rows to import", code="empty_import")
    bad = [i for i, r in enumerate(rows) if not isinstance(r, dict)]
    if bad:
        raise InvalidData(f"row {bad[0]} is not an object", code="invalid_rows")
    df = pd.DataFrame(rows)
    for col in ("grader", "notes", "initial_condition"):
        if col in df.columns:
            df[col] = df[col].fillna("").astype(str)
    if "block" in df.columns:
        df["block"] = df["block"].astype(object).where(df["block"].notna(), "").astype(str)
    return scoring.TrialSet.from_frame(df, rubric, source=source, line_offset=0)


def _ensure_policies(session: Session, benchmark_id: int, new: list[str]) -> dict[str, int]:
    """Create the policies the rows name that the benchmark does not have; their ids."""
    if not new:
        return {}
    deleted = set(session.execute(select(Policy.name).where(
        Policy.benchmark_id == benchmark_id, Policy.name.in_(new),
        Policy.deleted_at.is_not(None))).scalars())
    if deleted:
        raise Conflict(f"polic(ies) {', '.join(sorted(deleted))} were deleted; their names "
                       "cannot be reused", code="deleted_policy")
    rows = [Policy(benchmark_id=benchmark_id, name=name) for name in new]
    session.add_all(rows)
    session.flush()
    return {row.name: row.id for row in rows}


@dataclass
class _Group:
    """The rows of one (task, policy) in an import: its trial numbers (sorted, distinct) and
    the most grades one of its trials carries."""

    trials: np.ndarray
    most_grades: int


def _groups(columns: dict[str, np.ndarray],
            graded: pd.DataFrame | None) -> dict[tuple[str, str], _Group]:
    """Each (task, policy) of rows sorted by task, policy, trial and stage."""
    most = _grades_per_trial(graded)
    task, policy, trial = columns["task"], columns["policy"], columns["trial"]
    starts = np.flatnonzero(np.concatenate([[True], (task[1:] != task[:-1])
                                            | (policy[1:] != policy[:-1])]))
    pairs = zip(task[starts].tolist(), policy[starts].tolist(), strict=True)
    ends = [*starts[1:].tolist(), len(task)]
    return {pair: _Group(np.unique(trial[a:z]), most.get(pair, 1))
            for pair, a, z in zip(pairs, starts.tolist(), ends, strict=True)}


def _target_campaigns(session: Session, groups: dict[tuple[str, str], _Group], benchmark_id: int,
                      task_ids: dict[str, int], created: dict[str, int],
                      actor: User | None) -> tuple[dict[tuple, int], set[int]]:
    """The campaign of every (task, policy): its newest open one, or a new one (asking for as
    many grades per trial as the rows carry), and the new ones' ids. ``created``: the policies
    this import made."""
    out: dict[tuple[str, str], int] = {}
    made: set[int] = set()
    now = utcnow()
    problems = []
    for (task, policy), group in groups.items():
        tid, wanted = task_ids[task], group.trials
        first, last = int(wanted[0]), int(wanted[-1])
        newest = session.execute(_NEWEST_OPEN, {
            "task_id": tid, "policy": policy, "benchmark_id": benchmark_id, "first": first,
            "last": last}).first()
        if newest is None:
            pid = created.get(policy) or session.execute(_POLICY_ID, {
                "benchmark_id": benchmark_id, "policy": policy}).scalar_one()
            camp = Campaign(name=f"{policy} on {task} (import {now:%Y-%m-%d})", task_id=tid,
                            policy_id=pid, planned_trials=len(group.trials),
                            grades_per_trial=group.most_grades,
                            created_by_id=actor.id if actor else None)
            session.add(camp)
            session.flush()
            cid = camp.id
            made.add(cid)
        else:
            cid, k, in_range = newest
            if group.most_grades > k:
                raise InvalidData(
                    f"campaign {cid} ('{policy}' on '{task}') asks for {k} grade(s) per trial; "
                    f"these rows carry {group.most_grades}: a researcher can raise its "
                    "grades_per_trial first", code="too_many_grades")
            if in_range:  # some stored trial numbers lie in the range: which of these exactly?
                # A range, not an IN list: a group can hold more trials than SQL has parameters.
                stored = np.fromiter(session.execute(_INDEXES_BETWEEN, {
                    "campaign_id": cid, "first": first, "last": last}).scalars(), dtype=np.int64)
                problems += [{"task": task, "policy": policy, "trial": int(t), "campaign_id": cid}
                             for t in np.intersect1d(wanted, stored)]
        out[(task, policy)] = cid
    if problems:
        p = problems[0]
        raise Conflict(
            f"{len(problems)} trial(s) already exist, e.g. trial {p['trial']} of "
            f"'{p['policy']}' on '{p['task']}' (campaign {p['campaign_id']}); nothing was "
            "imported. Renumber the trials or freeze that campaign to import into a new one",
            code="duplicate_trial_index", details={"problems": problems[:200]},
        )
    return out, made


def _grades_per_trial(graded: pd.DataFrame | None) -> dict[tuple[str, str], int]:
    """The most grades any trial of each (task, policy) carries (at most 5 are kept)."""
    if graded is None:
        return {}
    per = graded.groupby(["task", "policy", "trial"], sort=False)["grade"].nunique()
    most = per.groupby(level=["task", "policy"], sort=False).max()
    if (most > 5).any():
        raise InvalidData("a trial carries more than 5 grades; a campaign keeps at most 5",
                          code="too_many_grades")
    return {(t, p): int(n) for (t, p), n in most.items()}
