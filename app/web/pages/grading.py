"""Grading at the robot: score the next trial of a campaign, and edit a past one with a reason."""

from __future__ import annotations

import uuid
from typing import Any

from fastapi import APIRouter, Request
from pydantic import ValidationError
from starlette.datastructures import FormData

from app.core.errors import AppError, InvalidData
from app.models import AdjudicationCreate, StageScoreBase, TrialCreate, TrialUpdate
from app.models._types import MAX_ID
from app.services import grades, grading, schedules, trials
from app.services.campaigns import sees_everything
from app.web.deps import GraderUser, PageForm, SessionDep
from app.web.pages._common import cache, checked_id, form_errors, secret
from app.web.pages._render import redirect, render
from app.web.pages._route import PageRoute

router = APIRouter(route_class=PageRoute, include_in_schema=False)
_DETAILS = ("initial_condition", "video_url", "notes", "station")


@router.get("/campaigns/{campaign_id}/grade")
def grade_form(request: Request, campaign_id: int, session: SessionDep, user: GraderUser,
               saved: int | None = None, slot: int | None = None):
    """The grading form for the next trial of a campaign (for a schedule's slot: ``slot``)."""
    ctx = grading.grading_context(session, campaign_id=checked_id(campaign_id), viewer=user,
                                  secret=secret(request), cache=cache(request),
                                  slot_id=None if slot is None else checked_id(slot))
    saved_uuid = _saved_uuid(session, saved, campaign_id, user)
    return _form_page(request, ctx, values={}, client_uuid=str(uuid.uuid4()),
                      saved_uuid=saved_uuid)


@router.post("/campaigns/{campaign_id}/trials")
def submit_trial(request: Request, campaign_id: int, session: SessionDep,
                       user: GraderUser, form: PageForm):
    """Store a graded trial (retrying with the same form is safe: the client UUID dedupes)."""
    campaign_id = checked_id(campaign_id)
    slot_id = _int(form.get("schedule_slot_id"))
    client_uuid = _uuid(form.get("client_uuid"))
    if slot_id is not None and client_uuid and trials.trial_by_uuid(session, client_uuid):
        slot_id = None  # a retry of a saved form: the slot is done, the UUID returns the trial
    ctx = grading.grading_context(session, campaign_id=campaign_id, viewer=user,
                                  secret=secret(request), slot_id=slot_id,
                                  cache=cache(request))
    values = _values(form, len(ctx.task.stages))
    values["off_schedule_reason"] = str(form.get("off_schedule_reason", "")).strip()
    errors = _missing(values, ctx)
    if ctx.driving is not None and not values["off_schedule_reason"]:
        errors.append(f"{ctx.driving.title} runs this campaign: grade its next slot, or say "
                      "why you record this trial outside the schedule.")
    if not errors:
        try:
            data = TrialCreate(campaign_id=campaign_id, client_uuid=client_uuid,
                               scores=_scores(values), schedule_slot_id=slot_id,
                               off_schedule_reason=values["off_schedule_reason"]
                               if ctx.driving is not None else "", **_details(values))
            trial, created = trials.create_trial(session, data=data, actor=user)
        except (ValidationError, AppError) as exc:
            errors = form_errors(exc)[0]
    if errors:
        return _form_page(request, ctx, values=values, client_uuid=client_uuid, errors=errors,
                          status_code=422)
    outcome = grading.trial_outcomes(session, task_slug=ctx.task.slug, items=[trial],
                                     viewer=user, cache=cache(request))[0]
    verb = "saved" if created else "was already saved"
    flash = f"Trial {trial.index} {verb}. {_summary(outcome)}"
    if ctx.slot is not None:
        return redirect(request, _after_slot(session, request, ctx.slot.schedule_id, user,
                                             trial.id), flash=flash)
    return redirect(request, f"/campaigns/{campaign_id}/grade?saved={trial.id}", flash=flash)


