"""Benchmarks: a named set of task rubrics and the policies evaluated on them."""

from datetime import datetime

import sqlalchemy as sa
from sqlmodel import Field, SQLModel

from app.models._types import FreeText, Name, Slug, UTCDateTime, utcnow


class BenchmarkBase(SQLModel):
    name: Slug = Field(max_length=64, unique=True, index=True)
    title: Name = Field(max_length=200)
    source: FreeText = Field(default="", sa_type=sa.Text)


class Benchmark(BenchmarkBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    version: int = 1
    # Bumped by every write that can change a number of this benchmark (cache key).
    data_version: int = 0
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    updated_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    deleted_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class BenchmarkCreate(BenchmarkBase):
    pass


class BenchmarkUpdate(SQLModel):
    title: Name | None = Field(default=None, max_length=200)
    source: FreeText | None = None
    version: int | None = Field(default=None, ge=1, description="Optimistic concurrency.")


class BenchmarkPublic(BenchmarkBase):
    id: int
    version: int
    created_at: datetime
    updated_at: datetime
    deleted_at: datetime | None
