"""Double grading in the browser: a second grader's form, the adjudication queue."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import ValidationError

from app.core.errors import AppError, Conflict, InvalidData, NotFound
from app.models import AdjudicationCreate, GradeCreate, StageScoreBase
from app.services import campaigns, grades, grading, marks, queue, trials, videos
from app.services.campaigns import sees_everything
from app.services.tasks import get_task
from app.web.deps import GraderUser, PageForm, ResearcherUser, SessionDep
from app.web.pages._common import cache, checked_id, form_errors, secret
from app.web.pages._render import redirect, render
from app.web.pages._route import PageRoute
from app.web.pages.grading import _missing, _scores, _values

router = APIRouter(route_class=PageRoute, include_in_schema=False)


@router.get("/trials/{trial_id}/grade")
def grade_trial_form(request: Request, trial_id: int, session: SessionDep, user: GraderUser):
    """Your independent grade of a trial someone else recorded (no other scores shown)."""
    trial, ctx = _trial_and_context(request, session, checked_id(trial_id), user)
    return _page(request, ctx, trial, values={})


@router.post("/trials/{trial_id}/grade")
def submit_grade(request: Request, trial_id: int, session: SessionDep, user: GraderUser,
                 form: PageForm):
    """Store your grade; the trial's resolved scores follow the resolution rule."""
    trial, ctx = _trial_and_context(request, session, checked_id(trial_id), user)
    values = _values(form, len(ctx.task.stages))
    errors = _missing(values, ctx)
    if not errors:
        try:
            grades.submit_grade(session, trial_id=trial.id, actor=user, data=GradeCreate(
                scores=_scores(values), notes=values["notes"]))
        except (ValidationError, AppError) as exc:
            errors = form_errors(exc)[0]
    if errors:
        return _page(request, ctx, trial, values=values, errors=errors, status_code=422)
    row = campaigns.campaign_row(session, campaign_id=trial.campaign_id, viewer=user,
                                 secret=secret(request))
    step = queue.next_step(session, viewer=user, secret=secret(request), rows=[row])
    more = step is not None and step.kind == "grade"
    return redirect(request, step.url if more else "/grade",
                    flash=f"Your grade of trial {trial.index} is saved."
                    + (" The next trial waiting for your grade is below." if more else ""))


@router.get("/adjudication")
def adjudication_queue(request: Request, session: SessionDep, user: ResearcherUser,
                       campaign_id: int | None = None):
    """Double-graded trials whose grades disagree, side by side, to record final scores."""
    return _queue(request, session, user, campaign_id)


@router.post("/trials/{trial_id}/adjudicate")
def adjudicate(request: Request, trial_id: int, session: SessionDep, user: ResearcherUser,
               form: PageForm):
    """Record a trial's final scores with the reason (kept in its history)."""
    trial = trials.get_trial(session, trial_id=checked_id(trial_id), viewer=user)
    task = get_task(session, slug=trial.task)
    reason = str(form.get("reason", "")).strip()
    try:
        scores = [StageScoreBase(score=_level(form.get(f"score_{i}")),
                                 intervention=bool(form.get(f"intervention_{i}")))
                  for i in range(1, len(task.stages) + 1)]
        grades.adjudicate(session, trial_id=trial.id, actor=user,
                          data=AdjudicationCreate(scores=scores, reason=reason))
    except (ValidationError, AppError) as exc:
        return _queue(request, session, user, None, errors=form_errors(exc)[0],
                      status_code=422)
    return redirect(request, "/adjudication",
                    flash=f"Trial {trial.index} adjudicated; its final scores enter the tables.")


# --- helpers ---------------------------------------------------------------------------------


def _trial_and_context(request: Request, session, trial_id: int, user):
    trial = trials.get_trial(session, trial_id=trial_id, viewer=user)
    ctx = grading.grading_context(session, campaign_id=trial.campaign_id, viewer=user,
                                  secret=secret(request), cache=cache(request))
    if trial.grades_per_trial < 2:
        raise InvalidData("this campaign asks for one grade per trial", code="single_grading")
    if not trial.scores_hidden and not sees_everything(user):
        raise Conflict(f"you graded trial {trial.index} already", code="already_graded")
    return trial, ctx


def _page(request: Request, ctx, trial, *, values: dict, errors: list[str] | None = None,
          status_code: int = 200):
    return render(request, "grading/grade.html", {
        "ctx": ctx, "c": ctx.campaign, "task": ctx.task, "values": values, "errors": errors or [],
        "mode": "grade", "trial": trial, "client_uuid": None, "saved_uuid": None,
        "action": f"/trials/{trial.id}/grade", "index": trial.index,
        "draft_key": f"vitaceval.draft.grade.{trial.id}",
    }, status_code=status_code)


def _queue(request: Request, session, user, campaign_id: int | None, *,
           errors: list[str] | None = None, status_code: int = 200):
    items = grades.adjudication_queue(session, viewer=user, campaign_id=campaign_id)
    stages = {i.task: [s.name for s in get_task(session, slug=i.task).stages] for i in items}
    return render(request, "grading/adjudication.html", {
        "items": items, "stages": stages, "films": _films(session, user, items, stages),
        "errors": errors or []}, status_code=status_code)


def _films(session, user, items, stages) -> dict[int, dict]:
    """Per queued trial with a video ``user`` may watch: the video and each grader's stage-end
    marks as a column (grade order first, then anyone else who marked), for playing side by side."""
    shas = videos.trial_videos(session, [i.grades.trial_id for i in items])
    out = {}
    for item in items:
        tid = item.grades.trial_id
        if tid not in shas:
            continue
        try:
            video = videos.get_video(session, sha256=shas[tid], viewer=user)
        except NotFound:  # the one home of who may watch says no: no player, no marks
            continue
        by: dict[str, dict[int, float]] = {g.grader: {} for g in item.grades.grades}
        for m in marks.stage_marks(session, trial_id=tid, viewer=user):
            by.setdefault(m.grader, {})[m.stage] = m.at_s
        names = stages[item.task]
        out[tid] = {"video": video, "columns": [
            {"grader": who, "marks": [(n, got.get(i)) for i, n in enumerate(names, 1)]}
            for who, got in by.items()]}
    return out


def _level(value) -> int:
    try:
        level = int(str(value))
    except (TypeError, ValueError):
        raise InvalidData("give every stage a final score 0–3") from None
    if not 0 <= level <= 3:
        raise InvalidData("give every stage a final score 0–3")
    return level