@router.get("/trials/{trial_id}/edit")
def edit_form(request: Request, trial_id: int, session: SessionDep, user: GraderUser):
    """A stored trial in the grading form, with its history; saving asks for a reason."""
    trial = trials.get_trial(session, trial_id=checked_id(trial_id), viewer=user)
    ctx = grading.grading_context(session, campaign_id=trial.campaign_id, viewer=user,
                                  secret=secret(request), cache=cache(request))
    return _edit_page(request, session, ctx, trial, values=_trial_values(trial))


@router.post("/trials/{trial_id}/edit")
def save_edit(request: Request, trial_id: int, session: SessionDep, user: GraderUser, form: PageForm):
    """Save an edit of a trial; the reason goes into its history."""
    trial = trials.get_trial(session, trial_id=checked_id(trial_id), viewer=user)
    ctx = grading.grading_context(session, campaign_id=trial.campaign_id, viewer=user,
                                  secret=secret(request), cache=cache(request))
    values = _values(form, len(ctx.task.stages))
    values["reason"] = str(form.get("reason", "")).strip()
    errors = _missing(values, ctx)
    if not values["reason"]:
        errors.append("Say why you change this trial: the reason is kept in its history.")
    if not errors:
        try:
            _save_edit(session, trial, values, _int(form.get("version")), user)
        except (ValidationError, AppError) as exc:
            errors = form_errors(exc)[0]
            if getattr(exc, "code", "") == "stale_version":
                errors = ["Someone changed this trial after you opened it. Your edit is "
                          "still in the form: compare it with the history below, then save "
                          "again."]
                trial = trials.get_trial(session, trial_id=trial.id, viewer=user)
    if errors:
        return _edit_page(request, session, ctx, trial, values=values, errors=errors,
                          status_code=409 if "after you opened" in errors[0] else 422)
    return redirect(request, f"/campaigns/{trial.campaign_id}",
                    flash=f"Trial {trial.index} updated; the change is in its history.")


# --- helpers ---------------------------------------------------------------------------------


def _save_edit(session, trial, values: dict, version: int | None, user) -> None:
    """Save an edit. A researcher's new scores of a double-graded trial are its final scores:
    an adjudication with the edit's reason (its details are saved first, so a stale version
    stops both); a grader's are refused in words."""
    scores = _scores(values)
    judged = (trial.grades_per_trial > 1 and sees_everything(user)
              and [(s.score, s.intervention) for s in scores]
              != [(s.score, s.intervention) for s in trial.scores])
    if judged and (trial.n_grades or 1) < 2:
        raise InvalidData(f"Trial {trial.index} has one grade so far: its scores follow the "
                          "grades, so wait for the other grader (or change the campaign to "
                          "one grade per trial).", code="one_grade")
    data = TrialUpdate(scores=None if judged else scores, version=version,
                       reason=values["reason"], **_details(values))
    if judged:
        AdjudicationCreate(scores=scores, reason=values["reason"])  # valid before any write
    trials.update_trial(session, trial_id=trial.id, data=data, if_match=None, actor=user)
    if judged:
        grades.adjudicate(session, trial_id=trial.id, actor=user,
                          data=AdjudicationCreate(scores=scores, reason=values["reason"]))




def _after_slot(session, request: Request, schedule_id: int, user, trial_id: int) -> str:
    """Where a trial recorded for a slot leads: the schedule's next slot, or the schedule."""
    view = schedules.schedule_view(session, schedule_id=schedule_id, viewer=user,
                                   secret=secret(request))
    nxt = view.next_slot
    if nxt is None:
        return f"/schedules/{schedule_id}"
    return f"/campaigns/{nxt.campaign_id}/grade?slot={nxt.id}&saved={trial_id}"


def _form_page(request: Request, ctx, *, values: dict, client_uuid: str | None,
               errors: list[str] | None = None, saved_uuid: str | None = None,
               status_code: int = 200):
    if ctx.slot is not None:
        values = {**values, "initial_condition": ctx.slot.initial_condition}
    draft = (f"vitaceval.draft.slot.{ctx.slot.id}" if ctx.slot is not None
             else f"vitaceval.draft.campaign.{ctx.campaign.id}")
    return render(request, "grading/grade.html", {
        "ctx": ctx, "c": ctx.campaign, "task": ctx.task, "values": values, "errors": errors or [],
        "client_uuid": client_uuid or str(uuid.uuid4()), "saved_uuid": saved_uuid,
        "mode": "new", "action": f"/campaigns/{ctx.campaign.id}/trials",
        "draft_key": draft, "index": ctx.next_index, "slot": ctx.slot,
    }, status_code=status_code)


