"""Many sites, one server: the one rule for which raw arena pairs a user may read.

**The rule lives here, and only here.** Labs write to one vitaceval; each user, and each robot
station (the name its station tokens carry), belongs to at most one site (``site_member``). A
pair recorded by a site member carries that site. A user below researcher reads a pair's raw
record (its two trials, scores, progress, preference, reason, initial condition, station,
grader, history) only when

- the pair names no site (a server that never names sites works as one lab), or
- it is their own site's (a station token reads as its station's site, else its user's), or
- a researcher shared that site's pairs with their site, in this arena or in every arena
  (``site_share``; each share and unshare is in the history), or
- they recorded it themselves.

Everyone who may read the arena reads its ranking, win rates, who met whom and pair counts,
over every site's pairs, cut by site or by task on request: those are numbers, not raw
trials. Researchers and admins read everything. A pair hidden from a viewer answers 404, as a
missing one does, and leaves every list and download of pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import false, or_, true
from sqlmodel import Session, select

from app.models import ArenaPair, SiteMember, SiteShare, User
from app.services.campaigns import sees_everything


@dataclass(frozen=True)
class SiteSight:
    """Whose raw pairs one viewer may read now."""

    everything: bool
    site: str | None = None
    user_id: int | None = None
    shared: frozenset[tuple[int, str]] = frozenset()  # (arena id or 0 for every arena, site)

    def sees(self, pair: ArenaPair) -> bool:
        """Whether this pair's raw record may be shown (module docstring)."""
        if self.everything or not pair.site or pair.site == self.site:
            return True
        if self.user_id is not None and pair.grader_id == self.user_id:
            return True
        return (pair.arena_id, pair.site) in self.shared or (0, pair.site) in self.shared

    def where(self, arena_id: int):
        """The same rule as a SQL condition on ``arena_pair`` rows of one arena."""
        if self.everything:
            return true()
        sites = sorted({s for scope, s in self.shared if scope in (0, arena_id)} | ({self.site} - {None}))
        mine = ArenaPair.grader_id == self.user_id if self.user_id is not None else false()
        return or_(ArenaPair.site == "", ArenaPair.site.in_(sites), mine)


EVERYTHING = SiteSight(everything=True)


def site_of(session: Session, viewer: User | None, *, station: str | None = None) -> str | None:
    """The viewer's site: the station's when asked with a station token of a site member, else the user's."""
    if station:
        found = session.exec(select(SiteMember.site).where(SiteMember.station == station)).first()
        if found is not None:
            return found
    if viewer is None or viewer.id is None:
        return None
    return session.exec(select(SiteMember.site).where(SiteMember.user_id == viewer.id)).first()


def site_sight(session: Session, viewer: User | None, *, station: str | None = None) -> SiteSight:
    """Whose raw pairs ``viewer`` (asking with ``station``'s token, if any) may read (two queries)."""
    if sees_everything(viewer):
        return EVERYTHING
    site = site_of(session, viewer, station=station)
    shared = frozenset()
    if site is not None:
        shared = frozenset((int(scope), s) for scope, s in session.exec(
            select(SiteShare.scope, SiteShare.site).where(SiteShare.with_site == site)).all())
    return SiteSight(everything=False, site=site, user_id=viewer.id if viewer is not None else None,
                     shared=shared)
