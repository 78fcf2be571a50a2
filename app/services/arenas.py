"""Arenas: open one over a pool and tasks, hand out pairs, record them whole, edit, reveal.

Rules kept here: a pair is recorded from a draw the arena handed out (so the operator never
names a policy), in one transaction with both trials and the preference, or not at all; a
rubric task takes stage scores (HNS from the rubric), an open task a progress score 0–100;
edits need the current version and a reason and go to the history; only researchers open and
reveal arenas. Who sees which policy is the blind rule's (``campaigns.arena_hidden``); whose
raw pairs a viewer reads is the site rule's (``site_sight``); which site a new pair carries is
``sites.pair_site``. A pool member is a policy (by name) or one of its checkpoints (by id).
"""

from __future__ import annotations

import secrets
from typing import Any

from sqlalchemy import func, update
from sqlmodel import Session, select

import scoring
from app.core.errors import Conflict, Forbidden, InvalidData, NotFound
from app.models import (
    Arena,
    ArenaCreate,
    ArenaDraw,
    ArenaPair,
    ArenaPolicy,
    ArenaTask,
    ArenaTrial,
    Checkpoint,
    HistoryPublic,
    PairCreate,
    PairUpdate,
    Policy,
    Task,
    TrialIn,
    User,
)
from app.models._types import utcnow
from app.services._base import check_version, commit, jsonable, record, unit_of_work
from app.services._rubric import scoring_benchmark
from app.services.benchmarks import default_benchmark
from app.services.campaigns import arena_hidden, sees_everything
from app.services.history import entity_history
from app.services.policies import get_checkpoint, policy_by_name
from app.services.site_sight import site_sight
from app.services.sites import pair_site

SIDES = ("A", "B")


@unit_of_work
def create_arena(session: Session, *, data: ArenaCreate, actor: User | None) -> Arena:
    """Open an arena over named policies, rubric tasks and open tasks; the seed is stored."""
    if not data.tasks and not data.open_tasks:
        raise InvalidData("name at least one task: a rubric task slug in 'tasks' or a sentence in 'open_tasks'")
    if len(set(data.policies)) != len(data.policies):
        raise InvalidData("a policy is named twice in 'policies'")
    if len(set(data.checkpoints)) != len(data.checkpoints):
        raise InvalidData("a checkpoint is named twice in 'checkpoints'")
    if len(data.policies) + len(data.checkpoints) < 2:
        raise InvalidData("a pool needs at least two members: policies by name, checkpoints by id")
    bench = default_benchmark(session, name=data.benchmark)
    arena = Arena(name=data.name, notes=data.notes, benchmark_id=bench.id, selection=data.selection,
                  seed=data.seed if data.seed is not None else secrets.randbelow(2**31 - 1),
                  created_by_id=actor.id if actor else None)
    session.add(arena)
    session.flush()
    members = [(policy_by_name(session, benchmark_id=bench.id, name=name).id, None, name) for name in data.policies]
    members += [_checkpoint_member(session, bench.id, ckpt) for ckpt in data.checkpoints]
    if len({label for *_, label in members}) != len(members):
        raise InvalidData("two pool members would show the same name: give the checkpoints distinct names")
    for position, (policy_id, checkpoint_id, label) in enumerate(members):
        session.add(ArenaPolicy(arena_id=arena.id, position=position, policy_id=policy_id,
                                checkpoint_id=checkpoint_id, label=label))
    for slug in dict.fromkeys(data.tasks):
        task = session.exec(select(Task).where(Task.benchmark_id == bench.id, Task.slug == slug,
                                               Task.deleted_at.is_(None))).first()
        if task is None:
            raise NotFound(f"no task '{slug}' in benchmark '{bench.name}'")
        session.add(ArenaTask(arena_id=arena.id, task_id=task.id, label=slug))
    for sentence in dict.fromkeys(t.strip() for t in data.open_tasks if t.strip()):
        session.add(ArenaTask(arena_id=arena.id, label=sentence))
    record(session, entity="arena", entity_id=arena.id, action="create",
           changes={"name": arena.name, "policies": [label for *_, label in members],
                    "checkpoint_ids": list(data.checkpoints), "seed": arena.seed}, actor=actor)
    commit(session)
    return arena


