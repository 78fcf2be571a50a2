"""Snapshots: a named set of campaigns frozen for a paper, their trials and rubric copied in.

A snapshot is written once and never changed: ``trials_csv`` is the tidy trial CSV of its
campaigns exactly as the export gave it (every column), ``rubric_json`` the benchmark
document of its tasks as scoring read it, ``data_hash`` the sha256 of the CSV's UTF-8 bytes.
"""

from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlmodel import JSON, Field, SQLModel

from app.models._types import FreeText, Id, Name, UTCDateTime, utcnow


class Snapshot(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    name: str = Field(max_length=200)
    notes: str = Field(default="", sa_type=sa.Text)
    benchmark_id: int = Field(foreign_key="benchmark.id", index=True)
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    created_by: str = Field(default="", max_length=64)
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    n_trials: int = 0
    data_hash: str = Field(max_length=64)
    task_fingerprints: dict[str, Any] = Field(default_factory=dict, sa_type=JSON)
    software: str = Field(default="", max_length=64)
    trials_csv: str = Field(sa_type=sa.Text)
    rubric_json: str = Field(sa_type=sa.Text)
    trials_json: str = Field(sa_type=sa.Text)  # [{id, campaign_id, index, version, ...}]
    campaigns_json: str = Field(sa_type=sa.Text)  # the campaigns as they were frozen


class SnapshotCampaign(SQLModel, table=True):
    """Which campaigns a snapshot froze (a campaign may be in several)."""

    __tablename__ = "snapshot_campaign"

    snapshot_id: int = Field(foreign_key="snapshot.id", primary_key=True)
    campaign_id: int = Field(foreign_key="campaign.id", primary_key=True, index=True)


class SnapshotCreate(SQLModel):
    name: Name = Field(max_length=200)
    notes: FreeText = ""
    campaign_ids: list[Id] = Field(min_length=1, max_length=1000)


class SnapshotCampaignPublic(SQLModel):
    id: int
    name: str
    task: str
    policy: str
    blind: bool
    n_trials: int


class SnapshotPublic(SQLModel):
    id: int
    name: str
    notes: str
    benchmark: str
    created_by: str
    created_at: datetime
    n_trials: int
    data_hash: str = Field(description="sha256 of the frozen trial CSV "
                                       "(GET /snapshots/{id}/trials.csv gives those bytes).")
    rubric_fingerprint: str = Field(description="The combined fingerprint of its tasks' rubrics.")
    task_fingerprints: dict[str, str]
    software: str
    campaigns: list[SnapshotCampaignPublic]
