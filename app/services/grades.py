"""Double grading: every grader's independent grade of a trial, agreement, adjudication.

A campaign with ``grades_per_trial`` k ≥ 2 keeps each grade in ``trial_grade``; the trial's
own stage scores are the resolved scores (``scoring.RESOLUTION_RULE``: adjudicated, else the
mean rounded half down, intervention if any grader saw one) and are rewritten through
``trials.rewrite_scores`` whenever a grade or an adjudication arrives, so the history and the
outcome counts stay exact. The first grade is the trial as recorded (``trials.create_trial``).

Graders are blind to each other (``trials.scores_hidden``): below researcher, a trial's scores,
grades and score history stay hidden from whoever has not submitted their own grade of it.
Trials whose grades disagree beyond the campaign's threshold (``scoring.disagreements``) wait
in the adjudication queue until a researcher records final scores with a reason.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import func
from sqlmodel import Session, select

import scoring
from app.core.errors import Conflict, Forbidden, InvalidData, NotFound
from app.models import (
    Adjudication,
    AdjudicationCreate,
    AdjudicationPublic,
    Campaign,
    GradeCreate,
    GradePublic,
    StageScoreBase,
    StageScorePublic,
    Task,
    Trial,
    TrialGrade,
    TrialGrades,
    TrialGradeScore,
    TrialPublic,
    User,
)
from app.models._types import utcnow
from app.services import campaigns, trials
from app.services._base import commit, lock_benchmark, record, unit_of_work
from app.services._cache import ResultCache
from app.services._rubric import scoring_benchmark
from app.services.grade_sight import grade_sight
from app.services.tasks import get_task_row

GRADE_FIRST = ("graders grade blind to each other: submit your own grade of this trial "
               "before you see its scores")


@dataclass(frozen=True)
class QueueItem:
    """A trial waiting for adjudication: its campaign, task and grades side by side."""

    campaign_id: int
    campaign: str
    task: str
    grades: TrialGrades


# --- grades --------------------------------------------------------------------------------


@unit_of_work
def submit_grade(session: Session, *, trial_id: int, data: GradeCreate,
                 actor: User | None) -> TrialGrades:
    """Add the signed-in grader's grade to a trial of a double-graded campaign and rewrite the
    trial's resolved scores (history and outcome counts follow)."""
    trial, campaign, task = _locked(session, trial_id)
    if campaign.grades_per_trial < 2:
        raise InvalidData(f"campaign {campaign.id} asks for one grade per trial; a researcher "
                          "can set grades_per_trial to 2–5 to double-grade it",
                          code="single_grading")
    trials._ensure_open(session, campaign)
    grader = trials.grader_of_new_trial(data.grader, actor)
    trials._check_scores(session, task, len(data.scores))
    rows = _grade_rows(session, [trial.id]).get(trial.id, [])
    if not rows:  # recorded before the campaign asked for several grades: that is grade 1
        rows = [_legacy_grade(session, trial, actor)]
    if any(g.grader == grader for g, _ in rows):
        raise Conflict(f"{grader} already graded trial {trial.index}; a researcher can "
                       "adjudicate it", code="already_graded")
    if len(rows) >= campaign.grades_per_trial:
        raise Conflict(f"trial {trial.index} already has its {campaign.grades_per_trial} "
                       "grades", code="grades_complete")
    number = max(g.number for g, _ in rows) + 1
    grade = trials.add_grade_rows(session, trial_id=trial.id, number=number, grader=grader,
                                  actor=actor, notes=data.notes, scores=data.scores)
    record(session, entity="trial_grade", entity_id=grade.id, action="create", actor=actor,
           trial_id=trial.id, changes={"number": number, "grader": grader,
                                       "scores": _pairs(data.scores)})
    before = trial.version
    _resolve(session, trial, task, actor, reason=f"grade {number} by {grader}")
    _moved(trial, before)
    commit(session)
    return trial_grades(session, trial_id=trial.id, viewer=actor)


