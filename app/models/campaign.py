"""Campaigns: a planned series of trials of one policy (optionally one checkpoint) on one task."""

from datetime import datetime
from typing import Literal

import sqlalchemy as sa
from sqlmodel import Field, SQLModel

from app.models._types import MAX_ID, FreeText, Name, Slug, UTCDateTime, utcnow

CampaignStatus = Literal["open", "frozen"]


class CampaignBase(SQLModel):
    name: str = Field(default="", max_length=200)
    planned_trials: int = Field(default=10, ge=0, le=100_000)
    blind: bool = Field(default=False, description="Graders do not see which policy runs.")
    status: CampaignStatus = Field(default="open", sa_type=sa.String(16))
    notes: FreeText = Field(default="", sa_type=sa.Text)
    grades_per_trial: int = Field(default=1, ge=1, le=5, description=(
        "Independent grades each trial gets (2–5: double grading; graders do not see each "
        "other's scores until they submitted their own)."))
    adjudication_threshold: int = Field(default=1, ge=0, le=3, description=(
        "Grades that differ by more than this many points on a stage (or in any success "
        "criterion) go to the adjudication queue."))


class Campaign(CampaignBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    task_id: int = Field(foreign_key="task.id", index=True)
    policy_id: int = Field(foreign_key="policy.id", index=True)
    checkpoint_id: int | None = Field(default=None, foreign_key="checkpoint.id")
    version: int = 1
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    updated_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    deleted_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class CampaignCreate(CampaignBase):
    name: Name | None = Field(default=None, max_length=200)  # type: ignore[assignment]
    task: Slug = Field(max_length=64)
    policy: Name = Field(max_length=200)
    checkpoint_id: int | None = Field(default=None, ge=1, le=MAX_ID)
    status: Literal["open"] = "open"  # type: ignore[assignment]


class CampaignUpdate(SQLModel):
    name: Name | None = Field(default=None, max_length=200)
    planned_trials: int | None = Field(default=None, ge=0, le=100_000)
    blind: bool | None = None
    status: CampaignStatus | None = None
    notes: FreeText | None = None
    checkpoint_id: int | None = Field(default=None, ge=1, le=MAX_ID)
    grades_per_trial: int | None = Field(default=None, ge=1, le=5)
    adjudication_threshold: int | None = Field(default=None, ge=0, le=3)
    version: int | None = Field(default=None, ge=1, le=MAX_ID)
    reason: FreeText = ""


class CampaignPublic(CampaignBase):
    id: int
    task: str
    policy: str | None = Field(description="Null for graders and viewers while the campaign "
                                           "is blind and open.")
    code: str | None = Field(default=None, description="A blind campaign's code: graders see "
                                                       "'Policy {code}'.")
    checkpoint_id: int | None = Field(description="Null while the policy is hidden.")
    n_trials: int
    version: int
    created_at: datetime
    updated_at: datetime
    deleted_at: datetime | None