def _checkpoint_member(session: Session, benchmark_id: int, checkpoint_id: int) -> tuple[int, int, str]:
    """(policy id, checkpoint id, label "policy · checkpoint") of a checkpoint of this benchmark."""
    ckpt: Checkpoint = get_checkpoint(session, checkpoint_id=checkpoint_id)
    policy = session.get(Policy, ckpt.policy_id)
    if policy.benchmark_id != benchmark_id or policy.deleted_at is not None:
        raise InvalidData(f"checkpoint {checkpoint_id} belongs to a policy of another benchmark")
    return policy.id, ckpt.id, f"{policy.name} · {ckpt.name}"


def get_arena(session: Session, *, arena_id: int) -> Arena:
    """The arena with this id."""
    arena = session.get(Arena, arena_id)
    if arena is None:
        raise NotFound(f"no arena with id {arena_id}")
    return arena


def pool(session: Session, arena_id: int) -> list[ArenaPolicy]:
    """The arena's pool members in order."""
    return list(session.exec(select(ArenaPolicy).where(ArenaPolicy.arena_id == arena_id)
                             .order_by(ArenaPolicy.position)).all())


def tasks_of(session: Session, arena_id: int) -> list[ArenaTask]:
    """The arena's tasks, rubric tasks first."""
    rows = session.exec(select(ArenaTask).where(ArenaTask.arena_id == arena_id).order_by(ArenaTask.id)).all()
    return sorted(rows, key=lambda t: t.task_id is None)


def hidden(arena: Arena, viewer: User | None) -> bool:
    """Whether ``viewer`` sees this arena's policies only as A and B."""
    return arena_hidden(viewer, revealed=arena.revealed_at is not None)


def arena_public(session: Session, arena: Arena, viewer: User | None) -> dict[str, Any]:
    """The arena as ``viewer`` may see it (pool names left out while blind to them)."""
    members = pool(session, arena.id)
    blind = hidden(arena, viewer)
    n_pairs = session.exec(select(func.count()).where(ArenaPair.arena_id == arena.id)).one()
    return {"id": arena.id, "name": arena.name, "notes": arena.notes, "revealed": arena.revealed_at is not None,
            "selection": arena.selection, "seed": None if blind else arena.seed,
            "policies": None if blind else [m.label for m in members],
            "checkpoint_ids": None if blind else [m.checkpoint_id for m in members], "n_policies": len(members),
            "tasks": [t.label for t in tasks_of(session, arena.id)], "n_pairs": int(n_pairs),
            "created_at": arena.created_at, "version": arena.version}


def list_arenas(session: Session, *, viewer: User | None) -> list[dict[str, Any]]:
    """Every arena, newest first, as ``viewer`` may see it."""
    rows = session.exec(select(Arena).order_by(Arena.id.desc())).all()
    return [arena_public(session, a, viewer) for a in rows]


# --- drawing and recording pairs ---------------------------------------------------------------


def pairs_of(session: Session, arena_id: int, *, site: str | None = None,
             task: str | None = None) -> scoring.ArenaPairs:
    """The arena's recorded pairs for the scoring library (optionally one site's, one task's)."""
    members = pool(session, arena_id)
    position = {m.id: m.position for m in members}
    stmt = (select(ArenaPair.policy_a_id, ArenaPair.policy_b_id, ArenaPair.preference, ArenaTask.label)
            .join(ArenaTask, ArenaTask.id == ArenaPair.arena_task_id).where(ArenaPair.arena_id == arena_id))
    if site:
        stmt = stmt.where(ArenaPair.site == site)
    if task:
        stmt = stmt.where(ArenaTask.label == task)
    names = [m.label for m in members]
    rows = [(names[position[a]], names[position[b]], pref, label)
            for a, b, pref, label in session.execute(stmt).all()]
    return scoring.arena_pairs(rows, policies=names) if rows else scoring.arena_pairs([], policies=names)


