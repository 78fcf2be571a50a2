"""Campaigns: a planned series of trials of one policy on one task; open or frozen."""

from __future__ import annotations

from sqlalchemy import func
from sqlmodel import Session, select

from app.errors import InvalidData, NotFound
from app.models import (
    Campaign,
    CampaignCreate,
    CampaignPublic,
    CampaignUpdate,
    Checkpoint,
    Policy,
    Role,
    Task,
    Trial,
    User,
)
from app.models._types import utcnow
from app.services._base import apply_changes, check_version, commit, lock_benchmark, record
from app.services.policies import get_checkpoint, policy_by_name
from app.services.tasks import get_task_row


def sees_policy(viewer: User | None, campaign: Campaign) -> bool:
    """Blind campaigns hide the policy from everyone below researcher."""
    if not campaign.blind:
        return True
    return viewer is not None and Role(viewer.role).rank >= Role.researcher.rank


def create_campaign(session: Session, *, data: CampaignCreate, actor: User | None) -> Campaign:
    """A new open campaign of ``data.policy`` on ``data.task``."""
    task = get_task_row(session, slug=data.task)
    policy = policy_by_name(session, benchmark_id=task.benchmark_id, name=data.policy)
    _check_checkpoint(session, data.checkpoint_id, policy)
    row = Campaign(
        name=data.name or f"{policy.name} on {task.name}", planned_trials=data.planned_trials,
        blind=data.blind, status="open", notes=data.notes, task_id=task.id,
        policy_id=policy.id, checkpoint_id=data.checkpoint_id,
        created_by_id=actor.id if actor else None,
    )
    session.add(row)
    session.flush()
    record(session, entity="campaign", entity_id=row.id, action="create", actor=actor,
           changes={"task": task.slug, "policy_id": policy.id, "blind": row.blind})
    commit(session)
    session.refresh(row)
    return row


def get_campaign(session: Session, *, campaign_id: int) -> Campaign:
    """The (not deleted) campaign with this id."""
    row = session.get(Campaign, campaign_id)
    if row is None or row.deleted_at is not None:
        raise NotFound(f"no campaign with id {campaign_id}")
    return row


def list_campaigns(
    session: Session, *, task: str | None = None, policy_id: int | None = None,
    status: str | None = None, offset: int = 0, limit: int = 100,
) -> tuple[list[Campaign], int]:
    """Campaigns, filtered, in creation order."""
    stmt = select(Campaign).where(Campaign.deleted_at.is_(None))
    if task:
        stmt = stmt.where(Campaign.task_id == get_task_row(session, slug=task).id)
    if policy_id is not None:
        stmt = stmt.where(Campaign.policy_id == policy_id)
    if status:
        stmt = stmt.where(Campaign.status == status)
    total = session.exec(select(func.count()).select_from(stmt.subquery())).one()
    rows = session.exec(stmt.order_by(Campaign.id).offset(offset).limit(limit)).all()
    return list(rows), int(total)


def update_campaign(
    session: Session, *, campaign_id: int, data: CampaignUpdate, if_match: int | None,
    actor: User | None,
) -> Campaign:
    """Edit a campaign; freezing it (status 'frozen') stops new trials and edits."""
    row = get_campaign(session, campaign_id=campaign_id)
    check_version(row, data.version if data.version is not None else if_match, what="campaign")
    fields = data.model_dump(exclude_unset=True, exclude={"version", "reason"},
                             exclude_none=True)
    if "checkpoint_id" in fields:
        _check_checkpoint(session, fields["checkpoint_id"], session.get(Policy, row.policy_id))
    changes = apply_changes(row, fields)
    if changes:
        row.version += 1
        row.updated_at = utcnow()
        record(session, entity="campaign", entity_id=row.id, action="update", changes=changes,
               actor=actor, reason=data.reason)
    commit(session)
    session.refresh(row)
    return row


def delete_campaign(session: Session, *, campaign_id: int, actor: User | None,
                    reason: str = "") -> None:
    """Soft-delete a campaign: its trials leave every table; nothing is lost."""
    row = get_campaign(session, campaign_id=campaign_id)
    lock_benchmark(session, session.get(Task, row.task_id).benchmark_id, task_ids=[row.task_id])
    row.deleted_at = utcnow()
    record(session, entity="campaign", entity_id=row.id, action="delete", changes={},
           actor=actor, reason=reason)
    commit(session)


def campaign_public(session: Session, row: Campaign, *, viewer: User | None) -> CampaignPublic:
    """The API view of a campaign (policy hidden from graders when blind)."""
    task = session.get(Task, row.task_id)
    policy = session.get(Policy, row.policy_id)
    n = session.exec(select(func.count(Trial.id)).where(
        Trial.campaign_id == row.id, Trial.deleted_at.is_(None))).one()
    return CampaignPublic(
        id=row.id, name=row.name, planned_trials=row.planned_trials, blind=row.blind,
        status=row.status, notes=row.notes, task=task.slug,
        policy=policy.name if sees_policy(viewer, row) else None,
        checkpoint_id=row.checkpoint_id, n_trials=int(n), version=row.version,
        created_at=row.created_at, updated_at=row.updated_at, deleted_at=row.deleted_at,
    )


def _check_checkpoint(session: Session, checkpoint_id: int | None, policy: Policy) -> None:
    if checkpoint_id is None:
        return
    ckpt: Checkpoint = get_checkpoint(session, checkpoint_id=checkpoint_id)
    if ckpt.policy_id != policy.id:
        raise InvalidData(f"checkpoint {checkpoint_id} belongs to another policy, "
                          f"not '{policy.name}'")
