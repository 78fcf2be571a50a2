"""Checkpoints and offline evaluation: the registry, datasets, a checkpoint's page, jobs.

Uploads, registrations, alias edits and evaluations go through the same services as the API
(``registry``, ``jobs``); a refused form comes back in the page with the reason.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from pydantic import ValidationError
from sqlmodel import Session
from starlette.datastructures import UploadFile

from app.core.errors import AppError, InvalidData
from app.models import CheckpointRegister, DatasetRegister, EvaluationCreate, User
from app.services import checkpoints, jobs, offline_agreement, policies, registry, results
from app.web import charts
from app.web.deps import PageForm, Reader, ResearcherUser, SessionDep
from app.web.pages._common import cache, checked_id, form_error, form_values, secret
from app.web.pages._common import figure as page_figure
from app.web.pages._render import redirect, render
from app.web.pages._route import PageRoute

router = APIRouter(route_class=PageRoute, include_in_schema=False)
_CHUNK = 1024 * 1024
MAX_EPISODES = 100_000


@router.get("/checkpoints")
def checkpoint_list(request: Request, session: SessionDep, user: Reader):
    """Registered checkpoints per policy: aliases, format, inspection, size, sha256."""
    return render(request, "checkpoints/list.html",
                  {"groups": checkpoints.checkpoint_groups(session)})


@router.get("/checkpoints/new")
def new_checkpoint(request: Request, session: SessionDep, user: ResearcherUser):
    """The upload form and the register-by-path form."""
    return _new_form(request, session, values={})


@router.post("/checkpoints/upload")
def upload(request: Request, session: SessionDep, user: ResearcherUser, form: PageForm):
    """Stream the chosen files into the store (the API's service) and open the new checkpoint."""
    values = form_values(form, "policy_id", "name", "task", "aliases")
    files = [f for f in form.getlist("files") if isinstance(f, UploadFile) and f.filename]
    try:
        if not files:
            raise InvalidData("choose a checkpoint file (or the native folder's files) to upload")
        policy, benchmark = _policy(session, values["policy_id"])
        row = registry.store_upload(
            session, settings=request.app.state.settings,
            files=[(f.filename or "", _chunks(f)) for f in files], policy=policy,
            benchmark=benchmark, name=values["name"] or _weights_name(files),
            task=values["task"] or None,
            aliases=_aliases(values["aliases"]), actor=user)
    except AppError as exc:
        return _new_form(request, session, values=values, upload_error=exc.message,
                         status_code=exc.status_code)
    return redirect(request, f"/checkpoints/{row.checkpoint_id}",
                    flash=f"Checkpoint “{row.name}” stored ({row.sha256[:12]}); a worker "
                          "inspects it next.")


@router.post("/checkpoints/register")
def register(request: Request, session: SessionDep, user: ResearcherUser, form: PageForm):
    """Register a checkpoint already on shared storage, by its absolute path."""
    values = form_values(form, "policy_id", "name", "task", "aliases", "path", "notes")
    try:
        policy, benchmark = _policy(session, values["policy_id"])
        data = CheckpointRegister(policy=policy, benchmark=benchmark, path=values["path"],
                                  name=values["name"] or None, task=values["task"] or None,
                                  aliases=_aliases(values["aliases"]), notes=values["notes"])
        row = registry.register_path(session, settings=request.app.state.settings, data=data,
                                     actor=user)
    except (AppError, ValidationError) as exc:
        message, status = form_error(exc)
        return _new_form(request, session, values=values, register_error=message,
                         status_code=status)
    return redirect(request, f"/checkpoints/{row.checkpoint_id}",
                    flash=f"Checkpoint “{row.name}” registered; a worker inspects it next.")


@router.get("/checkpoints/{checkpoint_id}")
def checkpoint_page(request: Request, checkpoint_id: int, session: SessionDep, user: Reader,
                    job: Annotated[int | None, Query(ge=1)] = None,
                    episode: Annotated[int | None, Query(ge=0)] = None):
    """Metadata, real-robot results, offline evaluations and their traces, together."""
    return _detail(request, session, user, checked_id(checkpoint_id), job=job, episode=episode)


@router.post("/checkpoints/{checkpoint_id}/aliases")
def set_aliases(request: Request, checkpoint_id: int, session: SessionDep,
                      user: ResearcherUser, form: PageForm):
    """Replace the checkpoint's aliases ("paper", "best")."""
    raw = str(form.get("aliases", ""))
    try:
        registry.set_aliases(session, checkpoint_id=checked_id(checkpoint_id),
                             aliases=_aliases(raw), actor=user)
    except AppError as exc:
        return _detail(request, session, user, checkpoint_id, alias_error=exc.message,
                       values={"aliases": raw}, status_code=exc.status_code)
    return redirect(request, f"/checkpoints/{checkpoint_id}", flash="Aliases saved.")


@router.post("/checkpoints/{checkpoint_id}/evaluations")
def launch_evaluation(request: Request, checkpoint_id: int, session: SessionDep,
                            user: ResearcherUser, form: PageForm):
    """Queue an offline evaluation on a dataset; the page follows its progress."""
    values = form_values(form, "dataset_id", "episodes", "device")
    values["allow_training_episodes"] = bool(form.get("allow_training_episodes"))
    try:
        data = EvaluationCreate(checkpoint_id=checked_id(checkpoint_id),
                                dataset_id=_int(values["dataset_id"], "dataset") or 0,
                                episodes=_episodes(values["episodes"]),
                                allow_training_episodes=values["allow_training_episodes"],
                                device=values["device"] or "auto")
        checkpoints.refuse_training_episodes(session, data=data)
        job = jobs.enqueue_evaluation(session, settings=request.app.state.settings, data=data,
                                      actor=user)
    except (AppError, ValidationError) as exc:
        message, status = form_error(exc)
        return _detail(request, session, user, checkpoint_id, eval_error=message,
                       values=values, status_code=status)
    return redirect(request, f"/checkpoints/{checkpoint_id}#evaluations",
                    flash=f"Evaluation {job.id} queued; its progress shows below.")


@router.post("/evaluations/{job_id}/cancel")
def cancel(request: Request, job_id: int, session: SessionDep, user: ResearcherUser):
    """Cancel a queued or running evaluation."""
    job = jobs.get_job(session, job_id=checked_id(job_id))
    back = f"/checkpoints/{job.checkpoint_id}#evaluations"
    try:
        jobs.cancel_job(session, job_id=job.id)
    except AppError as exc:
        return redirect(request, back, flash=exc.message, kind="error")
    return redirect(request, back, flash=f"Evaluation {job.id}: cancel requested.")


@router.get("/datasets")
def dataset_list(request: Request, session: SessionDep, user: Reader):
    """Held-out datasets and, for researchers, the form to register one."""
    return _datasets(request, session, values={})


@router.get("/datasets/{dataset_id}")
def dataset_page(request: Request, dataset_id: int, session: SessionDep, user: Reader):
    """One dataset: format, episodes, features and their storage, as inspected on registration."""
    row = registry.get_dataset(session, dataset_id=checked_id(dataset_id))
    return render(request, "checkpoints/dataset.html", {"dataset": row})


@router.post("/datasets")
def register_dataset(request: Request, session: SessionDep, user: ResearcherUser, form: PageForm):
    """Register a dataset folder (LeRobot v3 or ACT hdf5) under a storage root."""
    values = form_values(form, "path", "name")
    try:
        data = DatasetRegister(path=values["path"], name=values["name"] or None)
        row = registry.register_dataset(session, settings=request.app.state.settings,
                                        data=data, actor=user)
    except (AppError, ValidationError) as exc:
        message, status = form_error(exc)
        return _datasets(request, session, values=values, error=message, status_code=status)
    return redirect(request, "/datasets",
                    flash=f"Dataset “{row.name}” registered: {len(row.episodes)} episodes.")


# --- views -------------------------------------------------------------------------------


def _detail(request: Request, session: Session, user: User | None, checkpoint_id: int, *,
            job: int | None = None, episode: int | None = None, values: dict | None = None,
            status_code: int = 200, **errors: str):
    ckpt = registry.get_checkpoint_file(session, checkpoint_id=checkpoint_id)
    job_rows = jobs.list_jobs(session, checkpoint_id=checkpoint_id, kind="evaluate")
    chosen = next((j for j in job_rows if j.id == job and j.result), None) \
        or checkpoints.latest_report(job_rows)
    datasets = registry.list_datasets(session)
    view = _report_view(request, chosen, episode)
    linked = checkpoints.linked_results(session, checkpoint_id=checkpoint_id, viewer=user,
                                        secret=secret(request), cache=cache(request))
    agreements = offline_agreement.task_agreements(session, checkpoint_id=checkpoint_id, viewer=user,
                                                   secret=secret(request), cache=cache(request),
                                                   linked={checkpoint_id: linked})
    for a in agreements:
        if a.with_hns.spearman is not None:
            view.setdefault("figures", {})[f"agreement-{a.task}"] = page_figure(
                request, charts.agreement_chart, a.points, x_title=offline_agreement.OFFLINE_LABEL,
                title=f"{a.task_name}: offline vs robot")
    return render(request, "checkpoints/detail.html", {
        "ck": ckpt, "jobs": job_rows, "datasets": datasets,
        "dataset_names": {d.id: d.name for d in datasets},
        "linked": linked,
        **view, "agreements": agreements, "values": values or {},
        "budget_ms": checkpoints.LATENCY_BUDGET_MS, **errors,
    }, status_code=status_code)


def _report_view(request: Request, job, episode: int | None) -> dict[str, Any]:
    """The chosen report's metric pairs, verdict, latency and trace charts' JSON."""
    if job is None:
        return {"report_job": None}
    report = job.result
    pairs = checkpoints.metric_pairs(report)
    trace = checkpoints.trace_of(report, episode)
    figures = {}
    if trace is not None:
        ep = trace["episode"]
        if trace.get("tactile"):
            figures["tactile"] = page_figure(
                request, charts.trace_chart, charts.trace_frame(trace, "tactile"),
                y_title="tactile signal", title=f"Episode {ep}: recorded vs predicted next touch")
        figures["action"] = page_figure(
            request, charts.trace_chart, charts.trace_frame(trace, "action"),
            y_title="action (joint units)",
            title=f"Episode {ep}: recorded vs predicted action (first chunk step)")
    return {"report_job": job, "report": report, "pairs": pairs,
            "verdict": checkpoints.verdict(pairs), "trace": trace, "figures": figures,
            "trace_episodes": [t["episode"] for t in report.get("traces") or []]}


def _new_form(request: Request, session: Session, *, values: dict, status_code: int = 200,
              **errors: str):
    return render(request, "checkpoints/new.html", {
        "values": values, "policies": policies.policy_choices(session),
        "tasks": results.task_rows(session, viewer=request.state.user),
        "roots": [str(r) for r in request.app.state.settings.allowed_roots()],
        "max_bytes": request.app.state.settings.max_checkpoint_bytes, **errors,
    }, status_code=status_code)


def _datasets(request: Request, session: Session, *, values: dict, error: str | None = None,
              status_code: int = 200):
    return render(request, "checkpoints/datasets.html", {
        "datasets": registry.list_datasets(session), "values": values, "error": error,
        "roots": [str(r) for r in request.app.state.settings.allowed_roots()],
    }, status_code=status_code)


# --- form helpers --------------------------------------------------------------------------


def _chunks(upload: UploadFile) -> Iterator[bytes]:
    """The parsed upload's bytes (already spooled by the form parser), read in a worker thread."""
    upload.file.seek(0)
    while chunk := upload.file.read(_CHUNK):
        yield chunk


def _weights_name(files: list[UploadFile]) -> str:
    """The default name of an upload: its weights file's, not a config's."""
    names = [f.filename or "" for f in files]
    return next((n for n in names if not n.lower().endswith((".json", ".pkl"))), names[0])


def _policy(session: Session, policy_id: str) -> tuple[str, str]:
    """(policy name, benchmark name) of the policy chosen in a form."""
    pid = _int(policy_id, "policy")
    for p in policies.policy_choices(session):
        if p["id"] == pid:
            return p["name"], p["benchmark"]
    raise InvalidData("choose the policy this checkpoint belongs to")


def _aliases(raw: str) -> list[str]:
    names = sorted({a.strip() for a in raw.replace(";", ",").split(",") if a.strip()})
    if len(names) > 20:
        raise InvalidData("at most 20 aliases")
    return names


def _episodes(raw: str) -> list[int] | None:
    """"3, 5, 8-10" as [3, 5, 8, 9, 10]; empty means the episodes it did not train on."""
    if not raw.strip():
        return None
    out: list[int] = []
    for part in raw.replace(" ", "").split(","):
        if not part:
            continue
        low, _, high = part.partition("-")
        a, b = _int(low, "episode"), _int(high or low, "episode")
        if a is None or b is None or a < 0 or b < a or len(out) + b - a >= MAX_EPISODES:
            raise InvalidData(f"episodes: '{part[:20]}' is not an episode or a range like 3-7")
        out.extend(range(a, b + 1))
    return sorted(set(out))


def _int(value: str, what: str) -> int | None:
    value = (value or "").strip()
    if not value:
        return None
    try:
        return int(value)
    except ValueError:
        raise InvalidData(f"{what} must be a whole number, not '{value[:20]}'") from None
