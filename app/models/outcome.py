"""Outcome counts: how many live trials of a campaign had each distinct outcome.

An outcome is the trial's raw stage scores and intervention flags, written as
``"<score digits>/<intervention bits>"`` (``"32/01"``: stage 1 scored 3, stage 2 scored 2
with an intervention). Raw, not effective, scores are counted, so a rubric change (weights,
penalties, criteria) needs no rebuild: scoring derives effective scores from the counts.
"""

from __future__ import annotations

from sqlmodel import Field, SQLModel


class OutcomeCount(SQLModel, table=True):
    __tablename__ = "outcome_count"

    campaign_id: int = Field(foreign_key="campaign.id", primary_key=True)
    outcome: str = Field(primary_key=True, max_length=120)
    n: int = Field(ge=0)
