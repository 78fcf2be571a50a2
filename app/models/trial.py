"""Trials and their stage scores: what a grader saw, stage by stage."""

import uuid
from datetime import datetime
from typing import Annotated

import sqlalchemy as sa
from pydantic import Field as PField
from pydantic import model_validator
from sqlmodel import CheckConstraint, Field, SQLModel, UniqueConstraint

from app.models._types import MAX_ID, FreeText, Name, ShortText, UTCDateTime, WebLink, utcnow

Score = Annotated[int, PField(ge=0, le=3, strict=True, description="Raw score 0–3.")]


class StageScoreBase(SQLModel):
    score: Score = Field(ge=0, le=3)
    intervention: bool = Field(default=False, description="A human intervened in this stage.")
    rationale: FreeText = Field(default="", sa_type=sa.Text)


class StageScore(StageScoreBase, table=True):
    __tablename__ = "stage_score"
    __table_args__ = (
        UniqueConstraint("trial_id", "stage"),
        CheckConstraint("score >= 0 AND score <= 3", name="score_range"),
    )

    id: int | None = Field(default=None, primary_key=True)
    trial_id: int = Field(foreign_key="trial.id")  # indexed by the unique constraint
    stage: int  # 1-based position in the task's stage list


class StageScorePublic(StageScoreBase):
    stage: int


class TrialBase(SQLModel):
    grader: str = Field(default="", max_length=200)
    started_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    ended_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    initial_condition: FreeText = Field(default="", sa_type=sa.Text)
    block: int | None = Field(default=None, ge=1, le=MAX_ID,
                              description="The block of a matched design (a schedule's block).")
    station: str = Field(default="", max_length=200)
    video_url: str = Field(default="", max_length=2000)
    notes: FreeText = Field(default="", sa_type=sa.Text)


class Trial(TrialBase, table=True):
    __table_args__ = (UniqueConstraint("campaign_id", "index"),)

    id: int | None = Field(default=None, primary_key=True)
    campaign_id: int = Field(foreign_key="campaign.id")  # indexed by the unique constraint
    index: int  # 1-based within the campaign
    client_uuid: str | None = Field(default=None, max_length=36, unique=True)
    import_id: int | None = Field(default=None, foreign_key="import_batch.id", index=True)
    version: int = 1
    # NULL for an imported trial (its import batch names who imported it): a NULL key is
    # not checked, 100k checks fewer for a 100k-trial import on PostgreSQL
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    updated_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    deleted_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class TrialCreate(SQLModel):
    campaign_id: int = Field(ge=1, le=MAX_ID)
    index: int | None = Field(default=None, ge=1, le=MAX_ID,
                              description="Position in the campaign; the next free one if absent.")
    client_uuid: uuid.UUID | None = Field(
        default=None, description="Retry with the same UUID: you get the first trial back."
    )
    grader: Name | None = Field(default=None, max_length=200,
                                description="Defaults to the signed-in user.")
    started_at: datetime | None = None
    ended_at: datetime | None = None
    initial_condition: FreeText = ""
    block: int | None = Field(default=None, ge=1, le=MAX_ID,
                              description="The block of a matched design; set by the slot.")
    schedule_slot_id: int | None = Field(
        default=None, ge=1, le=MAX_ID,
        description="Record this trial for a schedule's slot: it takes the slot's block and "
                    "initial condition, and the slot is done.")
    off_schedule_reason: FreeText = Field(
        default="", description="While a schedule runs the campaign, a trial without a slot "
                                "needs this reason; it is kept in the trial's and the "
                                "schedule's history.")
    station: ShortText = Field(default="", max_length=200)
    video_url: WebLink = Field(default="", max_length=2000,
                               description="An http:// or https:// link to the trial's video.")
    notes: FreeText = ""
    scores: list[StageScoreBase] = Field(min_length=1, max_length=50,
                                         description="One entry per stage, in stage order.")

    @model_validator(mode="after")
    def _times(self) -> "TrialCreate":
        if self.started_at and self.ended_at and self.ended_at < self.started_at:
            raise ValueError("ended_at is before started_at")
        return self


class TrialUpdate(SQLModel):
    index: int | None = Field(default=None, ge=1, le=MAX_ID)
    grader: Name | None = Field(default=None, max_length=200)
    started_at: datetime | None = None
    ended_at: datetime | None = None
    initial_condition: FreeText | None = None
    block: int | None = Field(default=None, ge=1, le=MAX_ID)
    station: ShortText | None = Field(default=None, max_length=200)
    video_url: WebLink | None = Field(default=None, max_length=2000,
                                      description="An http:// or https:// link, or empty.")
    notes: FreeText | None = None
    scores: list[StageScoreBase] | None = Field(default=None, min_length=1, max_length=50)
    version: int | None = Field(default=None, ge=1, le=MAX_ID,
                                description="The version you edited (or send If-Match).")
    reason: FreeText = Field(default="", description="Why; kept in the history.")


class TrialPublic(TrialBase):
    id: int
    campaign_id: int
    index: int
    task: str
    policy: str | None = Field(description="Hidden (null) from graders in a blind campaign.")
    client_uuid: str | None
    scores: list[StageScorePublic] = Field(description=(
        "The scores that enter the tables; empty (scores_hidden) for a grader of a "
        "double-graded trial until they submitted their own grade."))
    scores_hidden: bool = False
    grades_per_trial: int = 1
    n_grades: int = Field(default=0, description="Grades submitted (double-graded campaigns).")
    version: int
    created_at: datetime
    updated_at: datetime
    deleted_at: datetime | None
