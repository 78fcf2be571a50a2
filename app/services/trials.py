"""Trials and stage scores: record, read, edit with optimistic concurrency, soft-delete, history.

Creating a trial with a client UUID that is already stored returns the stored trial: a client
that lost the response can retry safely. Every change to a stored score is appended to the
history with the old value, who changed it, when and why.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import bindparam, func, insert
from sqlmodel import Session, select

from app.core.errors import Conflict, Forbidden, InvalidData, NotFound
from app.models import (
    Campaign,
    HistoryEntry,
    HistoryPublic,
    ImportBatch,
    Policy,
    Stage,
    StageScore,
    StageScorePublic,
    StationRun,
    Task,
    Trial,
    TrialCreate,
    TrialGrade,
    TrialGradeScore,
    TrialPublic,
    TrialUpdate,
    User,
)
from app.models._types import utcnow
from app.services import grade_sight, outcomes, schedules
from app.services._base import check_version, commit, jsonable, lock_benchmark, record, unit_of_work
from app.services.campaigns import OPERATOR, Sight, refuse_frozen, sees_everything, sight

_TRIAL_FIELDS = ("index", "grader", "started_at", "ended_at", "initial_condition", "block",
                 "station", "video_url", "notes")


@dataclass(frozen=True)
class _Context:
    campaign: Campaign
    task: Task
    policy: Policy


@unit_of_work
def create_trial(session: Session, *, data: TrialCreate, actor: User | None
                 ) -> tuple[TrialPublic, bool]:
    """Record a trial with one score per stage; returns (trial, created?)."""
    grader = grader_of_new_trial(data.grader, actor)
    uuid = str(data.client_uuid) if data.client_uuid else None
    # Checked before the first write (on SQLite the write lock is held from there to the
    # commit), then read again under the lock: a concurrent writer may have changed them.
    facts = _write_facts(session, data.campaign_id, uuid)
    if facts.existing is not None:
        return get_trial(session, trial_id=facts.existing, viewer=actor), False
    _ensure_open(session, facts.ctx.campaign)
    _check_scores(session, facts.ctx.task, len(data.scores), n_stages=facts.n_stages)
    seen = sight(session, actor)
    key = outcomes.outcome_key((s.score, s.intervention) for s in data.scores)
    scores = [StageScorePublic(stage=i, score=s.score, intervention=s.intervention,
                               rationale=s.rationale) for i, s in enumerate(data.scores, 1)]
    lock_benchmark(session, facts.ctx.task.benchmark_id, task_ids=[facts.ctx.task.id])
    # Under the lock: a concurrent retry with the same UUID has committed or not started.
    facts = _facts_under_lock(session, facts, data.campaign_id, uuid)
    if facts.existing is not None:
        session.rollback()  # nothing to write: release the lock, keep the data version
        return get_trial(session, trial_id=facts.existing, viewer=actor), False
    ctx = facts.ctx
    _ensure_open(session, ctx.campaign)
    _check_scores(session, ctx.task, len(data.scores), n_stages=facts.n_stages)
    block, condition, slot = data.block, data.initial_condition, None
    started, ended, station = data.started_at, data.ended_at, data.station
    if data.schedule_slot_id is not None:
        slot = schedules.claim_slot(session, slot_id=data.schedule_slot_id,
                                    campaign_id=ctx.campaign.id)
        if block is not None and block != slot.block:
            raise InvalidData(f"slot {slot.id} is in block {slot.block}, not block {block}",
                              code="wrong_slot")
        block, condition = slot.block, slot.initial_condition
        started, ended, station = _station_facts(session, slot.id, data)
    off_schedule = None if slot is not None else schedules.check_off_schedule(
        session, campaign_id=ctx.campaign.id, reason=data.off_schedule_reason)
    if data.index is None:
        index = facts.last_index + 1
    else:
        index = data.index
        _ensure_free_index(session, ctx.campaign.id, index)
    now = utcnow()
    trial = Trial(
        campaign_id=ctx.campaign.id, index=index, client_uuid=uuid,
        grader=grader, started_at=started,
        ended_at=ended, initial_condition=condition, block=block, station=station,
        video_url=data.video_url, notes=data.notes, created_by_id=actor.id if actor else None,
        created_at=now, updated_at=now,
    )
    session.add(trial)
    session.flush()
    if slot is not None:
        schedules.mark_recorded(session, slot=slot, trial=trial, actor=actor)
    elif off_schedule is not None:
        schedules.mark_off_schedule(session, schedule_id=off_schedule, trial=trial,
                                    reason=data.off_schedule_reason, actor=actor)
    session.execute(insert(StageScore), [
        {"trial_id": trial.id, "stage": i, "score": s.score, "intervention": s.intervention,
         "rationale": s.rationale} for i, s in enumerate(data.scores, 1)
    ])
    if ctx.campaign.grades_per_trial > 1:
        add_grade_rows(session, trial_id=trial.id, number=1, grader=grader, actor=actor,
                       notes=data.notes, scores=data.scores)
    outcomes.add(session, {(ctx.campaign.id, key): 1})
    graded = {trial.id: 1} if ctx.campaign.grades_per_trial > 1 else {}
    public = _public(trial, ctx, scores, seen, graded, {trial.id}, actor)
    commit(session)  # the answer is built first: the commit expires the rows it reads
    return public, True


def _station_facts(session: Session, slot_id: int, data: TrialCreate):
    """A trial recorded for a slot a station ran takes the run's start, end and station
    unless the grader gave them."""
    run = session.exec(select(StationRun).where(StationRun.slot_id == slot_id)
                       .order_by(StationRun.id.desc())).first()
    if run is None:
        return data.started_at, data.ended_at, data.station
    return (data.started_at or run.started_at, data.ended_at or run.ended_at,
            data.station or run.station)


def add_grade_rows(session: Session, *, trial_id: int, number: int, grader: str,
                   actor: User | None, notes: str, scores) -> TrialGrade:
    """Store one grade of a trial and its stage scores (the caller commits)."""
    grade = TrialGrade(trial_id=trial_id, number=number, grader=grader,
                       grader_id=actor.id if actor and actor.username == grader else None,
                       notes=notes, submitted_at=utcnow())
    session.add(grade)
    session.flush()
    session.execute(insert(TrialGradeScore), [
        {"grade_id": grade.id, "stage": i, "score": s.score, "intervention": s.intervention,
         "rationale": s.rationale} for i, s in enumerate(scores, 1)])
    return grade


def rewrite_scores(session: Session, *, trial: Trial, task: Task, scores, actor: User | None,
                   reason: str) -> int:
    """Replace a trial's stage scores (the resolved scores of its grades, or an adjudication)
    through the one update path: each change in the history, the outcome count moved, the
    version bumped. The caller holds the benchmark lock and commits; returns stages changed."""
    before = outcomes.trial_outcome(session, trial.id)
    changed = _update_scores(session, trial, task, TrialUpdate(scores=scores, reason=reason),
                             actor)
    if changed:
        session.flush()
        after = outcomes.trial_outcome(session, trial.id)
        if after != before:
            outcomes.add(session, {(trial.campaign_id, before): -1, (trial.campaign_id, after): 1})
        trial.version += 1
        trial.updated_at = utcnow()
    return changed


def scores_hidden(campaign: Campaign, trial: Trial, viewer: User | None,
                  counts: dict[int, int], mine: set[int]) -> bool:
    """Graders are blind to each other: whether ``trial``'s scores are hidden from ``viewer``
    (the rule: ``app.services.grade_sight``)."""
    return grade_sight.trial_hidden(campaign, trial.id, viewer, n_grades=counts.get(trial.id, 0),
                                    mine=mine, recorder=trial.grader)


def grade_facts(session: Session, trial_ids: list[int],
                viewer: User | None) -> tuple[dict[int, int], set[int]]:
    """Grades per trial, and the trials ``viewer`` has graded."""
    if not trial_ids:
        return {}, set()
    counts = dict(session.exec(select(TrialGrade.trial_id, func.count(TrialGrade.id))
                               .where(TrialGrade.trial_id.in_(trial_ids))
                               .group_by(TrialGrade.trial_id)).all())
    mine: set[int] = set()
    if viewer is not None and viewer.username:
        mine = set(session.exec(select(TrialGrade.trial_id).where(
            TrialGrade.trial_id.in_(trial_ids), TrialGrade.grader == viewer.username)).all())
    return {int(k): int(v) for k, v in counts.items()}, mine


def grader_of_new_trial(grader: str | None, actor: User | None) -> str:
    """Who graded a new trial: the signed-in user; a researcher may record for someone else
    (the trial's history then shows both)."""
    if actor is None or sees_everything(actor):
        return grader or (actor.username if actor else "")
    if grader and grader != actor.username:
        raise Forbidden(f"you record trials as yourself ({actor.username}); a researcher can "
                        "record a trial for someone else", code="not_your_trial")
    return actor.username


def check_owner(trial: Trial, data_reason: str, actor: User | None) -> None:
    """A grader changes only trials they graded, and says why."""
    if actor is None or sees_everything(actor):
        return
    if trial.grader != actor.username:
        raise Forbidden(f"trial {trial.id} was graded by someone else; only its grader or a "
                        "researcher can change it", code="not_your_trial")
    if not data_reason.strip():
        raise InvalidData("say why you change this trial (reason): it is kept in its history",
                          code="reason_required")


def get_trial(session: Session, *, trial_id: int, viewer: User | None,
              include_deleted: bool = False) -> TrialPublic:
    """One trial with its stage scores."""
    trial = session.get(Trial, trial_id)
    if trial is None or (trial.deleted_at is not None and not include_deleted):
        raise NotFound(f"no trial with id {trial_id}")
    ctx = _context(session, trial.campaign_id, include_deleted=True)
    counts, mine = grade_facts(session, [trial.id], viewer)
    return _public(trial, ctx, _scores(session, [trial.id])[trial.id], sight(session, viewer),
                   counts, mine, viewer)


def list_trials(
    session: Session, *, viewer: User | None, campaign_id: int | None = None,
    task: str | None = None, policy_id: int | None = None, offset: int = 0, limit: int = 100,
) -> tuple[list[TrialPublic], int]:
    """Trials (not deleted), filtered, by campaign then index. For ``viewer`` a filter by
    policy skips the campaigns whose policy is hidden from them, and a task whose results are
    withheld from them is listed only campaign by campaign."""
    seen = sight(session, viewer)
    stmt = (select(Trial).join(Campaign, Campaign.id == Trial.campaign_id)
            .where(Trial.deleted_at.is_(None), Campaign.deleted_at.is_(None)))
    if campaign_id is not None:
        stmt = stmt.where(Trial.campaign_id == campaign_id)
    elif seen.withheld_tasks:
        stmt = stmt.where(Campaign.task_id.not_in(list(seen.withheld_tasks)))
    if task:
        stmt = stmt.join(Task, Task.id == Campaign.task_id).where(Task.slug == task)
    if policy_id is not None:
        stmt = stmt.where(Campaign.policy_id == policy_id,
                          Campaign.id.not_in(list(seen.hidden_campaigns)))
    total = session.exec(select(func.count()).select_from(stmt.subquery())).one()
    rows = list(session.exec(stmt.order_by(Trial.campaign_id, Trial.index)
                             .offset(offset).limit(limit)).all())
    return public_trials(session, rows, viewer=viewer, seen=seen), int(total)


def public_trials(session: Session, rows: list[Trial], *, viewer: User | None,
                  seen: Sight | None = None) -> list[TrialPublic]:
    """Trials as ``viewer`` may see them, in the order given: their scores and grade facts in
    one query each, and each campaign's context once (not a query per trial)."""
    seen = seen if seen is not None else sight(session, viewer)
    scores = _scores(session, [t.id for t in rows])
    counts, mine = grade_facts(session, [t.id for t in rows], viewer)
    contexts: dict[int, _Context] = {}
    out = []
    for t in rows:
        if t.campaign_id not in contexts:
            contexts[t.campaign_id] = _context(session, t.campaign_id, include_deleted=True)
        out.append(_public(t, contexts[t.campaign_id], scores[t.id], seen, counts, mine,
                           viewer))
    return out


@unit_of_work
def update_trial(
    session: Session, *, trial_id: int, data: TrialUpdate, if_match: int | None,
    actor: User | None,
) -> TrialPublic:
    """Edit a trial's fields and scores; a stale version gets 409, never a silent overwrite."""
    campaign_id = _campaign_of_trial(session, trial_id)
    benchmark_id, task_id = _benchmark_of_campaign(session, campaign_id, include_deleted=True)
    lock_benchmark(session, benchmark_id, task_ids=[task_id])
    trial = session.get(Trial, trial_id, populate_existing=True)
    check_version(trial, data.version if data.version is not None else if_match, what="trial")
    ctx = _context(session, trial.campaign_id)
    _ensure_open(session, ctx.campaign)
    check_owner(trial, data.reason, actor)
    if data.grader is not None and data.grader != trial.grader:
        grader_of_new_trial(data.grader, actor)  # a grader cannot hand a trial to another
    fields = data.model_dump(exclude_unset=True, include=set(_TRIAL_FIELDS))
    fields = {k: v for k, v in fields.items() if v is not None or k in ("started_at", "ended_at")}
    if fields.get("index", trial.index) != trial.index:
        _ensure_free_index(session, trial.campaign_id, fields["index"])
    changes = {}
    for field, new in fields.items():
        if getattr(trial, field) != new:
            changes[field] = {"old": jsonable(getattr(trial, field)), "new": jsonable(new)}
            setattr(trial, field, new)
    if changes:
        record(session, entity="trial", entity_id=trial.id, action="update", changes=changes,
               actor=actor, reason=data.reason, trial_id=trial.id)
    if (data.scores is not None and ctx.campaign.grades_per_trial > 1
            and _pairs_of(data.scores) != _pairs_of(_scores(session, [trial.id])[trial.id])):
        raise Conflict(f"trial {trial.id} is double-graded: its scores come from its grades. "
                       "Submit your grade (POST /api/v1/trials/{id}/grades) or, as a "
                       "researcher, adjudicate (POST /api/v1/trials/{id}/adjudication)",
                       code="double_graded")
    before = outcomes.trial_outcome(session, trial.id)
    score_changes = _update_scores(session, trial, ctx.task, data, actor)
    if score_changes:
        session.flush()
        after = outcomes.trial_outcome(session, trial.id)
        if after != before:
            outcomes.add(session, {(trial.campaign_id, before): -1, (trial.campaign_id, after): 1})
    if changes or score_changes:
        trial.version += 1
        trial.updated_at = utcnow()
    commit(session)
    return get_trial(session, trial_id=trial_id, viewer=actor)


@unit_of_work
def delete_trial(session: Session, *, trial_id: int, if_match: int | None, actor: User | None,
                 reason: str = "") -> None:
    """Soft-delete a trial: it leaves every table but stays in the database and its history."""
    campaign_id = _campaign_of_trial(session, trial_id)
    benchmark_id, task_id = _benchmark_of_campaign(session, campaign_id, include_deleted=True)
    lock_benchmark(session, benchmark_id, task_ids=[task_id])
    trial = session.get(Trial, trial_id, populate_existing=True)
    if if_match is not None or (actor is not None and not sees_everything(actor)):
        check_version(trial, if_match, what="trial")
    _ensure_open(session, session.get(Campaign, trial.campaign_id))
    check_owner(trial, reason, actor)
    trial.deleted_at = utcnow()
    trial.version += 1
    outcomes.add(session, {(trial.campaign_id, outcomes.trial_outcome(session, trial.id)): -1})
    record(session, entity="trial", entity_id=trial.id, action="delete", changes={},
           actor=actor, reason=reason, trial_id=trial.id)
    commit(session)


_SCORE_ENTITIES = ("stage_score", "trial_grade", "adjudication")


def trial_history(session: Session, *, trial_id: int,
                  viewer: User | None = OPERATOR) -> list[HistoryPublic]:
    """Everything that happened to a trial, oldest first, starting with its creation; the
    score changes are left out while its scores are hidden from ``viewer`` (double grading)."""
    trial = session.get(Trial, trial_id)
    if trial is None:
        raise NotFound(f"no trial with id {trial_id}")
    counts, mine = grade_facts(session, [trial.id], viewer)
    hidden = scores_hidden(session.get(Campaign, trial.campaign_id), trial, viewer, counts, mine)
    origin = {}
    author = trial.created_by_id
    if trial.import_id:  # an imported trial's author is its import's (import_writer)
        batch = session.get(ImportBatch, trial.import_id)
        origin = {"import_id": batch.id, "source": batch.source}
        author = batch.created_by_id
    creator = session.get(User, author) if author else None
    if creator is not None and trial.grader != creator.username:
        origin["grader"] = trial.grader  # recorded by a researcher for someone else
    first = HistoryPublic(
        id=None, entity="trial", entity_id=trial.id, action="create", changes=origin,
        actor=creator.username if creator else "cli", reason="", changed_at=trial.created_at,
    )
    rows = session.exec(select(HistoryEntry).where(HistoryEntry.trial_id == trial_id)
                        .order_by(HistoryEntry.id)).all()
    shown = [HistoryPublic.model_validate(r, from_attributes=True) for r in rows]
    if hidden:
        shown = [e for e in map(_while_hidden, shown) if e is not None]
    return [first] + shown


# What a trial shows while its scores are hidden (``_public``): everything but these.
_HIDDEN_FIELDS = ("notes",)


def _while_hidden(entry: HistoryPublic) -> HistoryPublic | None:
    """A history entry as a viewer from whom the trial's scores are hidden may read it: no
    score, grade or adjudication entry, no hidden field, and no free-text reason (it may say
    what the scores were); an edit of hidden fields only is left out."""
    if entry.entity in _SCORE_ENTITIES:
        return None
    changes = {k: v for k, v in (entry.changes or {}).items() if k not in _HIDDEN_FIELDS}
    if entry.action == "update" and not changes:
        return None
    return entry.model_copy(update={"changes": changes, "reason": ""})


# --- helpers ---------------------------------------------------------------------------------


def _update_scores(session: Session, trial: Trial, task: Task, data: TrialUpdate,
                   actor: User | None) -> int:
    if data.scores is None:
        return 0
    _check_scores(session, task, len(data.scores))
    rows = {s.stage: s for s in session.exec(
        select(StageScore).where(StageScore.trial_id == trial.id))}
    n = 0
    for stage, new in enumerate(data.scores, 1):
        row = rows[stage]
        changes = {}
        for field in ("score", "intervention", "rationale"):
            if getattr(row, field) != getattr(new, field):
                changes[field] = {"old": getattr(row, field), "new": getattr(new, field)}
                setattr(row, field, getattr(new, field))
        if changes:
            changes["stage"] = stage
            record(session, entity="stage_score", entity_id=row.id, action="update",
                   changes=changes, actor=actor, reason=data.reason, trial_id=trial.id)
            n += 1
    return n


def trial_by_uuid(session: Session, client_uuid: str) -> int | None:
    """The id of the trial stored with this client UUID, if any."""
    return _by_uuid(session, client_uuid)


def _pairs_of(scores) -> list[tuple[int, bool]]:
    return [(int(s.score), bool(s.intervention)) for s in scores]


# The statements of every trial POST, built once: building one costs more than running it.
_BY_UUID = select(Trial.id).where(Trial.client_uuid == bindparam("uuid"))
# What a new trial needs, in one statement: its campaign, task, policy and stage count, the
# trial already stored under its client UUID (a retry), and the campaign's last index.
_STAGE_COUNT = (select(func.count(Stage.id)).where(Stage.task_id == Task.id,
                                                   Stage.deleted_at.is_(None))
                .correlate(Task).scalar_subquery())
_LAST_INDEX = (select(func.max(Trial.index)).where(Trial.campaign_id == Campaign.id)
               .correlate(Campaign).scalar_subquery())
_WRITE_FACTS = (
    select(Campaign, Task, Policy, _STAGE_COUNT, _BY_UUID.scalar_subquery(), _LAST_INDEX)
    .join(Task, Task.id == Campaign.task_id).join(Policy, Policy.id == Campaign.policy_id)
    .where(Campaign.id == bindparam("campaign_id"), Campaign.deleted_at.is_(None))
    .execution_options(populate_existing=True))

# Under the lock, what may have changed since that read: the rows' versions (every edit of a
# campaign, task or policy bumps its version), the stage count, a retry and the last index.
# Six columns instead of the three rows again: each column a result carries costs the driver.
_LOCKED_FACTS = (
    select(Campaign.version, Task.version, Policy.version, _STAGE_COUNT,
           _BY_UUID.scalar_subquery(), _LAST_INDEX)
    .join(Task, Task.id == Campaign.task_id).join(Policy, Policy.id == Campaign.policy_id)
    .where(Campaign.id == bindparam("campaign_id"), Campaign.deleted_at.is_(None)))


@dataclass(frozen=True)
class _WriteFacts:
    ctx: _Context | None  # None only for a retry whose campaign has gone
    n_stages: int
    existing: int | None  # the trial stored under the client UUID
    last_index: int  # 0 in an empty campaign


def _by_uuid(session: Session, uuid: str) -> int | None:
    return session.execute(_BY_UUID, {"uuid": uuid}).scalar()


def _benchmark_of_campaign(session: Session, campaign_id: int,
                           include_deleted: bool = False) -> tuple[int, int]:
    """(benchmark id, task id) of a campaign."""
    stmt = (select(Task.benchmark_id, Task.id).join(Campaign, Campaign.task_id == Task.id)
            .where(Campaign.id == campaign_id))
    if not include_deleted:
        stmt = stmt.where(Campaign.deleted_at.is_(None))
    row = session.exec(stmt).first()
    if row is None:
        raise NotFound(f"no campaign with id {campaign_id}")
    return row[0], row[1]


def _campaign_of_trial(session: Session, trial_id: int) -> int:
    campaign_id = session.exec(select(Trial.campaign_id).where(
        Trial.id == trial_id, Trial.deleted_at.is_(None))).first()
    if campaign_id is None:
        raise NotFound(f"no trial with id {trial_id}")
    return campaign_id


def _context(session: Session, campaign_id: int, include_deleted: bool = False) -> _Context:
    campaign = session.get(Campaign, campaign_id, populate_existing=True)
    if campaign is None or (campaign.deleted_at is not None and not include_deleted):
        raise NotFound(f"no campaign with id {campaign_id}")
    return _Context(campaign, session.get(Task, campaign.task_id),
                    session.get(Policy, campaign.policy_id))


def _write_facts(session: Session, campaign_id: int, uuid: str | None) -> _WriteFacts:
    """What creating a trial in ``campaign_id`` needs, freshly read (404: no such campaign)."""
    row = session.execute(_WRITE_FACTS, {"campaign_id": campaign_id, "uuid": uuid}).first()
    if row is None:
        if uuid and (existing := _by_uuid(session, uuid)) is not None:
            # A retry whose campaign has gone since: the trial it stored is still the answer.
            return _WriteFacts(None, 0, existing, 0)
        raise NotFound(f"no campaign with id {campaign_id}")
    return _WriteFacts(_Context(row[0], row[1], row[2]), int(row[3]), row[4], int(row[5] or 0))


def _facts_under_lock(session: Session, before: _WriteFacts, campaign_id: int,
                      uuid: str | None) -> _WriteFacts:
    """The write facts again, under the write lock: the rows read before it are kept when
    their versions show that nothing changed them meanwhile, else everything is read again."""
    row = session.execute(_LOCKED_FACTS, {"campaign_id": campaign_id, "uuid": uuid}).first()
    ctx = before.ctx
    if row is None or ctx is None or tuple(row[:3]) != (
            ctx.campaign.version, ctx.task.version, ctx.policy.version):
        return _write_facts(session, campaign_id, uuid)
    return _WriteFacts(ctx, int(row[3]), row[4], int(row[5] or 0))


def _ensure_open(session: Session, campaign: Campaign) -> None:
    refuse_frozen(session, campaign)


def _check_scores(session: Session, task: Task, n_scores: int,
                  n_stages: int | None = None) -> None:
    if n_stages is None:
        n_stages = session.exec(select(func.count(Stage.id)).where(
            Stage.task_id == task.id, Stage.deleted_at.is_(None))).one()
    if n_scores != n_stages:
        raise InvalidData(
            f"task '{task.slug}' has {n_stages} stages; send exactly one score per stage "
            f"(got {n_scores})", code="wrong_stage_count",
            details={"expected": n_stages, "got": n_scores},
        )


def _ensure_free_index(session: Session, campaign_id: int, index: int) -> None:
    taken = session.exec(select(Trial.id).where(
        Trial.campaign_id == campaign_id, Trial.index == index)).first()
    if taken is not None:
        raise Conflict(f"campaign {campaign_id} already has a trial {index} (id {taken}); "
                       "leave index out to get the next free one", code="duplicate_trial_index",
                       details={"trial_id": taken})


def _scores(session: Session, trial_ids: list[int]) -> dict[int, list[StageScorePublic]]:
    out: dict[int, list[StageScorePublic]] = {t: [] for t in trial_ids}
    if not trial_ids:
        return out
    for s in session.exec(select(StageScore).where(StageScore.trial_id.in_(trial_ids))
                          .order_by(StageScore.trial_id, StageScore.stage)):
        out[s.trial_id].append(StageScorePublic(stage=s.stage, score=s.score,
                                                intervention=s.intervention,
                                                rationale=s.rationale))
    return out


def _public(trial: Trial, ctx: _Context, scores: list[StageScorePublic], seen: Sight,
            counts: dict[int, int] | None = None, mine: set[int] | None = None,
            viewer: User | None = None) -> TrialPublic:
    hidden = scores_hidden(ctx.campaign, trial, viewer, counts or {}, mine or set())
    return TrialPublic(
        scores_hidden=hidden, grades_per_trial=ctx.campaign.grades_per_trial,
        n_grades=(counts or {}).get(trial.id, 0),
        id=trial.id, campaign_id=trial.campaign_id, index=trial.index, task=ctx.task.slug,
        policy=None if seen.hides(ctx.campaign.id) else ctx.policy.name,
        client_uuid=trial.client_uuid, grader=trial.grader, started_at=trial.started_at,
        ended_at=trial.ended_at, initial_condition=trial.initial_condition, block=trial.block,
        station=trial.station, video_url=trial.video_url, notes="" if hidden else trial.notes,
        scores=[] if hidden else scores,
        version=trial.version, created_at=trial.created_at, updated_at=trial.updated_at,
        deleted_at=trial.deleted_at,
    )

