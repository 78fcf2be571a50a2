"""Sites: the labs that write to one vitaceval. A user or a station belongs to at most one site;
a researcher shares one site's raw arena pairs with another, in one arena or in all of them."""

from datetime import datetime
from typing import Annotated

from pydantic import StringConstraints
from sqlmodel import CheckConstraint, Field, SQLModel, UniqueConstraint

from app.models._types import MAX_ID, FreeText, UTCDateTime, utcnow

SITE_PATTERN = r"^[a-z0-9][a-z0-9._-]{0,63}$"
SiteName = Annotated[str, StringConstraints(pattern=SITE_PATTERN)]
StationLabel = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")]


class SiteMember(SQLModel, table=True):
    """One member of a site: a user (``user_id``) or a robot station (``station``, the name its
    station tokens carry)."""

    __tablename__ = "site_member"
    __table_args__ = (CheckConstraint("(user_id IS NULL) <> (station IS NULL)", name="ck_site_member_one"),)

    id: int | None = Field(default=None, primary_key=True)
    site: str = Field(max_length=64, index=True)
    user_id: int | None = Field(default=None, foreign_key="user_account.id", unique=True)
    station: str | None = Field(default=None, max_length=64, unique=True)
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class SiteShare(SQLModel, table=True):
    """``site``'s raw pairs shown to ``with_site``: in one arena, or in every arena (``arena_id`` null)."""

    __tablename__ = "site_share"
    __table_args__ = (UniqueConstraint("site", "with_site", "scope"),)

    id: int | None = Field(default=None, primary_key=True)
    site: str = Field(max_length=64)
    with_site: str = Field(max_length=64, index=True)
    arena_id: int | None = Field(default=None, foreign_key="arena.id")
    scope: int = 0  # the arena id, or 0 for every arena: NULLs would not be unique
    created_by_id: int | None = Field(default=None, foreign_key="user_account.id")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


# --- API schemas -------------------------------------------------------------------------------


class MemberCreate(SQLModel):
    site: SiteName = Field(description="The site (lowercase letters, digits, . _ -).")
    username: str | None = Field(default=None, max_length=64, description="A user who joins the site.")
    station: StationLabel | None = Field(default=None, description="A robot station (its tokens) that joins it.")


class MemberPublic(SQLModel):
    id: int
    site: str
    username: str | None
    station: str | None
    created_at: datetime


class ShareCreate(SQLModel):
    site: SiteName = Field(description="Whose raw pairs are shared.")
    with_site: SiteName = Field(description="The site that may read them.")
    arena_id: int | None = Field(default=None, ge=1, le=MAX_ID, description="One arena; every arena when absent.")
    reason: FreeText = Field(default="", max_length=2000)


class SharePublic(SQLModel):
    id: int
    site: str
    with_site: str
    arena_id: int | None
    created_at: datetime


class SitePublic(SQLModel):
    name: str
    users: list[str]
    stations: list[str]
    pairs: int
    shared_with: list[SharePublic]
