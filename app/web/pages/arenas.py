"""Arenas in the browser: the list, the arena page (run a pair as A and B; after the reveal the
leaderboard with intervals, who met whom, the win-rate heatmap and the HNS ranking beside it)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import ValidationError

from app.core.errors import AppError
from app.models import PairCreate
from app.services import arena_rankings, arenas
from app.services.site_sight import site_of
from app.web import charts
from app.web.deps import GraderUser, PageForm, Reader, ResearcherUser, SessionDep
from app.web.pages._common import cache, cached, checked_id, form_error
from app.web.pages._render import redirect, render
from app.web.pages._route import PageRoute

router = APIRouter(route_class=PageRoute, include_in_schema=False)


@router.get("/arenas")
def arena_list(request: Request, session: SessionDep, user: Reader):
    """Every arena with its pool size and pairs."""
    return render(request, "arenas/list.html", {"arenas": arenas.list_arenas(session, viewer=user)})


@router.get("/arenas/{arena_id}")
def arena_page(request: Request, arena_id: int, session: SessionDep, user: Reader, draw: int | None = None,
               site: str | None = None, task: str | None = None, fit: str | None = None):
    """The arena: the pair to run now, and the ranking once it may be shown (the task-aware one
    beside it when asked for: ``?fit=task-aware``)."""
    row = arenas.get_arena(session, arena_id=checked_id(arena_id))
    view = arenas.arena_public(session, row, user)
    board, withheld, figures, aware = None, None, {}, None
    try:
        board = arena_rankings.arena_ranking(session, arena_id=row.id, viewer=user, cache=cache(request),
                                             site=site or None, task=task or None)
        # plotly builds a figure in tens of milliseconds: keep it with the fit, per data version
        figures["wins"] = cached(request, ("arena-wins", row.id, row.data_version, site or "", task or ""),
                                 lambda: charts.to_json(charts.win_rate_heatmap(board["policies"],
                                                                                board["win_rates"])))
        if fit == "task-aware":
            aware = arena_rankings.arena_ranking(session, arena_id=row.id, viewer=user, cache=cache(request),
                                                 site=site or None, task=task or None, fit="task-aware")
    except AppError as exc:
        withheld = exc.message
    current = None
    if draw is not None:
        found = arenas.get_draw(session, draw_id=checked_id(draw), arena_id=row.id)
        current = arenas.draw_public(session, found, user) if found.pair_id is None else None
    return render(request, "arenas/arena.html", {
        "arena": view, "board": board, "aware": aware, "withheld": withheld, "figures": figures, "draw": current,
        "site": site or "", "task": task or "", "my_site": site_of(session, user),
        "pairs": arenas.list_pairs(session, arena_id=row.id, viewer=user, limit=20)})


@router.post("/arenas/{arena_id}/draw")
def draw_pair(request: Request, arena_id: int, session: SessionDep, user: GraderUser):
    """Hand out the next pair and show its form."""
    try:
        found = arenas.draw_pair(session, arena_id=checked_id(arena_id), actor=user)
    except AppError as exc:
        return redirect(request, f"/arenas/{arena_id}", flash=exc.message, kind="error")
    return redirect(request, f"/arenas/{arena_id}?draw={found.id}")


def _trial(form, side: str) -> dict:
    """One side's trial from the form: stage scores '3 2' or a progress score."""
    scores = str(form.get(f"{side}_scores", "")).split()
    progress = str(form.get(f"{side}_progress", "")).strip()
    if scores:
        return {"scores": [int(s) if s.isdigit() else -1 for s in scores]}
    return {"progress": float(progress) if progress.replace(".", "", 1).isdigit() else -1}


@router.post("/arenas/{arena_id}/pairs")
def record_pair(request: Request, arena_id: int, session: SessionDep, user: GraderUser, form: PageForm):
    """Record the drawn pair whole; a refused form says why and keeps the draw open."""
    draw_id = str(form.get("draw_id", ""))
    try:
        data = PairCreate(draw_id=int(draw_id) if draw_id.isdigit() else 0, task=str(form.get("task", "")),
                          a=_trial(form, "a"), b=_trial(form, "b"), preference=str(form.get("preference", "")),
                          reason=str(form.get("reason", "")),
                          initial_condition=str(form.get("initial_condition", "")),
                          station=str(form.get("station", "")), site=str(form.get("site", "")))
        arenas.record_pair(session, arena_id=checked_id(arena_id), data=data, actor=user)
    except (ValidationError, AppError) as exc:
        message, _ = form_error(exc)
        return redirect(request, f"/arenas/{arena_id}?draw={draw_id}", flash=message, kind="error")
    return redirect(request, f"/arenas/{arena_id}", flash="Pair recorded: both trials and the preference.")


@router.post("/arenas/{arena_id}/reveal")
def reveal(request: Request, arena_id: int, session: SessionDep, user: ResearcherUser):
    """Reveal the arena to everyone."""
    try:
        arenas.reveal(session, arena_id=checked_id(arena_id), actor=user)
    except AppError as exc:
        return redirect(request, f"/arenas/{arena_id}", flash=exc.message, kind="error")
    return redirect(request, f"/arenas/{arena_id}", flash="Arena revealed: policies and ranking are shown.")
