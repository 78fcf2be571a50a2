"""Sites in the browser (researchers): who belongs to which site, and whose raw arena pairs are
shared with whom. The rule itself: ``app.services.site_sight``."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import ValidationError

from app.core.errors import AppError
from app.models import MemberCreate, ShareCreate
from app.services import sites
from app.web.deps import PageForm, ResearcherUser, SessionDep
from app.web.pages._common import checked_id, form_error
from app.web.pages._render import redirect, render
from app.web.pages._route import PageRoute

router = APIRouter(route_class=PageRoute, include_in_schema=False)


def _text(form, name: str) -> str | None:
    return str(form.get(name, "")).strip() or None


@router.get("/sites")
def site_list(request: Request, session: SessionDep, user: ResearcherUser):
    """Every site with its users, stations, pairs and shares, and the forms that change them."""
    return render(request, "sites/list.html", {"sites": sites.sites(session), "members": sites.members(session)})


@router.post("/sites/members")
def add_member(request: Request, session: SessionDep, user: ResearcherUser, form: PageForm):
    """Put a user or a station in a site."""
    try:
        data = MemberCreate(site=_text(form, "site") or "", username=_text(form, "username"),
                            station=_text(form, "station"))
        sites.add_member(session, data=data, actor=user)
    except (ValidationError, AppError) as exc:
        return redirect(request, "/sites", flash=form_error(exc)[0], kind="error")
    return redirect(request, "/sites", flash=f"{data.username or data.station} is now in site {data.site}.")


@router.post("/sites/members/{member_id}/remove")
def remove_member(request: Request, member_id: int, session: SessionDep, user: ResearcherUser):
    """Take a user or a station out of its site."""
    try:
        sites.remove_member(session, member_id=checked_id(member_id), actor=user)
    except AppError as exc:
        return redirect(request, "/sites", flash=exc.message, kind="error")
    return redirect(request, "/sites", flash="Removed from the site.")


@router.post("/sites/shares")
def share(request: Request, session: SessionDep, user: ResearcherUser, form: PageForm):
    """Show one site's raw pairs to another, in one arena or in all."""
    try:
        arena = _text(form, "arena_id")
        data = ShareCreate(site=_text(form, "site") or "", with_site=_text(form, "with_site") or "",
                           arena_id=int(arena) if arena and arena.isdigit() else (0 if arena else None),
                           reason=_text(form, "reason") or "")
        sites.share(session, data=data, actor=user)
    except (ValidationError, AppError) as exc:
        return redirect(request, "/sites", flash=form_error(exc)[0], kind="error")
    return redirect(request, "/sites", flash=f"Site {data.site}'s pairs are shared with {data.with_site}.")


@router.post("/sites/shares/{share_id}/remove")
def unshare(request: Request, share_id: int, session: SessionDep, user: ResearcherUser, form: PageForm):
    """End a share."""
    try:
        sites.unshare(session, share_id=checked_id(share_id), actor=user, reason=_text(form, "reason") or "")
    except AppError as exc:
        return redirect(request, "/sites", flash=exc.message, kind="error")
    return redirect(request, "/sites", flash="Share ended.")
