"""Arenas: pairwise A/B evaluations of a pool of policies on rubric and open tasks.

An arena hands the operator a draw (two pool members as "A" and "B", and which runs first);
the operator runs both back to back from one initial condition and records the pair: both
trials (rubric stage scores or a 0–100 progress score each) and the preference, in one
transaction. A draw never recorded stores no pair.
"""

from datetime import datetime
from typing import Literal

import sqlalchemy as sa
from pydantic import Field as PField
from pydantic import model_validator
from sqlmodel import JSON, Field, SQLModel, UniqueConstraint

from app.models._types import MAX_ID, FreeText, Name, ShortText, Slug, UTCDateTime, utcnow

Preference = Literal["A", "B", "tie"]
Side = Literal["A", "B"]
Selection = Literal["balanced", "uncertain"]


class Arena(SQLModel, table=True):
    id: int | None = Field(default=None, primary_key=True)
    name: str = Field(max_length=200)
    notes: str = Field(default="", sa_type=sa.Text)
    benchmark_id: int | None = Field(default=None, foreign_key="benchmark.id")
    seed: int
    selection: str = Field(default="balanced", sa_type=sa.String(16))
    revealed_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    data_version: int = 0  # bumped by every pair written: keys the cached fit
    version: int = 1
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class ArenaPolicy(SQLModel, table=True):
    """A pool member: a policy, optionally one of its checkpoints."""

    __tablename__ = "arena_policy"
    __table_args__ = (UniqueConstraint("arena_id", "position"),)

    id: int | None = Field(default=None, primary_key=True)
    arena_id: int = Field(foreign_key="arena.id")
    position: int
    policy_id: int = Field(foreign_key="policy.id")
    checkpoint_id: int | None = Field(default=None, foreign_key="checkpoint.id")
    label: str = Field(max_length=200)


class ArenaTask(SQLModel, table=True):
    """A task of the arena: a rubric task of the benchmark, or an open task named in a sentence."""

    __tablename__ = "arena_task"
    __table_args__ = (UniqueConstraint("arena_id", "label"),)

    id: int | None = Field(default=None, primary_key=True)
    arena_id: int = Field(foreign_key="arena.id", index=True)
    task_id: int | None = Field(default=None, foreign_key="task.id")
    label: str = Field(max_length=2000)


class ArenaDraw(SQLModel, table=True):
    """The pair handed to an operator; ``pair_id`` is set once it is recorded."""

    __tablename__ = "arena_draw"

    id: int | None = Field(default=None, primary_key=True)
    arena_id: int = Field(foreign_key="arena.id", index=True)
    policy_a_id: int = Field(foreign_key="arena_policy.id")
    policy_b_id: int = Field(foreign_key="arena_policy.id")
    drawn_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    drawn_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    pair_id: int | None = Field(default=None, foreign_key="arena_pair.id")


class ArenaPair(SQLModel, table=True):
    """One recorded A/B pair. A ran first unless ``first`` says B."""

    __tablename__ = "arena_pair"

    id: int | None = Field(default=None, primary_key=True)
    arena_id: int = Field(foreign_key="arena.id", index=True)
    arena_task_id: int = Field(foreign_key="arena_task.id")
    policy_a_id: int = Field(foreign_key="arena_policy.id")
    policy_b_id: int = Field(foreign_key="arena_policy.id")
    first: str = Field(default="A", sa_type=sa.String(1))
    preference: str = Field(sa_type=sa.String(3))
    reason: str = Field(default="", sa_type=sa.Text)
    initial_condition: str = Field(default="", sa_type=sa.Text)
    station: str = Field(default="", max_length=200)
    site: str = Field(default="", max_length=200)
    grader_id: int | None = Field(default=None, foreign_key="user_account.id")
    grader: str = Field(default="", max_length=64)
    version: int = 1
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class ArenaTrial(SQLModel, table=True):
    """One side of a pair: rubric stage scores (0–3) or a progress score (0–100)."""

    __tablename__ = "arena_trial"
    __table_args__ = (UniqueConstraint("pair_id", "side"),)

    id: int | None = Field(default=None, primary_key=True)
    pair_id: int = Field(foreign_key="arena_pair.id")
    side: str = Field(sa_type=sa.String(1))
    progress: float | None = None
    scores: list[int] | None = Field(default=None, sa_type=JSON)
    hns: float | None = None


# --- API schemas -------------------------------------------------------------------------------


class ArenaCreate(SQLModel):
    name: Name = Field(max_length=200)
    benchmark: Slug | None = Field(default=None, description="Whose rubric tasks and policies are used.")
    policies: list[Name] = PField(default_factory=list, max_length=100, description="Policy names of the pool.")
    checkpoints: list[int] = PField(default_factory=list, max_length=100,
                                    description="Checkpoint ids of the pool (each a member of its own).")
    tasks: list[Slug] = PField(default_factory=list, max_length=200, description="Rubric task slugs.")
    open_tasks: list[ShortText] = PField(default_factory=list, max_length=1000,
                                         description="Open tasks, each named in a sentence.")
    selection: Selection = "balanced"
    seed: int | None = Field(default=None, ge=0, le=MAX_ID, description="Drawn (and stored) when absent.")
    notes: FreeText = ""


class TrialIn(SQLModel):
    scores: list[int] | None = PField(default=None, max_length=50, description="Rubric stage scores 0–3.")
    progress: float | None = Field(default=None, ge=0, le=100, description="Progress 0–100 on an open task.")

    @model_validator(mode="after")
    def _one_kind(self) -> "TrialIn":
        if (self.scores is None) == (self.progress is None):
            raise ValueError("give either 'scores' (a rubric task) or 'progress' (an open task)")
        return self


class PairCreate(SQLModel):
    draw_id: int = Field(ge=1, le=MAX_ID, description="The draw that handed out A and B.")
    task: ShortText = Field(description="A rubric task slug of the arena, or an open task sentence.")
    a: TrialIn
    b: TrialIn
    preference: Preference
    first: Side = Field(default="A", description="Which ran first (A, as handed out, unless told).")
    reason: FreeText = ""
    initial_condition: ShortText = ""
    station: ShortText = ""
    site: ShortText = Field(default="", description=(
        "Left empty, the recorder's site (or their station's); only researchers outside every site name one."))


class PairUpdate(SQLModel):
    version: int = Field(ge=1)
    reason_for_change: FreeText = Field(min_length=1, description="Why; kept in the history.")
    preference: Preference | None = None
    reason: FreeText | None = None
    a: TrialIn | None = None
    b: TrialIn | None = None


class DrawPublic(SQLModel):
    id: int
    arena_id: int
    first: Side = "A"
    a: str = Field(description="'A', or the policy once the arena is revealed (or for researchers).")
    b: str


class PairPublic(SQLModel):
    id: int
    arena_id: int
    task: str
    a: str
    b: str
    first: Side
    preference: Preference
    reason: str
    initial_condition: str
    station: str
    site: str
    grader: str
    trials: dict[str, dict]
    version: int
    created_at: datetime


class ArenaPublic(SQLModel):
    id: int
    name: str
    notes: str
    revealed: bool
    selection: str
    seed: int | None
    policies: list[str] | None = Field(description="Null while the arena is blind to you.")
    checkpoint_ids: list[int | None] | None = Field(
        default=None, description="Each member's checkpoint (null: the policy itself); null while blind.")
    n_policies: int
    tasks: list[str]
    n_pairs: int
    created_at: datetime
    version: int