@unit_of_work
def draw_pair(session: Session, *, arena_id: int, actor: User | None) -> ArenaDraw:
    """Hand out the next pair (``scoring.next_pair``): A runs first, B second."""
    arena = get_arena(session, arena_id=arena_id)
    if arena.revealed_at is not None:
        raise Conflict("this arena is revealed: open a new arena to run more blind pairs")
    members = pool(session, arena.id)
    drawn = session.exec(select(func.count()).where(ArenaDraw.arena_id == arena.id)).one()
    pairs = pairs_of(session, arena.id)
    uncertain = arena.selection == "uncertain"
    first, second = scoring.next_pair(pairs, seed=arena.seed + int(drawn), uncertain=uncertain,
                                      ranking=_current_fit(pairs) if uncertain else None)
    draw = ArenaDraw(arena_id=arena.id, policy_a_id=members[first].id, policy_b_id=members[second].id,
                     drawn_by_id=actor.id if actor else None)
    session.add(draw)
    commit(session)
    return draw


def get_draw(session: Session, *, draw_id: int, arena_id: int) -> ArenaDraw:
    """A draw of this arena."""
    draw = session.get(ArenaDraw, draw_id)
    if draw is None or draw.arena_id != arena_id:
        raise NotFound(f"no draw {draw_id} in this arena: ask the arena for the next pair first")
    return draw


def _current_fit(pairs: scoring.ArenaPairs) -> scoring.Ranking | None:
    """The fit the most-uncertain choice uses; None (balanced choice) until one exists."""
    try:
        return scoring.fit_ranking(pairs)
    except scoring.ArenaError:
        return None


def draw_public(session: Session, draw: ArenaDraw, viewer: User | None) -> dict[str, Any]:
    """A draw as ``viewer`` may see it: "A" and "B", or the policies where visible."""
    arena = get_arena(session, arena_id=draw.arena_id)
    if hidden(arena, viewer):
        return {"id": draw.id, "arena_id": arena.id, "first": "A", "a": "A", "b": "B"}
    labels = {m.id: m.label for m in pool(session, arena.id)}
    return {"id": draw.id, "arena_id": arena.id, "first": "A", "a": labels[draw.policy_a_id],
            "b": labels[draw.policy_b_id]}


def _task_for(session: Session, arena: Arena, label: str) -> ArenaTask:
    """The arena's task of this label; an open task named for the first time is added."""
    found = session.exec(select(ArenaTask).where(ArenaTask.arena_id == arena.id, ArenaTask.label == label)).first()
    if found is not None:
        return found
    if session.exec(select(Task.id).where(Task.benchmark_id == arena.benchmark_id, Task.slug == label)).first():
        raise InvalidData(f"'{label}' is a rubric task this arena does not use; name an arena task or a sentence")
    task = ArenaTask(arena_id=arena.id, label=label)
    session.add(task)
    session.flush()
    return task


def _trial(session: Session, arena: Arena, task: ArenaTask, side: str, data: TrialIn) -> ArenaTrial:
    """One side's trial, checked against the task's rubric (HNS from it) or as progress."""
    if task.task_id is None:
        if data.progress is None:
            raise InvalidData(f"trial {side}: '{task.label}' is an open task: give 'progress' (0–100)")
        return ArenaTrial(side=side, progress=data.progress)
    if data.scores is None:
        raise InvalidData(f"trial {side}: '{task.label}' is a rubric task: give its stage 'scores' (0–3)")
    bench, _ = scoring_benchmark(session, benchmark_id=arena.benchmark_id)
    rubric = bench.task(task.label)
    if len(data.scores) != len(rubric.stages) or any(not 0 <= s <= scoring.MAX_SCORE for s in data.scores):
        raise InvalidData(f"trial {side}: '{task.label}' has {len(rubric.stages)} stages, each scored 0–3; "
                          f"got {data.scores}")
    return ArenaTrial(side=side, scores=list(data.scores), hns=float(rubric.hns(data.scores)))


