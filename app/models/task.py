"""Tasks and their rubric: ordered stages (weight, level texts), success criteria, penalties."""

from datetime import datetime
from typing import Annotated, Literal

import sqlalchemy as sa
from pydantic import Field as PField
from pydantic import field_validator
from sqlmodel import JSON, Field, SQLModel, UniqueConstraint

from app.models._types import MAX_ID, FreeText, Name, Slug, UTCDateTime, check_name, utcnow

Horizon = Literal["short", "long"]
MAX_STAGES = 50


class StageBase(SQLModel):
    name: Name = Field(max_length=200)
    weight: Annotated[float, PField(allow_inf_nan=False)] = Field(gt=0, le=1e6)
    levels: list[str] = Field(sa_type=JSON, min_length=4, max_length=4,
                              description="What scores 0, 1, 2 and 3 mean.")

    @field_validator("levels")
    @classmethod
    def _levels(cls, value: list[str]) -> list[str]:
        for level in value:
            check_name(level)
            if not level.strip() or len(level) > 500:
                raise ValueError("each level needs a description of 1–500 characters")
        return value


class Stage(StageBase, table=True):
    __table_args__ = (UniqueConstraint("task_id", "position"),)

    id: int | None = Field(default=None, primary_key=True)
    task_id: int = Field(foreign_key="task.id", index=True)
    position: int  # 1-based
    deleted_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class CriterionBase(SQLModel):
    name: Slug = Field(max_length=64)
    min_scores: list[int] = Field(sa_type=JSON, max_length=MAX_STAGES,
                                  description="Minimum effective score per stage.")
    no_intervention: bool = False
    description: FreeText = Field(default="", sa_type=sa.Text)


class Criterion(CriterionBase, table=True):
    __table_args__ = (UniqueConstraint("task_id", "name"),)

    id: int | None = Field(default=None, primary_key=True)
    task_id: int = Field(foreign_key="task.id", index=True)
    position: int
    deleted_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class CriterionIn(CriterionBase):
    min_scores: list[int] | int = Field(  # type: ignore[assignment]
        description="One integer for every stage, or one per stage."
    )


class PenaltyBase(SQLModel):
    stage: int = Field(ge=1, le=MAX_STAGES)
    deduct: int = Field(default=1, ge=1, le=3)
    trigger: Literal["intervention"] = Field(default="intervention", sa_type=sa.String(32))
    description: FreeText = Field(default="", sa_type=sa.Text)


class Penalty(PenaltyBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    task_id: int = Field(foreign_key="task.id", index=True)
    position: int
    deleted_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class TaskBase(SQLModel):
    slug: Slug = Field(max_length=64, unique=True, index=True)
    name: Name = Field(max_length=200)
    horizon: Horizon = Field(default="short", sa_type=sa.String(8))
    description: FreeText = Field(default="", sa_type=sa.Text)


class Task(TaskBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    benchmark_id: int = Field(foreign_key="benchmark.id", index=True)
    supersedes_id: int | None = Field(default=None, foreign_key="task.id")
    version: int = 1
    # Bumped by every write that can change this task's numbers (its leaderboard's cache key).
    data_version: int = 0
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    updated_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    deleted_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class TaskCreate(TaskBase):
    benchmark: Slug = Field(max_length=64)
    stages: list[StageBase] = Field(min_length=1, max_length=MAX_STAGES)
    criteria: list[CriterionIn] = Field(min_length=1, max_length=20)
    penalties: list[PenaltyBase] = Field(default_factory=list, max_length=MAX_STAGES)
    supersedes: Slug | None = Field(
        default=None, description="Slug of the task this one is a new version of."
    )


class TaskUpdate(SQLModel):
    name: Name | None = Field(default=None, max_length=200)
    horizon: Horizon | None = None
    description: FreeText | None = None
    stages: list[StageBase] | None = Field(default=None, min_length=1, max_length=MAX_STAGES)
    criteria: list[CriterionIn] | None = Field(default=None, min_length=1, max_length=20)
    penalties: list[PenaltyBase] | None = Field(default=None, max_length=MAX_STAGES)
    version: int | None = Field(default=None, ge=1, le=MAX_ID,
                                description="The version you edited (or send If-Match).")
    reason: FreeText = Field(default="", description="Why; kept in the history.")


class StagePublic(StageBase):
    position: int


class CriterionPublic(CriterionBase):
    pass


class TaskPublic(TaskBase):
    id: int
    benchmark: str
    supersedes: str | None
    version: int
    fingerprint: str = Field(description="sha256 of everything that changes a number.")
    stages: list[StagePublic]
    criteria: list[CriterionPublic]
    penalties: list[PenaltyBase]
    created_at: datetime
    updated_at: datetime
    deleted_at: datetime | None
