"""Arenas: pairwise A/B evaluations (open, draw the next pair, record it whole, edit, reveal)
and their ranking. Below researcher, policies show as "A" and "B" until the arena is revealed;
a site reads its own raw pairs and those shared with it (``site_sight``), everyone the ranking."""

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, Response, status

from app.models import ArenaCreate, ArenaPublic, DrawPublic, HistoryPublic, PairCreate, PairPublic, PairUpdate
from app.services import arena_rankings, arenas
from app.web.api._common import IdPath
from app.web.deps import CacheDep, GraderUser, Reader, ResearcherUser, SessionDep, StationName

router = APIRouter(prefix="/arenas", tags=["arenas"])
Cut = Annotated[str | None, Query(max_length=2000, description="Only the pairs of this site / task.")]
Fit = Annotated[Literal["davidson", "task-aware"], Query(description=(
    "davidson (Bradley–Terry with ties), or task-aware (RoboArena: task buckets, offsets, EM; seconds to fit)"))]


@router.get("", response_model=list[ArenaPublic])
def list_arenas(session: SessionDep, user: Reader):
    """Every arena, newest first (pool names left out while it is blind to you)."""
    return arenas.list_arenas(session, viewer=user)


@router.post("", response_model=ArenaPublic, status_code=status.HTTP_201_CREATED)
def create_arena(data: ArenaCreate, session: SessionDep, user: ResearcherUser):
    """Open an arena over a pool of policies and tasks (rubric slugs and open-task sentences)."""
    arena = arenas.create_arena(session, data=data, actor=user)
    return arenas.arena_public(session, arena, user)


@router.get("/{arena_id}", response_model=ArenaPublic)
def get_arena(arena_id: IdPath, session: SessionDep, user: Reader):
    """One arena."""
    return arenas.arena_public(session, arenas.get_arena(session, arena_id=arena_id), user)


@router.post("/{arena_id}/draws", response_model=DrawPublic, status_code=status.HTTP_201_CREATED)
def draw_pair(arena_id: IdPath, session: SessionDep, user: GraderUser):
    """The next pair to run: A first, then B (balanced over pairs and over who runs first)."""
    draw = arenas.draw_pair(session, arena_id=arena_id, actor=user)
    return arenas.draw_public(session, draw, user)


@router.post("/{arena_id}/pairs", response_model=PairPublic, status_code=status.HTTP_201_CREATED)
def record_pair(arena_id: IdPath, data: PairCreate, session: SessionDep, user: GraderUser, station: StationName):
    """Record a drawn pair: both trials and the preference, all or nothing (it carries your site)."""
    pair = arenas.record_pair(session, arena_id=arena_id, data=data, actor=user, station=station)
    return arenas.pair_public(session, pair, user)


@router.get("/{arena_id}/pairs", response_model=list[PairPublic])
def list_pairs(arena_id: IdPath, session: SessionDep, user: Reader, station: StationName,
               limit: Annotated[int, Query(ge=1, le=1000)] = 100, site: Cut = None):
    """The arena's latest pairs you may read (your site's, shared ones, your own), newest first."""
    return arenas.list_pairs(session, arena_id=arena_id, viewer=user, limit=limit, station=station, site=site)


@router.get("/{arena_id}/pairs.csv", response_class=Response)
def pairs_file(arena_id: IdPath, session: SessionDep, user: Reader, station: StationName,
               site: Cut = None) -> Response:
    """Every pair you may read as CSV, oldest first (A and B while the arena is blind to you)."""
    text, name = arenas.pairs_export(session, arena_id=arena_id, viewer=user, station=station, site=site)
    return Response(text, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{name}"'})


@router.post("/{arena_id}/reveal", response_model=ArenaPublic)
def reveal(arena_id: IdPath, session: SessionDep, user: ResearcherUser):
    """Reveal the arena's policies and ranking to everyone."""
    return arenas.arena_public(session, arenas.reveal(session, arena_id=arena_id, actor=user), user)


@router.get("/{arena_id}/ranking")
def ranking(arena_id: IdPath, session: SessionDep, cache: CacheDep, user: Reader, site: Cut = None,
            task: Cut = None, fit: Fit = "davidson") -> dict:
    """Davidson abilities with intervals on abilities and ranks, who met whom, win rates, pairs
    still needed, and the HNS ranking beside it; or (``fit=task-aware``) the task-aware abilities
    with intervals and the task buckets (withheld until the arena is revealed)."""
    return arena_rankings.arena_ranking(session, arena_id=arena_id, viewer=user, cache=cache, site=site,
                                        task=task, fit=fit)


@router.get("/{arena_id}/ranking.{ext}", response_class=Response)
def ranking_file(arena_id: IdPath, ext: Annotated[str, Path(pattern=r"^[a-z]{1,8}$")], session: SessionDep,
                 cache: CacheDep, user: Reader, site: Cut = None, task: Cut = None,
                 fit: Fit = "davidson") -> Response:
    """The leaderboard (Davidson, or task-aware) as CSV, LaTeX (tex), Markdown (md) or JSON."""
    text, media_type, name = arena_rankings.ranking_export(session, arena_id=arena_id, viewer=user, cache=cache,
                                                           extension=ext, site=site, task=task, fit=fit)
    return Response(text, media_type=media_type, headers={"Content-Disposition": f'attachment; filename="{name}"'})


@router.get("/pairs/{pair_id}", response_model=PairPublic)
def get_pair(pair_id: IdPath, session: SessionDep, user: Reader, station: StationName):
    """One pair with both trials (404 for another site's pair not shared with yours)."""
    return arenas.pair_public(session, arenas.visible_pair(session, pair_id=pair_id, viewer=user,
                                                            station=station), user)


@router.patch("/pairs/{pair_id}", response_model=PairPublic)
def update_pair(pair_id: IdPath, data: PairUpdate, session: SessionDep, user: GraderUser, station: StationName):
    """Change a pair (its version and a reason; the history keeps the old values)."""
    pair = arenas.update_pair(session, pair_id=pair_id, data=data, actor=user, station=station)
    return arenas.pair_public(session, pair, user)


@router.get("/pairs/{pair_id}/history", response_model=list[HistoryPublic])
def pair_history(pair_id: IdPath, session: SessionDep, user: Reader, station: StationName):
    """Every change to the pair: who, when, why."""
    return arenas.pair_history(session, pair_id=pair_id, viewer=user, station=station)