def _edit_page(request: Request, session, ctx, trial, *, values: dict,
               errors: list[str] | None = None, status_code: int = 200):
    history = trials.trial_history(session, trial_id=trial.id, viewer=request.state.user)
    return render(request, "grading/grade.html", {
        "ctx": ctx, "c": ctx.campaign, "task": ctx.task, "values": values, "errors": errors or [],
        "mode": "edit", "trial": trial, "history": history, "client_uuid": None,
        "action": f"/trials/{trial.id}/edit", "index": trial.index,
        "draft_key": f"vitaceval.draft.trial.{trial.id}.v{trial.version}", "saved_uuid": None,
    }, status_code=status_code)


def _values(form: FormData, n_stages: int) -> dict[str, Any]:
    """What the form sent, kept as typed so a refused form comes back filled in."""
    values: dict[str, Any] = {"scores": {}, "interventions": set(), "rationales": {},
                              "invalid": {}}
    for i in range(1, n_stages + 1):
        raw = str(form.get(f"score_{i}", "")).strip()
        if raw in ("0", "1", "2", "3"):
            values["scores"][i] = int(raw)
        elif raw:
            values["invalid"][i] = raw[:20]
        if form.get(f"intervention_{i}"):
            values["interventions"].add(i)
        values["rationales"][i] = str(form.get(f"rationale_{i}", "")).strip()
    for key in _DETAILS:
        values[key] = str(form.get(key, "")).strip()
    return values


def _trial_values(trial) -> dict[str, Any]:
    return {
        "scores": {s.stage: s.score for s in trial.scores},
        "interventions": {s.stage for s in trial.scores if s.intervention},
        "rationales": {s.stage: s.rationale for s in trial.scores},
        **{key: getattr(trial, key) or "" for key in _DETAILS},
    }


def _missing(values: dict, ctx) -> list[str]:
    """A sentence for each stage whose score is out of range, and one for those without."""
    invalid = values.get("invalid", {})
    errors = [f"Stage {i} ({s.name}): the score must be 0–3, not “{invalid[i]}”."
              for i, s in enumerate(ctx.task.stages, 1) if i in invalid]
    missing = [f"{i} ({s.name})" for i, s in enumerate(ctx.task.stages, 1)
               if i not in values["scores"] and i not in invalid]
    if missing:
        errors.append(f"Score every stage before saving: stage {', '.join(missing)} "
                      f"{'has' if len(missing) == 1 else 'have'} no score yet.")
    return errors


def _scores(values: dict) -> list[StageScoreBase]:
    return [StageScoreBase(score=values["scores"][i], intervention=i in values["interventions"],
                           rationale=values["rationales"].get(i, ""))
            for i in sorted(values["scores"])]


def _details(values: dict) -> dict[str, str]:
    return {key: values[key] for key in _DETAILS}


def _summary(outcome) -> str:
    if outcome.hns is None:
        return "Its numbers are shown once the blind campaign is frozen."
    marks = " · ".join(f"{name} {'✓' if ok else '✗'}" for name, ok in outcome.criteria.items())
    return f"HNS {outcome.hns:.2f} · {marks}"


def _saved_uuid(session, saved: int | None, campaign_id: int, user) -> str | None:
    """The client UUID of the trial just saved, so the page clears that draft only."""
    if saved is None or not 1 <= saved <= MAX_ID:
        return None
    try:
        trial = trials.get_trial(session, trial_id=saved, viewer=user)
    except AppError:
        return None
    return trial.client_uuid if trial.campaign_id == campaign_id else None


def _uuid(value: Any) -> str | None:
    try:
        return str(uuid.UUID(str(value)))
    except (ValueError, TypeError):
        return None


def _int(value: Any) -> int | None:
    try:
        number = int(str(value))
    except (ValueError, TypeError):
        return None
    return number if 1 <= number <= MAX_ID else None
