"""Grading: what the grading form shows (the campaign, its rubric, the next trial number, the
last trials) and what the scoring library makes of each stored trial.

Numbers computed from the trials of a task whose results are withheld from the viewer (one of
its blind campaigns is open, see ``campaigns``) are left out: a grader sees the scores they
typed, not an HNS.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from sqlalchemy import func
from sqlmodel import Session, select

import scoring
from app.core.errors import Conflict, InvalidData
from app.models import TaskPublic, Trial, TrialPublic, User, VideoPublic
from app.services import campaigns, grades, schedules, trials, videos
from app.services._cache import ResultCache
from app.services._rubric import scoring_benchmark
from app.services.tasks import get_task, get_task_row


@dataclass(frozen=True)
class TrialOutcome:
    """A stored trial and what the scoring library makes of it (None: hidden from the viewer)."""

    trial: TrialPublic
    effective: list[int] | None
    hns: float | None
    criteria: dict[str, bool] | None


@dataclass(frozen=True)
class GradingContext:
    """Everything the grading form shows: the campaign, its rubric and the recent trials."""

    campaign: campaigns.CampaignRow
    task: TaskPublic
    next_index: int
    recent: list[TrialOutcome] = field(default_factory=list)
    slot: schedules.SlotRow | None = None
    schedule_title: str = ""
    awaiting: list[TrialPublic] = field(default_factory=list)
    driving: schedules.ScheduleView | None = None  # a schedule runs this campaign (no slot given)
    slot_video: VideoPublic | None = None  # the station's rollout of the slot, to grade from

    def rubric_json(self) -> str:
        """The rubric the in-page preview computes with (weights, criteria, penalties)."""
        return json.dumps({
            "max_score": scoring.MAX_SCORE,
            "weights": [s.weight for s in self.task.stages],
            "criteria": [{"name": c.name, "min_scores": c.min_scores,
                          "no_intervention": c.no_intervention} for c in self.task.criteria],
            "penalties": [{"stage": p.stage, "deduct": p.deduct} for p in self.task.penalties],
        }).replace("<", "\\u003c")


def grading_context(session: Session, *, campaign_id: int, viewer: User | None, secret: str,
                    recent: int = 5, slot_id: int | None = None,
                    cache: ResultCache | None = None) -> GradingContext:
    """The grading form of a campaign: its rubric, the next trial number, the last trials,
    and the schedule slot it records (``slot_id``: pending, of this campaign)."""
    row = campaigns.campaign_row(session, campaign_id=campaign_id, viewer=viewer, secret=secret)
    task = get_task(session, slug=row.task)
    top = session.exec(select(func.max(Trial.index))
                       .where(Trial.campaign_id == campaign_id)).one()
    last, _ = trials.list_trials(session, viewer=viewer, campaign_id=campaign_id,
                                 offset=max(row.n_trials - recent, 0), limit=recent)
    outcomes = trial_outcomes(session, task_slug=row.task, items=list(reversed(last)),
                              viewer=viewer, cache=cache)
    slot, title, video = None, "", None
    if slot_id is not None:
        slot = schedules.slot_row(session, slot_id=slot_id, viewer=viewer, secret=secret)
        if slot.campaign_id != campaign_id:
            raise InvalidData(f"slot {slot_id} runs another campaign", code="wrong_slot")
        if slot.status != "pending":
            raise Conflict(f"slot {slot_id} is {slot.status}: take the schedule's next slot",
                           code="slot_not_pending")
        title = schedules.schedule_view(session, schedule_id=slot.schedule_id, viewer=viewer,
                                        secret=secret).title
        video = videos.slot_video(session, slot_id=slot.id, viewer=viewer)
    awaiting = (grades.awaiting_grade(session, campaign_id=campaign_id, viewer=viewer)
                if row.grades_per_trial > 1 else [])
    driving = None if slot is not None or row.status != "open" else schedules.driving(
        session, campaign_ids=[row.id], viewer=viewer, secret=secret).get(row.id)
    return GradingContext(campaign=row, task=task, next_index=int(top or 0) + 1, recent=outcomes,
                          slot=slot, schedule_title=title, awaiting=awaiting, driving=driving,
                          slot_video=video)


def trial_outcomes(session: Session, *, task_slug: str, items: list[TrialPublic],
                   viewer: User | None, cache: ResultCache | None = None) -> list[TrialOutcome]:
    """Effective scores, HNS and criteria of stored trials, computed by the scoring library
    (left out while the task's results are withheld from ``viewer``)."""
    if not items:
        return []
    seen = campaigns.sight(session, viewer)
    row = get_task_row(session, slug=task_slug)
    bench, _ = scoring_benchmark(session, benchmark_id=row.benchmark_id, cache=cache)
    task = bench.task(task_slug)
    out = []
    for t in items:
        if seen.withholds(row.id) or t.scores_hidden:
            out.append(TrialOutcome(trial=t, effective=None, hns=None, criteria=None))
            continue
        raw = [s.score for s in t.scores]
        interventions = [s.intervention for s in t.scores]
        effective = task.effective_scores(raw, interventions)
        out.append(TrialOutcome(
            trial=t, effective=effective, hns=task.hns(effective),
            criteria={c.name: c.passes(effective, interventions) for c in task.criteria},
        ))
    return out
