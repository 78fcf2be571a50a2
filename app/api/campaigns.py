"""Campaigns: a planned series of trials of one policy on one task."""

from typing import Literal

from fastapi import APIRouter, Response, status

from app.api._common import IdPath, Limit, Offset, OptionalId, OptionalSlug, Page, Reason
from app.deps import IfMatch, Reader, ResearcherUser, SessionDep
from app.models import CampaignCreate, CampaignPublic, CampaignUpdate
from app.services import campaigns

router = APIRouter(prefix="/campaigns", tags=["campaigns"])


@router.get("", response_model=Page[CampaignPublic])
def list_campaigns(session: SessionDep, user: Reader, task: OptionalSlug = None,
                   policy_id: OptionalId = None, status: Literal["open", "frozen"] | None = None,
                   offset: Offset = 0, limit: Limit = 100):
    """Campaigns, optionally of one task, policy or status."""
    items, total = campaigns.list_campaigns(session, task=task, policy_id=policy_id,
                                            status=status, offset=offset, limit=limit)
    return Page(items=[campaigns.campaign_public(session, c, viewer=user) for c in items],
                total=total, offset=offset, limit=limit)


@router.post("", response_model=CampaignPublic, status_code=status.HTTP_201_CREATED)
def create_campaign(data: CampaignCreate, session: SessionDep, user: ResearcherUser):
    """A new open campaign."""
    row = campaigns.create_campaign(session, data=data, actor=user)
    return campaigns.campaign_public(session, row, viewer=user)


@router.get("/{campaign_id}", response_model=CampaignPublic)
def get_campaign(campaign_id: IdPath, session: SessionDep, user: Reader, response: Response):
    """One campaign (ETag: its version)."""
    row = campaigns.get_campaign(session, campaign_id=campaign_id)
    response.headers["ETag"] = f'"{row.version}"'
    return campaigns.campaign_public(session, row, viewer=user)


@router.patch("/{campaign_id}", response_model=CampaignPublic)
def update_campaign(campaign_id: IdPath, data: CampaignUpdate, session: SessionDep,
                    user: ResearcherUser, if_match: IfMatch):
    """Edit a campaign; ``status: "frozen"`` stops new trials and edits."""
    row = campaigns.update_campaign(session, campaign_id=campaign_id, data=data,
                                    if_match=if_match, actor=user)
    return campaigns.campaign_public(session, row, viewer=user)


@router.delete("/{campaign_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_campaign(campaign_id: IdPath, session: SessionDep, user: ResearcherUser,
                    reason: Reason = ""):
    """Soft-delete a campaign and, with it, its trials."""
    campaigns.delete_campaign(session, campaign_id=campaign_id, actor=user, reason=reason)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