def trial_grades(session: Session, *, trial_id: int, viewer: User | None) -> TrialGrades:
    """A trial's grades, resolved scores, adjudication and disagreements (403 for a grader who
    has not submitted their own grade)."""
    trial = session.get(Trial, trial_id)
    if trial is None or trial.deleted_at is not None:
        raise NotFound(f"no trial with id {trial_id}")
    campaign = session.get(Campaign, trial.campaign_id)
    counts, mine = trials.grade_facts(session, [trial.id], viewer)
    if trials.scores_hidden(campaign, trial, viewer, counts, mine):
        raise Forbidden(GRADE_FIRST, code="grade_first")
    task = _scoring_task(session, campaign.task_id)
    return _view(session, trial, campaign, task, _grade_rows(session, [trial.id]))


def awaiting_grade(session: Session, *, campaign_id: int, viewer: User | None,
                   limit: int = 200) -> list[TrialPublic]:
    """Trials of a double-graded campaign that still need a grade and that ``viewer`` has not
    graded (the second grader's queue), in index order."""
    campaign = campaigns.get_campaign(session, campaign_id=campaign_id)
    if campaign.grades_per_trial < 2 or viewer is None:
        return []
    counts = dict(session.exec(
        select(TrialGrade.trial_id, func.count(TrialGrade.id))
        .join(Trial, Trial.id == TrialGrade.trial_id)
        .where(Trial.campaign_id == campaign_id).group_by(TrialGrade.trial_id)).all())
    mine = set(session.exec(select(TrialGrade.trial_id).join(Trial, Trial.id == TrialGrade.trial_id)
                            .where(Trial.campaign_id == campaign_id,
                                   TrialGrade.grader == viewer.username)).all())
    rows = session.exec(select(Trial).where(Trial.campaign_id == campaign_id,
                                            Trial.deleted_at.is_(None))
                        .order_by(Trial.index)).all()
    wanted = [t for t in rows if t.id not in mine and t.grader != viewer.username
              and counts.get(t.id, 1) < campaign.grades_per_trial]
    return trials.public_trials(session, wanted[:limit], viewer=viewer)


# --- adjudication --------------------------------------------------------------------------


@unit_of_work
def adjudicate(session: Session, *, trial_id: int, data: AdjudicationCreate,
               actor: User | None) -> TrialGrades:
    """A researcher's final scores of a double-graded trial, with the reason (kept in the
    history); they enter the tables from now on, whatever grades arrive later."""
    if actor is not None and not campaigns.sees_everything(actor):
        raise Forbidden("only a researcher adjudicates", code="researcher_only")
    if not data.reason.strip():
        raise InvalidData("say why these are the final scores (reason): it is kept in the "
                          "trial's history", code="reason_required")
    trial, campaign, task = _locked(session, trial_id)
    trials._ensure_open(session, campaign)
    trials._check_scores(session, task, len(data.scores))
    if len(_grade_rows(session, [trial.id]).get(trial.id, [])) < 2:
        raise InvalidData(f"trial {trial.index} has fewer than two grades: there is nothing "
                          "to adjudicate yet", code="not_double_graded")
    row = session.exec(select(Adjudication).where(Adjudication.trial_id == trial.id)).first()
    old = row.scores if row else None
    if row is None:
        row = Adjudication(trial_id=trial.id)
        session.add(row)
    row.scores, row.reason = _pairs(data.scores), data.reason.strip()
    row.actor, row.actor_id = (actor.username, actor.id) if actor else ("cli", None)
    row.decided_at = utcnow()
    session.flush()
    record(session, entity="adjudication", entity_id=row.id,
           action="create" if old is None else "update", actor=actor, reason=row.reason,
           trial_id=trial.id, changes={"scores": {"old": old, "new": row.scores}})
    before = trial.version
    trials.rewrite_scores(session, trial=trial, task=session.get(Task, campaign.task_id),
                          scores=data.scores, actor=actor, reason=row.reason)
    _moved(trial, before)
    commit(session)
    return trial_grades(session, trial_id=trial.id, viewer=actor)


