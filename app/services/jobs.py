"""Durable offline jobs: enqueue, claim, report progress, finish, cancel, recover.

A job's life: queued → running (one worker holds it, heartbeating) → succeeded | failed |
cancelled. A running job whose worker falls silent for ``job_stale_after_s`` (a crash or a
restart) is queued again, up to ``max_attempts`` tries; then it fails with that reason.
Claiming is one conditional UPDATE, so two workers never run the same job.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import timedelta
from typing import Any

from sqlalchemy import update
from sqlmodel import Session, select

from app.core.errors import Conflict, InvalidData, NotFound
from app.core.settings import Settings
from app.models import EvaluationCreate, Job, JobPublic, User
from app.models._types import utcnow
from app.models.evaluation import FINISHED
from app.services._base import commit, unit_of_work
from app.services.registry import apply_inspection, artifact, get_dataset


@unit_of_work
def enqueue_evaluation(session: Session, *, settings: Settings, data: EvaluationCreate,
                       actor: User | None) -> JobPublic:
    """Queue an offline evaluation of a registered checkpoint on a registered dataset."""
    art = artifact(session, checkpoint_id=data.checkpoint_id)
    dataset = get_dataset(session, dataset_id=data.dataset_id)
    if art.inspection == "failed":
        raise InvalidData(f"checkpoint {data.checkpoint_id} could not be loaded: "
                          f"{art.inspection_error}", code="bad_checkpoint")
    if data.episodes is not None:
        unknown = sorted(set(data.episodes) - set(dataset.episodes))
        if unknown:
            raise InvalidData(f"dataset {dataset.name!r} has no episode(s) "
                              f"{', '.join(map(str, unknown[:10]))}", code="unknown_episodes")
    spec = {"kind": "evaluate", "checkpoint": art.path, "dataset": dataset.path,
            "episodes": data.episodes, "allow_training_episodes": data.allow_training_episodes,
            "device": data.device, "files": art.files, "roots": [str(r) for r in settings.allowed_roots()]}
    job = Job(kind="evaluate", spec=spec, checkpoint_id=data.checkpoint_id,
              dataset_id=data.dataset_id, backend=settings.job_backend,
              wants_gpu=wants_gpu(art.io_spec, art.provenance, data.device), timeout_s=data.timeout_s,
              created_by_id=actor.id if actor else None)
    session.add(job)
    commit(session)
    return public(job)


def wants_gpu(io_spec: dict, provenance: dict, device: str = "auto") -> bool:
    """Whether a job asks for a GPU: its device is CUDA, or (auto) the checkpoint's spec says so
    or it was trained on CUDA. A CPU or MPS device asks for none."""
    if device != "auto":
        return device.startswith("cuda")
    if io_spec.get("wants_gpu") is not None:
        return bool(io_spec["wants_gpu"])
    return str(provenance.get("device", "")).startswith("cuda")


def get_job(session: Session, *, job_id: int) -> Job:
    """One job."""
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"no evaluation job with id {job_id}")
    return job


def list_jobs(session: Session, *, checkpoint_id: int | None = None, kind: str | None = None,
              status: str | None = None, limit: int = 100) -> list[JobPublic]:
    """Jobs, newest first, filtered by checkpoint, kind and status."""
    stmt = select(Job)
    if checkpoint_id is not None:
        stmt = stmt.where(Job.checkpoint_id == checkpoint_id)
    if kind is not None:
        stmt = stmt.where(Job.kind == kind)
    if status is not None:
        stmt = stmt.where(Job.status == status)
    rows = session.exec(stmt.order_by(Job.id.desc()).limit(limit)).all()
    return [public(j) for j in rows]


@unit_of_work
def cancel_job(session: Session, *, job_id: int) -> JobPublic:
    """Cancel a queued job at once; ask a running one's worker to stop it."""
    job = get_job(session, job_id=job_id)
    if job.status in FINISHED:
        raise Conflict(f"job {job_id} already {job.status}")
    if job.status == "queued":
        job.status, job.finished_at = "cancelled", utcnow()
    job.cancel_requested = True
    session.add(job)
    commit(session)
    return public(job)


