"""Checkpoint files in the registry, held-out datasets, and durable offline-evaluation jobs."""

from datetime import datetime
from typing import Annotated, Any, Literal

import sqlalchemy as sa
from pydantic import StringConstraints
from sqlmodel import JSON, Field, SQLModel

from app.models._types import MAX_ID, FreeText, Name, ShortText, Slug, UTCDateTime, utcnow

JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]
JobKind = Literal["evaluate", "inspect"]
FINISHED: tuple[str, ...] = ("succeeded", "failed", "cancelled")
DEVICE_PATTERN = r"^(auto|cpu|mps|cuda(:[0-9]{1,3})?)$"


class CheckpointArtifact(SQLModel, table=True):
    """The stored files of one checkpoint: where they are, their hash, what inspection found."""

    __tablename__ = "checkpoint_artifact"

    checkpoint_id: int = Field(foreign_key="checkpoint.id", primary_key=True)
    path: str = Field(max_length=2000, description="Directory or file the loader opens.")
    stored: bool = Field(description="True: in the content-addressed store; False: registered path.")
    sha256: str = Field(max_length=64, index=True)
    size_bytes: int = Field(default=0, sa_type=sa.BigInteger)
    files: dict[str, Any] = Field(default_factory=dict, sa_type=JSON)  # name -> sha256
    source_format: str = Field(default="", max_length=64)
    io_spec: dict[str, Any] = Field(default_factory=dict, sa_type=JSON)
    provenance: dict[str, Any] = Field(default_factory=dict, sa_type=JSON)
    aliases: list[str] = Field(default_factory=list, sa_type=JSON)
    task_slug: str | None = Field(default=None, max_length=64)
    inspection: str = Field(default="pending", max_length=16)  # pending | ok | failed
    inspection_error: str = Field(default="", sa_type=sa.Text)
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    inspected_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class CheckpointFilePublic(SQLModel):
    checkpoint_id: int
    policy: str
    name: str
    path: str
    stored: bool
    sha256: str
    size_bytes: int
    files: dict[str, Any]
    source_format: str
    io_spec: dict[str, Any]
    provenance: dict[str, Any]
    aliases: list[str]
    task: str | None
    inspection: str
    inspection_error: str
    created_at: datetime


class CheckpointRegister(SQLModel):
    """Register a checkpoint already on shared storage (under an allowed root)."""

    policy: Name = Field(max_length=200)
    benchmark: Slug = Field(default="vitacformer", max_length=64)
    name: Name | None = Field(default=None, max_length=200)
    path: ShortText = Field(max_length=2000)
    task: Slug | None = Field(default=None, max_length=64)
    aliases: list[Name] = Field(default_factory=list, max_length=20)
    notes: FreeText = ""


class AliasUpdate(SQLModel):
    aliases: list[Name] = Field(max_length=20)


class Dataset(SQLModel, table=True):
    """A held-out dataset on disk: its format, episodes and content hash."""

    id: int | None = Field(default=None, primary_key=True)
    name: str = Field(max_length=200, unique=True)
    path: str = Field(max_length=2000)
    format: str = Field(max_length=32)
    episodes: list[int] = Field(default_factory=list, sa_type=JSON)
    lengths: dict[str, int] = Field(default_factory=dict, sa_type=JSON)
    content_hash: str = Field(max_length=64)
    details: dict[str, Any] = Field(default_factory=dict, sa_type=JSON)
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class DatasetRegister(SQLModel):
    name: Name | None = Field(default=None, max_length=200)
    path: ShortText = Field(max_length=2000)


class DatasetPublic(SQLModel):
    id: int
    name: str
    path: str
    format: str
    episodes: list[int]
    lengths: dict[str, int]
    content_hash: str
    details: dict[str, Any]
    created_at: datetime


class Job(SQLModel, table=True):
    """A durable unit of offline work; workers claim queued jobs and report progress."""

    id: int | None = Field(default=None, primary_key=True)
    kind: str = Field(max_length=16)
    status: str = Field(default="queued", max_length=16, index=True)
    progress: float = 0.0
    spec: dict[str, Any] = Field(default_factory=dict, sa_type=JSON)
    result: dict[str, Any] | None = Field(default=None, sa_type=JSON)
    error: str = Field(default="", sa_type=sa.Text)
    backend: str = Field(default="local", max_length=16)
    wants_gpu: bool = False
    attempts: int = 0
    max_attempts: int = 3
    timeout_s: int = 3600
    worker: str = Field(default="", max_length=200)
    cancel_requested: bool = False
    checkpoint_id: int | None = Field(default=None, foreign_key="checkpoint.id", index=True)
    dataset_id: int | None = Field(default=None, foreign_key="dataset.id")
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    started_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    heartbeat_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    finished_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class EvaluationCreate(SQLModel):
    checkpoint_id: int = Field(ge=1, le=MAX_ID)
    dataset_id: int = Field(ge=1, le=MAX_ID)
    episodes: list[int] | None = Field(default=None, max_length=100_000)
    allow_training_episodes: bool = False
    timeout_s: int = Field(default=3600, ge=5, le=7 * 24 * 3600)
    # The runner's rule (app/envs/runner/devices.py) decides on the node; this only spells it.
    device: Annotated[str, StringConstraints(pattern=DEVICE_PATTERN, max_length=8)] = Field(
        default="auto", description="auto (CUDA where the job runs has a GPU, else the CPU), cpu, "
                                    "cuda, cuda:N or mps; a device the node lacks fails the job")


class JobPublic(SQLModel):
    id: int
    kind: str
    status: str
    progress: float
    checkpoint_id: int | None
    dataset_id: int | None
    spec: dict[str, Any]
    result: dict[str, Any] | None
    error: str
    backend: str
    attempts: int
    worker: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