def adjudication_queue(session: Session, *, viewer: User | None,
                       campaign_id: int | None = None) -> list[QueueItem]:
    """Trials whose grades disagree beyond their campaign's threshold and that no researcher
    has adjudicated yet, oldest campaign first (researchers only)."""
    if viewer is not None and not campaigns.sees_everything(viewer):
        raise Forbidden("the adjudication queue is for researchers", code="researcher_only")
    stmt = (select(Trial, Campaign).join(Campaign, Campaign.id == Trial.campaign_id)
            .where(Campaign.grades_per_trial > 1, Campaign.deleted_at.is_(None),
                   Trial.deleted_at.is_(None),
                   Trial.id.not_in(select(Adjudication.trial_id)))
            .order_by(Campaign.id, Trial.index))
    if campaign_id is not None:
        stmt = stmt.where(Campaign.id == campaign_id)
    rows = session.exec(stmt).all()
    grades = _grade_rows(session, [t.id for t, _ in rows])
    tasks: dict[int, Any] = {}
    out = []
    for trial, camp in rows:
        if len(grades.get(trial.id, [])) < 2:
            continue
        if camp.task_id not in tasks:
            tasks[camp.task_id] = _scoring_task(session, camp.task_id)
        view = _view(session, trial, camp, tasks[camp.task_id], grades)
        if view.needs_adjudication:
            out.append(QueueItem(camp.id, camp.name, tasks[camp.task_id].slug, view))
    return out


def grading_record(session: Session, trial_ids: list[int]
                   ) -> tuple[dict[int, list[tuple[TrialGrade, list]]], dict[int, Adjudication]]:
    """Every grade of these trials (in number order, each with its stage scores) and their
    adjudications: what a snapshot freezes beside the resolved scores."""
    grades: dict[int, list] = {}
    judged: dict[int, Adjudication] = {}
    for i in range(0, len(trial_ids), 900):
        chunk = trial_ids[i:i + 900]
        grades.update(_grade_rows(session, chunk))
        judged.update({a.trial_id: a for a in session.exec(
            select(Adjudication).where(Adjudication.trial_id.in_(chunk)))})
    return grades, judged


# --- numbers for the tables and the agreement pages ----------------------------------------


def grading_counts(session: Session, *, benchmark_id: int, task_ids: Any = None,
                   owed: dict[int, int] | None = None) -> dict[str, scoring.GradingCounts]:
    """Per task slug: live trials with two or more grades, and adjudicated ones, less the
    ``owed`` trials (hidden from the reader, ``grade_sight``), which are counted as awaiting
    (a task with none of these is left out: it counts zero of each).

    Read from the grades and adjudications first, then only their trials, so the cost follows
    the double-graded trials whatever the planner thinks of the trial table: it is on every
    table's path.
    """
    owed = owed or {}
    doubled_ids = set(session.exec(select(TrialGrade.trial_id).where(TrialGrade.number == 2)))
    judged_ids = list(session.exec(select(Adjudication.trial_id)))
    task_of: dict[int, str] = {}
    wanted = sorted(doubled_ids | set(judged_ids) | set(owed))
    for i in range(0, len(wanted), 900):
        stmt = (select(Trial.id, Task.slug).join(Campaign, Campaign.id == Trial.campaign_id)
                .join(Task, Task.id == Campaign.task_id)
                .where(Trial.id.in_(wanted[i:i + 900]), Task.benchmark_id == benchmark_id,
                       Trial.deleted_at.is_(None), Campaign.deleted_at.is_(None)))
        if task_ids is not None:
            stmt = stmt.where(Task.id.in_(list(task_ids)))
        task_of.update(session.exec(stmt).all())
    d: dict[str, int] = {}
    a: dict[str, int] = {}
    w: dict[str, int] = {}
    for ids, out in ((doubled_ids, d), (judged_ids, a), (owed, w)):
        for tid in ids:
            if tid in task_of and (out is w or tid not in owed):
                out[task_of[tid]] = out.get(task_of[tid], 0) + 1
    return {s: scoring.GradingCounts(d.get(s, 0), a.get(s, 0), w.get(s, 0))
            for s in sorted({*d, *a, *w})}