def _bump(session: Session, arena_id: int) -> None:
    """A pair was written: the arena's data version keys every cached fit."""
    session.execute(update(Arena).where(Arena.id == arena_id).values(data_version=Arena.data_version + 1))


@unit_of_work
def record_pair(session: Session, *, arena_id: int, data: PairCreate, actor: User | None,
                station: str | None = None) -> ArenaPair:
    """Store both trials and the preference of a handed-out draw, all or nothing; the pair carries
    the recorder's site (``sites.pair_site``) and, from a station token, its station."""
    arena = get_arena(session, arena_id=arena_id)
    if arena.revealed_at is not None:
        raise Conflict("this arena is revealed: its pairs are closed")
    draw = get_draw(session, draw_id=data.draw_id, arena_id=arena.id)
    if draw.pair_id is not None:
        raise Conflict(f"draw {draw.id} is already recorded as pair {draw.pair_id}; ask for the next pair")
    site = pair_site(session, actor=actor, station=station, given=data.site)
    task = _task_for(session, arena, data.task.strip())
    trials = [_trial(session, arena, task, side, t) for side, t in zip(SIDES, (data.a, data.b), strict=True)]
    pair = ArenaPair(arena_id=arena.id, arena_task_id=task.id, policy_a_id=draw.policy_a_id,
                     policy_b_id=draw.policy_b_id, first=data.first, preference=data.preference,
                     reason=data.reason, initial_condition=data.initial_condition,
                     station=data.station or station or "", site=site, grader_id=actor.id if actor else None,
                     grader=actor.username if actor else "cli")
    session.add(pair)
    session.flush()
    for trial in trials:
        trial.pair_id = pair.id
        session.add(trial)
    draw.pair_id = pair.id
    _bump(session, arena.id)
    record(session, entity="arena_pair", entity_id=pair.id, action="create", actor=actor,
           changes={"preference": pair.preference, "task": task.label, "draw": draw.id})
    commit(session)
    return pair


@unit_of_work
def update_pair(session: Session, *, pair_id: int, data: PairUpdate, actor: User | None,
                station: str | None = None) -> ArenaPair:
    """Change a pair's preference, reason or trials (current version and a reason; history kept)."""
    pair = visible_pair(session, pair_id=pair_id, viewer=actor, station=station)
    if actor is not None and not sees_everything(actor) and pair.grader_id != actor.id:
        raise Forbidden("a grader changes only the pairs they recorded")
    check_version(pair, data.version, what="pair")
    arena = get_arena(session, arena_id=pair.arena_id)
    changes: dict[str, Any] = {}
    for field in ("preference", "reason"):
        new = getattr(data, field)
        if new is not None and new != getattr(pair, field):
            changes[field] = {"old": getattr(pair, field), "new": new}
            setattr(pair, field, new)
    task = session.get(ArenaTask, pair.arena_task_id)
    for side, given in zip(SIDES, (data.a, data.b), strict=True):
        if given is None:
            continue
        row = session.exec(select(ArenaTrial).where(ArenaTrial.pair_id == pair.id, ArenaTrial.side == side)).one()
        new = _trial(session, arena, task, side, given)
        old = {"scores": row.scores, "progress": row.progress}
        row.scores, row.progress, row.hns = new.scores, new.progress, new.hns
        if old != {"scores": row.scores, "progress": row.progress}:
            changes[f"trial {side}"] = {"old": jsonable(old), "new": {"scores": row.scores, "progress": row.progress}}
    if changes:
        pair.version += 1
        _bump(session, arena.id)
        record(session, entity="arena_pair", entity_id=pair.id, action="update", changes=changes,
               actor=actor, reason=data.reason_for_change)
    commit(session)
    return pair


