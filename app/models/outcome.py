"""Outcome counts: how many live trials of a campaign had each distinct outcome.

An outcome is the trial's raw stage scores and intervention flags, written as
``"<score digits>/<intervention bits>"`` (``"32/01"``: stage 1 scored 3, stage 2 scored 2
with an intervention). Raw, not effective, scores are counted, so a rubric change (weights,
penalties, criteria) needs no rebuild: scoring derives effective scores from the counts.
"""

from __future__ import annotations

import sqlalchemy as sa
from sqlmodel import Field, SQLModel


class OutcomeCount(SQLModel, table=True):
    __tablename__ = "outcome_count"

    campaign_id: int = Field(foreign_key="campaign.id", primary_key=True)
    outcome: str = Field(primary_key=True, max_length=120)
    n: int = Field(ge=0)


class CampaignTally(SQLModel, table=True):
    """A campaign's trials as one cell tally (``scoring.CellTally``): stage score counts, the
    HNS histogram, success and intervention counts, under the task rubric named by
    ``fingerprint``. Kept in the transaction of every trial write, next to the outcome
    counts; a rubric change recomputes it from them. Derived data: rebuilt from the trials by
    ``vitaceval db check-counts --repair``."""

    __tablename__ = "campaign_tally"

    campaign_id: int = Field(foreign_key="campaign.id", primary_key=True)
    fingerprint: str = Field(max_length=64)
    n: int = Field(ge=0)
    tally: str = Field(sa_type=sa.Text)
