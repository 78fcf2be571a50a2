"""Sites: who belongs to which (users and robot stations), what a researcher shares, and which
site a new pair carries. What a viewer may read is the rule of ``app.services.site_sight``.

Rules kept here: only researchers manage memberships and shares; a user or a station belongs
to one site at a time (moving it is a new membership, the old one leaves, both in the
history); a share names the two sites and, optionally, one arena. A pair recorded by a site
member carries the member's site; only researchers record pairs for a site they do not
belong to.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import delete, func
from sqlmodel import Session, select

from app.core.errors import Conflict, Forbidden, InvalidData, NotFound
from app.models import Arena, ArenaPair, MemberCreate, ShareCreate, SiteMember, SiteShare, User
from app.services._base import commit, record, unit_of_work
from app.services.campaigns import sees_everything
from app.services.site_sight import site_of
from app.services.users import get_user


@unit_of_work
def add_member(session: Session, *, data: MemberCreate, actor: User | None) -> SiteMember:
    """Put a user or a station in a site (it leaves any site it was in)."""
    if (data.username is None) == (data.station is None):
        raise InvalidData("name either a 'username' or a 'station' to add to the site")
    user = get_user(session, username=data.username) if data.username is not None else None
    found = session.exec(select(SiteMember).where(
        SiteMember.user_id == user.id if user is not None else SiteMember.station == data.station)).first()
    who = {"username": data.username} if user is not None else {"station": data.station}
    if found is not None:
        if found.site == data.site:
            raise Conflict(f"{_who(who)} is already in site '{data.site}'")
        record(session, entity="site_member", entity_id=found.id, action="delete",
               changes={"site": found.site, **who}, actor=actor, reason=f"moved to site '{data.site}'")
        session.delete(found)
        session.flush()
    member = SiteMember(site=data.site, user_id=user.id if user is not None else None, station=data.station,
                        created_by_id=actor.id if actor else None)
    session.add(member)
    session.flush()
    record(session, entity="site_member", entity_id=member.id, action="create",
           changes={"site": data.site, **who}, actor=actor)
    commit(session)
    return member


@unit_of_work
def remove_member(session: Session, *, member_id: int, actor: User | None) -> None:
    """Take a user or a station out of its site."""
    member = session.get(SiteMember, member_id)
    if member is None:
        raise NotFound(f"no site member with id {member_id}")
    record(session, entity="site_member", entity_id=member.id, action="delete",
           changes={"site": member.site, **_member_names(session, [member])[member.id]}, actor=actor)
    session.delete(member)
    commit(session)


@unit_of_work
def share(session: Session, *, data: ShareCreate, actor: User | None) -> SiteShare:
    """Show ``data.site``'s raw pairs to ``data.with_site`` (in one arena, or in all)."""
    if data.site == data.with_site:
        raise InvalidData("a site always reads its own pairs: name two different sites")
    if data.arena_id is not None and session.get(Arena, data.arena_id) is None:
        raise NotFound(f"no arena with id {data.arena_id}")
    scope = data.arena_id or 0
    if session.exec(select(SiteShare.id).where(SiteShare.site == data.site, SiteShare.with_site == data.with_site,
                                               SiteShare.scope == scope)).first() is not None:
        raise Conflict(f"site '{data.site}' already shares its pairs with '{data.with_site}' "
                       f"{_where(data.arena_id)}")
    row = SiteShare(site=data.site, with_site=data.with_site, arena_id=data.arena_id, scope=scope,
                    created_by_id=actor.id if actor else None)
    session.add(row)
    session.flush()
    record(session, entity="site_share", entity_id=row.id, action="create", actor=actor, reason=data.reason,
           changes={"site": row.site, "with_site": row.with_site, "arena_id": row.arena_id})
    commit(session)
    return row


@unit_of_work
def unshare(session: Session, *, share_id: int, actor: User | None, reason: str = "") -> None:
    """End a share (the history keeps it)."""
    row = session.get(SiteShare, share_id)
    if row is None:
        raise NotFound(f"no share with id {share_id}")
    record(session, entity="site_share", entity_id=row.id, action="delete", actor=actor, reason=reason,
           changes={"site": row.site, "with_site": row.with_site, "arena_id": row.arena_id})
    session.execute(delete(SiteShare).where(SiteShare.id == row.id))
    commit(session)


def pair_site(session: Session, *, actor: User | None, station: str | None, given: str) -> str:
    """The site a new pair carries: the recorder's (or their station's); ``given`` only from a
    researcher who belongs to no site, or the command line."""
    mine = site_of(session, actor, station=station)
    given = given.strip()
    if mine is not None:
        if given and given != mine:
            raise InvalidData(f"you record pairs for site '{mine}': leave 'site' empty or give '{mine}'")
        return mine
    if given and actor is not None and not sees_everything(actor):
        raise Forbidden(f"you belong to no site, so you cannot record pairs for '{given}': leave 'site' "
                        "empty, or ask a researcher to add you to the site", code="not_a_member")
    return given


# --- read models -------------------------------------------------------------------------------


def members(session: Session) -> list[dict[str, Any]]:
    """Every membership, by site."""
    rows = list(session.exec(select(SiteMember).order_by(SiteMember.site, SiteMember.id)).all())
    names = _member_names(session, rows)
    return [{"id": m.id, "site": m.site, **names[m.id], "created_at": m.created_at} for m in rows]


def shares(session: Session) -> list[dict[str, Any]]:
    """Every share, oldest first."""
    return [{"id": s.id, "site": s.site, "with_site": s.with_site, "arena_id": s.arena_id,
             "created_at": s.created_at}
            for s in session.exec(select(SiteShare).order_by(SiteShare.id)).all()]


def sites(session: Session) -> list[dict[str, Any]]:
    """Every site named by a member, a share or a pair: its users, stations, pairs and shares."""
    listed = members(session)
    given = shares(session)
    counts = dict(session.exec(select(ArenaPair.site, func.count()).where(ArenaPair.site != "")
                               .group_by(ArenaPair.site)).all())
    names = sorted({m["site"] for m in listed} | {s["site"] for s in given} | {s["with_site"] for s in given}
                   | set(counts))
    return [{"name": n, "users": [m["username"] for m in listed if m["site"] == n and m["username"]],
             "stations": [m["station"] for m in listed if m["site"] == n and m["station"]],
             "pairs": int(counts.get(n, 0)), "shared_with": [s for s in given if s["site"] == n]} for n in names]


def _member_names(session: Session, rows: list[SiteMember]) -> dict[int, dict[str, str | None]]:
    ids = [m.user_id for m in rows if m.user_id is not None]
    users = dict(session.exec(select(User.id, User.username).where(User.id.in_(ids))).all()) if ids else {}
    return {m.id: {"username": users.get(m.user_id), "station": m.station} for m in rows}


def _who(who: dict) -> str:
    return f"user '{who['username']}'" if "username" in who else f"station '{who['station']}'"


def _where(arena_id: int | None) -> str:
    return f"in arena {arena_id}" if arena_id is not None else "in every arena"