def visible_pair(session: Session, *, pair_id: int, viewer: User | None, station: str | None = None) -> ArenaPair:
    """The pair with this id if ``viewer`` may read it (``site_sight``); 404 as for a missing one."""
    pair = session.get(ArenaPair, pair_id)
    if pair is None or not site_sight(session, viewer, station=station).sees(pair):
        raise NotFound(f"no pair with id {pair_id}")
    return pair


def pair_history(session: Session, *, pair_id: int, viewer: User | None,
                 station: str | None = None) -> list[HistoryPublic]:
    """Every change to a pair ``viewer`` may read: who, when, why."""
    visible_pair(session, pair_id=pair_id, viewer=viewer, station=station)
    return entity_history(session, entity="arena_pair", entity_id=pair_id)


def pair_public(session: Session, pair: ArenaPair, viewer: User | None) -> dict[str, Any]:
    """A pair as ``viewer`` may see it (A and B while blind to them); the caller checked the site rule."""
    return _pairs_public(session, get_arena(session, arena_id=pair.arena_id), [pair], viewer)[0]


def _pairs_public(session: Session, arena: Arena, pairs: list[ArenaPair], viewer: User | None) -> list[dict]:
    """Pairs of one arena as ``viewer`` may see them, with three reads for all of them."""
    labels = {m.id: m.label for m in pool(session, arena.id)}
    tasks = {t.id: t.label for t in tasks_of(session, arena.id)}
    blind = hidden(arena, viewer)
    trials: dict[int, dict] = {p.id: {} for p in pairs}
    for t in session.exec(select(ArenaTrial).where(ArenaTrial.pair_id.in_(list(trials)))).all():
        trials[t.pair_id][t.side] = {"scores": t.scores, "progress": t.progress, "hns": t.hns}
    return [{"id": p.id, "arena_id": arena.id, "task": tasks[p.arena_task_id],
             "a": "A" if blind else labels[p.policy_a_id], "b": "B" if blind else labels[p.policy_b_id],
             "first": p.first, "preference": p.preference, "reason": p.reason,
             "initial_condition": p.initial_condition, "station": p.station, "site": p.site,
             "grader": p.grader, "version": p.version, "created_at": p.created_at, "trials": trials[p.id]}
            for p in pairs]


def list_pairs(session: Session, *, arena_id: int, viewer: User | None, limit: int = 100,
               station: str | None = None, site: str | None = None) -> list[dict[str, Any]]:
    """The arena's latest pairs ``viewer`` may read (``site_sight``), newest first; optionally one site's."""
    arena = get_arena(session, arena_id=arena_id)
    stmt = select(ArenaPair).where(ArenaPair.arena_id == arena_id,
                                   site_sight(session, viewer, station=station).where(arena_id))
    if site:
        stmt = stmt.where(ArenaPair.site == site)
    rows = session.exec(stmt.order_by(ArenaPair.id.desc()).limit(limit)).all()
    return _pairs_public(session, arena, list(rows), viewer)


def pairs_export(session: Session, *, arena_id: int, viewer: User | None, station: str | None = None,
                 site: str | None = None) -> tuple[str, str]:
    """Every pair ``viewer`` may read as CSV (``scoring.export_pairs``): (text, file name)."""
    rows = list_pairs(session, arena_id=arena_id, viewer=viewer, station=station, site=site, limit=10**9)
    return scoring.export_pairs(rows[::-1]), f"arena-{arena_id}-pairs.csv"


@unit_of_work
def reveal(session: Session, *, arena_id: int, actor: User | None) -> Arena:
    """Reveal the arena: from now on everyone sees its policies and rankings (history kept)."""
    arena = get_arena(session, arena_id=arena_id)
    if arena.revealed_at is not None:
        raise Conflict("this arena is already revealed")
    arena.revealed_at = utcnow()
    arena.version += 1
    record(session, entity="arena", entity_id=arena.id, action="reveal", changes={}, actor=actor)
    commit(session)
    return arena
