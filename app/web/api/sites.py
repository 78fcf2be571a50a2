"""Sites: which users and robot stations belong to which lab, and whose raw arena pairs a
researcher shared with whom (researchers only; the rule itself: ``app.services.site_sight``)."""

from typing import Annotated

from fastapi import APIRouter, Query, status

from app.models import MemberCreate, MemberPublic, ShareCreate, SharePublic, SitePublic
from app.services import sites
from app.web.api._common import IdPath
from app.web.deps import ResearcherUser, SessionDep

router = APIRouter(prefix="/sites", tags=["sites"])


@router.get("", response_model=list[SitePublic])
def list_sites(session: SessionDep, user: ResearcherUser):
    """Every site: its users, stations, pairs and shares."""
    return sites.sites(session)


@router.get("/members", response_model=list[MemberPublic])
def list_members(session: SessionDep, user: ResearcherUser):
    """Every membership, by site."""
    return sites.members(session)


@router.post("/members", response_model=MemberPublic, status_code=status.HTTP_201_CREATED)
def add_member(data: MemberCreate, session: SessionDep, user: ResearcherUser):
    """Put a user or a station in a site (it leaves the site it was in; both in the history)."""
    member = sites.add_member(session, data=data, actor=user)
    return next(m for m in sites.members(session) if m["id"] == member.id)


@router.delete("/members/{member_id}", status_code=status.HTTP_204_NO_CONTENT)
def remove_member(member_id: IdPath, session: SessionDep, user: ResearcherUser) -> None:
    """Take a user or a station out of its site."""
    sites.remove_member(session, member_id=member_id, actor=user)


@router.get("/shares", response_model=list[SharePublic])
def list_shares(session: SessionDep, user: ResearcherUser):
    """Every share, oldest first."""
    return sites.shares(session)


@router.post("/shares", response_model=SharePublic, status_code=status.HTTP_201_CREATED)
def share(data: ShareCreate, session: SessionDep, user: ResearcherUser):
    """Show one site's raw pairs to another site, in one arena or in every arena."""
    return sites.share(session, data=data, actor=user)


@router.delete("/shares/{share_id}", status_code=status.HTTP_204_NO_CONTENT)
def unshare(share_id: IdPath, session: SessionDep, user: ResearcherUser,
            reason: Annotated[str, Query(max_length=2000)] = "") -> None:
    """End a share (the history keeps it, with the reason)."""
    sites.unshare(session, share_id=share_id, actor=user, reason=reason)
