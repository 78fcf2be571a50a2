"""Double grading: each grader's independent grade of a trial, and a researcher's adjudication.

A trial of a campaign that asks for k ≥ 2 grades keeps every grade here; the trial's own
stage scores hold the resolved scores (``scoring.RESOLUTION_RULE``) that enter the tables.
"""

from datetime import datetime

import sqlalchemy as sa
from sqlmodel import JSON, CheckConstraint, Field, SQLModel, UniqueConstraint

from app.models._types import FreeText, Name, UTCDateTime, utcnow
from app.models.trial import StageScoreBase, StageScorePublic


class TrialGrade(SQLModel, table=True):
    """One grader's grade of one trial (number 1 is the first submitted)."""

    __tablename__ = "trial_grade"
    __table_args__ = (UniqueConstraint("trial_id", "number"),
                      UniqueConstraint("trial_id", "grader"))

    id: int | None = Field(default=None, primary_key=True)
    trial_id: int = Field(foreign_key="trial.id")  # indexed by the unique constraints
    number: int
    grader: str = Field(max_length=200)
    grader_id: int | None = Field(default=None, foreign_key="user_account.id")
    notes: str = Field(default="", sa_type=sa.Text)
    submitted_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class TrialGradeScore(StageScoreBase, table=True):
    """One stage of one grade."""

    __tablename__ = "trial_grade_score"
    __table_args__ = (
        UniqueConstraint("grade_id", "stage"),
        CheckConstraint("score >= 0 AND score <= 3", name="grade_score_range"),
    )

    id: int | None = Field(default=None, primary_key=True)
    grade_id: int = Field(foreign_key="trial_grade.id")
    stage: int


class Adjudication(SQLModel, table=True):
    """A researcher's final scores of a trial whose grades disagreed, with the reason."""

    __tablename__ = "adjudication"

    id: int | None = Field(default=None, primary_key=True)
    trial_id: int = Field(foreign_key="trial.id", unique=True)
    scores: list = Field(default_factory=list, sa_type=JSON)  # [[score, intervention], …]
    reason: str = Field(default="", sa_type=sa.Text)
    actor: str = Field(default="", max_length=64)
    actor_id: int | None = Field(default=None, foreign_key="user_account.id")
    decided_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class GradeCreate(SQLModel):
    scores: list[StageScoreBase] = Field(min_length=1, max_length=50,
                                         description="One entry per stage, in stage order.")
    notes: FreeText = ""
    grader: Name | None = Field(default=None, max_length=200,
                                description="Defaults to the signed-in user.")


class GradePublic(SQLModel):
    number: int
    grader: str
    notes: str
    submitted_at: datetime
    scores: list[StageScorePublic]


class AdjudicationCreate(SQLModel):
    scores: list[StageScoreBase] = Field(min_length=1, max_length=50,
                                         description="The final score of every stage.")
    reason: FreeText = Field(description="Why these scores; kept in the trial's history.")


class AdjudicationPublic(SQLModel):
    scores: list[StageScorePublic]
    reason: str
    actor: str
    decided_at: datetime


class TrialGrades(SQLModel):
    trial_id: int
    campaign_id: int
    index: int
    video_url: str
    grades_per_trial: int
    grades: list[GradePublic]
    resolved: list[StageScorePublic] = Field(description="The scores that enter the tables.")
    adjudication: AdjudicationPublic | None
    disagreements: list[str] = Field(description="Why the grades need adjudication (empty: "
                                                 "they agree within the campaign's threshold).")
    needs_adjudication: bool
    rule: str
