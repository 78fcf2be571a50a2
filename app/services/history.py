"""Reading the append-only history."""

from __future__ import annotations

from sqlmodel import Session, select

from app.models import HistoryEntry, HistoryPublic


def entity_history(session: Session, *, entity: str, entity_id: int,
                   limit: int = 1000) -> list[HistoryPublic]:
    """Changes recorded for one thing (a task's rubric, a policy, …), oldest first."""
    rows = session.exec(select(HistoryEntry).where(
        HistoryEntry.entity == entity, HistoryEntry.entity_id == entity_id)
        .order_by(HistoryEntry.id).limit(limit)).all()
    return [HistoryPublic.model_validate(r, from_attributes=True) for r in rows]
