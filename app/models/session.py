"""Signed-in browser sessions, kept on the server so that they can be ended."""

from datetime import datetime

from sqlmodel import Field, SQLModel

from app.models._types import UTCDateTime, utcnow


class UserSession(SQLModel, table=True):
    """One browser sign-in. The cookie carries a random key; only its sha256 is stored."""

    __tablename__ = "user_session"

    id: int | None = Field(default=None, primary_key=True)
    key_hash: str = Field(max_length=64, unique=True)
    user_id: int = Field(foreign_key="user_account.id", index=True)
    csrf: str = Field(max_length=64)
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    last_seen_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    ended_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    ended_why: str = Field(default="", max_length=64)


class UserSessionPublic(SQLModel):
    id: int
    username: str
    created_at: datetime
    last_seen_at: datetime
    ended_at: datetime | None
    ended_why: str