def agreement(session: Session, *, viewer: User | None, campaign_id: int | None = None,
              task: str | None = None, seed: int = 0,
              cache: ResultCache | None = None) -> dict[str, Any]:
    """Inter-grader agreement of a campaign's or a task's double-graded trials (alpha per
    stage and pooled, kappa for two graders, bootstrap intervals); 403 while withheld."""
    if campaign_id is not None:
        camp = campaigns.get_campaign(session, campaign_id=campaign_id)
        task_row = session.get(Task, camp.task_id)
        ids = [camp.id]
    else:
        task_row = get_task_row(session, slug=task)
        ids = list(session.exec(select(Campaign.id).where(
            Campaign.task_id == task_row.id, Campaign.deleted_at.is_(None))).all())
    campaigns.refuse_withheld(session, task_id=task_row.id, viewer=viewer)
    version = task_row.data_version
    owed = grade_sight(session, viewer)
    hidden = owed.in_campaigns(set(ids))
    key = ("agreement", task_row.id, version, owed.key, campaign_id, seed)

    def compute() -> tuple[dict[str, Any], bool]:
        scored = _scoring_task(session, task_row.id, cache)
        ratings, graders = _ratings(session, ids, scored.n_stages, hidden=set(hidden))
        result = scoring.grading_agreement(scored, ratings, graders, seed=seed)
        judged = session.exec(select(Adjudication.trial_id)
                              .join(Trial, Trial.id == Adjudication.trial_id)
                              .where(Trial.campaign_id.in_(ids or [0]),
                                     Trial.deleted_at.is_(None))).all()
        body = {"task": task_row.slug, "campaign_id": campaign_id, **result.to_dict(),
                "n_adjudicated": len(set(judged) - set(hidden))}
        if hidden:
            body["n_awaiting"] = len(hidden)
            body["awaiting_note"] = scoring.AWAITING_NOTE
        return body, True

    if cache is None:
        return compute()[0]
    return cache.get_or_compute(key, compute)


def who_graded(session: Session, *, trial_ids: list[int]) -> dict[int, tuple[list[str], str]]:
    """Per trial of a double-graded campaign: its graders in grade order and who adjudicated it
    ("" when nobody did), for the trials table (names only: no grade is shown)."""
    if not trial_ids:
        return {}
    out: dict[int, tuple[list[str], str]] = {}
    for tid, grader in session.exec(select(TrialGrade.trial_id, TrialGrade.grader)
                                    .where(TrialGrade.trial_id.in_(trial_ids))
                                    .order_by(TrialGrade.trial_id, TrialGrade.number)).all():
        out.setdefault(tid, ([], ""))[0].append(grader)
    for tid, actor in session.exec(select(Adjudication.trial_id, Adjudication.actor)
                                   .where(Adjudication.trial_id.in_(trial_ids))).all():
        out[tid] = (out.get(tid, ([], ""))[0], actor or "cli")
    return out


# --- helpers -------------------------------------------------------------------------------


def _locked(session: Session, trial_id: int) -> tuple[Trial, Campaign, Task]:
    """The trial, its campaign and task, under its benchmark's write lock."""
    campaign_id = trials._campaign_of_trial(session, trial_id)
    benchmark_id, task_id = trials._benchmark_of_campaign(session, campaign_id)
    lock_benchmark(session, benchmark_id, task_ids=[task_id])
    trial = session.get(Trial, trial_id, populate_existing=True)
    campaign = session.get(Campaign, campaign_id, populate_existing=True)
    return trial, campaign, session.get(Task, task_id)


def _moved(trial: Trial, before: int) -> None:
    """Every grade and adjudication moves the trial's version (once), whether or not the
    resolved scores changed: a version that moved only on a change would tell a grader who
    has not graded yet whether the later grade agreed (the rule: ``grade_sight``)."""
    if trial.version == before:
        trial.version += 1
        trial.updated_at = utcnow()


def _legacy_grade(session: Session, trial: Trial, actor: User | None):
    scores = trials._scores(session, [trial.id])[trial.id]
    grade = trials.add_grade_rows(session, trial_id=trial.id, number=1, grader=trial.grader,
                                  actor=None, notes=trial.notes, scores=scores)
    return grade, [(s.score, s.intervention, s.rationale) for s in scores]


def _grade_rows(session: Session, trial_ids: list[int]) -> dict[int, list[tuple[TrialGrade, list]]]:
    """Per trial: its grades in number order, each with [(score, intervention, rationale)]."""
    if not trial_ids:
        return {}
    grades = session.exec(select(TrialGrade).where(TrialGrade.trial_id.in_(trial_ids))
                          .order_by(TrialGrade.trial_id, TrialGrade.number)).all()
    scores: dict[int, list] = defaultdict(list)
    for s in session.exec(select(TrialGradeScore).where(
            TrialGradeScore.grade_id.in_([g.id for g in grades]))
            .order_by(TrialGradeScore.grade_id, TrialGradeScore.stage)):
        scores[s.grade_id].append((s.score, s.intervention, s.rationale))
    out: dict[int, list] = defaultdict(list)
    for g in grades:
        out[g.trial_id].append((g, scores[g.id]))
    return out


