"""Schedules: a randomised, counterbalanced running order for a comparison of policies.

A researcher names a task, one open campaign per policy compared, the number of blocks and
the initial conditions (one per block, or a declared set to draw from); ``scoring`` draws the
slots from a stored seed (``scoring.draw_schedule``: Latin-square counterbalancing). The
grading queue follows the schedule: the next pending slot says which campaign (its policy, or
its blind code while the campaign is blind and open, see ``campaigns``) and initial condition
run next. Recording a trial for a slot gives the trial the slot's block and initial condition
(``trials.create_trial`` with ``schedule_slot_id``). Deviations are kept: a skipped slot
(with a reason) and a re-run (a new attempt of the slot; the earlier trial stays stored),
each with who and when in the slot and in the schedule's history.

Block numbers run on across a task's schedules, so blocks of two schedules never pair up.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass, field
from datetime import datetime

from sqlalchemy import func
from sqlmodel import Session, select

import scoring
from app.core.errors import Conflict, Forbidden, InvalidData, NotFound
from app.models import (
    Campaign,
    HistoryPublic,
    Schedule,
    ScheduleCreate,
    SchedulePublic,
    ScheduleSlot,
    SlotPublic,
    Task,
    Trial,
    User,
)
from app.models._types import MAX_ID, utcnow
from app.services import campaigns
from app.services._base import commit, lock_benchmark, record, unit_of_work
from app.services.history import entity_history
from app.services.tasks import get_task_row

ORDER = (ScheduleSlot.block, ScheduleSlot.position, ScheduleSlot.attempt)


@dataclass(frozen=True)
class SlotRow:
    """One slot as a viewer may see it (the campaign's blind code while it is hidden)."""

    id: int
    schedule_id: int
    block: int
    position: int
    attempt: int
    campaign_id: int
    label: str
    policy: str | None
    code: str | None
    campaign_open: bool
    initial_condition: str
    status: str
    trial_id: int | None
    reason: str
    changed_by: str
    changed_at: datetime | None


@dataclass(frozen=True)
class ScheduleView:
    """A schedule as a viewer may see it: neutral title while one of its campaigns is hidden."""

    id: int
    task: str
    task_name: str
    title: str
    notes: str
    seed: int
    n_blocks: int
    draw: bool
    initial_conditions: list[str]
    counterbalancing: str
    campaign_ids: list[int]
    hidden: bool
    slots: list[SlotRow]
    created_at: datetime
    # block -> who runs it (``block_graders``): the first grader to record, skip or re-run one
    # of its slots takes an untouched block; a block nobody has taken is missing
    block_graders: dict[int, list[str]] = field(default_factory=dict)

    @property
    def next_slot(self) -> SlotRow | None:
        """The first pending slot (block, position, attempt order) of an open campaign."""
        return next((s for s in self.slots if s.status == "pending" and s.campaign_open), None)

    def count(self, status: str) -> int:
        """How many slots have this status."""
        return sum(s.status == status for s in self.slots)


# --- writes ----------------------------------------------------------------------------------


@unit_of_work
def create_schedule(session: Session, *, data: ScheduleCreate, actor: User | None) -> Schedule:
    """Draw and store a schedule for open campaigns of one task (one campaign per policy)."""
    task = get_task_row(session, slug=data.task)
    lock_benchmark(session, task.benchmark_id, task_ids=[task.id])  # block numbers: one writer
    arms = _campaigns(session, task, data.campaign_ids)
    seed = data.seed if data.seed is not None else secrets.randbelow(MAX_ID + 1)
    try:
        drawn = scoring.draw_schedule(n_arms=len(arms), n_blocks=data.n_blocks, seed=seed,
                                      initial_conditions=data.initial_conditions,
                                      draw=data.draw)
    except scoring.ScoringError as exc:
        raise InvalidData(str(exc), code="invalid_schedule") from None
    row = Schedule(task_id=task.id, name=data.name or f"Schedule on {task.name}",
                   notes=data.notes, seed=seed, n_blocks=data.n_blocks, draw=data.draw,
                   initial_conditions=list(data.initial_conditions),
                   counterbalancing=scoring.counterbalancing(len(arms), data.n_blocks),
                   created_by_id=actor.id if actor else None)
    session.add(row)
    session.flush()
    offset = _block_offset(session, task.id)
    session.add_all([ScheduleSlot(schedule_id=row.id, block=offset + s.block,
                                  position=s.position, campaign_id=arms[s.arm].id,
                                  initial_condition=s.initial_condition) for s in drawn])
    record(session, entity="schedule", entity_id=row.id, action="create", actor=actor,
           changes={"task": task.slug, "campaign_ids": [a.id for a in arms], "seed": seed,
                    "n_blocks": data.n_blocks, "draw": data.draw, "first_block": offset + 1})
    commit(session)
    session.refresh(row)
    return row


def claim_slot(session: Session, *, slot_id: int, campaign_id: int) -> ScheduleSlot:
    """The pending slot a new trial of ``campaign_id`` is recorded for (inside that write)."""
    slot = session.get(ScheduleSlot, slot_id, populate_existing=True)
    if slot is None:
        raise NotFound(f"no schedule slot with id {slot_id}")
    if slot.campaign_id != campaign_id:
        raise InvalidData(f"slot {slot_id} runs another campaign, not campaign {campaign_id}",
                          code="wrong_slot")
    if slot.status != "pending":
        raise Conflict(f"slot {slot_id} (block {slot.block}, position {slot.position}) is "
                       f"{slot.status}; re-run it to record another trial for it",
                       code="slot_not_pending")
    return slot


def mark_recorded(session: Session, *, slot: ScheduleSlot, trial: Trial,
                  actor: User | None) -> None:
    """The slot is done: its trial is ``trial`` (inside the trial's write)."""
    slot.status, slot.trial_id = "done", trial.id
    slot.changed_by, slot.changed_at = _who(actor), utcnow()
    record(session, entity="schedule", entity_id=slot.schedule_id, action="record",
           actor=actor, trial_id=trial.id, changes=_slot_changes(slot))


@unit_of_work
def skip_slot(session: Session, *, slot_id: int, reason: str, actor: User | None) -> ScheduleSlot:
    """Skip a pending slot, saying why (kept in the slot and the schedule's history)."""
    slot = _slot_for_deviation(session, slot_id, reason, actor)
    if slot.status != "pending":
        raise Conflict(f"slot {slot_id} is {slot.status}; only a pending slot can be skipped",
                       code="slot_not_pending")
    slot.status, slot.reason = "skipped", reason.strip()
    slot.changed_by, slot.changed_at = _who(actor), utcnow()
    record(session, entity="schedule", entity_id=slot.schedule_id, action="skip", actor=actor,
           reason=slot.reason, changes=_slot_changes(slot))
    commit(session)
    session.refresh(slot)
    return slot


@unit_of_work
def rerun_slot(session: Session, *, slot_id: int, reason: str,
               actor: User | None) -> ScheduleSlot:
    """Run a done or skipped slot again: a new pending attempt; the earlier trial stays."""
    slot = _slot_for_deviation(session, slot_id, reason, actor)
    if slot.status not in ("done", "skipped"):
        raise Conflict(f"slot {slot_id} is {slot.status}; only a done or skipped slot can be "
                       "re-run", code="slot_not_finished")
    slot.status, slot.reason = "rerun", reason.strip()
    slot.changed_by, slot.changed_at = _who(actor), utcnow()
    again = ScheduleSlot(schedule_id=slot.schedule_id, block=slot.block, position=slot.position,
                         attempt=slot.attempt + 1, campaign_id=slot.campaign_id,
                         initial_condition=slot.initial_condition)
    session.add(again)
    session.flush()
    record(session, entity="schedule", entity_id=slot.schedule_id, action="rerun", actor=actor,
           reason=slot.reason, changes={**_slot_changes(slot), "new_slot": again.id})
    commit(session)
    session.refresh(again)
    return again


def pending_schedule_id(session: Session, *, campaign_id: int) -> int | None:
    """The schedule with a pending slot for this campaign (the lowest id), or None: while one
    exists the schedule drives the campaign and a trial outside it is a deviation."""
    return driving_schedules(session, campaign_ids=[campaign_id]).get(campaign_id)


def driving_schedules(session: Session, *, campaign_ids: list[int]) -> dict[int, int]:
    """Campaign id -> the schedule with a pending slot for it (the lowest id), for the
    campaigns a schedule drives now."""
    if not campaign_ids:
        return {}
    return {int(c): int(s) for c, s in session.exec(
        select(ScheduleSlot.campaign_id, func.min(ScheduleSlot.schedule_id)).where(
            ScheduleSlot.campaign_id.in_(campaign_ids), ScheduleSlot.status == "pending")
        .group_by(ScheduleSlot.campaign_id)).all()}


def check_off_schedule(session: Session, *, campaign_id: int, reason: str) -> int | None:
    """The driving schedule of a trial recorded without a slot; refused without a reason."""
    return refuse_off_schedule(session, campaign_ids=[campaign_id], reason=reason,
                               what="the trial").get(campaign_id)


def refuse_off_schedule(session: Session, *, campaign_ids: list[int], reason: str,
                        what: str) -> dict[int, int]:
    """The rule for trials recorded without a slot, one at a time or imported in bulk: while a
    schedule has a pending slot for a campaign, a trial recorded there outside the schedule
    needs a reason (409 ``off_schedule`` otherwise). Returns campaign id -> driving schedule
    for the campaigns that are driven (the caller records the deviation)."""
    driven = driving_schedules(session, campaign_ids=campaign_ids)
    if driven and not reason.strip():
        named = ", ".join(f"schedule {s} runs campaign {c}" for c, s in sorted(driven.items()))
        raise Conflict(f"{named}: record {what} for its next slot, or say why you record "
                       f"{'it' if what == 'the trial' else 'them'} outside the schedule "
                       "(off_schedule_reason)", code="off_schedule",
                       details={"campaigns": [{"campaign_id": c, "schedule_id": s}
                                              for c, s in sorted(driven.items())]})
    return driven


def mark_off_schedule(session: Session, *, schedule_id: int, trial: Trial, reason: str,
                      actor: User | None) -> None:
    """Keep a trial recorded outside its campaign's schedule, with the reason, in the
    schedule's and the trial's history (inside the trial's write)."""
    record(session, entity="schedule", entity_id=schedule_id, action="off_schedule",
           actor=actor, trial_id=trial.id, reason=reason.strip(),
           changes={"campaign_id": trial.campaign_id, "trial": trial.index})


def mark_import_off_schedule(session: Session, *, driven: dict[int, int], import_id: int,
                             trials_per_campaign: dict[int, int], reason: str,
                             actor: User | None) -> None:
    """Keep an import's trials recorded outside their campaigns' schedules, with the reason,
    in each schedule's history: one entry per campaign, naming the import and how many
    trials it brought (inside the import's write)."""
    for campaign_id, schedule_id in sorted(driven.items()):
        record(session, entity="schedule", entity_id=schedule_id, action="off_schedule",
               actor=actor, reason=reason.strip(),
               changes={"campaign_id": campaign_id, "import_id": import_id,
                        "trials": trials_per_campaign.get(campaign_id, 0)})


# --- reads -----------------------------------------------------------------------------------


def schedule_view(session: Session, *, schedule_id: int, viewer: User | None,
                  secret: str) -> ScheduleView:
    """One schedule with its slots, as ``viewer`` may see it (404 when missing)."""
    row = session.get(Schedule, schedule_id)
    if row is None:
        raise NotFound(f"no schedule with id {schedule_id}")
    return _views(session, [row], viewer=viewer, secret=secret)[0]


def schedule_views(session: Session, *, viewer: User | None, secret: str,
                   task: str | None = None) -> list[ScheduleView]:
    """Schedules (newest first), optionally of one task, as ``viewer`` may see them."""
    stmt = select(Schedule).join(Task, Task.id == Schedule.task_id).where(
        Task.deleted_at.is_(None))
    if task:
        stmt = stmt.where(Schedule.task_id == get_task_row(session, slug=task).id)
    rows = list(session.exec(stmt.order_by(Schedule.id.desc()).limit(200)).all())
    return _views(session, rows, viewer=viewer, secret=secret)


def next_up(session: Session, *, viewer: User | None, secret: str) -> list[ScheduleView]:
    """Schedules with a slot to run next (the grading queue's "next in schedule")."""
    return [v for v in schedule_views(session, viewer=viewer, secret=secret) if v.next_slot]


def driving(session: Session, *, campaign_ids: list[int], viewer: User | None,
            secret: str) -> dict[int, ScheduleView]:
    """For each campaign a schedule drives (a pending slot of it), that schedule as ``viewer``
    may see it: its next slot is where every "next" button of the campaign leads."""
    found = session.exec(select(ScheduleSlot.campaign_id, func.min(ScheduleSlot.schedule_id))
                         .where(ScheduleSlot.campaign_id.in_(campaign_ids),
                                ScheduleSlot.status == "pending")
                         .group_by(ScheduleSlot.campaign_id)).all()
    if not found:
        return {}
    rows = list(session.exec(select(Schedule).where(
        Schedule.id.in_(sorted({s for _, s in found})))).all())
    views = {v.id: v for v in _views(session, rows, viewer=viewer, secret=secret)}
    return {c: views[s] for c, s in found if s in views and views[s].next_slot is not None}


def slot_row(session: Session, *, slot_id: int, viewer: User | None, secret: str) -> SlotRow:
    """One slot as ``viewer`` may see it (404 when missing)."""
    slot = session.get(ScheduleSlot, slot_id)
    if slot is None:
        raise NotFound(f"no schedule slot with id {slot_id}")
    view = schedule_view(session, schedule_id=slot.schedule_id, viewer=viewer, secret=secret)
    return next(s for s in view.slots if s.id == slot_id)


def schedule_public(view: ScheduleView) -> SchedulePublic:
    """The API's view of a schedule."""
    return SchedulePublic(
        id=view.id, task=view.task, name=view.title, notes=view.notes, seed=view.seed,
        n_blocks=view.n_blocks, draw=view.draw, initial_conditions=view.initial_conditions,
        counterbalancing=view.counterbalancing, campaign_ids=view.campaign_ids,
        slots=[slot_public(s) for s in view.slots],
        next_slot=slot_public(view.next_slot) if view.next_slot else None,
        created_at=view.created_at, block_graders=view.block_graders)


def slot_public(slot: SlotRow) -> SlotPublic:
    """The API's view of a slot."""
    return SlotPublic(
        id=slot.id, block=slot.block, position=slot.position, attempt=slot.attempt,
        campaign_id=slot.campaign_id, policy=slot.policy, code=slot.code, label=slot.label,
        initial_condition=slot.initial_condition, status=slot.status, trial_id=slot.trial_id,
        reason=slot.reason, changed_by=slot.changed_by, changed_at=slot.changed_at)


def schedule_history(session: Session, *, schedule_id: int) -> list[HistoryPublic]:
    """Every event of a schedule: its creation, recorded slots, skips and re-runs."""
    if session.get(Schedule, schedule_id) is None:
        raise NotFound(f"no schedule with id {schedule_id}")
    return entity_history(session, entity="schedule", entity_id=schedule_id)


# --- helpers ---------------------------------------------------------------------------------


def _views(session: Session, rows: list[Schedule], *, viewer: User | None,
           secret: str) -> list[ScheduleView]:
    if not rows:
        return []
    slots = list(session.exec(select(ScheduleSlot).where(
        ScheduleSlot.schedule_id.in_([r.id for r in rows])).order_by(*ORDER)).all())
    camp_ids = sorted({s.campaign_id for s in slots})
    camps = {c.id: c for c in campaigns.campaign_rows(session, viewer=viewer, secret=secret,
                                                      campaign_ids=camp_ids, limit=10_000)[0]}
    graders = dict(session.exec(select(Trial.id, Trial.grader).where(
        Trial.id.in_([s.trial_id for s in slots if s.trial_id is not None] or [0]))).all())
    out = []
    for row in rows:
        mine = [s for s in slots if s.schedule_id == row.id and s.campaign_id in camps]
        running: dict[int, set[str]] = {}
        for s in (s for s in slots if s.schedule_id == row.id):  # as ``block_graders``
            who = {graders.get(s.trial_id) if s.trial_id is not None else None,
                   s.changed_by if s.status in ("skipped", "rerun") else None} - {None, ""}
            if who:
                running.setdefault(s.block, set()).update(who)
        ids = sorted({s.campaign_id for s in mine})
        hidden = any(camps[c].policy_hidden for c in ids)
        first = camps[ids[0]] if ids else None
        out.append(ScheduleView(
            id=row.id, task=first.task if first else "", task_name=first.task_name if first
            else "", title=f"Schedule {row.id} on {first.task_name if first else 'a task'}"
            if hidden else row.name, notes="" if hidden else row.notes, seed=row.seed,
            n_blocks=row.n_blocks, draw=row.draw, initial_conditions=list(row.initial_conditions),
            counterbalancing=row.counterbalancing, campaign_ids=ids, hidden=hidden,
            slots=[_slot(s, camps[s.campaign_id]) for s in mine], created_at=row.created_at,
            block_graders={b: sorted(g) for b, g in sorted(running.items())}))
    return out


def _slot(s: ScheduleSlot, camp: campaigns.CampaignRow) -> SlotRow:
    return SlotRow(id=s.id, schedule_id=s.schedule_id, block=s.block, position=s.position,
                   attempt=s.attempt, campaign_id=s.campaign_id, label=camp.policy_label,
                   policy=camp.policy, code=camp.code, campaign_open=camp.status == "open",
                   initial_condition=s.initial_condition, status=s.status, trial_id=s.trial_id,
                   reason=s.reason, changed_by=s.changed_by, changed_at=s.changed_at)


def _campaigns(session: Session, task: Task, ids: list[int]) -> list[Campaign]:
    if len(set(ids)) != len(ids):
        raise InvalidData("a schedule names each campaign once", code="invalid_schedule")
    rows = {c.id: c for c in session.exec(select(Campaign).where(
        Campaign.id.in_(ids), Campaign.deleted_at.is_(None))).all()}
    missing = [i for i in ids if i not in rows]
    if missing:
        raise NotFound(f"no campaign with id {missing[0]}")
    arms = [rows[i] for i in sorted(ids)]
    if any(c.task_id != task.id for c in arms):
        raise InvalidData(f"every campaign of a schedule must be of task '{task.slug}'",
                          code="invalid_schedule")
    if any(c.status != "open" for c in arms):
        raise Conflict("every campaign of a schedule must be open", code="campaign_frozen")
    if len({c.policy_id for c in arms}) != len(arms):
        raise InvalidData("a schedule compares policies: one campaign per policy",
                          code="invalid_schedule")
    return arms


def _block_offset(session: Session, task_id: int) -> int:
    trials = session.exec(select(func.max(Trial.block)).join(
        Campaign, Campaign.id == Trial.campaign_id).where(Campaign.task_id == task_id)).one()
    slots = session.exec(select(func.max(ScheduleSlot.block)).join(
        Schedule, Schedule.id == ScheduleSlot.schedule_id).where(
        Schedule.task_id == task_id)).one()
    return max(int(trials or 0), int(slots or 0))


def _slot_for_deviation(session: Session, slot_id: int, reason: str,
                        actor: User | None) -> ScheduleSlot:
    """The slot, read under its benchmark's write lock: a skip, a re-run and a trial recorded
    for the same slot are serialised, so a slot never ends both skipped and recorded. Only the
    block's grader or a researcher deviates from it (:func:`refuse_deviation`)."""
    found = session.exec(select(Task.benchmark_id, Task.id)
                         .join(Schedule, Schedule.task_id == Task.id)
                         .join(ScheduleSlot, ScheduleSlot.schedule_id == Schedule.id)
                         .where(ScheduleSlot.id == slot_id)).first()
    if found is None:
        raise NotFound(f"no schedule slot with id {slot_id}")
    lock_benchmark(session, found[0], task_ids=[found[1]])
    slot = session.get(ScheduleSlot, slot_id, populate_existing=True)
    if not reason.strip():
        raise InvalidData("say why (reason): a deviation from the schedule is kept with its "
                          "reason", code="reason_required")
    camp = session.get(Campaign, slot.campaign_id)
    if camp.status != "open" or camp.deleted_at is not None:
        raise Conflict(f"campaign {camp.id} is frozen; its slots no longer change",
                       code="campaign_frozen")
    refuse_deviation(session, slot, actor)
    return slot


def block_graders(session: Session, slot: ScheduleSlot) -> set[str]:
    """Who runs the slot's block at the robot: the graders of the trials recorded for its slots
    and whoever skipped or re-ran one of them."""
    same_block = (ScheduleSlot.schedule_id == slot.schedule_id, ScheduleSlot.block == slot.block)
    recorded = session.exec(select(Trial.grader).join(
        ScheduleSlot, ScheduleSlot.trial_id == Trial.id).where(*same_block)).all()
    deviated = session.exec(select(ScheduleSlot.changed_by).where(
        *same_block, ScheduleSlot.status.in_(("skipped", "rerun")))).all()
    return set(recorded) | {d for d in deviated if d}


def refuse_deviation(session: Session, slot: ScheduleSlot, actor: User | None) -> None:
    """A skip or re-run is the slot's grader's (whoever runs its block: the first grader to
    record, skip or re-run a slot of a block takes it) or a researcher's: another grader
    skipping it would quietly drop a policy's run from the paired design (403 ``not_your_slot``)."""
    if actor is None or campaigns.sees_everything(actor):
        return
    running = block_graders(session, slot)
    if not running or actor.username in running:
        return
    raise Forbidden(f"slot {slot.id} is in block {slot.block}, which "
                    f"{', '.join(sorted(running))} runs: only they or a researcher can skip or "
                    "re-run its slots", code="not_your_slot")


def _slot_changes(slot: ScheduleSlot) -> dict:
    return {"slot": slot.id, "block": slot.block, "position": slot.position,
            "attempt": slot.attempt, "campaign_id": slot.campaign_id, "status": slot.status}


def _who(actor: User | None) -> str:
    return actor.username if actor else "cli"