def claim_next(session: Session, *, worker: str, backend: str | None = None) -> Job | None:
    """Take the oldest queued job for this worker, atomically; None when there is none."""
    for _ in range(5):
        stmt = select(Job.id).where(Job.status == "queued").order_by(Job.id)
        if backend is not None:
            stmt = stmt.where(Job.backend.in_([backend, "any"]) | (Job.kind == "inspect"))
        job_id = session.exec(stmt.limit(1)).first()
        if job_id is None:
            return None
        now = utcnow()
        won = session.execute(
            update(Job).where(Job.id == job_id, Job.status == "queued")
            .values(status="running", worker=worker, started_at=now, heartbeat_at=now,
                    attempts=Job.attempts + 1, progress=0.0)
        ).rowcount
        commit(session)
        if won:
            return session.get(Job, job_id, populate_existing=True)
    return None


def heartbeat(session: Session, *, job_id: int, worker: str, progress: float | None = None) -> bool:
    """Record that the worker is alive (and how far it got); False if it should stop."""
    values: dict[str, Any] = {"heartbeat_at": utcnow()}
    if progress is not None:
        values["progress"] = max(0.0, min(1.0, float(progress)))
    session.execute(update(Job).where(Job.id == job_id, Job.worker == worker,
                                      Job.status == "running").values(**values))
    commit(session)
    job = session.get(Job, job_id, populate_existing=True)
    return job is not None and job.status == "running" and not job.cancel_requested


def finish(session: Session, *, job_id: int, worker: str, result: dict | None = None,
           error: str = "", cancelled: bool = False) -> None:
    """Close a job the worker holds: succeeded with a result, failed with an error, or cancelled."""
    job = session.get(Job, job_id, populate_existing=True)
    if job is None or job.status != "running" or job.worker != worker:
        return  # requeued or cancelled meanwhile: another worker owns the outcome
    job.status = "cancelled" if cancelled else ("failed" if error else "succeeded")
    job.result = result if not error else None
    job.error = error
    job.progress = 1.0 if job.status == "succeeded" else job.progress
    job.finished_at = utcnow()
    session.add(job)
    if job.kind == "inspect" and job.checkpoint_id is not None and not cancelled:
        apply_inspection(session, checkpoint_id=job.checkpoint_id, result=result, error=error)
    commit(session)


def requeue_stale(session: Session, *, settings: Settings,
                  dead_local_worker: Callable[[str], bool] = lambda _w: False) -> int:
    """Queue again running jobs whose worker went silent or is known dead (a restart).

    A job out of attempts fails instead, saying why. Returns how many jobs were touched.
    """
    cutoff = utcnow() - timedelta(seconds=settings.job_stale_after_s)
    stmt = select(Job).where(Job.status == "running")
    touched = 0
    for job in session.exec(stmt).all():
        silent = job.heartbeat_at is None or job.heartbeat_at < cutoff
        if not (silent or dead_local_worker(job.worker)):
            continue
        if job.attempts >= job.max_attempts:
            job.status, job.finished_at = "failed", utcnow()
            job.error = (f"the worker running this job stopped {job.attempts} times "
                         "(crash or restart); giving up")
            if job.kind == "inspect" and job.checkpoint_id is not None:
                apply_inspection(session, checkpoint_id=job.checkpoint_id, result=None,
                                 error=job.error)
        else:
            job.status, job.worker, job.progress = "queued", "", 0.0
        session.add(job)
        touched += 1
    if touched:
        commit(session)
    return touched


def public(job: Job) -> JobPublic:
    """The API view of a job."""
    return JobPublic.model_validate(job, from_attributes=True)