def _resolve(session: Session, trial: Trial, task: Task, actor: User | None, *,
             reason: str) -> None:
    """Rewrite the trial's scores by the resolution rule (an adjudication wins)."""
    if session.exec(select(Adjudication.id).where(Adjudication.trial_id == trial.id)).first():
        return
    rows = _grade_rows(session, [trial.id])[trial.id]
    resolved = scoring.resolve_grades([[(s, i) for s, i, _ in sc] for _, sc in rows])
    first = rows[0][1]
    scores = [StageScoreBase(score=s, intervention=i, rationale=first[j][2])
              for j, (s, i) in enumerate(resolved)]
    trials.rewrite_scores(session, trial=trial, task=task, scores=scores, actor=actor,
                          reason=f"{reason}: resolved from {len(rows)} grades "
                                 f"({scoring.RESOLUTION_RULE})")


def _view(session: Session, trial: Trial, campaign: Campaign, task, grades: dict) -> TrialGrades:
    rows = grades.get(trial.id, [])
    adj = session.exec(select(Adjudication).where(Adjudication.trial_id == trial.id)).first()
    pairs = [[(s, i) for s, i, _ in sc] for _, sc in rows]
    why = scoring.disagreements(task, pairs, threshold=campaign.adjudication_threshold)
    resolved = trials._scores(session, [trial.id])[trial.id]
    return TrialGrades(
        trial_id=trial.id, campaign_id=campaign.id, index=trial.index, video_url=trial.video_url,
        grades_per_trial=campaign.grades_per_trial, resolved=resolved, disagreements=why,
        needs_adjudication=bool(why) and adj is None, rule=scoring.RESOLUTION_RULE,
        grades=[GradePublic(number=g.number, grader=g.grader, notes=g.notes,
                            submitted_at=g.submitted_at,
                            scores=[StageScorePublic(stage=j, score=s, intervention=i,
                                                     rationale=r)
                                    for j, (s, i, r) in enumerate(sc, 1)])
                for g, sc in rows],
        adjudication=None if adj is None else AdjudicationPublic(
            reason=adj.reason, actor=adj.actor, decided_at=adj.decided_at,
            scores=[StageScorePublic(stage=j, score=s, intervention=i)
                    for j, (s, i) in enumerate(adj.scores, 1)]),
    )


def _ratings(session: Session, campaign_ids: list[int], n_stages: int, *,
             hidden: set[int]) -> tuple[np.ndarray, list[str]]:
    """(graders × trials × stages) raw scores of the campaigns' live graded trials, less the
    ``hidden`` ones (NaN: not graded by that grader)."""
    rows = session.exec(
        select(TrialGrade.trial_id, TrialGrade.grader, TrialGradeScore.stage,
               TrialGradeScore.score)
        .join(TrialGradeScore, TrialGradeScore.grade_id == TrialGrade.id)
        .join(Trial, Trial.id == TrialGrade.trial_id)
        .where(Trial.campaign_id.in_(campaign_ids or [0]), Trial.deleted_at.is_(None))).all()
    rows = [r for r in rows if r[0] not in hidden]
    graders = sorted({g for _, g, _, _ in rows})
    trial_ids = sorted({t for t, _, _, _ in rows})
    gi = {g: i for i, g in enumerate(graders)}
    ti = {t: i for i, t in enumerate(trial_ids)}
    out = np.full((len(graders), len(trial_ids), n_stages), np.nan)
    for t, g, stage, score in rows:
        if stage <= n_stages:
            out[gi[g], ti[t], stage - 1] = score
    return out, graders


def _scoring_task(session: Session, task_id: int, cache: ResultCache | None = None):
    row = session.get(Task, task_id)
    bench, _ = scoring_benchmark(session, benchmark_id=row.benchmark_id, cache=cache)
    return bench.task(row.slug)


def _pairs(scores) -> list[list]:
    return [[int(s.score), bool(s.intervention)] for s in scores]
