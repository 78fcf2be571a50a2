"""The append-only history (every change: old value, new value, who, when, why) and imports."""

from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlmodel import JSON, Field, SQLModel

from app.models._types import UTCDateTime, utcnow


class HistoryEntry(SQLModel, table=True):
    """One change to one thing. Rows are only ever inserted (the database refuses the rest)."""

    __tablename__ = "history"
    __table_args__ = (sa.Index("ix_history_entity", "entity", "entity_id"),)

    id: int | None = Field(default=None, primary_key=True)
    entity: str = Field(max_length=32)  # trial, stage_score, task, policy, campaign, ...
    entity_id: int
    trial_id: int | None = Field(default=None, foreign_key="trial.id", index=True)
    action: str = Field(max_length=16)  # update, delete, restore
    changes: dict[str, Any] = Field(default_factory=dict, sa_type=JSON)
    actor_id: int | None = Field(default=None, foreign_key="user_account.id")
    actor: str = Field(default="", max_length=64)
    reason: str = Field(default="", sa_type=sa.Text)
    changed_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class HistoryPublic(SQLModel):
    id: int | None
    entity: str
    entity_id: int
    action: str
    changes: dict[str, Any]
    actor: str
    reason: str
    changed_at: datetime


class ImportBatch(SQLModel, table=True):
    """One all-or-nothing import of trial rows."""

    __tablename__ = "import_batch"
    __table_args__ = (sa.Index("ix_import_batch_sha256", "benchmark_id", "sha256"),)  # retries

    id: int | None = Field(default=None, primary_key=True)
    benchmark_id: int = Field(foreign_key="benchmark.id")
    source: str = Field(default="", max_length=200)
    sha256: str = Field(max_length=64)
    n_trials: int = 0
    n_scores: int = 0
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    actor: str = Field(default="", max_length=64)
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
