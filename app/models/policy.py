"""Policies under evaluation and their checkpoints (metadata; files come later)."""

from datetime import datetime
from typing import Any, Literal

import sqlalchemy as sa
from sqlmodel import JSON, Field, SQLModel, UniqueConstraint

from app.models._types import (
    MAX_ID,
    Factors,
    FreeText,
    Name,
    ShortText,
    Slug,
    UTCDateTime,
    utcnow,
)

PolicyRole = Literal["baseline", "ours", "ablation"]


class PolicyBase(SQLModel):
    name: Name = Field(max_length=200)
    family: str = Field(default="", max_length=200)
    role: PolicyRole = Field(default="baseline", sa_type=sa.String(16))
    uses_touch: bool = False
    description: FreeText = Field(default="", sa_type=sa.Text)
    factors: Factors = Field(default_factory=dict, sa_type=JSON)


class Policy(PolicyBase, table=True):
    __table_args__ = (UniqueConstraint("benchmark_id", "name"),)

    id: int | None = Field(default=None, primary_key=True)
    benchmark_id: int = Field(foreign_key="benchmark.id", index=True)
    ablation_of_id: int | None = Field(default=None, foreign_key="policy.id")
    version: int = 1
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    updated_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    deleted_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class PolicyCreate(PolicyBase):
    benchmark: Slug = Field(max_length=64)
    family: Name | None = Field(default=None, max_length=200)  # type: ignore[assignment]
    ablation_of: Name | None = Field(default=None, max_length=200,
                                     description="Name of the policy this one ablates.")


class PolicyUpdate(SQLModel):
    name: Name | None = Field(default=None, max_length=200)
    family: Name | None = Field(default=None, max_length=200)
    role: PolicyRole | None = None
    uses_touch: bool | None = None
    description: FreeText | None = None
    factors: Factors | None = None
    ablation_of: Name | None = Field(default=None, max_length=200)
    version: int | None = Field(default=None, ge=1, le=MAX_ID)
    reason: FreeText = ""


class PolicyPublic(PolicyBase):
    id: int
    benchmark: str
    ablation_of: str | None
    version: int
    created_at: datetime
    updated_at: datetime
    deleted_at: datetime | None


class CheckpointBase(SQLModel):
    name: Name = Field(max_length=200)
    uri: ShortText = Field(default="", max_length=2000)
    sha256: str = Field(default="", max_length=64, regex=r"^([0-9a-f]{64})?$")
    step: int | None = Field(default=None, ge=0, le=MAX_ID)
    attributes: dict[str, Any] = Field(default_factory=dict, sa_type=JSON,
                                       description="Free-form metadata (config, epoch, …).")
    notes: FreeText = Field(default="", sa_type=sa.Text)


class Checkpoint(CheckpointBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    policy_id: int = Field(foreign_key="policy.id", index=True)
    version: int = 1
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    updated_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    deleted_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class CheckpointCreate(CheckpointBase):
    policy_id: int = Field(ge=1, le=MAX_ID)


class CheckpointUpdate(SQLModel):
    name: Name | None = Field(default=None, max_length=200)
    uri: ShortText | None = Field(default=None, max_length=2000)
    sha256: str | None = Field(default=None, max_length=64, regex=r"^([0-9a-f]{64})?$")
    step: int | None = Field(default=None, ge=0, le=MAX_ID)
    attributes: dict[str, Any] | None = None
    notes: FreeText | None = None
    version: int | None = Field(default=None, ge=1, le=MAX_ID)


class CheckpointPublic(CheckpointBase):
    id: int
    policy_id: int
    version: int
    created_at: datetime
    updated_at: datetime
    deleted_at: datetime | None
