"""Schedules: a randomised, counterbalanced running order of trials of several campaigns
(one per policy compared) on one task, block by block on the same initial condition."""

from datetime import datetime
from typing import Literal

import sqlalchemy as sa
from pydantic import Field as PField
from sqlmodel import JSON, Field, SQLModel, UniqueConstraint

from app.models._types import MAX_ID, FreeText, Name, ShortText, Slug, UTCDateTime, utcnow

SlotStatus = Literal["pending", "done", "skipped", "rerun"]


class Schedule(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    task_id: int = Field(foreign_key="task.id", index=True)
    name: str = Field(default="", max_length=200)
    notes: str = Field(default="", sa_type=sa.Text)
    seed: int
    n_blocks: int
    draw: bool = Field(default=False, description="Conditions drawn from a declared set.")
    initial_conditions: list[str] = Field(default_factory=list, sa_type=JSON)
    counterbalancing: str = Field(default="", sa_type=sa.Text)
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class ScheduleSlot(SQLModel, table=True):
    __tablename__ = "schedule_slot"
    __table_args__ = (UniqueConstraint("schedule_id", "block", "position", "attempt"),)

    id: int | None = Field(default=None, primary_key=True)
    schedule_id: int = Field(foreign_key="schedule.id")  # indexed by the unique constraint
    block: int  # numbered across the task's schedules, so blocks never collide
    position: int  # 1-based order within the block
    attempt: int = 1  # a re-run of a slot is the next attempt
    campaign_id: int = Field(foreign_key="campaign.id", index=True)
    initial_condition: str = Field(default="", sa_type=sa.Text)
    status: str = Field(default="pending", sa_type=sa.String(16))
    trial_id: int | None = Field(default=None, foreign_key="trial.id")
    reason: str = Field(default="", sa_type=sa.Text)
    changed_by: str = Field(default="", max_length=64)
    changed_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    station: str | None = Field(default=None, max_length=64, index=True,
                                description="The robot station this slot is assigned to.")


class ScheduleCreate(SQLModel):
    task: Slug = Field(max_length=64)
    campaign_ids: list[int] = PField(min_length=2, max_length=26,
                                     description="One open campaign per policy compared.")
    n_blocks: int = Field(ge=1, le=1000)
    initial_conditions: list[ShortText] = PField(
        min_length=1, max_length=1000,
        description="One per block, in order; or, with draw, the declared set to draw from.")
    draw: bool = False
    seed: int | None = Field(default=None, ge=0, le=MAX_ID,
                             description="Drawn at random (and stored) when absent.")
    name: Name | None = Field(default=None, max_length=200)
    notes: FreeText = ""


class SlotDeviation(SQLModel):
    reason: FreeText = Field(description="Why; kept in the schedule's history.")


class SlotPublic(SQLModel):
    id: int
    block: int
    position: int
    attempt: int
    campaign_id: int
    policy: str | None = Field(description="Null while the campaign is blind and open.")
    code: str | None
    label: str = Field(description="What the operator reads: the policy, or 'Policy K'.")
    initial_condition: str
    status: SlotStatus
    trial_id: int | None
    reason: str
    changed_by: str
    changed_at: datetime | None


class SchedulePublic(SQLModel):
    id: int
    task: str
    name: str
    notes: str
    seed: int
    n_blocks: int
    draw: bool
    initial_conditions: list[str]
    counterbalancing: str
    campaign_ids: list[int]
    slots: list[SlotPublic]
    next_slot: SlotPublic | None
    created_at: datetime
    block_graders: dict[int, list[str]] = Field(default_factory=dict, description=(
        "Who runs each taken block: the first grader to record, skip or re-run one of its "
        "slots; only they or a researcher skip or re-run its slots. A block nobody has "
        "taken is missing."))
